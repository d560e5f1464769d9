//! The learner's end when its actors are separate processes: transitions in over iceoryx2
//! shared memory (actors that reach it) and gRPC streams (the others), taken actor slot by
//! actor slot, and policy weights out over both.

use crate::run::Actors;
use candle_core::Tensor;
use std::sync::{Arc, Mutex};
use strata_transport::grpc::{GrpcInbox, GrpcPublisher};
use strata_transport::intake::{Inbox, Intake, StreamStats};
use strata_transport::shm::{ShmConfig, ShmInbox, WeightsPublisher, serialise_weights};
use strata_transport::{TransitionBatch, TransitionSource, TransportError, WeightsSink};

/// Batches taken from each actor slot so far, shared with whoever reports them.
pub type Tally = Arc<Mutex<Vec<u64>>>;

pub struct RemoteActors {
    intake: Intake,
    shm_weights: WeightsPublisher,
    grpc_weights: Option<GrpcPublisher>,
    tally: Tally,
    last_logged: StreamStats,
}

impl RemoteActors {
    /// `dims`: (obs, skill, action, disc) widths; `policy_bytes`: one serialised policy;
    /// `grpc`: the gRPC streams' server, if actors may stream.
    pub fn new(
        config: &ShmConfig,
        dims: (usize, usize, usize, usize),
        policy_bytes: usize,
        grpc: Option<GrpcInbox>,
        tally: Tally,
    ) -> Result<Self, TransportError> {
        let grpc_weights = grpc.as_ref().map(GrpcInbox::publisher);
        let mut inboxes: Vec<Box<dyn Inbox>> = vec![Box::new(ShmInbox::new(config)?)];
        inboxes.extend(grpc.map(|g| Box::new(g) as Box<dyn Inbox>));
        Ok(Self {
            intake: Intake::new(
                config.expected(dims),
                config.max_actors,
                config.max_batch,
                config.receive_timeout,
                inboxes,
            )
            .lockstep(config.lockstep_actors),
            shm_weights: WeightsPublisher::new(config, policy_bytes)?,
            grpc_weights,
            tally,
            last_logged: StreamStats::default(),
        })
    }
}

impl TransitionSource for RemoteActors {
    fn next_transitions(&mut self, count: usize) -> Result<TransitionBatch, TransportError> {
        let weights = &self.shm_weights;
        // While waiting, hand the newest weights to actors that joined since the last publish.
        let batch = self.intake.next_transitions_with(count, &mut || {
            if let Err(e) = weights.update_connections() {
                tracing::warn!(error = %e, "weights connections");
            }
        })?;
        *self.tally.lock().unwrap_or_else(|e| e.into_inner()) = self.intake.batches_by_actor();
        let stats = self.intake.stats();
        let (now, then) = (stats, self.last_logged);
        if (now.gaps, now.duplicates, now.rejected, now.incarnations)
            != (then.gaps, then.duplicates, then.rejected, then.incarnations)
        {
            tracing::info!(?stats, "transition stream");
            self.last_logged = stats;
        }
        Ok(batch)
    }
}

impl WeightsSink for RemoteActors {
    fn publish(
        &mut self,
        version: u64,
        weights: &[(String, Tensor)],
    ) -> Result<(), TransportError> {
        let bytes = serialise_weights(weights)?;
        self.shm_weights.publish_bytes(version, &bytes)?;
        if let Some(grpc) = &self.grpc_weights {
            grpc.publish_bytes(version, bytes);
        }
        Ok(())
    }
}

impl Actors for RemoteActors {}
