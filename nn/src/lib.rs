//! The networks both sides of a run hold: multi-layer perceptrons from named, seedably
//! initialised candle variables ([`mlp`]), and the skill-conditioned tanh-Gaussian policy
//! `pi(a | x, z)` ([`policy`]) that actors act with and the learner trains.

pub mod mlp;
pub mod policy;

pub use mlp::{Mlp, matrix};
pub use policy::{Policy, PolicySample, WeightsError};
