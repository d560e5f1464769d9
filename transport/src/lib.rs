//! The seams between actors and the learner, and what stands behind them.
//!
//! ```text
//! loop {                                          // learner
//!     let batch = source.next_transitions(M)?;    // actors' data, however it travels
//!     train(batch);
//!     weights.publish(version, &policy_tensors)?;
//! }
//! loop {                                          // actor
//!     if let Some((version, w)) = weights.latest()? { policy.set_weights(&w)?; }
//!     sink.send(&collect(&policy, version))?;
//! }
//! ```
//! `strata train` puts an in-process actor behind the learner's two traits; actor and
//! learner processes on one host put iceoryx2 shared memory there ([`shm`]), and actors on
//! other hosts gRPC streams ([`grpc`]); the learner takes from both at once, actor slot by
//! actor slot ([`intake`]). The algorithm code only sees the traits. [`wire`] is what a
//! batch looks like in shared memory and on a gRPC stream.

mod batch;
pub mod grpc;
pub mod intake;
pub mod shm;
pub mod wire;

pub use batch::{FIELD_NAMES, TransitionBatch};

use candle_core::Tensor;
use std::time::Duration;

/// Named weights, as a policy holds them.
pub type Weights = Vec<(String, Tensor)>;

/// Boxed errors of what stands behind a seam (an environment, a policy, a channel).
pub type Cause = Box<dyn std::error::Error + Send + Sync>;

/// Who is at the other end of a stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Peer {
    Learner,
    Actors,
    /// One actor slot, which a learner in lockstep waits for.
    Actor(u32),
}

impl std::fmt::Display for Peer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Peer::Learner => f.write_str("learner"),
            Peer::Actors => f.write_str("actors"),
            Peer::Actor(slot) => write!(f, "actor {slot} (collect.lockstep_actors waits for it)"),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// Nobody was at the other end within the timeout.
    #[error("no {peer} at the other end within {waited:?}")]
    NoPeer { peer: Peer, waited: Duration },
    /// The other end did not take a batch within the timeout (it is behind, or died).
    #[error(
        "the {peer} did not take the batch within {waited:?} (it is behind, or died); the batch is lost"
    )]
    Undelivered { peer: Peer, waited: Duration },
    /// The process was asked to stop while it waited.
    #[error("asked to stop while waiting for the {0}")]
    Aborted(Peer),
    #[error("a batch of {count} transitions is larger than the stream's max_batch {max}")]
    TooLarge { count: usize, max: usize },
    /// The channel itself failed (shared memory, a network stream).
    #[error("{what}: {cause}")]
    Channel { what: &'static str, cause: Cause },
    /// Collecting the transitions failed (an environment or the policy).
    #[error("collecting transitions: {0}")]
    Collect(#[source] Cause),
    /// Weights that do not decode or do not fit the policy.
    #[error("policy weights: {0}")]
    Weights(#[source] Cause),
}

/// Where a learner gets transitions from.
pub trait TransitionSource {
    /// Block until `count` fresh transitions are available and return them.
    fn next_transitions(&mut self, count: usize) -> Result<TransitionBatch, TransportError>;
}

/// Where a learner sends the policy weights actors act with.
pub trait WeightsSink {
    fn publish(&mut self, version: u64, weights: &[(String, Tensor)])
    -> Result<(), TransportError>;
}

/// Where an actor sends what it collected. A send waits while the learner is behind
/// (backpressure), but only so long.
pub trait TransitionSink {
    fn send(&mut self, batch: &TransitionBatch) -> Result<(), TransportError>;
}

/// Where an actor gets the learner's newest weights.
pub trait WeightsSource {
    /// The newest weights published since the last call, with their version, if any.
    fn latest(&mut self) -> Result<Option<(u64, Weights)>, TransportError>;
}
