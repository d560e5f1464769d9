//! `strata worker`: a long-lived process (one per container, or host) that takes the jobs of
//! its role from a coordinator started with `strata up --workers`, runs each as a child
//! process (`strata-learner` or `strata-actor` beside this binary, with the job's secret),
//! and tells the coordinator how it is doing ([`strata_coordinator::workers`] is the other
//! end). SIGTERM stops the job the way the coordinator would (a learner checkpoints), reports
//! its end and exits.

use crate::process;
use anyhow::{Context, Result, bail};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use strata_coordinator::launcher::{Exit, Launcher, ProcessLauncher, ProcessSpec};
use strata_coordinator::role::Role;
use strata_coordinator::server::Binaries;
use strata_proto::member::connect;
use strata_proto::v1::{self, work_order::Kind};

/// How often an idle or busy worker asks (well within the coordinator's 5 s timeout).
const EVERY: Duration = Duration::from_millis(250);
/// What a job gets between SIGTERM and SIGKILL when the worker itself is stopped.
const STOP_GRACE: Duration = Duration::from_secs(25);

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum WorkerRole {
    Learner,
    Actor,
}

#[derive(clap::Args)]
pub struct WorkerArgs {
    /// The coordinator (`strata up --workers`) to take jobs from, as this host reaches it.
    #[arg(long, env = "STRATA_COORDINATOR")]
    coordinator: String,
    /// The jobs it takes.
    #[arg(long, value_enum)]
    role: WorkerRole,
    /// Its name in `strata run status` (default: the host name).
    #[arg(long)]
    name: Option<String>,
    /// Where job logs go, under the names the coordinator gives: its data dir, shared (a
    /// learner also writes its run directory at the path the coordinator names).
    #[arg(long, default_value = "strata-data")]
    data_dir: PathBuf,
    /// Learner jobs: where they serve gRPC transition streams for actors that cannot reach
    /// their shared memory (port 0 picks one; 0.0.0.0:0 for actors on other hosts, which
    /// needs a token or --allow-no-token).
    #[arg(long, default_value = "127.0.0.1:0")]
    transitions_listen: String,
    /// Learner jobs: the host name or address actors dial for those streams (default: this
    /// host's address).
    #[arg(long)]
    advertise: Option<String>,
    /// Learner jobs: serve those streams without a token (a private network).
    #[arg(long)]
    allow_no_token: bool,
    /// Actor jobs: how their batches travel (auto: shared memory with a learner in this
    /// container's shared-memory domain, gRPC otherwise).
    #[arg(long, value_parser = ["auto", "shm", "grpc"], default_value = "auto")]
    transport: String,
}

impl WorkerArgs {
    /// What this worker adds to the arguments of its role's jobs.
    fn job_args(&self, role: Role) -> Vec<String> {
        match role {
            Role::Learner => {
                let mut args = vec![
                    "--transitions-listen".into(),
                    self.transitions_listen.clone(),
                ];
                if let Some(host) = &self.advertise {
                    args.extend(["--advertise".into(), host.clone()]);
                }
                if self.allow_no_token {
                    args.push("--allow-no-token".into());
                }
                args
            }
            Role::Actor => vec!["--transport".into(), self.transport.clone()],
        }
    }
}

/// Random for every worker process.
fn incarnation() -> Result<u64> {
    use std::io::Read;
    let mut bytes = [0u8; 8];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom")?;
    Ok(u64::from_le_bytes(bytes).max(1))
}

/// A log path the coordinator names: relative, and inside the data dir.
fn log_path(data_dir: &Path, log: &str) -> Result<PathBuf> {
    let rel = Path::new(log);
    if log.is_empty() || !rel.components().all(|c| matches!(c, Component::Normal(_))) {
        bail!("the coordinator named the log {log:?}: not a path inside the data dir");
    }
    Ok(data_dir.join(rel))
}

/// Whether the coordinator said no (to this worker, whatever it retries) rather than failed
/// to answer.
fn refused(code: tonic::Code) -> bool {
    use tonic::Code::*;
    matches!(
        code,
        InvalidArgument | FailedPrecondition | PermissionDenied | Unauthenticated | Unimplemented
    )
}

fn record_exit(job: &mut v1::Job, exit: Exit) {
    job.ended = true;
    (job.exit_code, job.signal) = match exit {
        Exit::Code(c) => (c, 0),
        Exit::Signal(s) => (0, s),
        // Not ours to know (never for a child): reported as a failure.
        _ => (-1, 0),
    };
}

pub fn worker(args: WorkerArgs) -> Result<process::Ended> {
    let stop = process::stop_on_signal()?;
    let bins =
        Binaries::beside_current_exe().context("locating strata-learner and strata-actor")?;
    let (role, program) = match args.role {
        WorkerRole::Learner => (Role::Learner, bins.learner),
        WorkerRole::Actor => (Role::Actor, bins.actor),
    };
    let name = args
        .name
        .clone()
        .or_else(process::host_name)
        .unwrap_or_else(|| "worker".into());
    let me = incarnation()?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let mut children = ProcessLauncher::default();
    // The job it runs, or has seen end, as it reports it.
    let mut current: Option<v1::Job> = None;
    let mut client = None;
    let mut warned = false;
    eprintln!(
        "worker {name}: taking {role} jobs from {}",
        args.coordinator
    );
    let ask = |client: &mut Option<_>, request: v1::WorkRequest| {
        runtime.block_on(async {
            let attempt = async {
                if client.is_none() {
                    *client = Some(connect(&args.coordinator).await?);
                }
                match client.as_mut() {
                    Some(c) => c.work(request).await.map(|r| r.into_inner()),
                    None => Err(tonic::Status::unavailable("no connection")),
                }
            };
            tokio::time::timeout(EVERY * 8, attempt)
                .await
                .unwrap_or_else(|_| Err(tonic::Status::unavailable("no answer within 2 s")))
        })
    };
    while !stop.load(Ordering::SeqCst) {
        if let Some(c) = current.as_mut().filter(|c| !c.ended) {
            for e in children.reap(Duration::MAX)? {
                eprintln!(
                    "worker {name}: {role} {} of run {} {}",
                    c.slot, c.run_id, e.exit
                );
                record_exit(c, e.exit);
            }
        }
        let request = v1::WorkRequest {
            name: name.clone(),
            role: v1::Role::from(role) as i32,
            incarnation: me,
            job: current.clone(),
        };
        let order = match ask(&mut client, request) {
            Ok(o) => {
                warned = false;
                o
            }
            Err(s) if !refused(s.code()) => {
                // A coordinator that is away, or a connection that broke with it (it was
                // killed): the job carries on (its own heartbeats say whether it still
                // belongs to a run), and so does the worker.
                if !warned {
                    eprintln!(
                        "worker {name}: {}: {}; retrying",
                        args.coordinator,
                        s.message()
                    );
                    warned = true;
                }
                client = None;
                std::thread::sleep(EVERY * 4);
                continue;
            }
            Err(s) => bail!(
                "the coordinator at {} refused: {}",
                args.coordinator,
                s.message()
            ),
        };
        let kind = Kind::try_from(order.kind).unwrap_or(Kind::Unspecified);
        match kind {
            Kind::Start => {
                let job = order.job.clone().context("a START without a job")?;
                let slot = job.slot;
                let spec = ProcessSpec {
                    role,
                    slot,
                    program: program.clone(),
                    args: [order.args.clone(), args.job_args(role)].concat(),
                    coordinator: Some(args.coordinator.clone()),
                    env: Vec::new(),
                    log: log_path(&args.data_dir, &order.log)?,
                };
                if let Some(dir) = spec.log.parent() {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("creating {}", dir.display()))?;
                }
                let mut job = job;
                match children.launch_with(spec, job.token.clone()) {
                    Ok(pid) => {
                        job.pid = pid;
                        eprintln!(
                            "worker {name}: started {role} {slot} of run {} (pid {pid})",
                            job.run_id
                        );
                    }
                    Err(e) => {
                        eprintln!("worker {name}: {e}");
                        record_exit(&mut job, Exit::Code(127));
                    }
                }
                current = Some(job);
            }
            Kind::Terminate => {
                if let Some(c) = &current {
                    children.terminate(role, c.slot);
                }
            }
            Kind::Kill => match &current {
                Some(c) if order.job.as_ref().is_some_and(|j| j.token == c.token) => {
                    children.kill(role, c.slot)
                }
                _ => {}
            },
            // Carry on; an ended job the coordinator has now heard of is forgotten.
            Kind::Wait | Kind::Unspecified => {
                if current.as_ref().is_some_and(|c| c.ended) {
                    current = None;
                }
            }
        }
        std::thread::sleep(EVERY);
    }
    // Stopped (docker stop, Ctrl-C): the job stops as the coordinator would stop it, and
    // its end is reported once.
    if let Some(mut c) = current.filter(|c| !c.ended) {
        for e in children.stop_all(STOP_GRACE)? {
            record_exit(&mut c, e.exit);
        }
        let request = v1::WorkRequest {
            name: name.clone(),
            role: v1::Role::from(role) as i32,
            incarnation: me,
            job: Some(c),
        };
        let start = Instant::now();
        if let Err(s) = ask(&mut client, request) {
            eprintln!(
                "worker {name}: could not report the job's end ({}, {:?})",
                s.message(),
                start.elapsed()
            );
        }
    }
    eprintln!("worker {name}: stopped");
    Ok(process::Ended::Stopped)
}
