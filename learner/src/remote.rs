//! The learner's end when its actors are separate processes on this host: transitions in
//! and policy weights out over iceoryx2 shared memory.

use crate::run::Actors;
use candle_core::Tensor;
use strata_transport::shm::{ShmConfig, StreamStats, TransitionSubscriber, WeightsPublisher};
use strata_transport::{TransitionBatch, TransitionSource, TransportError, WeightsSink};

pub struct ShmActors {
    transitions: TransitionSubscriber,
    weights: WeightsPublisher,
    last_logged: StreamStats,
}

impl ShmActors {
    pub fn new(
        config: &ShmConfig,
        dims: (usize, usize, usize, usize),
        policy_bytes: usize,
    ) -> Result<Self, TransportError> {
        Ok(Self {
            transitions: TransitionSubscriber::new(config, dims)?,
            weights: WeightsPublisher::new(config, policy_bytes)?,
            last_logged: StreamStats::default(),
        })
    }
}

impl TransitionSource for ShmActors {
    fn next_transitions(&mut self, count: usize) -> Result<TransitionBatch, TransportError> {
        let weights = &self.weights;
        // While waiting, hand the newest weights to actors that joined since the last publish.
        let batch = self.transitions.next_transitions_with(count, &mut || {
            if let Err(e) = weights.update_connections() {
                tracing::warn!(error = %e, "weights connections");
            }
        })?;
        let stats = self.transitions.stats();
        if (
            stats.gaps,
            stats.duplicates,
            stats.rejected,
            stats.incarnations,
        ) != (
            self.last_logged.gaps,
            self.last_logged.duplicates,
            self.last_logged.rejected,
            self.last_logged.incarnations,
        ) {
            tracing::info!(?stats, "transition stream");
            self.last_logged = stats;
        }
        Ok(batch)
    }
}

impl WeightsSink for ShmActors {
    fn publish(
        &mut self,
        version: u64,
        weights: &[(String, Tensor)],
    ) -> Result<(), TransportError> {
        self.weights.publish(version, weights)
    }
}

impl Actors for ShmActors {}
