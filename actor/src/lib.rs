//! The rollout side of strata.
//!
//! An actor steps environments ([`env`]), draws a skill `z` every `T` steps and
//! normalises states by the state the skill started in ([`rollout`]), and runs the
//! skill-conditioned policy ([`policy`]) to choose actions. What it collects leaves
//! through a [`transport::TransitionSink`]; the learner never knows whether that
//! sink is an in-process call, shared memory or a network stream.

pub mod env;
pub mod nn;
pub mod policy;
pub mod rng;
pub mod rollout;
pub mod skill;
pub mod transport;

pub use env::{EnvConfig, EnvError, Environment};
pub use policy::Policy;
pub use rng::Rng;
pub use rollout::{Collector, CollectorState, RolloutConfig};
pub use skill::SkillPrior;
pub use transport::TransitionBatch;
