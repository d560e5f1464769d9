//! The in-process actor behind `strata train`: the same [`Collector`] a remote actor runs,
//! called synchronously, so one process with one seed gives one exact result.

use crate::snapshot::{Checkpointable, Snapshot, SnapshotError};
use candle_core::Tensor;
use strata_actor::Collector;
use strata_nn::Policy;
use strata_transport::{TransitionBatch, TransitionSource, TransportError, WeightsSink};

pub struct LocalActor {
    collector: Collector,
    policy: Policy,
    version: u64,
}

impl LocalActor {
    pub fn new(collector: Collector, policy: Policy) -> Self {
        Self {
            collector,
            policy,
            version: 0,
        }
    }
}

impl TransitionSource for LocalActor {
    fn next_transitions(&mut self, count: usize) -> Result<TransitionBatch, TransportError> {
        self.collector
            .collect(&self.policy, count, self.version)
            .map_err(|e| TransportError::Collect(Box::new(e)))
    }
}

impl WeightsSink for LocalActor {
    fn publish(
        &mut self,
        version: u64,
        weights: &[(String, Tensor)],
    ) -> Result<(), TransportError> {
        self.policy
            .set_weights(weights)
            .map_err(|e| TransportError::Weights(Box::new(e)))?;
        self.version = version;
        Ok(())
    }
}

impl Checkpointable for LocalActor {
    fn save(&self, snap: &mut Snapshot) -> Result<(), SnapshotError> {
        snap.put("actor/collector", &self.collector.state())?;
        snap.put("actor/version", &self.version)
    }

    fn restore(&mut self, snap: &Snapshot) -> Result<(), SnapshotError> {
        let state = snap.get("actor/collector")?;
        self.collector
            .restore(state)
            .map_err(|e| SnapshotError::Restore {
                name: "actor/collector".into(),
                source: Box::new(e),
            })?;
        self.version = snap.get("actor/version")?;
        Ok(())
    }
}
