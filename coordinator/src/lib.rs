//! The control plane of strata. [`registry`] keeps every run, its state history, layers,
//! checkpoints, last metrics and processes in an embedded SQLite database; [`launcher`]
//! starts a run's learner and actor processes on this host, reaps them and stops them, and
//! [`workers`] hands them as jobs to long-lived workers instead (`strata up --workers`);
//! [`server`] is the `Runs` and `Members` gRPC services on top of both, [`http`] the
//! dashboard and `/metrics` beside them, [`telemetry`] what `/metrics` counts; [`data_dir`]
//! is where it keeps all that. It reads configs and frozen layers through `strata-core`, and links
//! no MuJoCo, candle or shared memory: the skill explorer's rollouts come through
//! [`explore::Explorer`], which the binaries supply.

pub mod data_dir;
pub mod explore;
pub mod http;
pub mod launcher;
pub mod registry;
pub mod role;
pub mod server;
pub mod telemetry;
pub mod workers;
