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

pub mod shm;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("transport closed: {0}")]
    Closed(String),
    #[error("collecting transitions: {0}")]
    Collect(String),
}

/// A batch of transitions `(x, z, a, x', d', done, steps_left)`, each field row-major with one row per transition.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionBatch {
    pub obs_dim: usize,
    pub skill_dim: usize,
    pub action_dim: usize,
    /// Width of `disc_next`.
    pub disc_dim: usize,
    /// The (state-normalised) observation the action was chosen in.
    pub obs: Vec<f32>,
    pub skill: Vec<f32>,
    pub action: Vec<f32>,
    /// The (state-normalised, same `s0`) observation the action led to.
    pub next_obs: Vec<f32>,
    /// What the discriminator sees of the state the action led to (`discriminator.obs`,
    /// normalised by the same `s0`); `next_obs` itself unless a filter is set.
    pub disc_next: Vec<f32>,
    /// 1 for the last transition of a skill or episode: the SAC target never bootstraps past it.
    pub done: Vec<f32>,
    /// Transitions left in the current skill, this one included (1 where `done`). With
    /// `gamma = 1` the critic's target, the reward left in the skill, depends on it.
    pub steps_left: Vec<f32>,
    /// Which policy version produced this batch.
    pub policy_version: u64,
}

impl TransitionBatch {
    pub fn new(obs_dim: usize, skill_dim: usize, action_dim: usize, disc_dim: usize) -> Self {
        Self {
            obs_dim,
            skill_dim,
            action_dim,
            disc_dim,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.done.len()
    }

    pub fn is_empty(&self) -> bool {
        self.done.is_empty()
    }

    /// Append one transition; it ends its skill (`done`) when `steps_left` is 1.
    pub fn push(
        &mut self,
        obs: &[f32],
        skill: &[f32],
        action: &[f32],
        next_obs: &[f32],
        disc_next: &[f32],
        steps_left: usize,
    ) {
        self.obs.extend_from_slice(obs);
        self.skill.extend_from_slice(skill);
        self.action.extend_from_slice(action);
        self.next_obs.extend_from_slice(next_obs);
        self.disc_next.extend_from_slice(disc_next);
        self.done.push(if steps_left <= 1 { 1.0 } else { 0.0 });
        self.steps_left.push(steps_left as f32);
    }

    /// Append row `i` of `other`.
    pub fn push_row(&mut self, other: &TransitionBatch, i: usize) {
        let (o, z, a, d) = (
            other.obs_dim,
            other.skill_dim,
            other.action_dim,
            other.disc_dim,
        );
        self.push(
            &other.obs[i * o..(i + 1) * o],
            &other.skill[i * z..(i + 1) * z],
            &other.action[i * a..(i + 1) * a],
            &other.next_obs[i * o..(i + 1) * o],
            &other.disc_next[i * d..(i + 1) * d],
            other.steps_left[i] as usize,
        );
    }

    /// Append all of `other`; the result's policy version is the older of the two (the lag that counts).
    pub fn append(&mut self, other: &TransitionBatch) {
        self.policy_version = if self.is_empty() {
            other.policy_version
        } else {
            self.policy_version.min(other.policy_version)
        };
        self.obs.extend_from_slice(&other.obs);
        self.skill.extend_from_slice(&other.skill);
        self.action.extend_from_slice(&other.action);
        self.next_obs.extend_from_slice(&other.next_obs);
        self.disc_next.extend_from_slice(&other.disc_next);
        self.done.extend_from_slice(&other.done);
        self.steps_left.extend_from_slice(&other.steps_left);
    }

    /// Remove and return the first `n` transitions (all of them if there are fewer).
    pub fn split_off_front(&mut self, n: usize) -> TransitionBatch {
        let n = n.min(self.len());
        let (o, z, a, d) = (self.obs_dim, self.skill_dim, self.action_dim, self.disc_dim);
        let front = |v: &mut Vec<f32>, w: usize| -> Vec<f32> { v.drain(..n * w).collect() };
        TransitionBatch {
            obs_dim: o,
            skill_dim: z,
            action_dim: a,
            disc_dim: d,
            obs: front(&mut self.obs, o),
            skill: front(&mut self.skill, z),
            action: front(&mut self.action, a),
            next_obs: front(&mut self.next_obs, o),
            disc_next: front(&mut self.disc_next, d),
            done: front(&mut self.done, 1),
            steps_left: front(&mut self.steps_left, 1),
            policy_version: self.policy_version,
        }
    }

    /// Overwrite row `i` with row `j` of `other`.
    pub fn set_row(&mut self, i: usize, other: &TransitionBatch, j: usize) {
        let (o, z, a, d) = (self.obs_dim, self.skill_dim, self.action_dim, self.disc_dim);
        self.obs[i * o..(i + 1) * o].copy_from_slice(&other.obs[j * o..(j + 1) * o]);
        self.skill[i * z..(i + 1) * z].copy_from_slice(&other.skill[j * z..(j + 1) * z]);
        self.action[i * a..(i + 1) * a].copy_from_slice(&other.action[j * a..(j + 1) * a]);
        self.next_obs[i * o..(i + 1) * o].copy_from_slice(&other.next_obs[j * o..(j + 1) * o]);
        self.disc_next[i * d..(i + 1) * d].copy_from_slice(&other.disc_next[j * d..(j + 1) * d]);
        self.done[i] = other.done[j];
        self.steps_left[i] = other.steps_left[j];
    }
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
