//! A training run: the run directory, the layers trained bottom up, each layer's epoch
//! loop, evaluation, checkpoints, metrics, summary and freezing.
//!
//! ```text
//! out/
//!   config.toml        fully resolved config (a resume reads it back)
//!   metrics.csv        one row per epoch
//!   tensorboard/       the same scalars as TensorBoard events
//!   checkpoints/       epoch-NNNNNN/{tensors.safetensors,state.json}, `latest`
//!   figures/           skills.png discriminator.png coverage.png curves.png
//!   summary.json       final numbers (with `layers: [...]`)
//!   frozen/            layer-K.safetensors per finished layer, manifest.json
//! ```
//! With several layers, each layer's metrics, tensorboard, checkpoints, figures, summary
//! and resolved one-layer config are in `out/layer-K/` instead.

use crate::checkpoint::{self, CheckpointError};
use crate::config::{Config, ConfigError, StopRule, TrainConfig};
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
pub use strata_actor::hierarchy::layer_dir;
use strata_actor::hierarchy::{FrozenDir, FrozenError, FrozenLayer, FrozenMeta};
use strata_actor::transport::{TransitionSource, WeightsSink};
use strata_actor::{Collector, FrozenStack, Policy, Rng, RolloutConfig, SkillPrior};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(
        "{0} already exists and is not empty; pass --resume to continue that run or choose another --out"
    )]
    Exists(PathBuf),
    #[error("{0} is not a strata run directory (no config.toml)")]
    NotARun(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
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
    #[error(transparent)]
    Frozen(#[from] FrozenError),
    #[error("{0}")]
    Layer(String),
}

pub fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |source| RunError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub struct RunOptions {
    pub out: PathBuf,
    /// Continue the run in `out` from its latest checkpoint.
    pub resume: bool,
    /// Stop (resumably) once the layer in training has done this many epochs.
    pub stop_after: Option<usize>,
    /// Set from a signal handler: checkpoint at the end of the current epoch and stop.
    pub stop: Arc<AtomicBool>,
    /// Train only this layer (the learner process of a coordinated run); `None`: every
    /// layer not frozen yet, bottom up.
    pub layer: Option<usize>,
}

impl RunOptions {
    pub fn new(out: PathBuf) -> Self {
        Self {
            out,
            resume: false,
            stop_after: None,
            stop: Arc::default(),
            layer: None,
        }
    }
}

/// The final numbers of a run (top-level keys: its top layer) or of one layer.
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    #[serde(default = "first_layer")]
    pub layer: usize,
    /// The layer's skill length T, in its own decisions.
    #[serde(default)]
    pub skill_length: usize,
    pub coverage: usize,
    pub random_coverage: usize,
    pub coverage_ratio: f64,
    pub final_log_q: f64,
    pub final_intrinsic_reward: f64,
    /// Base-environment steps the layer collected.
    pub env_steps: u64,
    pub sac_steps: u64,
    pub epochs: usize,
    pub epoch_seconds_median: f64,
    pub seed: u64,
    /// Mean pairwise distance of the final positions of the skill grid's rollouts (continuous, d <= 2).
    pub grid_final_mean_distance: Option<f64>,
    /// Minimum pairwise distance of the final positions of every discrete skill.
    pub skills_final_min_distance: Option<f64>,
    /// Every layer of the run, bottom first (only in the run's own summary).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub layers: Vec<LayerSummary>,
}

fn first_layer() -> usize {
    1
}

#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct LayerSummary {
    pub layer: usize,
    pub skill_length: usize,
    pub coverage: usize,
    pub random_coverage: usize,
    pub coverage_ratio: f64,
    pub final_log_q: f64,
    pub final_intrinsic_reward: f64,
    pub env_steps: u64,
    pub epochs: usize,
}

impl From<&Summary> for LayerSummary {
    fn from(s: &Summary) -> Self {
        Self {
            layer: s.layer,
            skill_length: s.skill_length,
            coverage: s.coverage,
            random_coverage: s.random_coverage,
            coverage_ratio: s.coverage_ratio,
            final_log_q: s.final_log_q,
            final_intrinsic_reward: s.final_intrinsic_reward,
            env_steps: s.env_steps,
            epochs: s.epochs,
        }
    }
}

pub enum RunOutcome {
    Finished(Summary),
    Stopped { epoch: usize },
}

/// Where an epoch sits in the run, for progress displays.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    pub layer: usize,
    pub layers: usize,
    /// The layer's epoch budget.
    pub epochs: usize,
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

/// Builds a layer's actors from its config (see [`Config::layer`]) and the frozen layers below it.
pub type ActorsFactory<'a> =
    &'a dyn Fn(&Config, &Arc<FrozenStack>) -> Result<Box<dyn Actors>, RunError>;

/// Seed-stream id of the in-process actor.
const ACTOR_STREAM: u64 = 2;

/// The in-process actor: the embedded default.
pub fn local_actors(
    config: &Config,
    stack: &Arc<FrozenStack>,
) -> Result<Box<dyn Actors>, RunError> {
    let prior = config.skills.prior();
    let collector = Collector::new(
        &config.env,
        config.collect.num_envs,
        stack.clone(),
        prior,
        RolloutConfig::new(config)?,
        Rng::stream(config.seed, ACTOR_STREAM),
    )?;
    // The actor's copy starts with whatever weights; the learner publishes before the first collect.
    let policy = Policy::new(
        collector.obs_dim() + prior.input_dim(),
        collector.action_dim(),
        &config.sac.hidden,
        (config.sac.log_std_min, config.sac.log_std_max),
        1.0,
        &mut Rng::new(0),
    )?;
    Ok(Box::new(LocalActor::new(collector, policy)))
}

/// The frozen layers `1..k` of a run, checked against the config that describes them.
pub fn frozen_stack(
    config: &Config,
    run_dir: &Path,
    k: usize,
) -> Result<Arc<FrozenStack>, RunError> {
    let env = config.env.build()?;
    let layers = FrozenDir::new(run_dir).load(k - 1)?;
    for l in &layers {
        l.meta.check_against(config)?;
    }
    Ok(Arc::new(FrozenStack::new(
        layers,
        config.hierarchy.lower_actions,
        env.obs_dim(),
        env.action_dim(),
    )?))
}

struct Parts {
    learner: Learner,
    actor: Box<dyn Actors>,
    evaluator: Evaluator,
    /// The random-action baseline's rollouts: fixed by the seed, so drawn once per process.
    random_paths: Paths,
}

fn build(
    config: &Config,
    stack: &Arc<FrozenStack>,
    actors: ActorsFactory,
) -> Result<Parts, RunError> {
    let env = config.env.build()?;
    let learner = Learner::new(
        config,
        env.obs_dim(),
        stack.action_dim(env.action_dim()),
        stack.base_steps_per_decision() as u64,
    )?;
    let mut actor = actors(config, stack)?;
    learner.publish(actor.as_mut())?;
    let evaluator = Evaluator::new(config, stack.clone())?;
    let random_paths = evaluator.random_paths()?;
    Ok(Parts {
        learner,
        actor,
        evaluator,
        random_paths,
    })
}

fn save(parts: &Parts, out: &Path, keep: usize) -> Result<(), RunError> {
    let mut snap = Snapshot::default();
    parts.learner.save(&mut snap)?;
    parts.actor.save(&mut snap)?;
    checkpoint::save(&out.join("checkpoints"), parts.learner.epoch(), &snap, keep)?;
    Ok(())
}

/// Train (or resume) a run with the in-process actor; `on_epoch` sees every epoch's metrics.
pub fn train(
    config: Option<Config>,
    opts: &RunOptions,
    on_epoch: &mut dyn FnMut(&EpochMetrics, Progress),
) -> Result<RunOutcome, RunError> {
    train_with(config, opts, &local_actors, on_epoch)
}

/// A new run writes its config into an empty directory; any other reads it back.
fn open_run(config: Option<Config>, out: &Path, fresh: bool) -> Result<Config, RunError> {
    let config_path = out.join("config.toml");
    if !fresh {
        if !config_path.exists() {
            return Err(RunError::NotARun(out.to_path_buf()));
        }
        return Ok(Config::load(&config_path, &[])?);
    }
    let config = config.ok_or_else(|| RunError::NotARun(out.to_path_buf()))?;
    config.validate()?;
    // The environment must build (its model files load) before a run directory exists.
    config.env.build()?;
    create_empty(out)?;
    std::fs::write(&config_path, config.to_toml()).map_err(io_err(&config_path))?;
    Ok(config)
}

fn create_empty(dir: &Path) -> Result<(), RunError> {
    if dir.exists()
        && std::fs::read_dir(dir)
            .map_err(io_err(dir))?
            .next()
            .is_some()
    {
        return Err(RunError::Exists(dir.to_path_buf()));
    }
    std::fs::create_dir_all(dir).map_err(io_err(dir))
}

/// Train (or resume) a run with the actors `actors` builds: every layer not frozen yet, bottom
/// up, or only `opts.layer`. Each finished layer is frozen into `frozen/` before the next starts.
pub fn train_with(
    config: Option<Config>,
    opts: &RunOptions,
    actors: ActorsFactory,
    on_epoch: &mut dyn FnMut(&EpochMetrics, Progress),
) -> Result<RunOutcome, RunError> {
    let out = &opts.out;
    let config = open_run(
        config,
        out,
        !opts.resume && opts.layer.is_none_or(|k| k == 1),
    )?;
    let count = config.num_layers();
    let frozen: Vec<usize> = FrozenDir::new(out)
        .entries()?
        .iter()
        .map(|e| e.layer)
        .collect();
    let todo: Vec<usize> = match opts.layer {
        Some(k) if k == 0 || k > count => {
            return Err(RunError::Layer(format!(
                "layer {k} does not exist; the run has {count}"
            )));
        }
        Some(k) => vec![k],
        None => (1..=count).filter(|k| !frozen.contains(k)).collect(),
    };
    let mut last = None;
    for k in todo {
        match train_layer(&config, k, opts, actors, on_epoch)? {
            RunOutcome::Finished(summary) => last = Some(summary),
            stopped => return Ok(stopped),
        }
    }
    if opts.layer.is_some_and(|k| k < count) {
        return last
            .map(RunOutcome::Finished)
            .ok_or_else(|| RunError::Summary("no layer trained".into()));
    }
    Ok(RunOutcome::Finished(write_run_summary(out, count)?))
}

/// Train layer `k`: resume it from its latest checkpoint when `opts.resume` finds one, else
/// start it fresh on top of the frozen layers below; finish by freezing it.
fn train_layer(
    config: &Config,
    k: usize,
    opts: &RunOptions,
    actors: ActorsFactory,
    on_epoch: &mut dyn FnMut(&EpochMetrics, Progress),
) -> Result<RunOutcome, RunError> {
    let _span = tracing::info_span!("layer", layer = k).entered();
    let count = config.num_layers();
    let layer = config.layer(k);
    let out = layer_dir(&opts.out, k, count);
    // One layer lives in the run directory (a resume there needs its checkpoint); a layer of
    // several resumes only what it checkpointed and otherwise starts again.
    let resume = opts.resume && (count == 1 || out.join("checkpoints").join("latest").exists());
    if count > 1 && !resume {
        if out.exists() && !out.join("checkpoints").exists() {
            std::fs::remove_dir_all(&out).map_err(io_err(&out))?;
        }
        create_empty(&out)?;
        let path = out.join("config.toml");
        std::fs::write(&path, layer.to_toml()).map_err(io_err(&path))?;
    }
    let stack = frozen_stack(config, &opts.out, k)?;
    let mut parts = build(&layer, &stack, actors)?;
    let mut metrics = MetricsLog::open(&out, resume)?;
    if resume {
        let (epoch, snap) = checkpoint::load_latest(&out.join("checkpoints"))?;
        parts.learner.restore(&snap)?;
        parts.actor.restore(&snap)?;
        parts.learner.publish(parts.actor.as_mut())?;
        metrics.truncate_after(epoch)?;
        tracing::info!(epoch, "resumed from checkpoint");
    }

    let total = layer.train.epochs;
    let progress = Progress {
        layer: k,
        layers: count,
        epochs: total,
    };
    let log_q = |rows: &[EpochMetrics]| rows.iter().map(|r| r.log_q).collect::<Vec<_>>();
    let mut done =
        parts.learner.epoch() >= total || patience_exhausted(&log_q(metrics.rows()), &layer.train);
    while !done {
        let mut m = parts.learner.train_epoch(parts.actor.as_mut())?;
        parts.learner.publish(parts.actor.as_mut())?;
        done = m.epoch >= total
            || patience_exhausted(
                &[log_q(metrics.rows()), vec![m.log_q]].concat(),
                &layer.train,
            );
        if m.epoch % layer.eval.every == 0 || done {
            let t = std::time::Instant::now();
            let _span = tracing::info_span!("eval", epoch = m.epoch).entered();
            m.coverage = Some(
                parts
                    .evaluator
                    .coverage(&parts.evaluator.skill_paths(parts.learner.policy())?),
            );
            m.time_eval = t.elapsed().as_secs_f64();
        }
        metrics.append(&m)?;
        on_epoch(&m, progress);
        let stop_now =
            opts.stop_after.is_some_and(|n| m.epoch >= n) || opts.stop.load(Ordering::SeqCst);
        if m.epoch % layer.checkpoint.every == 0 || done || stop_now {
            let _span = tracing::info_span!("checkpoint", epoch = m.epoch).entered();
            save(&parts, &out, layer.checkpoint.keep)?;
        }
        if stop_now && !done {
            return Ok(RunOutcome::Stopped { epoch: m.epoch });
        }
    }

    // The final policy's evaluation rollouts serve the summary and the figures.
    let learned = parts.evaluator.skill_paths(parts.learner.policy())?;
    let summary = summarise(&layer, k, &parts, metrics.rows(), &learned)?;
    write_json(&out.join("summary.json"), &summary)?;
    figures::write_all(
        &out.join("figures"),
        &layer,
        &parts.learner,
        &parts.evaluator,
        &learned,
        &parts.random_paths,
        metrics.rows(),
    )
    .map_err(|e| RunError::Figures(e.to_string()))?;
    freeze(&layer, k, &opts.out, &parts, metrics.rows())?;
    Ok(RunOutcome::Finished(summary))
}

/// Whether the discriminator's mean `log q` (one value per epoch so far) has not improved by
/// more than `min_delta` for `patience` epochs.
fn patience_exhausted(log_q: &[f64], train: &TrainConfig) -> bool {
    if train.stop != StopRule::Patience {
        return false;
    }
    let (mut best, mut since) = (f64::NEG_INFINITY, 0);
    for &q in log_q {
        if q > best + train.min_delta {
            (best, since) = (q, 0);
        } else {
            since += 1;
        }
    }
    since >= train.patience
}

/// Write the trained layer's final policy into the run's `frozen/`.
fn freeze(
    layer: &Config,
    k: usize,
    run_dir: &Path,
    parts: &Parts,
    rows: &[EpochMetrics],
) -> Result<(), RunError> {
    let _span = tracing::info_span!("freeze", layer = k).entered();
    let policy = parts.learner.policy();
    let env = layer.env.build()?;
    let meta = FrozenMeta {
        layer: k,
        obs_dim: env.obs_dim(),
        skill_dim: layer.skills.prior().input_dim(),
        action_dim: policy.action_dim(),
        skill_length: layer.skills.length,
        state_norm: layer.skills.state_norm,
        hidden: layer.sac.hidden.clone(),
        log_std_min: layer.sac.log_std_min,
        log_std_max: layer.sac.log_std_max,
        policy_version: rows.last().map_or(0, |r| r.policy_version),
    };
    let entry = FrozenDir::new(run_dir).freeze(&FrozenLayer::new(meta, &policy.weights()?)?)?;
    tracing::info!(
        layer = k,
        checksum = format!("{:016x}", entry.checksum),
        bytes = entry.bytes,
        "frozen"
    );
    Ok(())
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RunError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| RunError::Summary(e.to_string()))?;
    std::fs::write(path, text + "\n").map_err(io_err(path))
}

pub fn read_summary(path: &Path) -> Result<Summary, RunError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| RunError::Summary(format!("{}: {e}", path.display())))
}

/// The run's `summary.json`: its top layer's numbers and one entry per layer.
pub fn write_run_summary(run_dir: &Path, count: usize) -> Result<Summary, RunError> {
    let layers = (1..=count)
        .map(|k| read_summary(&layer_dir(run_dir, k, count).join("summary.json")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut top = layers
        .last()
        .cloned()
        .ok_or_else(|| RunError::Summary("the run has no layers".into()))?;
    top.layers = layers.iter().map(LayerSummary::from).collect();
    write_json(&run_dir.join("summary.json"), &top)?;
    Ok(top)
}

fn summarise(
    config: &Config,
    layer: usize,
    parts: &Parts,
    rows: &[EpochMetrics],
    paths: &Paths,
) -> Result<Summary, RunError> {
    let last = rows.last().cloned().unwrap_or_default();
    let coverage = last.coverage.unwrap_or(0);
    let mut times: Vec<f64> = rows.iter().map(|r| r.time_epoch).collect();
    times.sort_by(f64::total_cmp);
    let median = if times.is_empty() {
        0.0
    } else {
        times[times.len() / 2]
    };
    let prior = config.skills.prior();
    let random_coverage = parts.evaluator.coverage(&parts.random_paths);
    let (grid, discrete) = match prior {
        SkillPrior::Continuous { .. } => {
            let n = prior.grid().len().min(paths.len());
            ((n > 1).then(|| final_position_spread(&paths[..n]).0), None)
        }
        SkillPrior::Discrete { count } => (
            None,
            Some(final_position_spread(&paths[..count.min(paths.len())]).1),
        ),
    };
    Ok(Summary {
        layer,
        skill_length: config.skills.length,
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
        layers: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patience_stops_once_log_q_has_not_improved_for_that_many_epochs() {
        let rule = TrainConfig {
            stop: StopRule::Patience,
            patience: 2,
            min_delta: 0.5,
            ..Default::default()
        };
        assert!(
            !patience_exhausted(&[-9.0, -8.0, -7.9], &rule),
            "one epoch without a 0.5 gain"
        );
        assert!(
            patience_exhausted(&[-9.0, -8.0, -7.9, -7.8], &rule),
            "two epochs without a 0.5 gain"
        );
        assert!(
            !patience_exhausted(&[-9.0, -8.0, -7.9, -7.4], &rule),
            "improved by 0.6 on the best"
        );
        let fixed = TrainConfig {
            stop: StopRule::Fixed,
            ..rule
        };
        assert!(!patience_exhausted(&[-1.0, -1.0, -1.0, -1.0], &fixed));
    }
}
