//! `strata-coordinator`: the gRPC control plane. It serves `strata.v1.Runs` (and the
//! internal `Members`, health and reflection), launches each run's learner and actors on
//! this host, and keeps the run registry under `--data-dir`. `strata up` runs the same.

#[path = "../../cli/src/preamble.rs"]
mod preamble;

use anyhow::{Context, Result};
use clap::Parser;
use std::net::SocketAddr;
use std::path::PathBuf;
use strata_coordinator::server::{Binaries, ServeOptions, serve};

#[derive(Parser)]
#[command(
    name = "strata-coordinator",
    version,
    about = "The strata control plane (gRPC)"
)]
struct Args {
    /// Registry, run configs, logs and run directories live here.
    #[arg(long, default_value = "strata-data")]
    data_dir: PathBuf,
    /// Address to serve gRPC on; port 0 picks a free one (printed on stdout).
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: SocketAddr,
    /// Actor processes of a run that does not ask for a number.
    #[arg(long, default_value_t = 2)]
    actors: u32,
}

#[tokio::main]
async fn main() -> Result<()> {
    preamble::init();
    let args = Args::parse();
    let bins =
        Binaries::beside_current_exe().context("locating strata-learner and strata-actor")?;
    let opts = ServeOptions {
        data_dir: args.data_dir.clone(),
        listen: args.listen,
        bins,
        default_actors: args.actors,
    };
    serve(
        opts,
        |addr| println!("strata-coordinator listening on {addr}"),
        preamble::shutdown_signal(),
    )
    .await
    .with_context(|| {
        format!(
            "coordinator on {} with data dir {}",
            args.listen,
            args.data_dir.display()
        )
    })
}
