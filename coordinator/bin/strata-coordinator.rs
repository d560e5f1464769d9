//! `strata-coordinator`: the gRPC control plane. It serves `strata.v1.Runs`, launches each
//! run's learner and actors on this host, and keeps the run registry under `--data-dir`.

use anyhow::{Context, Result};
use clap::Parser;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;
use strata_coordinator::server::{Binaries, Coordinator};
use strata_proto::v1::runs_server::RunsServer;

#[derive(Parser)]
#[command(name = "strata-coordinator", version, about = "The strata control plane (gRPC)")]
struct Args {
    /// Registry, run configs, logs and run directories live here.
    #[arg(long, default_value = "strata-data")]
    data_dir: PathBuf,
    /// Address to serve gRPC on; port 0 picks a free one (printed on stdout).
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: SocketAddr,
}

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::try_from_env("STRATA_LOG").unwrap_or_else(|_| "warn".into())).with_writer(std::io::stderr).init();
    let args = Args::parse();
    let bins = Binaries::beside_current_exe().context("locating strata-learner and strata-actor")?;
    let coordinator = Coordinator::new(&args.data_dir, bins).with_context(|| format!("opening {}", args.data_dir.display()))?;
    let listener = tokio::net::TcpListener::bind(args.listen).await.with_context(|| format!("listening on {}", args.listen))?;
    println!("strata-coordinator listening on {}", listener.local_addr()?);

    let follower = coordinator.clone();
    tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_millis(200));
        loop {
            every.tick().await;
            let c = follower.clone();
            let _ = tokio::task::spawn_blocking(move || c.tick()).await;
        }
    });

    let shutdown = async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending().await } } => {}
        }
    };
    tonic::transport::Server::builder()
        .add_service(RunsServer::new(coordinator.clone()))
        .serve_with_incoming_shutdown(tokio_stream::wrappers::TcpListenerStream::new(listener), shutdown)
        .await
        .context("serving gRPC")?;
    let c = coordinator.clone();
    tokio::task::spawn_blocking(move || c.shutdown()).await?;
    Ok(())
}
