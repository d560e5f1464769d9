//! The `Runs` gRPC service. It validates a run's config, launches the run's learner and
//! actors on this host, follows them ([`Coordinator::tick`]) and keeps the registry.

use crate::launcher::{LaunchError, ProcessLauncher, ProcessSpec};
use crate::registry::{Registry, RegistryError, RunRecord, RunState};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use strata_actor::Config;
use strata_proto::v1;
use strata_proto::wire::fnv1a;
use tonic::{Request, Response, Status};

/// Actor processes a run may ask for; the shared-memory streams are sized for them.
pub const MAX_ACTORS: u32 = 16;
const DEFAULT_ACTORS: u32 = 2;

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
        Ok(Self { learner: dir.join("strata-learner"), actor: dir.join("strata-actor") })
    }
}

impl From<RegistryError> for Status {
    fn from(e: RegistryError) -> Self {
        match e {
            RegistryError::NotFound(_) => Status::not_found(e.to_string()),
            RegistryError::Transition { .. } | RegistryError::Live { .. } => Status::failed_precondition(e.to_string()),
            _ => Status::internal(e.to_string()),
        }
    }
}

impl From<LaunchError> for Status {
    fn from(e: LaunchError) -> Self {
        Status::internal(e.to_string())
    }
}

struct Inner {
    registry: Registry,
    data_dir: PathBuf,
    bins: Binaries,
    /// The processes of every live run.
    processes: HashMap<i64, ProcessLauncher>,
}

#[derive(Clone)]
pub struct Coordinator {
    inner: Arc<Mutex<Inner>>,
}

fn proto_state(s: RunState) -> v1::RunState {
    match s {
        RunState::Pending => v1::RunState::Pending,
        RunState::Running => v1::RunState::Running,
        RunState::Stopping => v1::RunState::Stopping,
        RunState::Stopped => v1::RunState::Stopped,
        RunState::Succeeded => v1::RunState::Succeeded,
        RunState::Failed => v1::RunState::Failed,
    }
}

impl Coordinator {
    pub fn new(data_dir: &Path, bins: Binaries) -> Result<Self, RegistryError> {
        let runs = data_dir.join("runs");
        std::fs::create_dir_all(&runs).map_err(|source| RegistryError::Io { path: runs, source })?;
        let registry = Registry::open(&data_dir.join("registry.db"))?;
        Ok(Self { inner: Arc::new(Mutex::new(Inner { registry, data_dir: data_dir.to_path_buf(), bins, processes: HashMap::new() })) })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves the registry consistent (every write is one
        // statement), so carry on with it.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Follow every live run: record progress, replace dead actors, finish runs whose
    /// learner has ended. Called a few times a second.
    pub fn tick(&self) {
        let mut inner = self.lock();
        let ids: Vec<i64> = inner.processes.keys().copied().collect();
        for id in ids {
            if let Err(e) = inner.follow(id) {
                tracing::warn!(run = id, error = %e, "following run");
            }
        }
    }

    /// Stop every process of every run (the coordinator is shutting down).
    pub fn shutdown(&self) {
        let mut inner = self.lock();
        for (id, mut p) in inner.processes.drain().collect::<Vec<_>>() {
            let _ = p.stop_all(Duration::from_secs(10));
            let _ = inner.registry.event(id, "coordinator", "shut down; processes stopped");
        }
    }
}

impl Inner {
    fn run_message(&self, run: RunRecord) -> Result<v1::Run, RegistryError> {
        let members = self.registry.members(run.id)?.into_iter().map(|m| v1::Member { role: m.role, slot: m.slot, pid: m.pid }).collect();
        let last_checkpoint = self.registry.last_checkpoint(run.id)?.map(|c| c.path).unwrap_or_default();
        Ok(v1::Run {
            id: run.id,
            name: run.name,
            state: proto_state(run.state) as i32,
            reason: run.reason.unwrap_or_default(),
            out_dir: run.out_dir,
            layer: run.layer,
            epoch: run.epoch,
            env_steps: run.env_steps,
            metrics_json: run.metrics.unwrap_or_default(),
            summary_json: run.summary.unwrap_or_default(),
            members,
            last_checkpoint,
            created_at: run.created_at,
            updated_at: run.updated_at,
        })
    }

    fn config_path(&self, id: i64) -> PathBuf {
        self.data_dir.join("runs").join(format!("{id}.toml"))
    }

    fn log_path(&self, id: i64, role: &str, slot: u32) -> PathBuf {
        self.data_dir.join("runs").join(format!("{id}-{role}-{slot}.log"))
    }

    /// The shared-memory namespace of a run: distinct for every data dir and run.
    fn stream_id(&self, id: i64) -> u64 {
        fnv1a(format!("{}/{id}", self.data_dir.display()).as_bytes()) >> 1
    }

    fn actor_spec(&self, id: i64, slot: u32) -> ProcessSpec {
        let args = vec!["--config".into(), self.config_path(id).display().to_string(), "--run".into(), self.stream_id(id).to_string(), "--actor".into(), slot.to_string(), "--max-actors".into(), MAX_ACTORS.to_string(), "--learner-timeout".into(), "60".into()];
        ProcessSpec { role: "actor".into(), slot, program: self.bins.actor.clone(), args, log: self.log_path(id, "actor", slot) }
    }

    fn launch(&mut self, id: i64, spec: ProcessSpec) -> Result<(), Status> {
        let (role, slot) = (spec.role.clone(), spec.slot);
        let pid = self.processes.entry(id).or_default().launch(spec)?;
        self.registry.join(id, &role, slot, pid)?;
        Ok(())
    }

    fn start(&mut self, name: &str, config: &Config, actors: u32) -> Result<RunRecord, Status> {
        let run = self.registry.create_run(name, &config.to_toml(), "")?;
        let id = run.id;
        let out = self.data_dir.join("runs").join(id.to_string());
        self.registry.set_out_dir(id, &out.display().to_string())?;
        let config_path = self.config_path(id);
        std::fs::write(&config_path, config.to_toml()).map_err(|e| Status::internal(format!("{}: {e}", config_path.display())))?;
        let learner_args = vec!["--config".into(), config_path.display().to_string(), "--out".into(), out.display().to_string(), "--run".into(), self.stream_id(id).to_string(), "--max-actors".into(), MAX_ACTORS.to_string(), "--receive-timeout".into(), "60".into()];
        let learner = ProcessSpec { role: "learner".into(), slot: 0, program: self.bins.learner.clone(), args: learner_args, log: self.log_path(id, "learner", 0) };
        let launched = self.launch(id, learner).and_then(|()| (0..actors).try_for_each(|slot| self.launch(id, self.actor_spec(id, slot))));
        if let Err(status) = launched {
            if let Some(mut p) = self.processes.remove(&id) {
                let _ = p.stop_all(Duration::from_secs(2));
            }
            self.registry.set_state(id, RunState::Failed, Some(status.message()))?;
            return Err(status);
        }
        Ok(self.registry.set_state(id, RunState::Running, None)?)
    }

    /// Record what the learner has written to its run directory.
    fn record_progress(&self, run: &RunRecord) -> Result<(), RegistryError> {
        let out = Path::new(&run.out_dir);
        if let Ok(text) = std::fs::read_to_string(out.join("metrics.csv")) {
            let mut lines = text.lines();
            if let (Some(header), Some(last)) = (lines.next(), lines.last()) {
                let row: serde_json::Map<String, serde_json::Value> = header.split(',').zip(last.split(',')).map(|(k, v)| (k.to_string(), v.parse::<f64>().map(serde_json::Value::from).unwrap_or(serde_json::Value::Null))).collect();
                let epoch = row.get("epoch").and_then(|v| v.as_f64()).unwrap_or(0.0) as u64;
                let env_steps = row.get("env_steps").and_then(|v| v.as_f64()).unwrap_or(0.0) as u64;
                if epoch != run.epoch {
                    self.registry.record_progress(run.id, run.layer, epoch, env_steps, &serde_json::Value::Object(row).to_string())?;
                }
            }
        }
        if let Ok(latest) = std::fs::read_to_string(out.join("checkpoints").join("latest")) {
            let name = latest.trim();
            if let Some(epoch) = name.strip_prefix("epoch-").and_then(|e| e.parse::<u64>().ok()) {
                self.registry.record_checkpoint(run.id, run.layer, epoch, &out.join("checkpoints").join(name).display().to_string())?;
            }
        }
        Ok(())
    }

    fn follow(&mut self, id: i64) -> Result<(), Status> {
        let run = self.registry.get(id)?;
        self.record_progress(&run)?;
        let ended = self.processes.get_mut(&id).map(|p| p.reap()).transpose()?.unwrap_or_default();
        let mut learner_exit = None;
        for e in ended {
            self.registry.leave(id, &e.spec.role, e.spec.slot, &e.exit.to_string())?;
            if e.spec.role == "learner" {
                learner_exit = Some(e);
            } else if run.state == RunState::Running {
                tracing::info!(run = id, slot = e.spec.slot, exit = %e.exit, "replacing actor");
                self.launch(id, self.actor_spec(id, e.spec.slot))?;
            }
        }
        let Some(e) = learner_exit else { return Ok(()) };
        let summary = std::fs::read_to_string(Path::new(&run.out_dir).join("summary.json")).ok();
        let (next, reason) = match (run.state, e.exit.success(), summary) {
            (RunState::Running, true, Some(s)) => {
                self.registry.set_summary(id, s.trim())?;
                (RunState::Succeeded, None)
            }
            (RunState::Stopping, true, _) => (RunState::Stopped, Some("stopped on request".to_string())),
            (RunState::Stopping, false, _) => (RunState::Stopped, Some(format!("stopped on request; learner {}", e.exit))),
            _ => (RunState::Failed, Some(format!("learner {} (log: {})", e.exit, e.spec.log.display()))),
        };
        if let Some(mut p) = self.processes.remove(&id) {
            for a in p.stop_all(Duration::from_secs(5))? {
                self.registry.leave(id, &a.spec.role, a.spec.slot, &a.exit.to_string())?;
            }
        }
        self.record_progress(&self.registry.get(id)?)?;
        self.registry.set_state(id, next, reason.as_deref())?;
        Ok(())
    }
}

fn parse_states(states: &[i32]) -> Result<Vec<RunState>, Status> {
    states
        .iter()
        .map(|&s| match v1::RunState::try_from(s) {
            Ok(v1::RunState::Pending) => Ok(RunState::Pending),
            Ok(v1::RunState::Running) => Ok(RunState::Running),
            Ok(v1::RunState::Stopping) => Ok(RunState::Stopping),
            Ok(v1::RunState::Stopped) => Ok(RunState::Stopped),
            Ok(v1::RunState::Succeeded) => Ok(RunState::Succeeded),
            Ok(v1::RunState::Failed) => Ok(RunState::Failed),
            _ => Err(Status::invalid_argument(format!("states: {s} is not a run state"))),
        })
        .collect()
}

#[tonic::async_trait]
impl v1::runs_server::Runs for Coordinator {
    async fn start_run(&self, request: Request<v1::StartRunRequest>) -> Result<Response<v1::Run>, Status> {
        let req = request.into_inner();
        if req.name.trim().is_empty() {
            return Err(Status::invalid_argument("name: must not be empty"));
        }
        let actors = if req.actors == 0 { DEFAULT_ACTORS } else { req.actors };
        if actors > MAX_ACTORS {
            return Err(Status::invalid_argument(format!("actors: {actors} is more than {MAX_ACTORS}")));
        }
        let config = Config::from_toml(&req.config_toml, &req.overrides).map_err(|e| Status::invalid_argument(e.to_string()))?;
        config.validate().map_err(|e| Status::invalid_argument(e.to_string()))?;
        if !config.collect.actor_batch.is_multiple_of(8) {
            return Err(Status::invalid_argument(format!("collect.actor_batch: {} is not a multiple of the actors' 8 environments", config.collect.actor_batch)));
        }
        let mut inner = self.lock();
        let run = inner.start(&req.name, &config, actors)?;
        Ok(Response::new(inner.run_message(run)?))
    }

    async fn stop_run(&self, request: Request<v1::RunId>) -> Result<Response<v1::Run>, Status> {
        let id = request.into_inner().id;
        let inner = self.lock();
        let run = inner.registry.get(id)?;
        let run = match run.state {
            RunState::Running => {
                inner.processes.get(&id).map(|p| p.terminate("learner", 0));
                inner.registry.set_state(id, RunState::Stopping, None)?
            }
            RunState::Pending => inner.registry.set_state(id, RunState::Stopped, Some("stopped before it started"))?,
            _ => run,
        };
        Ok(Response::new(inner.run_message(run)?))
    }

    async fn get_run(&self, request: Request<v1::RunId>) -> Result<Response<v1::Run>, Status> {
        let inner = self.lock();
        let run = inner.registry.get(request.into_inner().id)?;
        Ok(Response::new(inner.run_message(run)?))
    }

    async fn list_runs(&self, request: Request<v1::ListRunsRequest>) -> Result<Response<v1::ListRunsResponse>, Status> {
        let states = parse_states(&request.into_inner().states)?;
        let inner = self.lock();
        let runs = inner.registry.list(&states)?.into_iter().map(|r| inner.run_message(r)).collect::<Result<Vec<_>, _>>()?;
        Ok(Response::new(v1::ListRunsResponse { runs }))
    }

    async fn delete_run(&self, request: Request<v1::RunId>) -> Result<Response<v1::DeleteRunResponse>, Status> {
        self.lock().registry.delete(request.into_inner().id)?;
        Ok(Response::new(v1::DeleteRunResponse {}))
    }
}
