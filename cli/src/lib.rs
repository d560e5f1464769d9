//! The `strata` command line (`src/main.rs`) and the process binaries (`src/bin/`:
//! `strata-coordinator`, `strata-learner`, `strata-actor`) share how they start, stop and
//! exit, and how a run process joins the coordinator that launched it ([`process`]); the
//! coordinator in the foreground ([`up`]), with the dashboard's skill explorer
//! ([`explore`]); a worker that runs a coordinator's jobs ([`worker`]).

pub mod explore;
pub mod process;
pub mod up;
pub mod worker;
