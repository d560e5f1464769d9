//! A training run on one machine: the run directory, the epoch loop, evaluation,
//! checkpoints, metrics and the summary.
//!
//! ```text
//! out/
//!   config.toml        fully resolved config (a resume reads it back)
//!   metrics.csv        one row per epoch
//!   tensorboard/       the same scalars as TensorBoard events
//!   checkpoints/       epoch-NNNNNN/{tensors.safetensors,state.json}, `latest`
//!   figures/           skills.png discriminator.png coverage.png curves.png
//!   summary.json       final numbers
//! ```

use crate::checkpoint::{self, CheckpointError};
use crate::config::{Config, ConfigError};
use crate::eval::{Evaluator, Paths, final_position_spread};
use crate::figures;
use crate::learner::{EpochMetrics, Learner, LearnerError};
use crate::local::LocalActor;
use crate::metrics::MetricsLog;
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use strata_actor::transport::{TransitionSource, WeightsSink};
use strata_actor::{Collector, Policy, Rng, RolloutConfig, SkillPrior};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{0} already exists and is not empty; pass --resume to continue that run or choose another --out")]
    Exists(PathBuf),
    #[error("{0} is not a strata run directory (no config.toml)")]
    NotARun(PathBuf),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Env(#[from] strata_actor::EnvError),
    #[error(transparent)]
    Learner(#[from] LearnerError),
    #[error(transparent)]
    Shm(#[from] strata_actor::transport::shm::ShmError),
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("figures: {0}")]
    Figures(String),
    #[error("summary: {0}")]
    Summary(String),
}

pub fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |source| RunError::Io { path: path.to_path_buf(), source }
}

pub struct RunOptions {
    pub out: PathBuf,
    /// Continue the run in `out` from its latest checkpoint.
    pub resume: bool,
    /// Stop (resumably) once this many epochs are done in total.
    pub stop_after: Option<usize>,
    /// Set from a signal handler: checkpoint at the end of the current epoch and stop.
    pub stop: Arc<AtomicBool>,
}

#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    pub coverage: usize,
    pub random_coverage: usize,
    pub coverage_ratio: f64,
    pub final_log_q: f64,
    pub final_intrinsic_reward: f64,
    pub env_steps: u64,
    pub sac_steps: u64,
    pub epochs: usize,
    pub epoch_seconds_median: f64,
    pub seed: u64,
    /// Mean pairwise distance of the final positions of the skill grid's rollouts (continuous, d <= 2).
    pub grid_final_mean_distance: Option<f64>,
    /// Minimum pairwise distance of the final positions of every discrete skill.
    pub skills_final_min_distance: Option<f64>,
}

pub enum RunOutcome {
    Finished(Summary),
    Stopped { epoch: usize },
}

/// Where a run's transitions come from and its weights go: the in-process actor of
/// `strata train`, or actor processes over shared memory.
pub trait Actors: TransitionSource + WeightsSink {
    /// What of the actors' state a checkpoint holds: the in-process actor's episodes, so
    /// that a resume is exact; nothing for actor processes, which carry on by themselves.
    fn save(&self, _snap: &mut Snapshot) -> Result<(), SnapshotError> {
        Ok(())
    }
    fn restore(&mut self, _snap: &Snapshot) -> Result<(), SnapshotError> {
        Ok(())
    }
}

impl Actors for LocalActor {
    fn save(&self, snap: &mut Snapshot) -> Result<(), SnapshotError> {
        Checkpointable::save(self, snap)
    }
    fn restore(&mut self, snap: &Snapshot) -> Result<(), SnapshotError> {
        Checkpointable::restore(self, snap)
    }
}

/// Builds a run's actors from its config.
pub type ActorsFactory<'a> = &'a dyn Fn(&Config) -> Result<Box<dyn Actors>, RunError>;

/// Seed-stream id of the in-process actor.
const ACTOR_STREAM: u64 = 2;

/// The in-process actor: the embedded default.
pub fn local_actors(config: &Config) -> Result<Box<dyn Actors>, RunError> {
    let prior = config.skills.prior();
    let rollout = RolloutConfig { skill_length: config.skills.length, episode_length: config.skills.episode_length, state_norm: config.skills.state_norm };
    let collector = Collector::new(&config.env, config.collect.num_envs, prior, rollout, Rng::stream(config.seed, ACTOR_STREAM))?;
    // The actor's copy starts with whatever weights; the learner publishes before the first collect.
    let policy = Policy::new(collector.obs_dim() + prior.input_dim(), collector.action_dim(), &config.sac.hidden, (config.sac.log_std_min, config.sac.log_std_max), 1.0, &mut Rng::new(0))?;
    Ok(Box::new(LocalActor::new(collector, policy)))
}

struct Parts {
    learner: Learner,
    actor: Box<dyn Actors>,
    evaluator: Evaluator,
    /// The random-action baseline's rollouts: fixed by the seed, so drawn once per process.
    random_paths: Paths,
}

fn build(config: &Config, actors: ActorsFactory) -> Result<Parts, RunError> {
    let prior = config.skills.prior();
    let env = config.env.build()?;
    let learner = Learner::new(config, env.obs_dim(), env.action_dim())?;
    let mut actor = actors(config)?;
    learner.publish(actor.as_mut())?;
    let evaluator = Evaluator::new(config.env.clone(), prior, config.eval.rollouts, config.skills.length, config.skills.state_norm, config.seed, config.eval.cell);
    let random_paths = evaluator.random_paths()?;
    Ok(Parts { learner, actor, evaluator, random_paths })
}

fn save(parts: &Parts, out: &Path, keep: usize) -> Result<(), RunError> {
    let mut snap = Snapshot::default();
    parts.learner.save(&mut snap)?;
    parts.actor.save(&mut snap)?;
    checkpoint::save(&out.join("checkpoints"), parts.learner.epoch(), &snap, keep)?;
    Ok(())
}

/// Train (or resume) a run with the in-process actor; `on_epoch` sees every epoch's metrics.
pub fn train(config: Option<Config>, opts: &RunOptions, on_epoch: &mut dyn FnMut(&EpochMetrics, usize)) -> Result<RunOutcome, RunError> {
    train_with(config, opts, &local_actors, on_epoch)
}

/// Train (or resume) a run with the actors `actors` builds.
pub fn train_with(config: Option<Config>, opts: &RunOptions, actors: ActorsFactory, on_epoch: &mut dyn FnMut(&EpochMetrics, usize)) -> Result<RunOutcome, RunError> {
    let out = &opts.out;
    let config_path = out.join("config.toml");
    let config = if opts.resume {
        if !config_path.exists() {
            return Err(RunError::NotARun(out.clone()));
        }
        Config::load(&config_path, &[])?
    } else {
        let config = config.ok_or_else(|| RunError::NotARun(out.clone()))?;
        config.validate()?;
        if out.exists() && std::fs::read_dir(out).map_err(io_err(out))?.next().is_some() {
            return Err(RunError::Exists(out.clone()));
        }
        std::fs::create_dir_all(out).map_err(io_err(out))?;
        std::fs::write(&config_path, config.to_toml()).map_err(io_err(&config_path))?;
        config
    };

    let mut parts = build(&config, actors)?;
    let mut metrics = MetricsLog::open(out, opts.resume)?;
    if opts.resume {
        let (epoch, snap) = checkpoint::load_latest(&out.join("checkpoints"))?;
        parts.learner.restore(&snap)?;
        parts.actor.restore(&snap)?;
        parts.learner.publish(parts.actor.as_mut())?;
        metrics.truncate_after(epoch)?;
        tracing::info!(epoch, "resumed from checkpoint");
    }

    let total = config.train.epochs;
    while parts.learner.epoch() < total {
        let mut m = parts.learner.train_epoch(parts.actor.as_mut())?;
        parts.learner.publish(parts.actor.as_mut())?;
        if m.epoch % config.eval.every == 0 || m.epoch == total {
            let t = std::time::Instant::now();
            let _span = tracing::info_span!("eval", epoch = m.epoch).entered();
            m.coverage = Some(parts.evaluator.coverage(&parts.evaluator.skill_paths(parts.learner.policy())?));
            m.time_eval = t.elapsed().as_secs_f64();
        }
        metrics.append(&m)?;
        on_epoch(&m, total);
        let stop_now = opts.stop_after.is_some_and(|n| m.epoch >= n) || opts.stop.load(Ordering::SeqCst);
        if m.epoch % config.checkpoint.every == 0 || m.epoch == total || stop_now {
            let _span = tracing::info_span!("checkpoint", epoch = m.epoch).entered();
            save(&parts, out, config.checkpoint.keep)?;
        }
        if stop_now && m.epoch < total {
            return Ok(RunOutcome::Stopped { epoch: m.epoch });
        }
    }

    // The final policy's evaluation rollouts serve the summary and the figures.
    let learned = parts.evaluator.skill_paths(parts.learner.policy())?;
    let summary = summarise(&config, &parts, metrics.rows(), &learned)?;
    let path = out.join("summary.json");
    let text = serde_json::to_string_pretty(&summary).map_err(|e| RunError::Summary(e.to_string()))?;
    std::fs::write(&path, text + "\n").map_err(io_err(&path))?;
    figures::write_all(&out.join("figures"), &config, &parts.learner, &parts.evaluator, &learned, &parts.random_paths, metrics.rows()).map_err(|e| RunError::Figures(e.to_string()))?;
    Ok(RunOutcome::Finished(summary))
}

fn summarise(config: &Config, parts: &Parts, rows: &[EpochMetrics], paths: &Paths) -> Result<Summary, RunError> {
    let last = rows.last().cloned().unwrap_or_default();
    let coverage = last.coverage.unwrap_or(0);
    let mut times: Vec<f64> = rows.iter().map(|r| r.time_epoch).collect();
    times.sort_by(f64::total_cmp);
    let median = if times.is_empty() { 0.0 } else { times[times.len() / 2] };
    let prior = config.skills.prior();
    let random_coverage = parts.evaluator.coverage(&parts.random_paths);
    let (grid, discrete) = match prior {
        SkillPrior::Continuous { .. } => {
            let n = prior.grid().len().min(paths.len());
            ((n > 1).then(|| final_position_spread(&paths[..n]).0), None)
        }
        SkillPrior::Discrete { count } => (None, Some(final_position_spread(&paths[..count.min(paths.len())]).1)),
    };
    Ok(Summary {
        coverage,
        random_coverage,
        coverage_ratio: coverage as f64 / random_coverage.max(1) as f64,
        final_log_q: last.log_q,
        final_intrinsic_reward: last.intrinsic_reward,
        env_steps: last.env_steps,
        sac_steps: last.sac_steps,
        epochs: last.epoch,
        epoch_seconds_median: median,
        seed: config.seed,
        grid_final_mean_distance: grid,
        skills_final_min_distance: discrete,
    })
}
