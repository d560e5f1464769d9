//! The coordinator: the `Runs` gRPC service users call and the `Members` service the run
//! processes call. It validates a run's config, launches the run's learner and actors on
//! this host, follows them ([`Coordinator::tick`]): replaces dead actors, restarts a crashed
//! learner from its checkpoint, finishes the run when the learner is done. A coordinator
//! that restarts adopts the processes its predecessor left running.

use crate::launcher::{Exit, LaunchError, ProcessLauncher, ProcessSpec};
use crate::registry::{Frozen, Registry, RegistryError, RunRecord, RunState};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use strata_actor::Config;
use strata_actor::hierarchy::{FrozenDir, FrozenLayer, copy_frozen, layer_dir};
use strata_proto::v1;
use strata_proto::wire::fnv1a;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

/// Actor processes a run may ask for; the shared-memory streams are sized for them.
pub const MAX_ACTORS: u32 = 16;
/// A process silent for this long (no heartbeat) is taken for hung and killed.
pub const HEARTBEAT_TIMEOUT: Duration = Duration::from_secs(10);
/// Restarts of a crashed learner before the run is failed.
pub const MAX_LEARNER_RESTARTS: u64 = 3;
const LOG_TAIL: u64 = 64 << 10;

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

/// What a coordinator needs to know about its host.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Registry, run configs, logs and run directories.
    pub data_dir: PathBuf,
    pub bins: Binaries,
    /// The URL the run processes reach this coordinator at.
    pub url: String,
    /// Actors of a run that does not ask for a number.
    pub default_actors: u32,
}

impl From<RegistryError> for Status {
    fn from(e: RegistryError) -> Self {
        match e {
            RegistryError::NotFound(_) => Status::not_found(e.to_string()),
            RegistryError::Transition { .. } | RegistryError::Live { .. } => {
                Status::failed_precondition(e.to_string())
            }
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
    settings: Settings,
    /// The processes of every live run.
    live: HashMap<i64, ProcessLauncher>,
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
    /// Open the registry under the data dir and adopt the processes of every run that a
    /// previous coordinator left live.
    pub fn new(settings: Settings) -> Result<Self, RegistryError> {
        let runs = settings.data_dir.join("runs");
        std::fs::create_dir_all(&runs)
            .map_err(|source| RegistryError::Io { path: runs, source })?;
        let registry = Registry::open(&settings.data_dir.join("registry.db"))?;
        let mut inner = Inner {
            registry,
            settings,
            live: HashMap::new(),
        };
        for run in inner
            .registry
            .list(&[RunState::Running, RunState::Stopping])?
        {
            let mut launcher = ProcessLauncher::default();
            let members = inner.registry.members(run.id)?;
            for m in &members {
                let spec = if m.role == "learner" {
                    inner.learner_spec(run.id)
                } else {
                    inner.actor_spec(run.id, m.slot)
                };
                launcher.adopt(spec, m.pid);
            }
            inner.registry.event(
                run.id,
                "coordinator",
                &format!("restarted; adopting {} processes", members.len()),
            )?;
            inner.live.insert(run.id, launcher);
        }
        Ok(Self {
            inner: Arc::new(Mutex::new(inner)),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves the registry consistent (every write is one
        // statement), so carry on with it.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Follow every live run: record progress, replace dead actors, restart or finish runs
    /// whose learner has ended. Called a few times a second.
    pub fn tick(&self) {
        let mut inner = self.lock();
        let ids: Vec<i64> = inner.live.keys().copied().collect();
        for id in ids {
            if let Err(e) = inner.follow(id) {
                tracing::warn!(run = id, error = %e, "following run");
            }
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
                processes.terminate("learner", 0);
            }
        }
        let start = std::time::Instant::now();
        while !self.lock().live.is_empty() && start.elapsed() < Duration::from_secs(20) {
            self.tick();
            std::thread::sleep(Duration::from_millis(50));
        }
        let mut inner = self.lock();
        for id in inner.live.keys().copied().collect::<Vec<_>>() {
            if let Err(e) = inner.finish(id, RunState::Stopped, Some(WHY)) {
                tracing::warn!(run = id, error = %e, "stopping run");
            }
        }
    }
}

impl Inner {
    fn run_message(&self, run: RunRecord) -> Result<v1::Run, RegistryError> {
        let members = self
            .registry
            .members(run.id)?
            .into_iter()
            .map(|m| v1::Member {
                role: m.role,
                slot: m.slot,
                pid: m.pid,
            })
            .collect();
        let last_checkpoint = self
            .registry
            .last_checkpoint(run.id)?
            .map(|c| c.path)
            .unwrap_or_default();
        let metrics: serde_json::Value = run
            .metrics
            .as_deref()
            .and_then(|m| serde_json::from_str(m).ok())
            .unwrap_or_default();
        let number = |k: &str| metrics.get(k).and_then(|v| v.as_f64()).unwrap_or(0.0);
        // Per epoch: the counters are cumulative and every epoch is the same size.
        let per_second = |k: &str| {
            if number("epoch") > 0.0 && number("time_epoch_s") > 0.0 {
                number(k) / number("epoch") / number("time_epoch_s")
            } else {
                0.0
            }
        };
        let config = Config::from_toml(&run.config, &[]).ok();
        let epochs = config
            .as_ref()
            .map_or(0, |c| c.layer(run.layer as usize).train.epochs as u64);
        let layers = config.as_ref().map_or(1, |c| c.num_layers() as u32);
        let frozen = self
            .registry
            .frozen(run.id)?
            .into_iter()
            .map(frozen_message)
            .collect();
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
            epochs,
            env_steps_per_s: per_second("env_steps"),
            updates_per_s: per_second("sac_steps"),
            policy_lag: number("policy_lag") as u64,
            learner_restarts: self.registry.count_events(run.id, "restart")? as u32,
            layers,
            frozen,
        })
    }

    fn runs_dir(&self) -> PathBuf {
        self.settings.data_dir.join("runs")
    }

    fn out_dir(&self, id: i64) -> PathBuf {
        self.runs_dir().join(id.to_string())
    }

    fn log_path(&self, id: i64, role: &str, slot: u32) -> PathBuf {
        self.runs_dir().join(format!("{id}-{role}-{slot}.log"))
    }

    /// The shared-memory namespace of a run: distinct for every data dir and run.
    fn stream_id(&self, id: i64) -> u64 {
        fnv1a(format!("{}/{id}", self.settings.data_dir.display()).as_bytes()) >> 1
    }

    /// Where the run process's coordinator is; it registers there for the rest.
    fn member_args(&self, id: i64) -> Vec<String> {
        vec![
            "--coordinator".into(),
            self.settings.url.clone(),
            "--run-id".into(),
            id.to_string(),
        ]
    }

    fn actor_spec(&self, id: i64, slot: u32) -> ProcessSpec {
        let mut args = self.member_args(id);
        args.extend([
            "--actor".into(),
            slot.to_string(),
            "--learner-timeout".into(),
            "60".into(),
        ]);
        ProcessSpec {
            role: "actor".into(),
            slot,
            program: self.settings.bins.actor.clone(),
            args,
            log: self.log_path(id, "actor", slot),
        }
    }

    fn learner_spec(&self, id: i64) -> ProcessSpec {
        let mut args = self.member_args(id);
        args.extend(["--receive-timeout".into(), "60".into()]);
        ProcessSpec {
            role: "learner".into(),
            slot: 0,
            program: self.settings.bins.learner.clone(),
            args,
            log: self.log_path(id, "learner", 0),
        }
    }

    /// What a registering member is to do. The learner continues the run directory when it
    /// holds a checkpoint (a restart), and starts it otherwise.
    fn assignment(&self, who: &v1::HeartbeatRequest) -> Result<v1::Assignment, Status> {
        let run = self.registry.get(who.run_id)?;
        let member = (who.role.clone(), who.slot, who.pid);
        if !self
            .live
            .get(&who.run_id)
            .is_some_and(|p| p.running().contains(&member))
        {
            return Err(Status::failed_precondition(format!(
                "{} {} (pid {}) is not a process of live run {}",
                who.role, who.slot, who.pid, who.run_id
            )));
        }
        let launch = self
            .registry
            .times_joined(run.id, &who.role, who.slot)?
            .saturating_sub(1);
        Ok(v1::Assignment {
            config_toml: run.config,
            stream_id: self.stream_id(run.id),
            layer: run.layer,
            max_actors: MAX_ACTORS,
            seed_stream: strata_actor::Rng::actor_stream(who.slot, launch, MAX_ACTORS as u64),
            out_dir: run.out_dir,
            resume: who.role == "learner"
                && self
                    .registry
                    .last_checkpoint_of(run.id, run.layer)?
                    .is_some(),
            frozen: self
                .registry
                .frozen(run.id)?
                .into_iter()
                .filter(|f| f.layer < run.layer)
                .map(frozen_message)
                .collect(),
        })
    }

    fn launch(&mut self, id: i64, spec: ProcessSpec) -> Result<(), Status> {
        let (role, slot) = (spec.role.clone(), spec.slot);
        let pid = self.live.entry(id).or_default().launch(spec)?;
        self.registry.join(id, &role, slot, pid)?;
        Ok(())
    }

    fn start(
        &mut self,
        name: &str,
        config: &Config,
        actors: u32,
        from: Option<FromRun>,
    ) -> Result<RunRecord, Status> {
        let run = self.registry.create_run(name, &config.to_toml(), "")?;
        let id = run.id;
        self.registry
            .set_out_dir(id, &self.out_dir(id).display().to_string())?;
        let launched = match from {
            Some(from) => self.copy_frozen(id, config, &from),
            None => Ok(()),
        };
        let launched = launched.and_then(|()| self.launch_layer(id, actors));
        if let Err(status) = launched {
            self.finish(id, RunState::Failed, Some(status.message()))?;
            return Err(status);
        }
        Ok(self.registry.set_state(id, RunState::Running, None)?)
    }

    fn launch_layer(&mut self, id: i64, actors: u32) -> Result<(), Status> {
        self.launch(id, self.learner_spec(id))?;
        (0..actors).try_for_each(|slot| self.launch(id, self.actor_spec(id, slot)))
    }

    /// Check that run `from_run`'s first `layers` frozen layers can carry `config`'s upper
    /// layers, before anything starts.
    fn check_from_run(
        &self,
        config: &Config,
        from_run: i64,
        layers: u32,
    ) -> Result<FromRun, Status> {
        if from_run == 0 || layers == 0 {
            return Err(Status::invalid_argument(
                "from_run and from_layers: give both (a run id and at least 1 layer) or neither",
            ));
        }
        let source = self.registry.get(from_run)?;
        let frozen = self.registry.frozen(from_run)?;
        if frozen.len() < layers as usize {
            return Err(Status::failed_precondition(format!(
                "from_layers: run {from_run} has {} frozen layers; {layers} were asked for",
                frozen.len()
            )));
        }
        if config.num_layers() <= layers as usize {
            return Err(Status::invalid_argument(format!(
                "layers: the config has {} layers, so with {layers} frozen none is left to train",
                config.num_layers()
            )));
        }
        let source_config = Config::from_toml(&source.config, &[])
            .map_err(|e| Status::internal(format!("run {from_run}'s config: {e}")))?;
        if source_config.env != config.env {
            return Err(Status::invalid_argument(format!(
                "env: differs from run {from_run}'s, whose frozen layers act in that environment"
            )));
        }
        let mut checksums = Vec::new();
        for f in &frozen[..layers as usize] {
            let bytes = std::fs::read(&f.path).map_err(|e| {
                Status::data_loss(format!(
                    "frozen layer {} of run {from_run}: {}: {e}",
                    f.layer, f.path
                ))
            })?;
            let meta = FrozenLayer::from_blob(f.layer as usize, &bytes, f.checksum)
                .map_err(|e| Status::data_loss(format!("run {from_run}: {e}")))?
                .meta;
            meta.check_against(config)
                .map_err(|e| Status::invalid_argument(format!("layers: run {from_run}'s {e}")))?;
            checksums.push(f.checksum);
        }
        Ok(FromRun {
            run: from_run,
            out_dir: PathBuf::from(&source.out_dir),
            layers: source_config.num_layers(),
            checksums,
        })
    }

    /// Give run `id` the frozen layers of `from` (copied and checked) and move it to the layer above them.
    fn copy_frozen(&mut self, id: i64, config: &Config, from: &FromRun) -> Result<(), Status> {
        let out = self.out_dir(id);
        std::fs::create_dir_all(&out)
            .map_err(|e| Status::internal(format!("{}: {e}", out.display())))?;
        let path = out.join("config.toml");
        std::fs::write(&path, config.to_toml())
            .map_err(|e| Status::internal(format!("{}: {e}", path.display())))?;
        let copied = copy_frozen(
            &from.out_dir,
            from.layers,
            &out,
            config.num_layers(),
            &from.checksums,
        )
        .map_err(|e| Status::data_loss(format!("run {}: {e}", from.run)))?;
        for entry in &copied {
            let summary = std::fs::read_to_string(
                layer_dir(&out, entry.layer, config.num_layers()).join("summary.json"),
            )
            .unwrap_or_default();
            let f = Frozen {
                layer: entry.layer as u32,
                path: out.join("frozen").join(&entry.file).display().to_string(),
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
            "layer",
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
    fn register_frozen_layer(
        &self,
        run: &RunRecord,
        k: u32,
        layers: usize,
    ) -> Result<Frozen, String> {
        let out = Path::new(&run.out_dir);
        let dir = FrozenDir::new(out);
        let entry = dir
            .entries()
            .map_err(|e| e.to_string())?
            .into_iter()
            .find(|e| e.layer == k as usize)
            .ok_or_else(|| format!("the learner of layer {k} ended without freezing it"))?;
        let bytes = dir.blob(&entry).map_err(|e| e.to_string())?;
        let found = fnv1a(&bytes);
        if found != entry.checksum {
            return Err(format!(
                "frozen layer {k}: the blob's checksum {found:016x} is not the {:016x} it was written with; refused",
                entry.checksum
            ));
        }
        let summary =
            std::fs::read_to_string(layer_dir(out, k as usize, layers).join("summary.json"))
                .map_err(|e| format!("layer {k}'s summary: {e}"))?;
        let f = Frozen {
            layer: k,
            path: out.join("frozen").join(&entry.file).display().to_string(),
            checksum: entry.checksum,
            bytes: entry.bytes,
            version: entry.version,
            summary: summary.trim().to_string(),
        };
        self.registry
            .register_frozen(run.id, &f)
            .map_err(|e| e.to_string())?;
        self.registry
            .event(
                run.id,
                "frozen",
                &format!(
                    "layer {k}: {} bytes, checksum {:016x}, policy version {}",
                    f.bytes, f.checksum, f.version
                ),
            )
            .map_err(|e| e.to_string())?;
        Ok(f)
    }

    /// Layer `run.layer` finished below the top: freeze it, stop its actors, and start the
    /// next layer's learner and actors (which download the frozen stack).
    fn advance_layer(&mut self, run: &RunRecord, layers: usize) -> Result<(), Status> {
        let (id, k) = (run.id, run.layer);
        let frozen = match self.register_frozen_layer(run, k, layers) {
            Ok(f) => f,
            Err(why) => return self.finish(id, RunState::Failed, Some(&why)),
        };
        let mut actors = self.settings.default_actors;
        if let Some(processes) = self.live.get_mut(&id) {
            let running = processes
                .running()
                .iter()
                .filter(|(role, _, _)| role == "actor")
                .count() as u32;
            actors = if running > 0 { running } else { actors };
            for e in processes.stop_all(Duration::from_secs(10))? {
                self.registry
                    .leave(id, &e.spec.role, e.spec.slot, &e.exit.to_string())?;
            }
        }
        self.registry.set_layer(id, k + 1)?;
        let s: serde_json::Value = serde_json::from_str(&frozen.summary).unwrap_or_default();
        let get = |key: &str| s.get(key).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
        self.registry.event(id, "layer", &format!("layer {k} of {layers} finished (coverage {}, log q {:.3}, reward {:.3}) and frozen; layer {} starts", get("coverage"), get("final_log_q"), get("final_intrinsic_reward"), k + 1))?;
        if let Err(status) = self.launch_layer(id, actors) {
            return self.finish(id, RunState::Failed, Some(status.message()));
        }
        Ok(())
    }

    /// Record what a learner reports: a new epoch (with an "epoch" event), a new checkpoint
    /// (a "checkpoint" event), the summary once finished.
    fn record_report(&self, id: i64, p: &v1::LearnerProgress) -> Result<(), RegistryError> {
        let run = self.registry.get(id)?;
        if p.epoch != run.epoch && !p.metrics_json.is_empty() {
            self.registry
                .record_progress(id, run.layer, p.epoch, p.env_steps, &p.metrics_json)?;
            let row: serde_json::Value = serde_json::from_str(&p.metrics_json).unwrap_or_default();
            let get = |k: &str| row.get(k).and_then(|v| v.as_f64());
            let coverage = get("coverage")
                .map(|c| format!(", coverage {c}"))
                .unwrap_or_default();
            self.registry.event(
                id,
                "epoch",
                &format!(
                    "epoch {}: log q {:.3}, reward {:.3}{coverage}",
                    p.epoch,
                    get("log_q").unwrap_or(f64::NAN),
                    get("intrinsic_reward").unwrap_or(f64::NAN)
                ),
            )?;
        }
        if !p.checkpoint.is_empty()
            && self
                .registry
                .last_checkpoint(id)?
                .is_none_or(|c| c.path != p.checkpoint)
        {
            self.registry
                .record_checkpoint(id, run.layer, p.checkpoint_epoch, &p.checkpoint)?;
            self.registry.event(id, "checkpoint", &p.checkpoint)?;
        }
        // A lower layer's summary is registered with its frozen weights; the top layer's is the run's.
        if !p.summary_json.is_empty()
            && run.summary.is_none()
            && run.layer as usize == layer_count(&run)
        {
            self.registry.set_summary(id, p.summary_json.trim())?;
        }
        Ok(())
    }

    fn follow(&mut self, id: i64) -> Result<(), Status> {
        let run = self.registry.get(id)?;
        let ended = match self.live.get_mut(&id) {
            Some(processes) => processes.reap(HEARTBEAT_TIMEOUT)?,
            None => return Ok(()),
        };
        let mut learner_exit = None;
        for e in ended {
            self.registry
                .leave(id, &e.spec.role, e.spec.slot, &e.exit.to_string())?;
            if e.spec.role == "learner" {
                learner_exit = Some(e.exit);
            } else if run.state == RunState::Running {
                tracing::info!(run = id, slot = e.spec.slot, exit = %e.exit, "replacing actor");
                self.launch(id, self.actor_spec(id, e.spec.slot))?;
            }
        }
        // A live run whose learner is nowhere (say the coordinator died while restarting
        // it) is treated as one whose learner just vanished.
        let has_learner = self
            .live
            .get(&id)
            .is_some_and(|p| p.running().iter().any(|(role, _, _)| role == "learner"));
        match learner_exit {
            Some(exit) => self.learner_ended(&run, exit),
            None if !has_learner => self.learner_ended(&run, Exit::Gone),
            None => Ok(()),
        }
    }

    /// The learner has ended: the run has succeeded or stopped, or the learner crashed and
    /// is restarted from its latest checkpoint, or the run has failed.
    fn learner_ended(&mut self, run: &RunRecord, exit: Exit) -> Result<(), Status> {
        let id = run.id;
        let layers = layer_count(run);
        if run.state == RunState::Running && exit.success() && (run.layer as usize) < layers {
            return self.advance_layer(run, layers);
        }
        // The learner's final report carries the summary; from a learner that could not
        // deliver it, summary.json in its run directory (on this host) tells the same.
        let summary =
            self.registry.get(id)?.summary.or_else(|| {
                std::fs::read_to_string(Path::new(&run.out_dir).join("summary.json")).ok()
            });
        let log = self.log_path(id, "learner", 0);
        let (next, reason) = match (run.state, summary) {
            (RunState::Running, Some(s)) => {
                self.registry.set_summary(id, s.trim())?;
                match self.register_frozen_layer(run, run.layer, layers) {
                    Ok(_) => (RunState::Succeeded, None),
                    Err(why) => (RunState::Failed, Some(why)),
                }
            }
            (RunState::Stopping, _) => {
                let why = run
                    .reason
                    .clone()
                    .unwrap_or_else(|| "stopped on request".into());
                (
                    RunState::Stopped,
                    Some(if exit.success() {
                        why
                    } else {
                        format!("{why}; learner {exit}")
                    }),
                )
            }
            // Killed from outside (the learner's own errors are exit codes): carry on from the
            // checkpoint, which holds everything down to the replay buffer and the RNGs.
            (RunState::Running, None) if !matches!(exit, Exit::Code(_)) => {
                let restarts = self.registry.count_events(id, "restart")?;
                let checkpoint = self.registry.last_checkpoint(id)?;
                match checkpoint {
                    Some(c) if restarts < MAX_LEARNER_RESTARTS => {
                        self.registry.event(id, "restart", &format!("learner {exit}; restarting from its latest checkpoint (last reported: {})", c.path))?;
                        return self.launch(id, self.learner_spec(id));
                    }
                    Some(_) => (
                        RunState::Failed,
                        Some(format!(
                            "learner {exit} after {restarts} restarts (log: {})",
                            log.display()
                        )),
                    ),
                    None => (
                        RunState::Failed,
                        Some(format!(
                            "learner {exit} before its first checkpoint (log: {})",
                            log.display()
                        )),
                    ),
                }
            }
            _ => (
                RunState::Failed,
                Some(format!("learner {exit} (log: {})", log.display())),
            ),
        };
        self.finish(id, next, reason.as_deref())
    }

    /// Stop what is left of the run's processes and move the run to `next`.
    fn finish(&mut self, id: i64, next: RunState, reason: Option<&str>) -> Result<(), Status> {
        let run = self.registry.get(id)?;
        if next == RunState::Stopped && run.state == RunState::Running {
            self.registry.set_state(id, RunState::Stopping, None)?;
        }
        if let Some(mut processes) = self.live.remove(&id) {
            for e in processes.stop_all(Duration::from_secs(10))? {
                self.registry
                    .leave(id, &e.spec.role, e.spec.slot, &e.exit.to_string())?;
            }
        }
        self.registry.set_state(id, next, reason)?;
        Ok(())
    }

    /// The tails of the run's process logs, learner first.
    fn logs(&self, id: i64, role: &str, tail: u64) -> Result<Vec<v1::LogFile>, Status> {
        self.registry.get(id)?;
        let prefix = format!("{id}-");
        let entries = std::fs::read_dir(self.runs_dir())
            .map_err(|e| Status::internal(format!("{}: {e}", self.runs_dir().display())))?;
        let mut logs = Vec::new();
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let Some(rest) = name
                .strip_prefix(&prefix)
                .and_then(|r| r.strip_suffix(".log"))
            else {
                continue;
            };
            let Some((r, slot)) = rest.split_once('-') else {
                continue;
            };
            let Ok(slot) = slot.parse::<u32>() else {
                continue;
            };
            if !role.is_empty() && r != role {
                continue;
            }
            let bytes = std::fs::read(entry.path())
                .map_err(|e| Status::internal(format!("{}: {e}", entry.path().display())))?;
            let from = bytes.len().saturating_sub(tail as usize);
            logs.push(v1::LogFile {
                role: r.to_string(),
                slot,
                path: entry.path().display().to_string(),
                text: String::from_utf8_lossy(&bytes[from..]).into_owned(),
            });
        }
        logs.sort_by(|a, b| {
            (a.role != "learner", &a.role, a.slot).cmp(&(b.role != "learner", &b.role, b.slot))
        });
        Ok(logs)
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
            _ => Err(Status::invalid_argument(format!(
                "states: {s} is not a run state"
            ))),
        })
        .collect()
}

#[tonic::async_trait]
impl v1::runs_server::Runs for Coordinator {
    async fn start_run(
        &self,
        request: Request<v1::StartRunRequest>,
    ) -> Result<Response<v1::Run>, Status> {
        let req = request.into_inner();
        if req.name.trim().is_empty() {
            return Err(Status::invalid_argument("name: must not be empty"));
        }
        let mut inner = self.lock();
        let actors = if req.actors == 0 {
            inner.settings.default_actors
        } else {
            req.actors
        };
        if actors > MAX_ACTORS {
            return Err(Status::invalid_argument(format!(
                "actors: {actors} is more than {MAX_ACTORS}"
            )));
        }
        let config = Config::from_toml(&req.config_toml, &req.overrides)
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        config
            .validate()
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        let from = if req.from_run != 0 || req.from_layers != 0 {
            Some(inner.check_from_run(&config, req.from_run, req.from_layers)?)
        } else {
            None
        };
        let run = inner.start(&req.name, &config, actors, from)?;
        Ok(Response::new(inner.run_message(run)?))
    }

    async fn stop_run(&self, request: Request<v1::RunId>) -> Result<Response<v1::Run>, Status> {
        let id = request.into_inner().id;
        let inner = self.lock();
        let run = inner.registry.get(id)?;
        let run = match run.state {
            RunState::Running => {
                inner.live.get(&id).map(|p| p.terminate("learner", 0));
                inner.registry.set_state(id, RunState::Stopping, None)?
            }
            RunState::Pending => inner.registry.set_state(
                id,
                RunState::Stopped,
                Some("stopped before it started"),
            )?,
            _ => run,
        };
        Ok(Response::new(inner.run_message(run)?))
    }

    async fn get_run(&self, request: Request<v1::RunId>) -> Result<Response<v1::Run>, Status> {
        let inner = self.lock();
        let run = inner.registry.get(request.into_inner().id)?;
        Ok(Response::new(inner.run_message(run)?))
    }

    async fn list_runs(
        &self,
        request: Request<v1::ListRunsRequest>,
    ) -> Result<Response<v1::ListRunsResponse>, Status> {
        let states = parse_states(&request.into_inner().states)?;
        let inner = self.lock();
        let runs = inner
            .registry
            .list(&states)?
            .into_iter()
            .map(|r| inner.run_message(r))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Response::new(v1::ListRunsResponse { runs }))
    }

    async fn delete_run(
        &self,
        request: Request<v1::RunId>,
    ) -> Result<Response<v1::DeleteRunResponse>, Status> {
        self.lock().registry.delete(request.into_inner().id)?;
        Ok(Response::new(v1::DeleteRunResponse {}))
    }

    type WatchRunStream = ReceiverStream<Result<v1::RunEvent, Status>>;

    async fn watch_run(
        &self,
        request: Request<v1::WatchRunRequest>,
    ) -> Result<Response<Self::WatchRunStream>, Status> {
        let req = request.into_inner();
        let (id, mut after) = (req.id, req.after_event);
        self.lock().registry.get(id)?;
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        let me = self.clone();
        tokio::spawn(async move {
            loop {
                let batch = {
                    let inner = me.lock();
                    inner.registry.events(id, after).and_then(|events| {
                        let record = inner.registry.get(id)?;
                        Ok((events, record.state.is_final(), inner.run_message(record)?))
                    })
                };
                let (events, over, run) = match batch {
                    Ok(b) => b,
                    Err(e) => {
                        let _ = tx.send(Err(Status::from(e))).await;
                        return;
                    }
                };
                let quiet = events.is_empty();
                for (number, e) in events {
                    after = number;
                    let event = v1::RunEvent {
                        number,
                        at: e.at,
                        kind: e.kind,
                        detail: e.detail,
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
        if !matches!(req.role.as_str(), "" | "learner" | "actor") {
            return Err(Status::invalid_argument(format!(
                "role: `{}` is neither learner nor actor",
                req.role
            )));
        }
        let tail = if req.tail_bytes == 0 {
            LOG_TAIL
        } else {
            req.tail_bytes
        };
        Ok(Response::new(v1::GetLogsResponse {
            logs: self.lock().logs(req.id, &req.role, tail)?,
        }))
    }
}

/// The policy tensors (`weights/actor.*`, without the `weights/` prefix: the names the
/// actors' policy has) of a checkpoint as safetensors bytes, and its policy version.
fn checkpoint_policy(dir: &Path) -> Result<(Vec<u8>, u64), String> {
    let tensors_path = dir.join("tensors.safetensors");
    let bytes =
        std::fs::read(&tensors_path).map_err(|e| format!("{}: {e}", tensors_path.display()))?;
    let all = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| format!("{}: {e}", tensors_path.display()))?;
    let policy: Vec<(String, safetensors::tensor::TensorView)> = all
        .tensors()
        .into_iter()
        .filter_map(|(name, view)| {
            name.strip_prefix("weights/")
                .filter(|n| n.starts_with("actor."))
                .map(|n| (n.to_string(), view))
        })
        .collect();
    if policy.is_empty() {
        return Err(format!(
            "{} holds no policy weights",
            tensors_path.display()
        ));
    }
    let blob = safetensors::serialize(policy, None).map_err(|e| e.to_string())?;
    let state_path = dir.join("state.json");
    let state: serde_json::Value = std::fs::read(&state_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .ok_or_else(|| format!("{}: missing or not JSON", state_path.display()))?;
    Ok((blob, state["learner/version"].as_u64().unwrap_or(0)))
}

#[tonic::async_trait]
impl v1::members_server::Members for Coordinator {
    async fn register(
        &self,
        request: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::Assignment>, Status> {
        let who = request.into_inner();
        let inner = self.lock();
        let assignment = inner.assignment(&who)?;
        inner.registry.event(
            who.run_id,
            "registered",
            &format!("{} {} (pid {})", who.role, who.slot, who.pid),
        )?;
        Ok(Response::new(assignment))
    }

    async fn heartbeat(
        &self,
        request: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatResponse>, Status> {
        let hb = request.into_inner();
        let mut inner = self.lock();
        let known = inner
            .live
            .get_mut(&hb.run_id)
            .is_some_and(|p| p.heartbeat(&hb.role, hb.slot, hb.pid));
        if known {
            inner.registry.heartbeat(hb.run_id, &hb.role, hb.slot)?;
            if let (Some(progress), "learner") = (&hb.progress, hb.role.as_str()) {
                inner.record_report(hb.run_id, progress)?;
            }
        } else {
            tracing::warn!(run = hb.run_id, role = %hb.role, slot = hb.slot, pid = hb.pid, "heartbeat from a process no live run has; telling it to stop");
        }
        Ok(Response::new(v1::HeartbeatResponse { stop: !known }))
    }

    type FetchWeightsStream = ReceiverStream<Result<v1::WeightsChunk, Status>>;

    async fn fetch_weights(
        &self,
        request: Request<v1::FetchWeightsRequest>,
    ) -> Result<Response<Self::FetchWeightsStream>, Status> {
        let req = request.into_inner();
        if req.frozen {
            let frozen = self
                .lock()
                .registry
                .frozen(req.run_id)?
                .into_iter()
                .find(|f| f.layer == req.layer)
                .ok_or_else(|| {
                    Status::not_found(format!(
                        "run {} has no frozen layer {}",
                        req.run_id, req.layer
                    ))
                })?;
            let bytes = tokio::task::spawn_blocking({
                let path = frozen.path.clone();
                move || std::fs::read(&path)
            })
            .await
            .map_err(|e| Status::internal(e.to_string()))?
            .map_err(|e| {
                Status::data_loss(format!(
                    "frozen layer {} of run {}: {}: {e}",
                    frozen.layer, req.run_id, frozen.path
                ))
            })?;
            let found = fnv1a(&bytes);
            if found != frozen.checksum {
                return Err(Status::data_loss(format!(
                    "frozen layer {} of run {}: {} has checksum {found:016x}, registered {:016x}; not served",
                    frozen.layer, req.run_id, frozen.path, frozen.checksum
                )));
            }
            return Ok(Response::new(stream_blob(bytes, frozen.version, 0)));
        }
        let checkpoint = {
            let inner = self.lock();
            let run = inner.registry.get(req.run_id)?;
            let layer = if req.layer == 0 { run.layer } else { req.layer };
            if layer != run.layer {
                return Err(Status::not_found(format!(
                    "run {} has no layer {layer}",
                    req.run_id
                )));
            }
            inner.registry.last_checkpoint(req.run_id)?.ok_or_else(|| {
                Status::failed_precondition(format!("run {} has no checkpoint yet", req.run_id))
            })?
        };
        let (blob, policy_version) =
            tokio::task::spawn_blocking(move || checkpoint_policy(Path::new(&checkpoint.path)))
                .await
                .map_err(|e| Status::internal(e.to_string()))?
                .map_err(Status::data_loss)?;
        Ok(Response::new(stream_blob(
            blob,
            policy_version,
            checkpoint.epoch,
        )))
    }
}

/// A blob as `WeightsChunk`s, each naming the whole blob's length and checksum.
fn stream_blob(
    blob: Vec<u8>,
    policy_version: u64,
    epoch: u64,
) -> ReceiverStream<Result<v1::WeightsChunk, Status>> {
    let checksum = fnv1a(&blob);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::spawn(async move {
        for (i, data) in blob.chunks(strata_proto::weights::CHUNK_BYTES).enumerate() {
            let chunk = v1::WeightsChunk {
                total_bytes: blob.len() as u64,
                offset: (i * strata_proto::weights::CHUNK_BYTES) as u64,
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

fn frozen_message(f: Frozen) -> v1::FrozenLayer {
    v1::FrozenLayer {
        layer: f.layer,
        checksum: f.checksum,
        bytes: f.bytes,
        version: f.version,
        summary_json: f.summary,
    }
}

/// Where a run started with `from_run` takes its frozen layers.
struct FromRun {
    run: i64,
    out_dir: PathBuf,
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
    Registry(#[from] RegistryError),
    #[error("gRPC reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("serving gRPC: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// What `serve` needs beyond [`Settings`] (whose `url` it fills in from the bound address).
pub struct ServeOptions {
    pub data_dir: PathBuf,
    pub listen: SocketAddr,
    pub bins: Binaries,
    pub default_actors: u32,
}

/// Serve `Runs`, `Members`, `grpc.health.v1` and server reflection on `listen` until
/// `shutdown` completes, following the runs meanwhile; then stop every run.
/// `on_listening` gets the bound address (port 0 picks a free one).
pub async fn serve(
    opts: ServeOptions,
    on_listening: impl FnOnce(SocketAddr),
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServeError> {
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
    // The run processes dial this: a wildcard address is reached on loopback.
    let dial = if addr.ip().is_unspecified() {
        SocketAddr::from(([127, 0, 0, 1], addr.port()))
    } else {
        addr
    };
    let settings = Settings {
        data_dir: opts.data_dir,
        bins: opts.bins,
        url: format!("http://{dial}"),
        default_actors: opts.default_actors,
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

    let follower = coordinator.clone();
    let following = tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_millis(200));
        loop {
            every.tick().await;
            let c = follower.clone();
            let _ = tokio::task::spawn_blocking(move || c.tick()).await;
        }
    });
    on_listening(addr);
    // Stop the runs while still serving: their learners report on their way out.
    let stopper = coordinator.clone();
    let shutdown = async move {
        shutdown.await;
        let _ = tokio::task::spawn_blocking(move || stopper.shutdown()).await;
    };
    let served = tonic::transport::Server::builder()
        .add_service(v1::runs_server::RunsServer::new(coordinator.clone()))
        .add_service(v1::members_server::MembersServer::new(coordinator))
        .add_service(health_service)
        .add_service(reflection)
        .serve_with_incoming_shutdown(
            tokio_stream::wrappers::TcpListenerStream::new(listener),
            shutdown,
        )
        .await;
    following.abort();
    Ok(served?)
}
