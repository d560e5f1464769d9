//! The coordinator: the `Runs` gRPC service users call and the `Members` service the run
//! processes call. It validates a run's config, launches the run's learner and actors on
//! this host, follows them ([`Coordinator::tick`]): replaces dead actors, restarts a crashed
//! learner from its checkpoint, finishes the run when the learner is done. A coordinator
//! that restarts adopts the processes its predecessor left running.
//!
//! The domain code ([`Inner`]) returns [`CoordinatorError`]s; they become `tonic::Status`
//! in one place, at the service impls.

use crate::data_dir::DataDir;
use crate::launcher::{Ended, Exit, LaunchError, Launched, Launcher, ProcessLauncher, ProcessSpec};
use crate::registry::{Event, EventKind, Frozen, Registry, RegistryError, RunRecord, RunState};
use crate::role::Role;
use crate::telemetry::{RpcMetricsLayer, Telemetry};
use crate::workers::{WorkError, WorkerPool};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use strata_core::checksum::fnv1a;
use strata_core::frozen::{FrozenError, FrozenMeta, MAX_BLOB_BYTES, check_checksum};
use strata_core::fs::{read_regular, read_regular_text, read_tail};
use strata_core::run_dir::{CheckpointDir, checkpoint_names, copy_frozen};
use strata_core::{
    Config, ConfigError, EpochMetrics, LayerSummary, Rng, RunDir, Summary, exit_code,
};
use strata_proto::auth::{self, Token};
use strata_proto::v1;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

/// Actor processes a run may ask for; the shared-memory streams are sized for them.
pub const MAX_ACTORS: u32 = 16;
/// A process silent for this long (no heartbeat) is taken for hung and killed.
pub const HEARTBEAT_TIMEOUT: Duration = Duration::from_secs(10);
/// Restarts of a crashed learner before the run is failed.
pub const MAX_LEARNER_RESTARTS: u64 = 3;
/// Log bytes `GetLogs` sends of each log when the request names no number, and at most.
const LOG_TAIL: u64 = 64 << 10;
const MAX_LOG_TAIL: u64 = 1 << 20;
/// The largest summary.json it reads.
const MAX_SUMMARY: u64 = 1 << 20;

/// Why a request cannot be done, or what went wrong doing it.
#[derive(Debug, thiserror::Error)]
pub enum CoordinatorError {
    /// A request field that is wrong, named.
    #[error("{field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
    /// The request's config (as `StartRun` names it).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The right process, the wrong secret: a forgery, or a process of another coordinator.
    #[error(
        "{role} {slot} (pid {pid}) of run {run}: the secret does not match the one it was launched with"
    )]
    Forged {
        run: i64,
        role: Role,
        slot: u32,
        pid: u32,
    },
    #[error("{role} {slot} (pid {pid}) is not a process of live run {run}")]
    NotAMember {
        run: i64,
        role: Role,
        slot: u32,
        pid: u32,
    },
    #[error("from_layers: run {run} has {have} frozen layers; {asked} were asked for")]
    TooFewFrozen { run: i64, have: usize, asked: u32 },
    #[error("run {run} has no frozen layer {layer}")]
    NoFrozenLayer { run: i64, layer: u32 },
    #[error("run {run} has no layer {layer}")]
    NoLayer { run: i64, layer: u32 },
    #[error("run {0} has no checkpoint yet")]
    NoCheckpoint(i64),
    /// Past one of the coordinator's [`Limits`].
    #[error("{0}")]
    Exhausted(String),
    /// Saved weights that are gone, unreadable, or fail their checksum: never served.
    #[error("{what}: {source}")]
    Corrupt {
        what: String,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A run the registry holds whose stored config no longer reads.
    #[error("run {run}'s stored config: {source}")]
    StoredConfig { run: i64, source: ConfigError },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Registry(#[from] RegistryError),
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// `Work` on a coordinator that forks its run processes.
    #[error(
        "this coordinator launches its run processes itself; start it with --workers for workers to take them"
    )]
    NoWorkers,
}

impl From<WorkError> for CoordinatorError {
    fn from(e: WorkError) -> Self {
        Self::Invalid {
            field: e.field,
            message: e.message,
        }
    }
}

impl CoordinatorError {
    fn corrupt(what: String, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Corrupt {
            what,
            source: Box::new(source),
        }
    }
}

/// The most of a message a reply carries: an error never echoes a large input back.
const MAX_MESSAGE: usize = 2048;

/// `text` as a client sees it: paths relative to the data dir `root` (a client never learns
/// where on the host the coordinator keeps its files), at most [`MAX_MESSAGE`] bytes.
fn for_client(root: &Path, text: &str) -> String {
    let root = root.display().to_string();
    let mut text = if root.is_empty() {
        text.to_string()
    } else {
        text.replace(&format!("{}/", root.trim_end_matches('/')), "")
    };
    if text.len() > MAX_MESSAGE {
        let mut end = MAX_MESSAGE;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let more = text.len() - end;
        text.truncate(end);
        text.push_str(&format!("... ({more} bytes more)"));
    }
    text
}

impl CoordinatorError {
    /// The gRPC status a client gets, its message as [`for_client`] gives it under the data
    /// dir `root`.
    pub fn into_status(self, root: &Path) -> Status {
        use CoordinatorError as E;
        let message = for_client(root, &self.to_string());
        match self {
            E::Invalid { .. } | E::Config(_) => Status::invalid_argument(message),
            E::Forged { .. } => Status::permission_denied(message),
            E::Exhausted(_) => Status::resource_exhausted(message),
            E::NotAMember { .. } | E::TooFewFrozen { .. } | E::NoCheckpoint(_) | E::NoWorkers => {
                Status::failed_precondition(message)
            }
            E::NoFrozenLayer { .. } | E::NoLayer { .. } => Status::not_found(message),
            E::Corrupt { .. } => Status::data_loss(message),
            E::Registry(RegistryError::NotFound(_)) => Status::not_found(message),
            E::Registry(RegistryError::Transition { .. } | RegistryError::Live { .. }) => {
                Status::failed_precondition(message)
            }
            E::StoredConfig { .. } | E::Io { .. } | E::Registry(_) | E::Launch(_) => {
                Status::internal(message)
            }
        }
    }
}

type Result<T, E = CoordinatorError> = std::result::Result<T, E>;

/// A coordinator's result as a reply: its error as [`Coordinator::status`] tells it.
trait Reply<T> {
    fn reply(self, to: &Coordinator) -> Result<T, Status>;
}

impl<T, E: Into<CoordinatorError>> Reply<T> for Result<T, E> {
    fn reply(self, to: &Coordinator) -> Result<T, Status> {
        self.map_err(|e| to.status(e))
    }
}

/// An I/O error on `path`.
fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CoordinatorError + '_ {
    move |source| CoordinatorError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Where the process binaries are.
#[derive(Clone, Debug)]
pub struct Binaries {
    pub learner: PathBuf,
    pub actor: PathBuf,
}

impl Binaries {
    /// `strata-learner` and `strata-actor` beside the running executable (how cargo and the
    /// release archives place them).
    pub fn beside_current_exe() -> std::io::Result<Self> {
        let exe = std::env::current_exe()?;
        let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(Self {
            learner: dir.join("strata-learner"),
            actor: dir.join("strata-actor"),
        })
    }
}

/// A run's config and files, as the dashboard reads them.
pub struct RunFiles {
    /// The run's TOML config, fully resolved.
    pub config: String,
    pub dir: RunDir,
    pub layers: u32,
    /// The layer it trains now (or trained last).
    pub layer: u32,
}

/// What a coordinator needs to know about its host.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Registry, run configs, logs and run directories.
    pub data_dir: DataDir,
    pub bins: Binaries,
    /// The URL the run processes reach this coordinator at.
    pub url: String,
    /// What the run processes need in their environment to call it (token, TLS).
    pub client_env: Vec<(String, String)>,
    /// Actors of a run that does not ask for a number.
    pub default_actors: u32,
    pub limits: Limits,
    /// Hand the run processes to workers ([`crate::workers`]) instead of forking them.
    pub workers: bool,
}

/// What one coordinator takes on at most; `StartRun` past a limit is RESOURCE_EXHAUSTED.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Live runs (pending, running, stopping).
    pub runs: usize,
    /// Learner and actor processes of all live runs together.
    pub processes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            runs: 8,
            processes: 64,
        }
    }
}

/// A run name's most bytes.
const MAX_NAME_BYTES: usize = 256;
/// An actor that ends within this long of its start counts as crashed at once.
const ACTOR_STABLE: Duration = Duration::from_secs(60);
/// Crashes in a row (each within [`ACTOR_STABLE`]) after which the run fails.
const MAX_ACTOR_CRASHES: u32 = 8;

/// The first wait before relaunching a crashed actor, and a crashed learner.
const ACTOR_BACKOFF: Duration = Duration::from_millis(250);
const LEARNER_BACKOFF: Duration = Duration::from_secs(1);

/// How long to wait before relaunching a process that crashed `crashes` times in a row:
/// `first`, doubling, at most 30 s.
fn backoff(first: Duration, crashes: u32) -> Duration {
    let doubled = first.saturating_mul(1 << crashes.saturating_sub(1).min(16));
    doubled.min(Duration::from_secs(30))
}

/// A crashed process waiting to be relaunched.
#[derive(Clone, Copy, Debug, Default)]
struct Relaunch {
    /// Crashes in a row.
    crashes: u32,
    /// When to launch it again (None: it runs).
    due: Option<Instant>,
}

/// How long the processes of a run that ends get between SIGTERM and SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(10);

/// The processes of a run to be stopped off the lock ([`Coordinator::close`]), and what
/// happens to the run once they have.
struct Closing {
    id: i64,
    processes: Box<dyn Launcher>,
    then: Then,
}

enum Then {
    /// The run ends in this state.
    End {
        next: RunState,
        reason: Option<String>,
    },
    /// Layer `layer` is done and frozen: the next one starts with this many actors, and
    /// this event says so.
    NextLayer {
        layer: u32,
        actors: u32,
        event: String,
    },
}

struct Inner {
    registry: Registry,
    settings: Settings,
    /// The processes of every live run.
    live: HashMap<i64, Box<dyn Launcher>>,
    /// Where the run processes run when workers take them.
    pool: Option<WorkerPool>,
    /// Processes of live runs that crashed, by (run, role, slot).
    relaunch: HashMap<(i64, Role, u32), Relaunch>,
    /// Runs whose processes are to be stopped, not yet handed to a closer.
    closing: Vec<Closing>,
    /// Runs whose processes are being stopped, with how many there are.
    stopping: HashMap<i64, usize>,
    /// What the processes of live runs say of their transition streams (kept in memory: a
    /// restarted coordinator hears it again with the next heartbeats).
    streams: HashMap<i64, Streams>,
    telemetry: Arc<Telemetry>,
}

/// A live run layer's transition streams, as its learner and actors report them.
#[derive(Default)]
struct Streams {
    /// The learner's gRPC transitions address and shared-memory domain.
    learner: Option<(String, String)>,
    /// Each actor slot's transport ("shm", "grpc") and the batches it produced.
    transports: HashMap<u32, (String, u64)>,
    /// Batches the learner has taken from each actor slot.
    batches: Vec<u64>,
}

#[derive(Clone)]
pub struct Coordinator {
    inner: Arc<Mutex<Inner>>,
    /// Also in `inner`: workers ask for work without taking the coordinator's lock.
    pool: Option<WorkerPool>,
    /// The data dir, which no reply names (also in `inner`, read here without the lock).
    root: Arc<Path>,
}

impl From<RunState> for v1::RunState {
    fn from(s: RunState) -> Self {
        match s {
            RunState::Pending => v1::RunState::Pending,
            RunState::Running => v1::RunState::Running,
            RunState::Stopping => v1::RunState::Stopping,
            RunState::Stopped => v1::RunState::Stopped,
            RunState::Succeeded => v1::RunState::Succeeded,
            RunState::Failed => v1::RunState::Failed,
        }
    }
}

impl From<EventKind> for v1::run_event::Kind {
    fn from(kind: EventKind) -> Self {
        use v1::run_event::Kind;
        match kind {
            EventKind::State => Kind::State,
            EventKind::Epoch => Kind::Epoch,
            EventKind::Checkpoint => Kind::Checkpoint,
            EventKind::Joined => Kind::Joined,
            EventKind::Registered => Kind::Registered,
            EventKind::Left => Kind::Left,
            EventKind::Restart => Kind::Restart,
            EventKind::Frozen => Kind::Frozen,
            EventKind::Layer => Kind::Layer,
            EventKind::Coordinator => Kind::Coordinator,
        }
    }
}

fn run_state(s: i32) -> Result<RunState> {
    let state = match v1::RunState::try_from(s) {
        Ok(v1::RunState::Pending) => RunState::Pending,
        Ok(v1::RunState::Running) => RunState::Running,
        Ok(v1::RunState::Stopping) => RunState::Stopping,
        Ok(v1::RunState::Stopped) => RunState::Stopped,
        Ok(v1::RunState::Succeeded) => RunState::Succeeded,
        Ok(v1::RunState::Failed) => RunState::Failed,
        _ => {
            return Err(CoordinatorError::Invalid {
                field: "states",
                message: format!("{s} is not a run state"),
            });
        }
    };
    Ok(state)
}

/// The role a request names (`UNSPECIFIED` is not one).
fn role(r: i32) -> Result<Role> {
    v1::Role::try_from(r)
        .ok()
        .and_then(|r| Role::try_from(r).ok())
        .ok_or_else(|| CoordinatorError::Invalid {
            field: "role",
            message: format!("{r} is neither ROLE_LEARNER nor ROLE_ACTOR"),
        })
}

fn timestamp(unix_seconds: i64) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: unix_seconds,
        nanos: 0,
    }
}

/// A checkpoint directory a learner reports: it must lie inside its own run directory `root`
/// (no `..`, no symbolic link out of it), so that the coordinator never serves or records a
/// path the learner chose outside it.
fn checkpoint_inside(root: &Path, reported: &str) -> Result<()> {
    let invalid = |message: &str| CoordinatorError::Invalid {
        field: "progress.checkpoint",
        message: format!("{message}; refused"),
    };
    let path = Path::new(reported);
    let plain = path.components().all(|c| {
        matches!(
            c,
            std::path::Component::Normal(_) | std::path::Component::RootDir
        )
    });
    if !plain || !path.starts_with(root) {
        return Err(invalid("not a directory inside the run's own directory"));
    }
    match (path.canonicalize(), root.canonicalize()) {
        (Ok(p), Ok(r)) if p.starts_with(&r) && p.is_dir() => Ok(()),
        (Ok(_), Ok(_)) => Err(invalid("leads out of the run's directory")),
        _ => Err(invalid("does not exist")),
    }
}

/// A stored summary.json, if it still reads (a layer that never finished has none).
fn stored_summary(run: i64, text: &str) -> Option<Summary> {
    Summary::from_json(text)
        .inspect_err(|e| tracing::warn!(run, error = %e, "stored summary"))
        .ok()
}

impl Coordinator {
    /// Open the registry under the data dir and adopt the processes of every run that a
    /// previous coordinator left live.
    pub fn new(settings: Settings) -> Result<Self> {
        let root: Arc<Path> = settings.data_dir.root().into();
        let runs = settings.data_dir.runs();
        std::fs::create_dir_all(&runs).map_err(io(&runs))?;
        let registry = Registry::open(&settings.data_dir.registry())?;
        registry.reserve_ids_through(settings.data_dir.highest_run_id().map_err(io(&runs))?)?;
        let pool = settings
            .workers
            .then(|| WorkerPool::new(settings.data_dir.root()));
        let mut inner = Inner {
            registry,
            settings,
            live: HashMap::new(),
            pool: pool.clone(),
            relaunch: HashMap::new(),
            closing: Vec::new(),
            stopping: HashMap::new(),
            streams: HashMap::new(),
            telemetry: Arc::default(),
        };
        for run in inner
            .registry
            .list(&[RunState::Running, RunState::Stopping])?
        {
            let mut launcher = inner.launcher(run.id);
            let members = inner.registry.members(run.id)?;
            for m in &members {
                let launched = Launched {
                    pid: m.pid,
                    token: m.token.clone(),
                };
                launcher.adopt(inner.spec(run.id, m.role, m.slot), launched);
            }
            inner.registry.event(
                run.id,
                EventKind::Coordinator,
                &format!("restarted; adopting {} processes", members.len()),
            )?;
            inner.live.insert(run.id, launcher);
        }
        Ok(Self {
            inner: Arc::new(Mutex::new(inner)),
            pool,
            root,
        })
    }

    /// `e` as a client is told it: the status its kind maps to, no host path in its message.
    pub fn status(&self, e: impl Into<CoordinatorError>) -> Status {
        e.into().into_status(&self.root)
    }

    /// The counters `/metrics` shows.
    pub fn telemetry(&self) -> Arc<Telemetry> {
        self.lock().telemetry.clone()
    }

    /// Run `id`'s config and where its files are.
    pub fn run_files(&self, id: i64) -> Result<RunFiles> {
        let inner = self.lock();
        let run = inner.registry.get(id)?;
        Ok(RunFiles {
            layers: layer_count(&run) as u32,
            layer: run.layer,
            dir: inner.out_dir(id),
            config: run.config,
        })
    }

    /// Run `id`'s events after number `after`, oldest first, as a client sees them.
    pub fn events(&self, id: i64, after: i64) -> Result<Vec<(i64, Event)>> {
        let inner = self.lock();
        inner.registry.get(id)?;
        let mut events = inner.registry.events(id, after)?;
        for (_, e) in &mut events {
            e.detail = for_client(&self.root, &e.detail);
        }
        Ok(events)
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves the registry consistent (every write is one
        // statement), so carry on with it.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Follow every live run: record progress, replace dead actors, restart or finish runs
    /// whose learner has ended. Called a few times a second.
    pub fn tick(&self) {
        {
            let mut inner = self.lock();
            let ids: Vec<i64> = inner.live.keys().copied().collect();
            for id in ids {
                if let Err(e) = inner.follow(id) {
                    tracing::warn!(run = id, error = %e, "following run");
                }
            }
        }
        self.close();
    }

    /// Stop the processes of the runs that ended, each run on a thread of its own and off
    /// the lock (a process may take the whole grace period), then move each run on.
    fn close(&self) {
        let queued = std::mem::take(&mut self.lock().closing);
        for c in queued {
            let coordinator = self.clone();
            std::thread::spawn(move || {
                let Closing {
                    id,
                    mut processes,
                    then,
                } = c;
                let ended = processes.stop_all(STOP_GRACE);
                let mut inner = coordinator.lock();
                if let Err(e) = inner.closed(id, ended, then) {
                    tracing::warn!(run = id, error = %e, "ending run");
                }
                inner.stopping.remove(&id);
            });
        }
    }

    /// Stop every run (the coordinator is shutting down): each learner checkpoints and
    /// reports, and the run ends STOPPED. Called while the server still serves, so that the
    /// learners' final reports arrive.
    pub fn shutdown(&self) {
        const WHY: &str = "the coordinator shut down (checkpoint kept)";
        {
            let inner = self.lock();
            for (id, processes) in &inner.live {
                if inner
                    .registry
                    .get(*id)
                    .is_ok_and(|r| r.state == RunState::Running)
                {
                    let _ = inner.registry.set_state(*id, RunState::Stopping, Some(WHY));
                }
                processes.terminate(Role::Learner, 0);
            }
        }
        let start = std::time::Instant::now();
        while !self.lock().live.is_empty() && start.elapsed() < Duration::from_secs(20) {
            self.tick();
            std::thread::sleep(Duration::from_millis(50));
        }
        {
            let mut inner = self.lock();
            for id in inner.live.keys().copied().collect::<Vec<_>>() {
                if let Err(e) = inner.finish(id, RunState::Stopped, Some(WHY)) {
                    tracing::warn!(run = id, error = %e, "stopping run");
                }
            }
        }
        self.close();
        let waited = Instant::now();
        while !self.lock().stopping.is_empty() && waited.elapsed() < STOP_GRACE * 2 {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// The launcher of run `id`'s processes: this host's, or the workers'.
fn new_launcher(pool: Option<&WorkerPool>, id: i64) -> Box<dyn Launcher> {
    match pool {
        Some(pool) => Box::new(pool.launcher(id)),
        None => Box::new(ProcessLauncher::default()),
    }
}

impl Inner {
    fn launcher(&self, id: i64) -> Box<dyn Launcher> {
        new_launcher(self.pool.as_ref(), id)
    }

    fn run_message(&self, run: RunRecord) -> Result<v1::Run> {
        let live = self.live.get(&run.id);
        let members = self
            .registry
            .members(run.id)?
            .into_iter()
            .map(|m| {
                let running = live.and_then(|l| {
                    let pid = l
                        .running()
                        .into_iter()
                        .find(|r| (r.0, r.1) == (m.role, m.slot));
                    pid.map(|p| (p.2, l.host(m.role, m.slot).unwrap_or_default()))
                });
                let (pid, host) = running.unwrap_or((m.pid, String::new()));
                let streams = self.streams.get(&run.id);
                let ((transport, batches_sent), batches) = match (m.role, streams) {
                    (Role::Actor, Some(s)) => (
                        s.transports.get(&m.slot).cloned().unwrap_or_default(),
                        s.batches.get(m.slot as usize).copied().unwrap_or(0),
                    ),
                    _ => (Default::default(), 0),
                };
                v1::Member {
                    role: v1::Role::from(m.role) as i32,
                    slot: m.slot,
                    pid,
                    host,
                    transport,
                    batches,
                    batches_sent,
                }
            })
            .collect();
        let data = &self.settings.data_dir;
        let last_checkpoint = self
            .registry
            .last_checkpoint(run.id)?
            .map(|c| data.relative(Path::new(&c.path)))
            .unwrap_or_default();
        let metrics: Option<EpochMetrics> = run.metrics.as_deref().and_then(|m| {
            serde_json::from_str(m)
                .inspect_err(|e| tracing::warn!(run = run.id, error = %e, "stored metrics"))
                .ok()
        });
        let (env_steps_per_s, updates_per_s) = metrics.as_ref().map_or((0.0, 0.0), |m| m.rates());
        let config = Config::from_toml(&run.config, &[]).ok();
        let epochs = config
            .as_ref()
            .map_or(0, |c| c.layer(run.layer as usize).train.epochs as u64);
        let layers = config.as_ref().map_or(1, |c| c.num_layers() as u32);
        let environment = config
            .as_ref()
            .map_or(v1::EnvironmentKind::Unspecified, |c| c.env.kind().into());
        let frozen = self
            .registry
            .frozen(run.id)?
            .into_iter()
            .map(|f| frozen_message(run.id, f))
            .collect();
        Ok(v1::Run {
            id: run.id,
            name: run.name,
            state: v1::RunState::from(run.state) as i32,
            reason: for_client(data.root(), run.reason.as_deref().unwrap_or_default()),
            out_dir: data.relative(Path::new(&run.out_dir)),
            layer: run.layer,
            epoch: run.epoch,
            env_steps: run.env_steps,
            policy_lag: metrics.as_ref().map_or(0, |m| m.policy_lag),
            metrics: metrics.as_ref().map(v1::EpochMetrics::from),
            summary: run
                .summary
                .as_deref()
                .and_then(|s| stored_summary(run.id, s))
                .as_ref()
                .map(v1::Summary::from),
            members,
            last_checkpoint,
            create_time: Some(timestamp(run.created_at)),
            update_time: Some(timestamp(run.updated_at)),
            epochs,
            env_steps_per_s,
            updates_per_s,
            learner_restarts: self.registry.count_events(run.id, EventKind::Restart)? as u32,
            layers,
            frozen,
            environment: environment as i32,
        })
    }

    fn out_dir(&self, id: i64) -> RunDir {
        self.settings.data_dir.run(id)
    }

    /// The shared-memory namespace of a run: distinct for every data dir and run.
    fn stream_id(&self, id: i64) -> u64 {
        let data = self.settings.data_dir.root().display();
        fnv1a(format!("{data}/{id}").as_bytes()) >> 1
    }

    /// How to launch the process in (`role`, `slot`) of run `id`: only where its coordinator
    /// is and who it is; it registers there for the rest.
    fn spec(&self, id: i64, role: Role, slot: u32) -> ProcessSpec {
        let mut args = vec!["--run-id".into(), id.to_string()];
        let program = match role {
            Role::Learner => {
                args.extend(["--receive-timeout".into(), "60".into()]);
                self.settings.bins.learner.clone()
            }
            Role::Actor => {
                args.extend([
                    "--actor".into(),
                    slot.to_string(),
                    "--learner-timeout".into(),
                    "60".into(),
                ]);
                self.settings.bins.actor.clone()
            }
        };
        ProcessSpec {
            role,
            slot,
            program,
            args,
            coordinator: Some(self.settings.url.clone()),
            env: self.settings.client_env.clone(),
            log: self.settings.data_dir.log(id, role, slot),
        }
    }

    /// What a registering member is to do. The learner continues the run directory when it
    /// holds a checkpoint (a restart), and starts it otherwise.
    fn assignment(&self, who: &v1::RegisterRequest) -> Result<v1::Assignment> {
        let run = self.registry.get(who.run_id)?;
        let r = self.check_member(who.run_id, who.role, who.slot, who.pid, &who.token)?;
        let launch = self
            .registry
            .times_joined(run.id, r, who.slot)?
            .saturating_sub(1);
        Ok(v1::Assignment {
            config_toml: run.config,
            stream_id: self.stream_id(run.id),
            layer: run.layer,
            max_actors: MAX_ACTORS,
            seed_stream: Rng::actor_stream(who.slot, launch, MAX_ACTORS as u64),
            out_dir: run.out_dir,
            resume: r == Role::Learner
                && self
                    .registry
                    .last_checkpoint_of(run.id, run.layer)?
                    .is_some(),
            frozen: self
                .registry
                .frozen(run.id)?
                .into_iter()
                .filter(|f| f.layer < run.layer)
                .map(|f| frozen_message(run.id, f))
                .collect(),
        })
    }

    /// Room for one more run of `actors` actors, within [`Limits`].
    fn check_capacity(&self, actors: u32) -> Result<()> {
        let limits = self.settings.limits;
        // Runs whose processes are still being stopped count until they are gone.
        let processes: usize = self.live.values().map(|p| p.running().len()).sum::<usize>()
            + self.stopping.values().sum::<usize>();
        let runs = self.live.len() + self.stopping.len();
        if runs >= limits.runs {
            return Err(CoordinatorError::Exhausted(format!(
                "{runs} runs are live, the most this coordinator takes (--max-runs)"
            )));
        }
        if processes + 1 + actors as usize > limits.processes {
            return Err(CoordinatorError::Exhausted(format!(
                "{processes} processes run; 1 learner and {actors} actors more would pass the \
                 limit of {} (--max-processes)",
                limits.processes
            )));
        }
        Ok(())
    }

    /// The role of the live process (`role`, `slot`, `pid`) of run `id`, if it holds the
    /// secret it was launched with.
    fn check_member(&self, id: i64, role: i32, slot: u32, pid: u32, token: &str) -> Result<Role> {
        let r = self::role(role)?;
        let processes = self.live.get(&id);
        if processes.is_some_and(|p| p.is_member(r, slot, pid, token)) {
            return Ok(r);
        }
        let (run, role) = (id, r);
        if processes.is_some_and(|p| p.running().contains(&(r, slot, pid))) {
            Err(CoordinatorError::Forged {
                run,
                role,
                slot,
                pid,
            })
        } else {
            Err(CoordinatorError::NotAMember {
                run,
                role,
                slot,
                pid,
            })
        }
    }

    fn launch(&mut self, id: i64, role: Role, slot: u32) -> Result<()> {
        let spec = self.spec(id, role, slot);
        let pool = self.pool.as_ref();
        let launched = self
            .live
            .entry(id)
            .or_insert_with(|| new_launcher(pool, id))
            .launch(spec)?;
        self.registry
            .join(id, role, slot, launched.pid, &launched.token)?;
        Ok(())
    }

    fn start(
        &mut self,
        name: &str,
        config: &Config,
        actors: u32,
        from: Option<FromRun>,
    ) -> Result<RunRecord> {
        let run = self.registry.create_run(name, &config.to_toml()?, "")?;
        let id = run.id;
        self.registry
            .set_out_dir(id, &self.out_dir(id).root().display().to_string())?;
        let launched = match from {
            Some(from) => self.copy_frozen(id, config, &from),
            None => Ok(()),
        };
        let launched = launched.and_then(|()| self.launch_layer(id, actors));
        if let Err(e) = launched {
            self.finish(id, RunState::Failed, Some(&e.to_string()))?;
            return Err(e);
        }
        Ok(self.registry.set_state(id, RunState::Running, None)?)
    }

    fn launch_layer(&mut self, id: i64, actors: u32) -> Result<()> {
        self.launch(id, Role::Learner, 0)?;
        (0..actors).try_for_each(|slot| self.launch(id, Role::Actor, slot))
    }

    /// Check that run `from_run`'s first `layers` frozen layers can carry `config`'s upper
    /// layers, before anything starts.
    fn check_from_run(&self, config: &Config, from_run: i64, layers: u32) -> Result<FromRun> {
        if from_run == 0 || layers == 0 {
            return Err(CoordinatorError::Invalid {
                field: "from_run and from_layers",
                message: "give both (a run id and at least 1 layer) or neither".into(),
            });
        }
        let source = self.registry.get(from_run)?;
        let frozen = self.registry.frozen(from_run)?;
        if frozen.len() < layers as usize {
            return Err(CoordinatorError::TooFewFrozen {
                run: from_run,
                have: frozen.len(),
                asked: layers,
            });
        }
        if config.num_layers() <= layers as usize {
            return Err(CoordinatorError::Invalid {
                field: "layers",
                message: format!(
                    "the config has {} layers, so with {layers} frozen none is left to train",
                    config.num_layers()
                ),
            });
        }
        let source_config = Config::from_toml(&source.config, &[]).map_err(|source| {
            CoordinatorError::StoredConfig {
                run: from_run,
                source,
            }
        })?;
        if source_config.env != config.env {
            return Err(CoordinatorError::Invalid {
                field: "env",
                message: format!(
                    "differs from run {from_run}'s, whose frozen layers act in that environment"
                ),
            });
        }
        let mut checksums = Vec::new();
        for f in &frozen[..layers as usize] {
            let what = || format!("frozen layer {} of run {from_run}: {}", f.layer, f.path);
            let bytes = read_regular(Path::new(&f.path), MAX_BLOB_BYTES)
                .map_err(|e| CoordinatorError::corrupt(what(), e))?;
            let meta = FrozenMeta::read(f.layer as usize, &bytes, f.checksum)
                .map_err(|e| CoordinatorError::corrupt(format!("run {from_run}"), e))?;
            meta.check_against(config)
                .map_err(|e| CoordinatorError::Invalid {
                    field: "layers",
                    message: format!("run {from_run}'s {e}"),
                })?;
            checksums.push(f.checksum);
        }
        Ok(FromRun {
            run: from_run,
            out_dir: RunDir::new(&source.out_dir),
            layers: source_config.num_layers(),
            checksums,
        })
    }

    /// Give run `id` the frozen layers of `from` (copied and checked) and move it to the layer
    /// above them.
    fn copy_frozen(&mut self, id: i64, config: &Config, from: &FromRun) -> Result<()> {
        let out = self.out_dir(id);
        std::fs::create_dir_all(out.root()).map_err(io(out.root()))?;
        let path = out.config();
        std::fs::write(&path, config.to_toml()?).map_err(io(&path))?;
        let copied = copy_frozen(
            &from.out_dir,
            from.layers,
            &out,
            config.num_layers(),
            &from.checksums,
        )
        .map_err(|e| CoordinatorError::corrupt(format!("run {}", from.run), e))?;
        for entry in &copied {
            let summary_path = out.layer(entry.layer, config.num_layers()).summary();
            let summary =
                read_regular_text(&summary_path, MAX_SUMMARY).map_err(io(&summary_path))?;
            let f = Frozen {
                layer: entry.layer as u32,
                path: out.frozen().path(entry).display().to_string(),
                checksum: entry.checksum,
                bytes: entry.bytes,
                version: entry.version,
                summary: summary.trim().to_string(),
            };
            self.registry.register_frozen(id, &f)?;
        }
        let n = copied.len() as u32;
        self.registry.set_layer(id, n + 1)?;
        self.registry.event(
            id,
            EventKind::Layer,
            &format!(
                "layers 1-{n} frozen from run {} (checksums checked); layer {} of {} starts",
                from.run,
                n + 1,
                config.num_layers()
            ),
        )?;
        Ok(())
    }

    /// Register the frozen weights the learner of layer `k` left in the run directory, after
    /// checking the blob against the checksum its manifest lists.
    fn register_frozen_layer(&self, run: &RunRecord, k: u32, layers: usize) -> Result<Frozen> {
        let out = RunDir::new(&run.out_dir);
        let dir = out.frozen();
        let what = || format!("frozen layer {k} of run {}", run.id);
        let entries = dir
            .entries()
            .map_err(|e| CoordinatorError::corrupt(what(), e))?;
        let entry = entries
            .into_iter()
            .find(|e| e.layer == k as usize)
            .ok_or_else(|| {
                CoordinatorError::corrupt(
                    what(),
                    FrozenError::Stack(format!(
                        "the learner of layer {k} ended without freezing it"
                    )),
                )
            })?;
        let bytes = dir
            .blob(&entry)
            .map_err(|e| CoordinatorError::corrupt(what(), e))?;
        check_checksum(k as usize, &bytes, entry.checksum)
            .map_err(|e| CoordinatorError::corrupt(what(), e))?;
        let summary_path = out.layer(k as usize, layers).summary();
        let summary = read_regular_text(&summary_path, MAX_SUMMARY).map_err(io(&summary_path))?;
        let f = Frozen {
            layer: k,
            path: dir.path(&entry).display().to_string(),
            checksum: entry.checksum,
            bytes: entry.bytes,
            version: entry.version,
            summary: summary.trim().to_string(),
        };
        self.registry.register_frozen(run.id, &f)?;
        self.registry.event(
            run.id,
            EventKind::Frozen,
            &format!(
                "layer {k}: {} bytes, checksum {:016x}, policy version {}",
                f.bytes, f.checksum, f.version
            ),
        )?;
        Ok(f)
    }

    /// Layer `run.layer` finished below the top: freeze it, stop its actors, and start the
    /// next layer's learner and actors (which download the frozen stack).
    fn advance_layer(&mut self, run: &RunRecord, layers: usize) -> Result<()> {
        let (id, k) = (run.id, run.layer);
        let frozen = match self.register_frozen_layer(run, k, layers) {
            Ok(f) => f,
            Err(why) => return self.finish(id, RunState::Failed, Some(&why.to_string())),
        };
        let processes = self.live.remove(&id).unwrap_or_else(|| self.launcher(id));
        let running = processes
            .running()
            .iter()
            .filter(|(role, _, _)| *role == Role::Actor)
            .count() as u32;
        let actors = if running > 0 {
            running
        } else {
            self.settings.default_actors
        };
        let s = stored_summary(id, &frozen.summary).unwrap_or_default();
        let event = format!(
            "layer {k} of {layers} finished (coverage {}, log q {:.3}, reward {:.3}) and \
             frozen; layer {} starts",
            s.coverage,
            s.final_log_q,
            s.final_intrinsic_reward,
            k + 1
        );
        let then = Then::NextLayer {
            layer: k,
            actors,
            event,
        };
        self.close_later(id, processes, then)
    }

    /// Layer `k`'s processes are gone: the next layer starts.
    fn start_next_layer(&mut self, id: i64, k: u32, actors: u32, event: &str) -> Result<()> {
        self.streams.remove(&id);
        self.registry.set_layer(id, k + 1)?;
        self.registry.event(id, EventKind::Layer, event)?;
        if let Err(e) = self.launch_layer(id, actors) {
            return self.finish(id, RunState::Failed, Some(&e.to_string()));
        }
        Ok(())
    }

    /// Record what a learner reports: a new epoch (with an "epoch" event), a new checkpoint
    /// (a "checkpoint" event), the summary once finished.
    fn record_report(&self, id: i64, p: &v1::LearnerProgress) -> Result<()> {
        let run = self.registry.get(id)?;
        if let Some(metrics) = p.metrics.as_ref().filter(|_| p.epoch != run.epoch) {
            let m = EpochMetrics::from(metrics);
            let row = serde_json::to_string(&m).map_err(|e| {
                CoordinatorError::corrupt(format!("run {id}'s epoch {} metrics", p.epoch), e)
            })?;
            self.registry
                .record_progress(id, run.layer, p.epoch, p.env_steps, &row)?;
            let coverage = m
                .coverage
                .map(|c| format!(", coverage {c}"))
                .unwrap_or_default();
            self.registry.event(
                id,
                EventKind::Epoch,
                &format!(
                    "epoch {}: log q {:.3}, reward {:.3}{coverage}",
                    p.epoch, m.log_q, m.intrinsic_reward
                ),
            )?;
        }
        if !p.checkpoint.is_empty()
            && self
                .registry
                .last_checkpoint(id)?
                .is_none_or(|c| c.path != p.checkpoint)
        {
            checkpoint_inside(Path::new(&run.out_dir), &p.checkpoint)?;
            self.registry
                .record_checkpoint(id, run.layer, p.checkpoint_epoch, &p.checkpoint)?;
            self.registry
                .event(id, EventKind::Checkpoint, &p.checkpoint)?;
        }
        // A lower layer's summary is registered with its frozen weights; the top layer's is
        // the run's.
        if let Some(summary) = &p.summary
            && run.summary.is_none()
            && run.layer as usize == layer_count(&run)
        {
            let text = Summary::from(summary)
                .to_json()
                .map_err(|e| CoordinatorError::corrupt(format!("run {id}'s summary"), e))?;
            self.registry.set_summary(id, &text)?;
        }
        Ok(())
    }

    fn follow(&mut self, id: i64) -> Result<()> {
        let run = self.registry.get(id)?;
        let ended = match self.live.get_mut(&id) {
            Some(processes) => processes.reap(HEARTBEAT_TIMEOUT)?,
            None => return Ok(()),
        };
        let mut learner_exit = None;
        for e in ended {
            if matches!(e.exit, Exit::Silent(_)) {
                self.telemetry.heartbeat_missed();
            }
            self.registry
                .leave(id, e.spec.role, e.spec.slot, &e.exit.to_string())?;
            if e.spec.role == Role::Learner {
                learner_exit = Some(e.exit);
            } else if run.state == RunState::Running {
                let slot = e.spec.slot;
                let r = self.relaunch.entry((id, Role::Actor, slot)).or_default();
                r.crashes = if e.lived >= ACTOR_STABLE {
                    1
                } else {
                    r.crashes + 1
                };
                if r.crashes > MAX_ACTOR_CRASHES {
                    let log = self.settings.data_dir.log(id, Role::Actor, slot);
                    let why = format!(
                        "actor {slot} ended {} times in a row, each within {} s of its start \
                         (last: {}; log: {})",
                        r.crashes,
                        ACTOR_STABLE.as_secs(),
                        e.exit,
                        self.settings.data_dir.relative(&log)
                    );
                    return self.finish(id, RunState::Failed, Some(&why));
                }
                let wait = backoff(ACTOR_BACKOFF, r.crashes);
                tracing::info!(run = id, slot, exit = %e.exit, ?wait, "replacing actor");
                r.due = Some(Instant::now() + wait);
            }
        }
        let due: Vec<(Role, u32)> = self
            .relaunch
            .iter()
            .filter(|((run, _, _), r)| *run == id && r.due.is_some_and(|t| t <= Instant::now()))
            .map(|((_, role, slot), _)| (*role, *slot))
            .collect();
        for (role, slot) in due {
            if let Some(r) = self.relaunch.get_mut(&(id, role, slot)) {
                r.due = None;
            }
            if self.registry.get(id)?.state == RunState::Running {
                self.telemetry.restart(role.as_str());
                self.launch(id, role, slot)?;
            }
        }
        // A live run whose learner is nowhere (say the coordinator died while restarting
        // it) is treated as one whose learner just vanished; one waiting out its backoff is
        // not.
        let waiting = self
            .relaunch
            .get(&(id, Role::Learner, 0))
            .is_some_and(|r| r.due.is_some());
        let has_learner = waiting
            || self.live.get(&id).is_some_and(|p| {
                p.running()
                    .iter()
                    .any(|(role, _, _)| *role == Role::Learner)
            });
        match learner_exit {
            Some(exit) => self.learner_ended(&run, exit),
            None if !has_learner => self.learner_ended(&run, Exit::Gone),
            None => Ok(()),
        }
    }

    /// The learner has ended: the run has succeeded or stopped, or the learner crashed and
    /// is restarted from its latest checkpoint, or the run has failed.
    fn learner_ended(&mut self, run: &RunRecord, exit: Exit) -> Result<()> {
        let id = run.id;
        let layers = layer_count(run);
        if run.state == RunState::Running && exit.success() && (run.layer as usize) < layers {
            return self.advance_layer(run, layers);
        }
        // The learner's final report carries the summary. From a learner that could not
        // deliver it, but finished (exit 0, or an adopted one whose exit is unknown),
        // summary.json tells the same, if it was written after the run was created: never a
        // file some earlier process left.
        let reported = self.registry.get(id)?.summary;
        let finished = exit.success() || exit == Exit::Gone;
        let summary = match reported {
            Some(s) => Some(s),
            None if finished => self.summary_written_by(run),
            None => None,
        };
        let log = self.settings.data_dir.log(id, Role::Learner, 0);
        let log = self.settings.data_dir.relative(&log);
        let stopped = exit == Exit::Code(exit_code::STOPPED);
        let (next, reason) = match (run.state, summary) {
            (RunState::Running, Some(s)) if finished => {
                self.registry.set_summary(id, s.trim())?;
                if let Some(done) = stored_summary(id, &s) {
                    // The progress an adopted run's learner could not report any more.
                    let metrics = run.metrics.as_deref().unwrap_or("{}");
                    self.registry.record_progress(
                        id,
                        run.layer,
                        done.epochs as u64,
                        done.env_steps,
                        metrics,
                    )?;
                }
                match self.register_frozen_layer(run, run.layer, layers) {
                    Ok(_) => (RunState::Succeeded, None),
                    Err(why) => (RunState::Failed, Some(why.to_string())),
                }
            }
            (RunState::Stopping, _) => {
                let why = run
                    .reason
                    .clone()
                    .unwrap_or_else(|| "stopped on request".into());
                let clean = exit.success() || stopped;
                (
                    RunState::Stopped,
                    Some(if clean {
                        why
                    } else {
                        format!("{why}; learner {exit}")
                    }),
                )
            }
            // Stopped from outside the coordinator (a SIGTERM of its own): resumable.
            (RunState::Running, _) if stopped => (
                RunState::Stopped,
                Some("the learner was stopped (checkpoint kept)".into()),
            ),
            // Killed from outside (the learner's own errors are exit codes): carry on from the
            // checkpoint, which holds everything down to the replay buffer and the RNGs.
            (RunState::Running, None) if !matches!(exit, Exit::Code(_)) => {
                let restarts = self.registry.count_events(id, EventKind::Restart)?;
                let checkpoint = self.registry.last_checkpoint(id)?;
                match checkpoint {
                    Some(c) if restarts < MAX_LEARNER_RESTARTS => {
                        let wait = backoff(LEARNER_BACKOFF, restarts as u32 + 1);
                        self.registry.event(
                            id,
                            EventKind::Restart,
                            &format!(
                                "learner {exit}; restarting in {:.0} s from its latest \
                                 checkpoint (last reported: {})",
                                wait.as_secs_f64(),
                                self.settings.data_dir.relative(Path::new(&c.path))
                            ),
                        )?;
                        self.relaunch.entry((id, Role::Learner, 0)).or_default().due =
                            Some(Instant::now() + wait);
                        return Ok(());
                    }
                    Some(_) => (
                        RunState::Failed,
                        Some(format!(
                            "learner {exit} after {restarts} restarts (log: {log})"
                        )),
                    ),
                    None => (
                        RunState::Failed,
                        Some(format!(
                            "learner {exit} before its first checkpoint (log: {log})"
                        )),
                    ),
                }
            }
            _ => (
                RunState::Failed,
                Some(format!("learner {exit} (log: {log})")),
            ),
        };
        self.finish(id, next, reason.as_deref())
    }

    /// summary.json of the run's directory, if it was written since the run was created.
    fn summary_written_by(&self, run: &RunRecord) -> Option<String> {
        let path = RunDir::new(&run.out_dir).summary();
        let written = std::fs::metadata(&path).and_then(|m| m.modified()).ok()?;
        let created = std::time::UNIX_EPOCH + Duration::from_secs(run.created_at.max(0) as u64);
        if written < created {
            tracing::warn!(run = run.id, "ignoring a summary.json older than the run");
            return None;
        }
        read_regular_text(&path, MAX_SUMMARY).ok()
    }

    /// Stop what is left of the run's processes and move the run to `next`.
    fn finish(&mut self, id: i64, next: RunState, reason: Option<&str>) -> Result<()> {
        self.relaunch.retain(|(run, _, _), _| *run != id);
        self.streams.remove(&id);
        let run = self.registry.get(id)?;
        if next == RunState::Stopped && run.state == RunState::Running {
            self.registry.set_state(id, RunState::Stopping, None)?;
        }
        let processes = self.live.remove(&id).unwrap_or_else(|| self.launcher(id));
        let then = Then::End {
            next,
            reason: reason.map(str::to_string),
        };
        self.close_later(id, processes, then)
    }

    /// Hand `processes` to a closer ([`Coordinator::close`]), or, when none runs, move the
    /// run on at once.
    fn close_later(&mut self, id: i64, processes: Box<dyn Launcher>, then: Then) -> Result<()> {
        let running = processes.running().len();
        if running == 0 {
            return self.closed(id, Ok(Vec::new()), then);
        }
        self.stopping.insert(id, running);
        self.closing.push(Closing {
            id,
            processes,
            then,
        });
        Ok(())
    }

    /// The run's processes have been stopped (`ended`): record how, then move it on.
    fn closed(
        &mut self,
        id: i64,
        ended: std::result::Result<Vec<Ended>, LaunchError>,
        then: Then,
    ) -> Result<()> {
        for e in ended? {
            self.registry
                .leave(id, e.spec.role, e.spec.slot, &e.exit.to_string())?;
        }
        match then {
            Then::End { next, reason } => {
                self.registry.set_state(id, next, reason.as_deref())?;
                Ok(())
            }
            Then::NextLayer {
                layer,
                actors,
                event,
            } => {
                let run = self.registry.get(id)?;
                if run.state == RunState::Running {
                    return self.start_next_layer(id, layer, actors, &event);
                }
                // Stopped while the finished layer's processes were being stopped.
                let why = run.reason.unwrap_or_else(|| "stopped on request".into());
                self.registry.set_state(id, RunState::Stopped, Some(&why))?;
                Ok(())
            }
        }
    }
}

/// The last `tail` bytes of each of run `id`'s process logs (only `role`'s, when given),
/// learner first. Read off the coordinator's lock: a large log keeps no other request waiting.
fn read_logs(
    data_dir: &DataDir,
    id: i64,
    role: Option<Role>,
    tail: u64,
) -> Result<Vec<v1::LogFile>> {
    let runs = data_dir.runs();
    let mut logs = Vec::new();
    for entry in std::fs::read_dir(&runs).map_err(io(&runs))?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some((r, slot)) = DataDir::log_of(id, &name) else {
            continue;
        };
        if role.is_some_and(|wanted| wanted != r) {
            continue;
        }
        let path = entry.path();
        let bytes = read_tail(&path, tail).map_err(io(&path))?;
        logs.push((
            r,
            v1::LogFile {
                role: v1::Role::from(r) as i32,
                slot,
                path: data_dir.relative(&path),
                text: String::from_utf8_lossy(&bytes).into_owned(),
            },
        ));
    }
    logs.sort_by_key(|(r, l)| (*r, l.slot));
    Ok(logs.into_iter().map(|(_, l)| l).collect())
}

#[tonic::async_trait]
impl v1::runs_server::Runs for Coordinator {
    async fn start_run(
        &self,
        request: Request<v1::StartRunRequest>,
    ) -> Result<Response<v1::Run>, Status> {
        let req = request.into_inner();
        if req.name.trim().is_empty() {
            return Err(CoordinatorError::Invalid {
                field: "name",
                message: "must not be empty".into(),
            })
            .reply(self);
        }
        if req.name.len() > MAX_NAME_BYTES {
            return Err(CoordinatorError::Invalid {
                field: "name",
                message: format!("{} bytes, more than {MAX_NAME_BYTES}", req.name.len()),
            })
            .reply(self);
        }
        let mut inner = self.lock();
        let actors = if req.actors == 0 {
            inner.settings.default_actors
        } else {
            req.actors
        };
        if actors > MAX_ACTORS {
            return Err(CoordinatorError::Invalid {
                field: "actors",
                message: format!("{actors} is more than {MAX_ACTORS}"),
            })
            .reply(self);
        }
        inner.check_capacity(actors).reply(self)?;
        let config = Config::from_toml(&req.config_toml, &req.overrides).reply(self)?;
        let lockstep = config.collect.lockstep_actors;
        if lockstep > 0 && lockstep != actors as usize {
            return Err(CoordinatorError::Invalid {
                field: "actors",
                message: format!(
                    "{actors} actors, but collect.lockstep_actors = {lockstep} takes exactly \
                     {lockstep}"
                ),
            })
            .reply(self);
        }
        let from = if req.from_run != 0 || req.from_layers != 0 {
            Some(
                inner
                    .check_from_run(&config, req.from_run, req.from_layers)
                    .reply(self)?,
            )
        } else {
            None
        };
        let run = inner.start(&req.name, &config, actors, from).reply(self)?;
        Ok(Response::new(inner.run_message(run).reply(self)?))
    }

    async fn stop_run(
        &self,
        request: Request<v1::StopRunRequest>,
    ) -> Result<Response<v1::Run>, Status> {
        let id = request.into_inner().id;
        let inner = self.lock();
        let run = inner.registry.get(id).reply(self)?;
        let run = match run.state {
            RunState::Running => {
                if let Some(p) = inner.live.get(&id) {
                    p.terminate(Role::Learner, 0);
                }
                inner.registry.set_state(id, RunState::Stopping, None)
            }
            RunState::Pending => {
                inner
                    .registry
                    .set_state(id, RunState::Stopped, Some("stopped before it started"))
            }
            _ => Ok(run),
        }
        .reply(self)?;
        Ok(Response::new(inner.run_message(run).reply(self)?))
    }

    async fn get_run(
        &self,
        request: Request<v1::GetRunRequest>,
    ) -> Result<Response<v1::Run>, Status> {
        let inner = self.lock();
        let run = inner.registry.get(request.into_inner().id).reply(self)?;
        Ok(Response::new(inner.run_message(run).reply(self)?))
    }

    async fn list_runs(
        &self,
        request: Request<v1::ListRunsRequest>,
    ) -> Result<Response<v1::ListRunsResponse>, Status> {
        let states = request
            .into_inner()
            .states
            .into_iter()
            .map(run_state)
            .collect::<Result<Vec<_>>>()
            .reply(self)?;
        let inner = self.lock();
        let runs = inner
            .registry
            .list(&states)
            .reply(self)?
            .into_iter()
            .map(|r| inner.run_message(r))
            .collect::<Result<Vec<_>>>()
            .reply(self)?;
        Ok(Response::new(v1::ListRunsResponse { runs }))
    }

    async fn delete_run(
        &self,
        request: Request<v1::DeleteRunRequest>,
    ) -> Result<Response<()>, Status> {
        self.lock()
            .registry
            .delete(request.into_inner().id)
            .reply(self)?;
        Ok(Response::new(()))
    }

    type WatchRunStream = ReceiverStream<Result<v1::RunEvent, Status>>;

    async fn watch_run(
        &self,
        request: Request<v1::WatchRunRequest>,
    ) -> Result<Response<Self::WatchRunStream>, Status> {
        let req = request.into_inner();
        let (id, mut after) = (req.id, req.after_event);
        self.lock().registry.get(id).reply(self)?;
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        let me = self.clone();
        tokio::spawn(async move {
            loop {
                let batch = {
                    let inner = me.lock();
                    inner
                        .registry
                        .events(id, after)
                        .map_err(CoordinatorError::from)
                        .and_then(|events| {
                            let record = inner.registry.get(id)?;
                            Ok((events, record.state.is_final(), inner.run_message(record)?))
                        })
                };
                let (events, over, run) = match batch {
                    Ok(b) => b,
                    Err(e) => {
                        let _ = tx.send(Err(me.status(e))).await;
                        return;
                    }
                };
                let quiet = events.is_empty();
                for (number, e) in events {
                    after = number;
                    let event = v1::RunEvent {
                        number,
                        time: Some(timestamp(e.at)),
                        kind: v1::run_event::Kind::from(e.kind) as i32,
                        detail: for_client(&me.root, &e.detail),
                        run: Some(run.clone()),
                    };
                    if tx.send(Ok(event)).await.is_err() {
                        return; // the client went away
                    }
                }
                if over && quiet {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn get_logs(
        &self,
        request: Request<v1::GetLogsRequest>,
    ) -> Result<Response<v1::GetLogsResponse>, Status> {
        let req = request.into_inner();
        let which = match req.role {
            r if r == v1::Role::Unspecified as i32 => None,
            r => Some(role(r).reply(self)?),
        };
        let tail = match req.tail_bytes {
            0 => LOG_TAIL,
            n => n.min(MAX_LOG_TAIL),
        };
        let data_dir = {
            let inner = self.lock();
            inner.registry.get(req.id).reply(self)?;
            inner.settings.data_dir.clone()
        };
        let logs = tokio::task::spawn_blocking(move || read_logs(&data_dir, req.id, which, tail))
            .await
            .map_err(|e| Status::internal(format!("reading logs: {e}")))?
            .reply(self)?;
        Ok(Response::new(v1::GetLogsResponse { logs }))
    }

    type ExportWeightsStream = WeightsStream;

    async fn export_weights(
        &self,
        request: Request<v1::ExportWeightsRequest>,
    ) -> Result<Response<Self::ExportWeightsStream>, Status> {
        let req = request.into_inner();
        Ok(Response::new(
            self.weights(req.id, req.layer, req.frozen)
                .await
                .reply(self)?,
        ))
    }

    type ExportFiguresStream = ReceiverStream<Result<v1::FigureFile, Status>>;

    async fn export_figures(
        &self,
        request: Request<v1::ExportFiguresRequest>,
    ) -> Result<Response<Self::ExportFiguresStream>, Status> {
        let req = request.into_inner();
        let files = self.run_files(req.id).reply(self)?;
        if req.layer > files.layers {
            return Err(CoordinatorError::NoLayer {
                run: req.id,
                layer: req.layer,
            })
            .reply(self);
        }
        let layers: Vec<u32> = match req.layer {
            0 => (1..=files.layers).collect(),
            k => vec![k],
        };
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        tokio::task::spawn_blocking(move || {
            for k in layers {
                let dir = files.dir.layer(k as usize, files.layers as usize).figures();
                for name in figure_names(&dir) {
                    let file = match read_regular(&dir.join(&name), MAX_FIGURE_BYTES) {
                        Ok(data) => Ok(v1::FigureFile {
                            layer: k,
                            name,
                            data,
                        }),
                        Err(e) => Err(Status::data_loss(format!(
                            "figure {name} of layer {k}: {e}"
                        ))),
                    };
                    let failed = file.is_err();
                    if tx.blocking_send(file).is_err() || failed {
                        return;
                    }
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

/// The largest figure `ExportFigures` sends (one gRPC message, under tonic's 4 MiB).
const MAX_FIGURE_BYTES: u64 = 3 << 20;

/// The PNGs of a layer's figures folder and of its `skills/` folder (as `skills/NAME`),
/// sorted; none when the folder is missing.
fn figure_names(dir: &Path) -> Vec<String> {
    let pngs = |sub: &str| -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir.join(sub))
            .map(|entries| {
                entries
                    .flatten()
                    .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
                    .filter_map(|e| e.file_name().to_str().map(String::from))
                    .filter(|n| n.ends_with(".png"))
                    .map(|n| match sub {
                        "" => n,
                        _ => format!("{sub}/{n}"),
                    })
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    };
    [pngs(""), pngs("skills")].concat()
}

/// The policy tensors (`weights/actor.*`, without the `weights/` prefix: the names the
/// actors' policy has) of a checkpoint as safetensors bytes, and its policy version.
fn checkpoint_policy(dir: &CheckpointDir) -> Result<(Vec<u8>, u64)> {
    use checkpoint_names::{POLICY, POLICY_VERSION, WEIGHTS};
    let path = dir.tensors();
    let what = || path.display().to_string();
    let bytes = dir
        .read_checked(&path)
        .map_err(|e| CoordinatorError::corrupt("checkpoint".into(), e))?;
    let all = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| CoordinatorError::corrupt(what(), e))?;
    let policy: Vec<(String, safetensors::tensor::TensorView)> = all
        .tensors()
        .into_iter()
        .filter_map(|(name, view)| {
            name.strip_prefix(WEIGHTS)
                .filter(|n| n.starts_with(POLICY))
                .map(|n| (n.to_string(), view))
        })
        .collect();
    if policy.is_empty() {
        return Err(CoordinatorError::corrupt(
            what(),
            FrozenError::Stack("the checkpoint holds no policy weights".into()),
        ));
    }
    let blob =
        safetensors::serialize(policy, None).map_err(|e| CoordinatorError::corrupt(what(), e))?;
    let state_path = dir.state();
    let text = dir
        .read_checked(&state_path)
        .map_err(|e| CoordinatorError::corrupt("checkpoint".into(), e))?;
    let state: serde_json::Value = serde_json::from_slice(&text)
        .map_err(|e| CoordinatorError::corrupt(state_path.display().to_string(), e))?;
    Ok((blob, state[POLICY_VERSION].as_u64().unwrap_or(0)))
}

#[tonic::async_trait]
impl v1::members_server::Members for Coordinator {
    async fn register(
        &self,
        request: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::Assignment>, Status> {
        let who = request.into_inner();
        let inner = self.lock();
        let assignment = inner.assignment(&who).reply(self)?;
        let r = role(who.role).reply(self)?;
        inner
            .registry
            .event(
                who.run_id,
                EventKind::Registered,
                &format!("{r} {} (pid {})", who.slot, who.pid),
            )
            .reply(self)?;
        Ok(Response::new(assignment))
    }

    async fn heartbeat(
        &self,
        request: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatResponse>, Status> {
        let hb = request.into_inner();
        let mut inner = self.lock();
        let r = match inner.check_member(hb.run_id, hb.role, hb.slot, hb.pid, &hb.token) {
            Ok(r) => r,
            Err(e @ CoordinatorError::NotAMember { .. }) => {
                tracing::warn!(error = %e, "heartbeat from a process no live run has; telling it to stop");
                return Ok(Response::new(v1::HeartbeatResponse {
                    stop: true,
                    ..Default::default()
                }));
            }
            Err(e) => return Err(self.status(e)),
        };
        if let Some(p) = inner.live.get_mut(&hb.run_id) {
            p.heartbeat(r, hb.slot, hb.pid, &hb.token);
        }
        inner
            .registry
            .heartbeat(hb.run_id, r, hb.slot)
            .reply(self)?;
        if let (Some(progress), Role::Learner) = (&hb.progress, r) {
            inner.record_report(hb.run_id, progress).reply(self)?;
        }
        let streams = inner.streams.entry(hb.run_id).or_default();
        let mut reply = v1::HeartbeatResponse::default();
        match r {
            Role::Learner => {
                if !hb.transitions_url.is_empty() {
                    streams.learner = Some((hb.transitions_url, hb.shm_domain));
                }
                if let Some(p) = &hb.progress {
                    streams.batches = p.actor_batches.clone();
                }
            }
            Role::Actor => {
                if !hb.transport.is_empty() {
                    streams
                        .transports
                        .insert(hb.slot, (hb.transport, hb.batches_sent));
                }
                if let Some((url, domain)) = &streams.learner {
                    reply.learner_transitions_url = url.clone();
                    reply.learner_shm_domain = domain.clone();
                }
            }
        }
        Ok(Response::new(reply))
    }

    type FetchWeightsStream = ReceiverStream<Result<v1::WeightsChunk, Status>>;

    async fn fetch_weights(
        &self,
        request: Request<v1::FetchWeightsRequest>,
    ) -> Result<Response<Self::FetchWeightsStream>, Status> {
        let req = request.into_inner();
        self.lock()
            .check_member(req.run_id, req.role, req.slot, req.pid, &req.token)
            .reply(self)?;
        Ok(Response::new(
            self.weights(req.run_id, req.layer, req.frozen)
                .await
                .reply(self)?,
        ))
    }

    async fn work(
        &self,
        request: Request<v1::WorkRequest>,
    ) -> Result<Response<v1::WorkOrder>, Status> {
        let pool = self
            .pool
            .as_ref()
            .ok_or(CoordinatorError::NoWorkers)
            .reply(self)?;
        let order = pool.work(&request.into_inner()).reply(self)?;
        Ok(Response::new(order))
    }
}

impl Coordinator {
    /// The frozen blob of `layer`, or the policy of the run's latest registered checkpoint
    /// (`layer` 0 or the run's current one), read off the lock and verified.
    async fn weights(&self, id: i64, layer: u32, frozen: bool) -> Result<WeightsStream> {
        if frozen {
            let frozen = self
                .lock()
                .registry
                .frozen(id)?
                .into_iter()
                .find(|f| f.layer == layer)
                .ok_or(CoordinatorError::NoFrozenLayer { run: id, layer })?;
            let path = frozen.path.clone();
            let bytes =
                tokio::task::spawn_blocking(move || read_regular(Path::new(&path), MAX_BLOB_BYTES))
                    .await
                    .map_err(|e| CoordinatorError::corrupt("reading weights".into(), e))?;
            let what = || format!("frozen layer {} of run {id}", frozen.layer);
            let bytes = bytes.map_err(|e| CoordinatorError::corrupt(what(), e))?;
            check_checksum(frozen.layer as usize, &bytes, frozen.checksum)
                .map_err(|e| CoordinatorError::corrupt(what(), e))?;
            return Ok(stream_blob(bytes, frozen.version, 0));
        }
        let checkpoint = {
            let inner = self.lock();
            let run = inner.registry.get(id)?;
            let layer = if layer == 0 { run.layer } else { layer };
            if layer != run.layer {
                return Err(CoordinatorError::NoLayer { run: id, layer });
            }
            inner
                .registry
                .last_checkpoint(id)?
                .ok_or(CoordinatorError::NoCheckpoint(id))?
        };
        let dir = CheckpointDir::at(&checkpoint.path);
        let (blob, policy_version) = tokio::task::spawn_blocking(move || checkpoint_policy(&dir))
            .await
            .map_err(|e| CoordinatorError::corrupt("reading weights".into(), e))??;
        Ok(stream_blob(blob, policy_version, checkpoint.epoch))
    }
}

type WeightsStream = ReceiverStream<Result<v1::WeightsChunk, Status>>;

/// A blob as `WeightsChunk`s, each naming the whole blob's length and checksum.
fn stream_blob(
    blob: Vec<u8>,
    policy_version: u64,
    epoch: u64,
) -> ReceiverStream<Result<v1::WeightsChunk, Status>> {
    use strata_proto::weights::CHUNK_BYTES;
    let checksum = fnv1a(&blob);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::spawn(async move {
        for (i, data) in blob.chunks(CHUNK_BYTES).enumerate() {
            let chunk = v1::WeightsChunk {
                total_bytes: blob.len() as u64,
                offset: (i * CHUNK_BYTES) as u64,
                data: data.to_vec(),
                checksum,
                policy_version,
                epoch,
            };
            if tx.send(Ok(chunk)).await.is_err() {
                return;
            }
        }
    });
    ReceiverStream::new(rx)
}

/// The number of layers of a run's config (1 if it cannot be read).
fn layer_count(run: &RunRecord) -> usize {
    Config::from_toml(&run.config, &[]).map_or(1, |c| c.num_layers())
}

fn frozen_message(run: i64, f: Frozen) -> v1::FrozenLayer {
    v1::FrozenLayer {
        layer: f.layer,
        checksum: f.checksum,
        bytes: f.bytes,
        version: f.version,
        summary: stored_summary(run, &f.summary)
            .as_ref()
            .map(|s| v1::LayerSummary::from(&LayerSummary::from(s))),
    }
}

/// Where a run started with `from_run` takes its frozen layers.
struct FromRun {
    run: i64,
    out_dir: RunDir,
    /// The source run's layer count (where its layer directories are).
    layers: usize,
    /// The registered checksums of the layers to copy, bottom first.
    checksums: Vec<u64>,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("listening on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error(transparent)]
    Coordinator(#[from] CoordinatorError),
    #[error("gRPC reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("serving gRPC: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error(
        "listening on {0} needs a token (--token-file FILE, or STRATA_TOKEN): only loopback \
         addresses are served without one, unless --allow-no-token says the address is private"
    )]
    NeedsToken(SocketAddr),
}

/// Who may call the coordinator ([`strata_proto::auth`]).
#[derive(Clone, Debug, Default)]
pub struct ServeAuth {
    /// Every RPC must carry it; required to listen beyond loopback.
    pub token: Option<Token>,
    pub tls: Option<ServeTls>,
    /// Listen beyond loopback without a token (a container whose port is published on the
    /// host's loopback only).
    pub allow_no_token: bool,
}

/// The coordinator's certificate and key (PEM), and what its own run processes trust.
#[derive(Clone, Debug)]
pub struct ServeTls {
    pub cert: Vec<u8>,
    pub key: Vec<u8>,
    /// The CA certificate that signed `cert`, handed to the run processes.
    pub ca: PathBuf,
    /// The name in `cert` the run processes check it against.
    pub domain: String,
}

/// What `serve` needs beyond [`Settings`] (whose `url` it fills in from the bound address).
pub struct ServeOptions {
    pub data_dir: PathBuf,
    pub listen: SocketAddr,
    pub bins: Binaries,
    pub default_actors: u32,
    pub limits: Limits,
    pub auth: ServeAuth,
    /// Workers take the run processes ([`Settings::workers`]).
    pub workers: bool,
    /// Where to serve the dashboard and `/metrics` ([`crate::http`]), under the same token
    /// rules as gRPC.
    pub http: Option<SocketAddr>,
    /// What rolls skills out for the dashboard's skill explorer (the binary that links the
    /// environments gives one; without it the explorer answers UNIMPLEMENTED).
    pub explorer: Option<Arc<dyn crate::explore::Explorer>>,
}

/// The addresses `serve` listens on.
#[derive(Clone, Copy, Debug)]
pub struct Listening {
    pub grpc: SocketAddr,
    pub http: Option<SocketAddr>,
}

/// Serve `Runs`, `Members`, `grpc.health.v1` and server reflection on `listen` (and the
/// dashboard on `http`) until `shutdown` completes, following the runs meanwhile; then stop
/// every run. `on_listening` gets the bound addresses (port 0 picks a free one).
pub async fn serve(
    opts: ServeOptions,
    on_listening: impl FnOnce(Listening),
    shutdown: impl Future<Output = ()>,
) -> std::result::Result<(), ServeError> {
    let listener = tokio::net::TcpListener::bind(opts.listen)
        .await
        .map_err(|source| ServeError::Bind {
            addr: opts.listen,
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| ServeError::Bind {
        addr: opts.listen,
        source,
    })?;
    let auth = opts.auth;
    let http =
        match opts.http {
            Some(listen) => Some(tokio::net::TcpListener::bind(listen).await.map_err(
                |source| ServeError::Bind {
                    addr: listen,
                    source,
                },
            )?),
            None => None,
        };
    let http_addr = match &http {
        Some(l) => Some(
            l.local_addr()
                .map_err(|source| ServeError::Bind { addr, source })?,
        ),
        None => None,
    };
    for a in std::iter::once(addr).chain(http_addr) {
        if auth.token.is_none() && !auth.allow_no_token && !a.ip().is_loopback() {
            return Err(ServeError::NeedsToken(a));
        }
    }
    // The run processes dial this: a wildcard address is reached on loopback.
    let dial = if addr.ip().is_unspecified() {
        SocketAddr::from(([127, 0, 0, 1], addr.port()))
    } else {
        addr
    };
    let mut client_env = Vec::new();
    if let Some(token) = &auth.token {
        client_env.push((auth::TOKEN_ENV.into(), token.expose().into()));
    }
    if let Some(tls) = &auth.tls {
        client_env.push((auth::TLS_CA_ENV.into(), tls.ca.display().to_string()));
        client_env.push((auth::TLS_DOMAIN_ENV.into(), tls.domain.clone()));
    }
    let scheme = if auth.tls.is_some() { "https" } else { "http" };
    let settings = Settings {
        data_dir: DataDir::new(opts.data_dir),
        bins: opts.bins,
        url: format!("{scheme}://{dial}"),
        client_env,
        default_actors: opts.default_actors,
        limits: opts.limits,
        workers: opts.workers,
    };
    let coordinator = Coordinator::new(settings)?;

    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_serving::<v1::runs_server::RunsServer<Coordinator>>()
        .await;
    health
        .set_serving::<v1::members_server::MembersServer<Coordinator>>()
        .await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    // grpcio-reflection (Python) and older grpcurl speak only v1alpha.
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;

    let follower = coordinator.clone();
    let following = tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_millis(200));
        loop {
            every.tick().await;
            let c = follower.clone();
            let _ = tokio::task::spawn_blocking(move || c.tick()).await;
        }
    });
    let dashboard = http.map(|listener| {
        let d = crate::http::Dashboard::new(coordinator.clone(), auth.token.clone())
            .with_explorer(opts.explorer.clone());
        tokio::spawn(crate::http::serve(listener, d))
    });
    on_listening(Listening {
        grpc: addr,
        http: http_addr,
    });
    // Stop the runs while still serving: their learners report on their way out. Health
    // says NOT_SERVING meanwhile, so that nobody sends new work.
    let stopper = coordinator.clone();
    let shutdown = async move {
        shutdown.await;
        health
            .set_service_status("", tonic_health::ServingStatus::NotServing)
            .await;
        health
            .set_not_serving::<v1::runs_server::RunsServer<Coordinator>>()
            .await;
        let _ = tokio::task::spawn_blocking(move || stopper.shutdown()).await;
    };
    let mut server = tonic::transport::Server::builder();
    if let Some(tls) = &auth.tls {
        let identity = tonic::transport::Identity::from_pem(&tls.cert, &tls.key);
        server = server.tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))?;
    }
    let served = server
        .layer(RpcMetricsLayer(coordinator.telemetry()))
        .layer(tonic::service::InterceptorLayer::new(auth::RequireToken(
            auth.token,
        )))
        .add_service(v1::runs_server::RunsServer::new(coordinator.clone()))
        .add_service(v1::members_server::MembersServer::new(coordinator))
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .serve_with_incoming_shutdown(
            // Small replies go out at once, not after the client's delayed ACK (40 ms).
            tokio_stream::StreamExt::map(
                tokio_stream::wrappers::TcpListenerStream::new(listener),
                |accepted| accepted.and_then(|s| s.set_nodelay(true).map(|()| s)),
            ),
            shutdown,
        )
        .await;
    following.abort();
    if let Some(d) = dashboard {
        d.abort();
    }
    Ok(served?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crashed_process_waits_twice_as_long_each_time_up_to_30_s() {
        let waits: Vec<u64> = (1..=MAX_ACTOR_CRASHES)
            .map(|n| backoff(ACTOR_BACKOFF, n).as_millis() as u64)
            .collect();
        assert_eq!(waits, [250, 500, 1000, 2000, 4000, 8000, 16000, 30000]);
        let learner: Vec<u64> = (1..=MAX_LEARNER_RESTARTS as u32)
            .map(|n| backoff(LEARNER_BACKOFF, n).as_secs())
            .collect();
        assert_eq!(learner, [1, 2, 4]);
        assert_eq!(backoff(ACTOR_BACKOFF, u32::MAX), Duration::from_secs(30));
    }

    #[test]
    fn client_messages_are_short_and_name_no_host_path() {
        let root = Path::new("/srv/strata");
        assert_eq!(
            for_client(root, "/srv/strata/runs/7/summary.json: gone"),
            "runs/7/summary.json: gone"
        );
        // Each coordinator strips its own data dir, and only that.
        assert_eq!(
            for_client(Path::new("/srv/other"), "/srv/strata/runs/7: gone"),
            "/srv/strata/runs/7: gone"
        );
        let long = for_client(root, &"é".repeat(5000));
        assert!(
            long.len() < MAX_MESSAGE + 40 && long.ends_with("bytes more)"),
            "{long}"
        );
    }

    #[test]
    fn a_reported_checkpoint_must_be_a_directory_inside_the_run() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("runs/7");
        let good = run.join("checkpoints/epoch-000003");
        std::fs::create_dir_all(&good).unwrap();
        std::fs::create_dir_all(tmp.path().join("runs/8/checkpoints")).unwrap();
        std::fs::write(run.join("config.toml"), "").unwrap();
        std::os::unix::fs::symlink("/etc", run.join("checkpoints/escape")).unwrap();
        let check = |p: &Path| checkpoint_inside(&run, p.to_str().unwrap());
        assert!(check(&good).is_ok());
        for (path, why) in [
            (
                tmp.path().join("runs/8/checkpoints"),
                "inside the run's own",
            ),
            (
                run.join("checkpoints/../../8/checkpoints"),
                "inside the run's own",
            ),
            (PathBuf::from("/etc"), "inside the run's own"),
            (
                PathBuf::from("checkpoints/epoch-000003"),
                "inside the run's own",
            ),
            (run.join("checkpoints/escape"), "leads out"),
            (run.join("config.toml"), "leads out"),
            (run.join("checkpoints/epoch-000004"), "does not exist"),
        ] {
            let e = check(&path).unwrap_err().to_string();
            assert!(
                e.starts_with("progress.checkpoint: ") && e.contains(why) && e.ends_with("refused"),
                "{}: {e}",
                path.display()
            );
        }
    }
}
