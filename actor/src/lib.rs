//! The rollout side of strata.
//!
//! An actor steps environments ([`env`]), draws a skill `z` every `T` steps and
//! normalises states by the state the skill started in ([`rollout`]), and runs the
//! skill-conditioned policy ([`policy`]) to choose actions. The learner reads what it
//! collects through a [`transport::TransitionSource`] and sends it weights through a
//! [`transport::WeightsSink`]; it never knows whether those are an in-process call,
//! shared memory or a network stream.

pub mod config;
pub mod env;
pub mod hierarchy;
pub mod nn;
pub mod policy;
pub mod rng;
pub mod rollout;
pub mod skill;
pub mod transport;

pub use config::Config;
pub use env::{EnvConfig, EnvError, Environment};
pub use hierarchy::{FrozenStack, LowerActions};
pub use policy::Policy;
pub use rng::Rng;
pub use rollout::{Collector, CollectorState, RolloutConfig};
pub use skill::SkillPrior;
pub use transport::TransitionBatch;
