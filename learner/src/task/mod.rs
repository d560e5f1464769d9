//! The task learner (`strata task`): SAC on a task's extrinsic reward, acting with base
//! actions (flat) or choosing skills of a frozen stack (a manager), one decision at a time as
//! CleanRL's and Stable-Baselines3's SAC do:
//!
//! ```text
//! obs <- env.reset()
//! until train.steps base-environment steps:
//!     a <- uniform in [-1, 1]^m            for the first learning_starts decisions
//!          ~ pi(.|obs)                     after
//!     (obs', r, terminated, truncated) <- env.step(a)    // r summed over a skill's steps
//!     replay.add(obs, a, r, obs', terminated)           // a time limit bootstraps, unless
//!                                                       // train.bootstrap_time_limit = false
//!     after every train_every decisions past learning_starts: sac.steps SAC updates
//!     obs <- obs', or env.reset() where the episode ended
//!     every eval_every base steps: an epoch ends with eval_episodes episodes of the
//!         deterministic policy (return, success rate, final distance to the goal)
//! ```
//!
//! The run directory is `strata train`'s: `config.toml` (the task config), `metrics.csv`,
//! `tensorboard/`, `checkpoints/`, `figures/curves.png`, `summary.json`; and `learner.json`
//! (flat, or which skills), with the skills' frozen layers copied under `skills/` so that a
//! resume needs nothing outside the directory.

use crate::alpha::AlphaSchedule;
use crate::checkpoint::{self, CheckpointError};
use crate::figures::{self, FigureError};
use crate::run::{RunError, create_empty, frozen_stack};
use crate::sac::{Sac, SacMetrics};
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError};
use crate::tensorboard::EventWriter;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use strata_actor::FrozenStack;
use strata_actor::task::{self, TaskEnv, TaskEnvState, TaskError};
use strata_core::Rng;
use strata_core::config::{Config, ConfigError};
use strata_core::run_dir::{Figure, RunDir};
use strata_core::task::{TaskConfig, TaskLearnerKind, TaskMetrics, TaskSummary};
use strata_nn::threads::Threads;

mod replay;
mod zero_shot;
use replay::{Row, TaskReplay, hindsight};
pub use zero_shot::{ZeroShotReport, zero_shot};

#[derive(Debug, thiserror::Error)]
pub enum TaskRunError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{0} is not a task run directory (no config.toml and learner.json)")]
    NotATaskRun(PathBuf),
    #[error("--skills {}: {message}", run.display())]
    Skills { run: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error(transparent)]
    Task(#[from] TaskError),
    #[error(transparent)]
    Run(Box<RunError>),
    #[error(transparent)]
    Snapshot(Box<SnapshotError>),
    #[error(transparent)]
    Checkpoint(Box<CheckpointError>),
    #[error("figures: {0}")]
    Figures(Box<FigureError>),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(
        "{what} is {value} at decision {decision}; the run stops and the last good checkpoint is kept"
    )]
    NonFinite {
        what: &'static str,
        value: f64,
        decision: u64,
    },
    #[error("learner_threads = {threads}: could not start the learner's threads: {source}")]
    Threads {
        threads: usize,
        source: std::io::Error,
    },
}

boxed_from!(
    TaskRunError:
    Run(RunError),
    Snapshot(SnapshotError),
    Checkpoint(CheckpointError),
    Figures(FigureError),
);

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TaskRunError + '_ {
    move |source| TaskRunError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Seed streams of the task learner, apart from the skill learner's (1 to 201); a task run
/// is a process of its own, so that `strata eval composability`'s 301 is no concern.
const LEARNER_STREAM: u64 = 301;
const ENV_STREAM: u64 = 302;
const LOWER_STREAM: u64 = 303;
const EVAL_STREAM: u64 = 304;

/// Where a task run lives and when it stops early.
pub struct TaskOptions {
    pub out: PathBuf,
    /// Stop (resumably) once this many epochs (evaluations) are done.
    pub stop_after: Option<usize>,
    /// Set from a signal handler: checkpoint at the end of the current epoch and stop.
    pub stop: Arc<AtomicBool>,
}

pub enum TaskOutcome {
    Finished(TaskSummary),
    Stopped { epoch: usize },
}

/// A new task run: the config, and the skills to act with (`None`: flat SAC).
pub struct NewTaskRun {
    pub config: TaskConfig,
    pub skills: Option<(PathBuf, Option<usize>)>,
}

/// The episode in progress and the finished ones since the last evaluation.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
struct Episodes {
    obs: Vec<f32>,
    ret: f64,
    finished: u64,
    finished_return: f64,
}

/// Everything of a task run that changes as it trains.
struct TaskLearner {
    config: TaskConfig,
    env: TaskEnv,
    eval_env: TaskEnv,
    sac: Sac,
    replay: TaskReplay,
    threads: Threads,
    /// Actions, minibatches and SAC noise.
    rng: Rng,
    /// Episode starts and goals.
    env_rng: Rng,
    /// The frozen layers' action noise, where they sample.
    lower_rng: Rng,
    episodes: Episodes,
    decisions: u64,
    env_steps: u64,
    rows: Vec<TaskMetrics>,
}

/// Means of the SAC metrics over an epoch's updates.
#[derive(Default)]
struct UpdateSums {
    sum: SacMetrics,
    count: usize,
}

impl UpdateSums {
    fn add(&mut self, m: &SacMetrics) {
        let s = &mut self.sum;
        s.critic_loss += m.critic_loss;
        s.actor_loss += m.actor_loss;
        s.alpha += m.alpha;
        s.entropy += m.entropy;
        s.q += m.q;
        self.count += 1;
    }

    fn mean(&self) -> SacMetrics {
        let n = self.count.max(1) as f64;
        let s = &self.sum;
        SacMetrics {
            critic_loss: s.critic_loss / n,
            actor_loss: s.actor_loss / n,
            alpha: s.alpha / n,
            alpha_loss: 0.0,
            entropy: s.entropy / n,
            q: s.q / n,
        }
    }
}

impl TaskLearner {
    fn new(config: &TaskConfig, stack: Arc<FrozenStack>) -> Result<Self, TaskRunError> {
        let threads =
            Threads::new(config.learner_threads).map_err(|source| TaskRunError::Threads {
                threads: config.learner_threads,
                source,
            })?;
        let mut env = TaskEnv::new(config, stack.clone())?;
        let eval_env = TaskEnv::new(config, stack)?;
        let (obs_dim, action_dim) = (env.obs_dim(), env.action_dim());
        let mut rng = Rng::stream(config.seed, LEARNER_STREAM);
        let schedule = AlphaSchedule::from_config(&config.alpha, action_dim);
        let sac = Sac::new(
            obs_dim,
            obs_dim,
            action_dim,
            &config.sac,
            schedule,
            &mut rng,
        )?;
        let mut env_rng = Rng::stream(config.seed, ENV_STREAM);
        let obs = env.reset(&mut env_rng);
        // The replay never holds more than the budget's decisions.
        let capacity = config.sac.buffer_size.min(config.train.steps as usize);
        let her = hindsight(config, env.base_steps_per_decision());
        Ok(Self {
            config: config.clone(),
            env,
            eval_env,
            sac,
            replay: TaskReplay::new(capacity, obs_dim, action_dim, her),
            threads,
            rng,
            env_rng,
            lower_rng: Rng::stream(config.seed, LOWER_STREAM),
            episodes: Episodes {
                obs,
                ..Episodes::default()
            },
            decisions: 0,
            env_steps: 0,
            rows: Vec::new(),
        })
    }

    /// Train up to the next evaluation (or the end of the budget), then evaluate.
    #[tracing::instrument(skip_all, fields(epoch = self.rows.len() + 1))]
    fn epoch(&mut self) -> Result<TaskMetrics, TaskRunError> {
        let start = Instant::now();
        let t = &self.config.train;
        let epoch = self.rows.len() + 1;
        let end = (epoch as u64 * t.eval_every).min(t.steps);
        let (learning_starts, train_every) = (t.learning_starts as u64, t.train_every as u64);
        let bootstrap_time_limit = t.bootstrap_time_limit;
        let m = self.env.action_dim();
        let mut sums = UpdateSums::default();
        let (finished_before, return_before) =
            (self.episodes.finished, self.episodes.finished_return);
        tracing::info_span!("train").in_scope(|| -> Result<(), TaskRunError> {
            while self.env_steps < end {
                let obs = &self.episodes.obs;
                let action = if self.decisions < learning_starts {
                    (0..m).map(|_| self.rng.uniform_in(-1.0, 1.0)).collect()
                } else {
                    self.sac.actor().act(obs.clone(), 1, Some(&mut self.rng))?
                };
                // Hindsight relabels with what the transitions achieved.
                let her = self.replay.her.is_some();
                let achieved = if her { self.env.achieved() } else { Vec::new() };
                let (next, step) = self.env.step(&action, &mut self.lower_rng)?;
                self.decisions += 1;
                self.env_steps += step.base_steps as u64;
                if !step.reward.is_finite() {
                    return Err(TaskRunError::NonFinite {
                        what: "task reward",
                        value: step.reward,
                        decision: self.decisions,
                    });
                }
                // A diverged step's transition does not follow from its action: dropped.
                if next.iter().all(|v| v.is_finite()) {
                    let time_end = step.truncated && !bootstrap_time_limit;
                    self.replay.push(Row {
                        obs,
                        action: &action,
                        reward: step.reward as f32,
                        next_obs: &next,
                        terminal: step.terminated || time_end,
                        achieved: &achieved,
                        path: if her { self.env.path() } else { &[] },
                        time_end,
                    });
                }
                self.episodes.ret += step.reward;
                self.episodes.obs = if step.terminated || step.truncated {
                    self.replay.end_episode();
                    self.episodes.finished += 1;
                    self.episodes.finished_return += std::mem::take(&mut self.episodes.ret);
                    self.env.reset(&mut self.env_rng)
                } else {
                    next
                };
                if self.decisions > learning_starts && self.decisions.is_multiple_of(train_every) {
                    self.train_round(&mut sums)?;
                }
            }
            Ok(())
        })?;
        let eval_start = Instant::now();
        let eval = tracing::info_span!("eval").in_scope(|| self.evaluate())?;
        tracing::debug!(seconds = eval_start.elapsed().as_secs_f64(), "evaluated");
        let s = sums.mean();
        let finished = self.episodes.finished - finished_before;
        let row = TaskMetrics {
            epoch,
            env_steps: self.env_steps,
            decisions: self.decisions,
            sac_steps: self.sac.steps(),
            eval_return: eval.ret,
            success_rate: eval.success_rate,
            final_distance: eval.final_distance,
            train_return: (finished > 0)
                .then(|| (self.episodes.finished_return - return_before) / finished as f64),
            train_episodes: finished,
            critic_loss: s.critic_loss,
            actor_loss: s.actor_loss,
            alpha: if sums.count > 0 {
                s.alpha
            } else {
                self.sac.alpha()?
            },
            entropy: s.entropy,
            q: s.q,
            time_s: start.elapsed().as_secs_f64(),
        };
        self.rows.push(row.clone());
        Ok(row)
    }

    /// `sac.steps` updates on replay minibatches.
    fn train_round(&mut self, sums: &mut UpdateSums) -> Result<(), TaskRunError> {
        let threads = self.threads.clone();
        threads.busy(|| {
            for _ in 0..self.config.sac.steps {
                let batch = self
                    .replay
                    .sample(self.config.sac.batch_size, &mut self.rng);
                let m = self.sac.update(&batch)?;
                for (what, value) in [("critic loss", m.critic_loss), ("actor loss", m.actor_loss)]
                {
                    if !value.is_finite() {
                        return Err(TaskRunError::NonFinite {
                            what,
                            value,
                            decision: self.decisions,
                        });
                    }
                }
                sums.add(&m);
            }
            Ok(())
        })
    }

    /// The deterministic policy on the evaluation episodes.
    fn evaluate(&mut self) -> Result<Evaluation, TaskRunError> {
        let actor = self.sac.actor();
        run_episodes(&self.config, &mut self.eval_env, |_, obs| {
            Ok(actor.act(obs, 1, None)?)
        })
    }
}

/// A policy's score on a task's evaluation episodes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Evaluation {
    /// Mean return.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Goal tasks: the fraction of episodes that succeeded, and the mean final distance.
    pub success_rate: Option<f64>,
    pub final_distance: Option<f64>,
}

/// `eval_episodes` episodes of `act` (the decision for an observation of `env`) from the
/// same starts (and goals) every time.
fn run_episodes(
    config: &TaskConfig,
    env: &mut TaskEnv,
    mut act: impl FnMut(&TaskEnv, Vec<f32>) -> Result<Vec<f32>, TaskRunError>,
) -> Result<Evaluation, TaskRunError> {
    best_episodes(config, env, 1, |env, obs, _| act(env, obs))
}

/// How one episode ended.
#[derive(Clone, Copy)]
struct Ending {
    ret: f64,
    success: bool,
    distance: f64,
}

impl Ending {
    /// Success first, then nearer the goal, then the higher return.
    fn better_than(&self, other: &Ending) -> bool {
        (self.success, -self.distance, self.ret) > (other.success, -other.distance, other.ret)
    }
}

/// [`run_episodes`] where each episode is tried `tries` times from the same start and goal
/// (`act` is told which try) and scored by its best try: what a controller that may pick one
/// of `tries` ways per episode could reach.
fn best_episodes(
    config: &TaskConfig,
    env: &mut TaskEnv,
    tries: usize,
    mut act: impl FnMut(&TaskEnv, Vec<f32>, usize) -> Result<Vec<f32>, TaskRunError>,
) -> Result<Evaluation, TaskRunError> {
    let (mut rng, mut lower) = (
        Rng::stream(config.seed, EVAL_STREAM),
        Rng::stream(config.seed, EVAL_STREAM + 1),
    );
    let episodes = config.train.eval_episodes;
    let (mut ret, mut successes, mut distance) = (0.0, 0usize, 0.0);
    for _ in 0..episodes {
        let first = env.reset(&mut rng);
        let start = env.state();
        let mut best: Option<Ending> = None;
        for t in 0..tries {
            if t > 0 {
                env.restore(start.clone()).map_err(TaskError::from)?;
            }
            let (mut obs, mut episode_return) = (first.clone(), 0.0);
            // The last decision's success: a goal task's arrival ends its episode, and a
            // Fetch episode succeeds where it ends (gymnasium-robotics's is_success).
            let success = loop {
                let action = act(env, obs, t)?;
                let (next, step) = env.step(&action, &mut lower)?;
                episode_return += step.reward;
                obs = next;
                if step.terminated || step.truncated {
                    break step.success;
                }
            };
            let ending = Ending {
                ret: episode_return,
                success,
                distance: task::distance(&env.achieved(), env.goal()),
            };
            if best.is_none_or(|b| ending.better_than(&b)) {
                best = Some(ending);
            }
        }
        if let Some(b) = best {
            ret += b.ret;
            successes += usize::from(b.success);
            distance += b.distance;
        }
    }
    let n = episodes as f64;
    let goal_task = config.task.kind.has_goal();
    Ok(Evaluation {
        ret: ret / n,
        success_rate: goal_task.then_some(successes as f64 / n),
        final_distance: goal_task.then_some(distance / n),
    })
}

impl Checkpointable for TaskLearner {
    fn save(&self, snap: &mut Snapshot) -> Result<(), SnapshotError> {
        self.sac.save(snap)?;
        self.replay.save(snap)?;
        snap.put("task/rng", &self.rng)?;
        snap.put("task/env_rng", &self.env_rng)?;
        snap.put("task/lower_rng", &self.lower_rng)?;
        snap.put("task/env", &self.env.state())?;
        snap.put("task/episodes", &self.episodes)?;
        snap.put("task/decisions", &self.decisions)?;
        snap.put("task/env_steps", &self.env_steps)?;
        snap.put("task/rows", &self.rows)
    }

    fn restore(&mut self, snap: &Snapshot) -> Result<(), SnapshotError> {
        self.sac.restore(snap)?;
        self.replay.restore(snap)?;
        self.rng = snap.get("task/rng")?;
        self.env_rng = snap.get("task/env_rng")?;
        self.lower_rng = snap.get("task/lower_rng")?;
        let env: TaskEnvState = snap.get("task/env")?;
        self.env.restore(env).map_err(|e| SnapshotError::Mismatch {
            name: "task/env".into(),
            message: e.to_string(),
        })?;
        self.episodes = snap.get("task/episodes")?;
        self.decisions = snap.get("task/decisions")?;
        self.env_steps = snap.get("task/env_steps")?;
        self.rows = snap.get("task/rows")?;
        Ok(())
    }
}

/// The run directory's extra files.
fn learner_file(run: &RunDir) -> PathBuf {
    run.root().join("learner.json")
}

fn skills_dir(run: &RunDir) -> RunDir {
    RunDir::new(run.root().join("skills"))
}

/// The frozen stack of layers `1..=layer` of the skills run in `dir`, for `task`'s
/// environment.
fn skills_stack(
    task: &TaskConfig,
    dir: &Path,
    layer: Option<usize>,
) -> Result<(Arc<FrozenStack>, usize), TaskRunError> {
    let fail = |message: String| TaskRunError::Skills {
        run: dir.to_path_buf(),
        message,
    };
    let skills = RunDir::new(dir);
    if !skills.config().exists() {
        return Err(fail("not a strata run directory (no config.toml)".into()));
    }
    let config =
        Config::load(&skills.config(), &[]).map_err(|e| fail(format!("its config.toml: {e}")))?;
    if config.env != task.env {
        return Err(fail(format!(
            "its skills were trained on env.kind = \"{}\" with other settings than the task's \
             [env] (\"{}\"); a manager acts in the environment its skills know",
            config.env.kind(),
            task.env.kind()
        )));
    }
    let frozen = skills.frozen().entries().map_err(|e| fail(e.to_string()))?;
    let top = frozen.iter().map(|e| e.layer).max().unwrap_or(0);
    if top == 0 {
        return Err(fail(
            "the run has no frozen layers yet (a layer is frozen when it finishes training)".into(),
        ));
    }
    let k = layer.unwrap_or(top);
    if k == 0 || k > top {
        return Err(fail(format!(
            "--layer {k} does not exist; the run's frozen layers are 1 to {top}"
        )));
    }
    Ok((
        frozen_stack(&config, dir, k + 1, task.task.skill_length)?,
        k,
    ))
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), TaskRunError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| TaskRunError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text + "\n").map_err(io_err(path))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, TaskRunError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|source| TaskRunError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Copy the skills run's config and frozen layers `1..=k` into the task run's `skills/`.
fn copy_skills(from: &Path, to: &RunDir, k: usize) -> Result<(), TaskRunError> {
    let (from, to) = (RunDir::new(from), skills_dir(to));
    std::fs::create_dir_all(to.root()).map_err(io_err(to.root()))?;
    std::fs::copy(from.config(), to.config()).map_err(io_err(&to.config()))?;
    let (source, target) = (from.frozen(), to.frozen());
    let entries = source.entries().map_err(RunError::from)?;
    for layer in 1..=k {
        let entry = source.entry(&entries, layer).map_err(RunError::from)?;
        let blob = source.blob(entry).map_err(RunError::from)?;
        target
            .add(layer, &blob, entry.checksum)
            .map_err(RunError::from)?;
    }
    Ok(())
}

/// A new task run's directory, written once everything is checked, or an existing one read
/// back: its config, what it acts with and its learner (not yet restored from a checkpoint).
fn open(
    new: Option<NewTaskRun>,
    run: &RunDir,
) -> Result<(TaskConfig, TaskLearnerKind, TaskLearner), TaskRunError> {
    Ok(match new {
        Some(NewTaskRun { config, skills }) => {
            config.validate()?;
            let (kind, stack) = match &skills {
                None => (TaskLearnerKind::Flat, Arc::default()),
                Some((dir, layer)) => {
                    let (stack, k) = skills_stack(&config, dir, *layer)?;
                    let kind = TaskLearnerKind::Skills {
                        run: dir.display().to_string(),
                        layer: k,
                    };
                    (kind, stack)
                }
            };
            // Everything is checked (the environments built) before the run directory exists.
            let learner = TaskLearner::new(&config, stack)?;
            create_empty(run.root())?;
            std::fs::write(run.config(), config.to_toml()?).map_err(io_err(&run.config()))?;
            if let (Some((dir, _)), TaskLearnerKind::Skills { layer, .. }) = (&skills, &kind) {
                copy_skills(dir, run, *layer)?;
            }
            write_json(&learner_file(run), &kind)?;
            (config, kind, learner)
        }
        None => {
            if !run.config().exists() || !learner_file(run).exists() {
                return Err(TaskRunError::NotATaskRun(run.root().to_path_buf()));
            }
            let config = TaskConfig::load(&run.config(), &[])?;
            let kind: TaskLearnerKind = read_json(&learner_file(run))?;
            let stack = match &kind {
                TaskLearnerKind::Flat => Arc::default(),
                TaskLearnerKind::Skills { layer, .. } => {
                    skills_stack(&config, skills_dir(run).root(), Some(*layer))?.0
                }
            };
            let learner = TaskLearner::new(&config, stack)?;
            (config, kind, learner)
        }
    })
}

/// Start a task run (`new`) in `opts.out`, or continue the one there from its latest
/// checkpoint (`None`); `on_epoch` sees every evaluation.
pub fn run_task(
    new: Option<NewTaskRun>,
    opts: &TaskOptions,
    on_epoch: &mut dyn FnMut(&TaskMetrics, usize),
) -> Result<TaskOutcome, TaskRunError> {
    let run = RunDir::new(&opts.out);
    let resume = new.is_none();
    let (config, kind, mut learner) = open(new, &run)?;
    let layer = run.layer(1, 1);
    if resume {
        let (_, snap) = checkpoint::load_latest(&layer.checkpoints())?;
        learner.restore(&snap)?;
    }
    let epochs = config.train.steps.div_ceil(config.train.eval_every) as usize;
    let metrics = layer.metrics();
    let mut tensorboard =
        EventWriter::create(&layer.tensorboard()).map_err(io_err(&layer.tensorboard()))?;
    rewrite_metrics(&metrics, &learner.rows)?;
    while learner.rows.len() < epochs {
        let row = learner.epoch()?;
        append_metrics(&metrics, &row)?;
        let mut scalars = vec![
            ("task/return", row.eval_return),
            ("sac/critic_loss", row.critic_loss),
            ("sac/actor_loss", row.actor_loss),
            ("sac/alpha", row.alpha),
            ("sac/entropy", row.entropy),
        ];
        scalars.extend(row.success_rate.map(|s| ("task/success_rate", s)));
        scalars.extend(row.final_distance.map(|d| ("task/final_distance", d)));
        scalars.extend(row.train_return.map(|r| ("task/train_return", r)));
        tensorboard
            .scalars(row.env_steps as i64, &scalars)
            .map_err(io_err(&layer.tensorboard()))?;
        on_epoch(&row, epochs);
        let done = row.epoch == epochs;
        let stop =
            opts.stop.load(Ordering::SeqCst) || opts.stop_after.is_some_and(|n| row.epoch >= n);
        if done || stop || row.epoch.is_multiple_of(config.checkpoint.every) {
            let mut snap = Snapshot::default();
            learner.save(&mut snap)?;
            tracing::info_span!("checkpoint").in_scope(|| {
                checkpoint::save(
                    &layer.checkpoints(),
                    row.epoch,
                    &snap,
                    config.checkpoint.keep,
                )
            })?;
        }
        if stop && !done {
            return Ok(TaskOutcome::Stopped { epoch: row.epoch });
        }
    }
    figures::task_curves(&layer.figure(Figure::Curves), &learner.rows)?;
    let summary = TaskSummary::new(kind, config.seed, &learner.rows);
    write_json(&layer.summary(), &summary)?;
    Ok(TaskOutcome::Finished(summary))
}

fn rewrite_metrics(path: &Path, rows: &[TaskMetrics]) -> Result<(), TaskRunError> {
    let mut text = TaskMetrics::csv_header() + "\n";
    for r in rows {
        text += &(r.to_csv_row() + "\n");
    }
    std::fs::write(path, text).map_err(io_err(path))
}

fn append_metrics(path: &Path, row: &TaskMetrics) -> Result<(), TaskRunError> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(io_err(path))?;
    writeln!(f, "{}", row.to_csv_row()).map_err(io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The terminal flags in the replay and the episodes finished after 100 random steps
    /// towards a goal that no 10-step episode reaches (at most 1.4 units a 10-step episode):
    /// every episode ends at its time limit.
    fn terminals_and_episodes(bootstrap_time_limit: bool) -> (f32, u64) {
        let text = format!(
            "[env]\nkind = \"nav\"\nbox = 10.0\n\
             [task]\nkind = \"goal\"\ngoal = [6.0, 6.0]\nradius = 0.5\nepisode_length = 10\n\
             [train]\nsteps = 100\nlearning_starts = 100\neval_every = 100\neval_episodes = 1\n\
             bootstrap_time_limit = {bootstrap_time_limit}\n"
        );
        let config = TaskConfig::from_toml(&text, &[]).unwrap();
        let mut learner = TaskLearner::new(&config, Arc::default()).unwrap();
        learner.epoch().unwrap();
        (
            learner.replay.terminal.iter().sum(),
            learner.episodes.finished,
        )
    }

    /// Three ways through a 10-step episode toward a goal 0.3 ahead: away, toward, still.
    /// Alone, only "toward" arrives; tried from the same start, the best of the three does.
    #[test]
    fn the_best_of_several_tries_scores_each_episode_by_its_best() {
        let config = TaskConfig::from_toml(
            "[env]\nkind = \"nav\"\n[task]\nkind = \"goal\"\ngoal = [0.3, 0.0]\n\
             radius = 0.05\nepisode_length = 10\n[train]\neval_episodes = 3\n",
            &[],
        )
        .unwrap();
        let mut env = TaskEnv::new(&config, Arc::default()).unwrap();
        let ways = [vec![-1.0, 0.0], vec![1.0, 0.0], vec![0.0, 0.0]];
        let alone = |env: &mut TaskEnv, way: usize| {
            run_episodes(&config, env, |_, _| Ok(ways[way].clone())).unwrap()
        };
        let (away, toward) = (alone(&mut env, 0), alone(&mut env, 1));
        assert_eq!(
            (away.success_rate, toward.success_rate),
            (Some(0.0), Some(1.0))
        );
        let best = best_episodes(&config, &mut env, 3, |_, _, t| Ok(ways[t].clone())).unwrap();
        assert_eq!(best, toward);
        let without = best_episodes(
            &config,
            &mut env,
            3,
            |_, _, t| Ok(ways[2 * (t % 2)].clone()),
        );
        let without = without.unwrap();
        assert_eq!(without.success_rate, Some(0.0));
        assert!(
            without.final_distance < away.final_distance,
            "{without:?} {away:?}"
        );
    }

    #[test]
    fn a_time_limit_ends_the_return_only_where_bootstrapping_through_it_is_off() {
        assert_eq!(terminals_and_episodes(true), (0.0, 10));
        assert_eq!(terminals_and_episodes(false), (10.0, 10));
    }
}
