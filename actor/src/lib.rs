//! The rollout side of strata.
//!
//! An actor steps environments ([`env`]), draws a skill `z` every `T` steps and
//! normalises states by the state the skill started in ([`rollout`], [`state_norm`]), executes
//! the frozen layers below the one in training ([`hierarchy`]), and runs the skill-conditioned
//! policy to choose actions. An actor process sends what it collects to the learner through a
//! transition sink and takes weights from a weights source ([`worker`]); it never knows
//! whether those are an in-process call, shared memory or a network stream.

pub mod env;
pub mod hierarchy;
pub mod rollout;
pub mod state_norm;
pub mod task;
pub mod worker;

pub use env::{EnvError, Environment};
pub use hierarchy::{FrozenLayer, FrozenLayerError, FrozenStack, Stepping, load_frozen};
pub use rollout::{Collector, CollectorState, RolloutConfig, RolloutError, acting_policy};
