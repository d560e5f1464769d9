//! The seams between actors and the learner.
//!
//! ```text
//! loop {                                        // learner
//!     let batch = source.next_transitions(M)?;  // actors' data, however it travels
//!     train(batch);
//!     weights.publish(version, &policy_tensors)?;
//! }
//! ```
//! `strata train` puts an in-process actor behind both traits; the distributed runtime
//! puts shared memory or gRPC there. The algorithm code only sees the traits.

use candle_core::Tensor;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("transport closed: {0}")]
    Closed(String),
    #[error("collecting transitions: {0}")]
    Collect(String),
}

/// A batch of transitions `(x, z, a, x', done)`, each field row-major with one row per transition.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionBatch {
    pub obs_dim: usize,
    pub skill_dim: usize,
    pub action_dim: usize,
    /// The (state-normalised) observation the action was chosen in.
    pub obs: Vec<f32>,
    pub skill: Vec<f32>,
    pub action: Vec<f32>,
    /// The (state-normalised, same `s0`) observation the action led to.
    pub next_obs: Vec<f32>,
    /// 1 for the last transition of a skill or episode: the SAC target never bootstraps past it.
    pub done: Vec<f32>,
    /// Which policy version produced this batch.
    pub policy_version: u64,
}

impl TransitionBatch {
    pub fn new(obs_dim: usize, skill_dim: usize, action_dim: usize) -> Self {
        Self { obs_dim, skill_dim, action_dim, ..Default::default() }
    }

    pub fn len(&self) -> usize {
        self.done.len()
    }

    pub fn is_empty(&self) -> bool {
        self.done.is_empty()
    }

    pub fn push(&mut self, obs: &[f32], skill: &[f32], action: &[f32], next_obs: &[f32], done: bool) {
        self.obs.extend_from_slice(obs);
        self.skill.extend_from_slice(skill);
        self.action.extend_from_slice(action);
        self.next_obs.extend_from_slice(next_obs);
        self.done.push(if done { 1.0 } else { 0.0 });
    }
}

/// Where a learner gets transitions from.
pub trait TransitionSource {
    /// Block until `count` fresh transitions are available and return them.
    fn next_transitions(&mut self, count: usize) -> Result<TransitionBatch, TransportError>;
}

/// Where a learner sends the policy weights actors act with.
pub trait WeightsSink {
    fn publish(&mut self, version: u64, weights: &[(String, Tensor)]) -> Result<(), TransportError>;
}
