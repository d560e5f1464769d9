//! The control plane of strata. [`registry`] keeps every run, its state history, layers,
//! checkpoints, last metrics and processes in an embedded SQLite database; [`launcher`]
//! starts a run's learner and actor processes on this host, reaps them and stops them;
//! [`server`] is the `Runs` gRPC service on top of both.

pub mod launcher;
pub mod registry;
pub mod server;
