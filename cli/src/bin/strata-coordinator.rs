//! `strata-coordinator`: the gRPC control plane. It serves `strata.v1.Runs` (and the
//! internal `Members`, health and reflection), launches each run's learner and actors on
//! this host, and keeps the run registry under `--data-dir`. `strata up` runs the same.

use clap::Parser;
use std::process::ExitCode;
use strata_cli::process::{self, ENVIRONMENT, EXIT_CODES};
use strata_cli::up::{UpArgs, up};

#[derive(Parser)]
#[command(
    name = "strata-coordinator",
    version,
    about = "The strata control plane (gRPC)",
    after_help = format!("{ENVIRONMENT}\n\n{EXIT_CODES}")
)]
struct Args {
    #[command(flatten)]
    up: UpArgs,
}

fn main() -> ExitCode {
    process::init();
    process::exit(up(Args::parse().up))
}
