//! A coordinator in the foreground: `strata up` and `strata-coordinator` are the same.

use crate::process;
use anyhow::{Context, Result};
use std::net::SocketAddr;
use std::path::PathBuf;
use strata_coordinator::server::{
    Binaries, Limits, Listening, ServeAuth, ServeOptions, ServeTls, serve,
};
use strata_proto::auth::Token;

#[derive(clap::Args)]
pub struct UpArgs {
    /// Actor processes of a run that does not ask for a number.
    #[arg(long, default_value_t = 2)]
    actors: u32,
    /// Registry, run configs, logs and run directories live here.
    #[arg(long, default_value = "strata-data")]
    data_dir: PathBuf,
    /// Address to serve gRPC on (port 0 picks a free one; the first line on stdout names it).
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: SocketAddr,
    /// Serve the dashboard (a web page and JSON API) and Prometheus `/metrics` here too;
    /// `--http` alone serves them on 127.0.0.1:8080. The second line on stdout names it.
    /// Beyond loopback it takes the same token as gRPC.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8080")]
    http: Option<SocketAddr>,
    /// Live runs at most; StartRun past it is refused (RESOURCE_EXHAUSTED).
    #[arg(long, default_value_t = Limits::default().runs)]
    max_runs: usize,
    /// Learner and actor processes of all live runs at most.
    #[arg(long, default_value_t = Limits::default().processes)]
    max_processes: usize,
    /// A file holding the bearer token every RPC must carry (else $STRATA_TOKEN; required
    /// to listen beyond loopback). The run processes get it in their environment.
    #[arg(long, env = "STRATA_TOKEN_FILE", value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// Fork no run processes: long-lived workers (`strata worker`, one per container or
    /// host) take them as jobs.
    #[arg(long)]
    workers: bool,
    /// Listen beyond loopback without a token: only where the address is private (a
    /// container whose port is published on the host's loopback only).
    #[arg(long)]
    allow_no_token: bool,
    /// Serve TLS with this certificate (PEM; with --tls-key and --tls-ca).
    #[arg(long, value_name = "FILE", requires_all = ["tls_key", "tls_ca"])]
    tls_cert: Option<PathBuf>,
    /// The certificate's private key (PEM).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// The CA certificate that signed --tls-cert; the run processes trust it.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_ca: Option<PathBuf>,
    /// The name in the certificate the run processes check it against.
    #[arg(long, default_value = "localhost", requires = "tls_cert")]
    tls_domain: String,
}

impl UpArgs {
    fn auth(&self) -> Result<ServeAuth> {
        let token = Token::from_file_or_env(self.token_file.as_deref())?;
        let read = |path: &PathBuf| {
            std::fs::read(path).with_context(|| format!("reading {}", path.display()))
        };
        let tls = match (&self.tls_cert, &self.tls_key, &self.tls_ca) {
            (Some(cert), Some(key), Some(ca)) => Some(ServeTls {
                cert: read(cert)?,
                key: read(key)?,
                ca: ca
                    .canonicalize()
                    .with_context(|| format!("--tls-ca {}", ca.display()))?,
                domain: self.tls_domain.clone(),
            }),
            _ => None,
        };
        Ok(ServeAuth {
            token,
            tls,
            allow_no_token: self.allow_no_token,
        })
    }
}

/// Serve until Ctrl-C or SIGTERM, which stop every run with a checkpoint.
pub fn up(args: UpArgs) -> Result<process::Ended> {
    let bins =
        Binaries::beside_current_exe().context("locating strata-learner and strata-actor")?;
    let opts = ServeOptions {
        data_dir: args.data_dir.clone(),
        listen: args.listen,
        bins,
        default_actors: args.actors,
        limits: Limits {
            runs: args.max_runs,
            processes: args.max_processes,
        },
        auth: args.auth()?,
        workers: args.workers,
        http: args.http,
        explorer: Some(std::sync::Arc::new(crate::explore::RunExplorer)),
    };
    let data_dir = args.data_dir.display().to_string();
    let runtime = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    let listening = |at: Listening| {
        // Scripts (and the tests) read the addresses from these lines.
        println!(
            "strata coordinator listening on {} (data dir {data_dir}); Ctrl-C stops it and \
             its runs",
            at.grpc
        );
        if let Some(http) = at.http {
            println!("strata dashboard on http://{http}/");
        }
    };
    let stopping = async {
        process::shutdown_signal().await;
        eprintln!("stopping every run (each learner checkpoints first)");
    };
    runtime
        .block_on(serve(opts, listening, stopping))
        .with_context(|| {
            format!(
                "coordinator on {} with data dir {}",
                args.listen,
                args.data_dir.display()
            )
        })?;
    eprintln!("coordinator stopped");
    Ok(process::Ended::Finished)
}
