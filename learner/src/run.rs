//! A training run: the layers trained bottom up, each layer's epoch loop, evaluation,
//! checkpoints, metrics, summary and freezing, in the run directory
//! (`strata_core::run_dir` is its layout).

use crate::checkpoint::{self, CheckpointError};
use crate::eval::{Evaluator, Paths, final_position_spread, mean_final_distance};
use crate::figures::{self, FigureError};
use crate::learner::{Learner, LearnerError};
use crate::local::LocalActor;
use crate::metrics::{MetricsError, MetricsLog};
use crate::provenance;
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError};
use std::panic::resume_unwind;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::ScopedJoinHandle;
use std::time::Instant;
use strata_actor::rollout::RolloutError;
use strata_actor::{
    Collector, EnvError, FrozenLayer, FrozenLayerError, FrozenStack, RolloutConfig, acting_policy,
    env, load_frozen,
};
use strata_core::config::{Config, ConfigError, StopRule, TrainConfig};
use strata_core::frozen::{FrozenError, FrozenMeta};
use strata_core::summary::SummaryError;
use strata_core::{EpochMetrics, LayerSummary, Rng, RunDir, SkillPrior, Summary};
use strata_nn::Policy;
use strata_transport::{TransitionSource, TransportError, WeightsSink};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(
        "{0} already exists and is not empty; pass --resume to continue that run or choose \
         another --out"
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
    Env(#[from] EnvError),
    #[error(transparent)]
    Learner(Box<LearnerError>),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Rollout(#[from] RolloutError),
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    #[error(transparent)]
    Snapshot(Box<SnapshotError>),
    #[error(transparent)]
    Checkpoint(Box<CheckpointError>),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("figures: {0}")]
    Figures(Box<FigureError>),
    #[error("summary: {0}")]
    Summary(#[from] SummaryError),
    #[error(transparent)]
    Frozen(#[from] FrozenError),
    #[error(transparent)]
    FrozenLayer(Box<FrozenLayerError>),
    #[error("{0}")]
    Layer(String),
}

boxed_from!(
    RunError:
    Learner(LearnerError),
    Snapshot(SnapshotError),
    Checkpoint(CheckpointError),
    Figures(FigureError),
    FrozenLayer(FrozenLayerError),
);

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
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

pub enum RunOutcome {
    /// Boxed: the summary is much larger than a stop's epoch.
    Finished(Box<Summary>),
    Stopped {
        epoch: usize,
    },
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

/// Builds a layer's actors from its config (see [`Config::layer`]) and the frozen layers
/// below it.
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
    let policy = acting_policy(config, collector.obs_dim(), collector.action_dim())?;
    Ok(Box::new(LocalActor::new(collector, policy)))
}

/// The frozen layers `1..k` of a run, checked against the config that describes them.
/// `hold`: the top layer's skills are held this many of its steps (layer `k`'s `hold`, a task
/// manager's K) instead of its own skill length.
pub fn frozen_stack(
    config: &Config,
    run_dir: &Path,
    k: usize,
    hold: Option<usize>,
) -> Result<Arc<FrozenStack>, RunError> {
    let layers = load_frozen(&RunDir::new(run_dir).frozen(), k - 1)?;
    Ok(Arc::new(stack_of(config, layers)?.holding(hold)))
}

/// Frozen layer `k` of a run and the stack of the layers below it, each blob read once.
pub fn frozen_layer(
    config: &Config,
    run_dir: &Path,
    k: usize,
) -> Result<(FrozenLayer, Arc<FrozenStack>), RunError> {
    let mut layers = load_frozen(&RunDir::new(run_dir).frozen(), k)?;
    let top = layers
        .pop()
        .ok_or_else(|| RunError::Layer(format!("layer {k} did not load")))?;
    top.meta.check_against(config)?;
    Ok((
        top,
        Arc::new(stack_of(config, layers)?.holding(config.hold(k))),
    ))
}

/// The config of the finished or stopped run in `run_dir`; `NotARun` where it has none.
pub fn run_config(run_dir: &Path) -> Result<Config, RunError> {
    let path = RunDir::new(run_dir).config();
    if !path.exists() {
        return Err(RunError::NotARun(run_dir.to_path_buf()));
    }
    Ok(Config::load(&path, &[])?)
}

/// Frozen layer `layer` (default: the top one) of the run in `run_dir` that `config` describes,
/// with the stack below it; refused, naming the layer, where the run has no such layer or has
/// not frozen it yet.
pub fn frozen_skills(
    config: &Config,
    run_dir: &Path,
    layer: Option<usize>,
) -> Result<(usize, FrozenLayer, Arc<FrozenStack>), RunError> {
    let count = config.num_layers();
    let k = layer.unwrap_or(count);
    if k == 0 || k > count {
        return Err(RunError::Layer(format!(
            "layer {k} does not exist; the run has {count}"
        )));
    }
    if !RunDir::new(run_dir)
        .frozen()
        .entries()?
        .iter()
        .any(|e| e.layer == k)
    {
        return Err(RunError::Layer(format!(
            "layer {k} of {} is not frozen yet (finish training it first)",
            run_dir.display()
        )));
    }
    let (top, stack) = frozen_layer(config, run_dir, k)?;
    Ok((k, top, stack))
}

fn stack_of(config: &Config, layers: Vec<FrozenLayer>) -> Result<FrozenStack, RunError> {
    for l in &layers {
        l.meta.check_against(config)?;
    }
    Ok(FrozenStack::new(
        layers,
        config.hierarchy.lower_actions,
        config.env.obs_dim(),
        config.env.action_dim(),
    )?)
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
    let learner = Learner::new(
        config,
        config.env.obs_dim(),
        stack.action_dim(config.env.action_dim()),
        stack.base_steps_per_decision() as u64,
    )?;
    let actor = actors(config, stack)?;
    let evaluator = Evaluator::new(config, stack.clone())?;
    let random_paths = evaluator.random_paths()?;
    Ok(Parts {
        learner,
        actor,
        evaluator,
        random_paths,
    })
}

/// The learner's and the actors' state, for a checkpoint.
fn snapshot(learner: &Learner, actors: &dyn Actors) -> Result<Snapshot, RunError> {
    let mut snap = Snapshot::default();
    learner.save(&mut snap)?;
    actors.save(&mut snap)?;
    Ok(snap)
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
fn open_run(config: Option<Config>, run: &RunDir, fresh: bool) -> Result<Config, RunError> {
    let config_path = run.config();
    if !fresh {
        if !config_path.exists() {
            return Err(RunError::NotARun(run.root().to_path_buf()));
        }
        let config = Config::load(&config_path, &[])?;
        provenance::record(run, false).map_err(io_err(&run.provenance()))?;
        return Ok(config);
    }
    let config = config.ok_or_else(|| RunError::NotARun(run.root().to_path_buf()))?;
    config.validate()?;
    // The environment must build (its model files load) before a run directory exists.
    env::build(&config.env)?;
    create_empty(run.root())?;
    std::fs::write(&config_path, config.to_toml()?).map_err(io_err(&config_path))?;
    provenance::record(run, true).map_err(io_err(&run.provenance()))?;
    Ok(config)
}

/// `dir`, created if absent; refused if it holds anything.
pub(crate) fn create_empty(dir: &Path) -> Result<(), RunError> {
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
/// up, or only `opts.layer`. Each finished layer is frozen into `frozen/` before the next
/// starts.
pub fn train_with(
    config: Option<Config>,
    opts: &RunOptions,
    actors: ActorsFactory,
    on_epoch: &mut dyn FnMut(&EpochMetrics, Progress),
) -> Result<RunOutcome, RunError> {
    let run = RunDir::new(&opts.out);
    let config = open_run(
        config,
        &run,
        !opts.resume && opts.layer.is_none_or(|k| k == 1),
    )?;
    let count = config.num_layers();
    let frozen: Vec<usize> = run.frozen().entries()?.iter().map(|e| e.layer).collect();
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
            .ok_or_else(|| RunError::Layer("no layer trained".into()));
    }
    Ok(RunOutcome::Finished(Box::new(write_run_summary(
        &run, count,
    )?)))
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
    let out = RunDir::new(&opts.out).layer(k, count);
    let checkpoints = out.checkpoints();
    // One layer lives in the run directory (a resume there needs its checkpoint); a layer of
    // several resumes only what it checkpointed and otherwise starts again.
    let resume = opts.resume && (count == 1 || checkpoints.latest_file().exists());
    if count > 1 && !resume {
        let root = out.root();
        if root.exists() && !checkpoints.root().exists() {
            std::fs::remove_dir_all(root).map_err(io_err(root))?;
        }
        create_empty(root)?;
        let path = out.config();
        std::fs::write(&path, layer.to_toml()?).map_err(io_err(&path))?;
    }
    let stack = frozen_stack(config, &opts.out, k, config.hold(k))?;
    let mut parts = build(&layer, &stack, actors)?;
    let mut metrics = MetricsLog::open(&out, resume)?;
    if !resume {
        metrics.config(&layer.to_toml()?)?;
    }
    if resume {
        let (epoch, snap) = checkpoint::load_latest(&checkpoints)?;
        parts.learner.restore(&snap)?;
        parts.actor.restore(&snap)?;
        metrics.truncate_after(epoch)?;
        tracing::info!(epoch, "resumed from checkpoint");
    }
    // Once, with the weights the run goes on from: in lockstep every publication asks the
    // actors for a share.
    parts.learner.publish(parts.actor.as_mut())?;

    let total = layer.train.epochs;
    let progress = Progress {
        layer: k,
        layers: count,
        epochs: total,
    };
    let log_q = |rows: &[EpochMetrics]| rows.iter().map(|r| r.log_q).collect::<Vec<_>>();
    let mut done =
        parts.learner.epoch() >= total || patience_exhausted(&log_q(metrics.rows()), &layer.train);
    // An epoch is finished in order: its metrics row, then its checkpoint (taken when it
    // ended), so that a resumed run finds the row of every checkpointed epoch.
    let mut finish = |metrics: &mut MetricsLog,
                      m: EpochMetrics,
                      snapshot: Option<Snapshot>|
     -> Result<(), RunError> {
        metrics.append(&m)?;
        on_epoch(&m, progress);
        if let Some(snap) = snapshot {
            let _span = tracing::info_span!("checkpoint", epoch = m.epoch).entered();
            checkpoint::save(&out.checkpoints(), m.epoch, &snap, layer.checkpoint.keep)?;
        }
        Ok(())
    };
    let evaluator = &parts.evaluator;
    // Writes the epoch's coverage and evaluation time into `m`; the paths serve the figures.
    let evaluate = |policy: &Policy, m: &mut EpochMetrics| -> Result<Paths, RunError> {
        let _span = tracing::info_span!("eval", epoch = m.epoch).entered();
        let t = Instant::now();
        let paths = evaluator.skill_paths(policy)?;
        m.coverage = Some(evaluator.coverage(&paths));
        m.time_eval = t.elapsed().as_secs_f64();
        Ok(paths)
    };
    let mut final_paths = None;
    let stopped = std::thread::scope(|scope| -> Result<Option<usize>, RunError> {
        // The previous epoch, its evaluation running beside this epoch's training on a copy
        // of the policy it ended with (evaluation never changes training, nor the converse).
        let mut pending: Option<(Option<Snapshot>, ScopedJoinHandle<'_, _>)> = None;
        while !done {
            let trained = parts.learner.train_epoch(parts.actor.as_mut());
            // The previous epoch is finished even when this one failed: its row and
            // checkpoint are not lost to a NaN here.
            if let Some((snapshot, evaluation)) = pending.take() {
                let previous = evaluation.join().unwrap_or_else(|p| resume_unwind(p))?;
                finish(&mut metrics, previous, snapshot)?;
            }
            let mut m = trained?;
            let epoch = m.epoch;
            parts.learner.publish(parts.actor.as_mut())?;
            done = m.epoch >= total
                || patience_exhausted(
                    &[log_q(metrics.rows()), vec![m.log_q]].concat(),
                    &layer.train,
                );
            let stop_now =
                opts.stop_after.is_some_and(|n| m.epoch >= n) || opts.stop.load(Ordering::SeqCst);
            let snapshot = (m.epoch % layer.checkpoint.every == 0 || done || stop_now)
                .then(|| snapshot(&parts.learner, parts.actor.as_ref()))
                .transpose()?;
            if m.epoch % layer.eval.every != 0 && !done {
                finish(&mut metrics, m, snapshot)?;
            } else if done || stop_now {
                // Nothing left to overlap with: evaluate now.
                final_paths = Some(evaluate(parts.learner.policy(), &mut m)?);
                finish(&mut metrics, m, snapshot)?;
            } else {
                let policy = parts.learner.policy().detached()?;
                let evaluation = scope.spawn(move || evaluate(&policy, &mut m).map(|_| m));
                pending = Some((snapshot, evaluation));
            }
            if stop_now && !done {
                return Ok(Some(epoch));
            }
        }
        Ok(None)
    })?;
    if let Some(epoch) = stopped {
        return Ok(RunOutcome::Stopped { epoch });
    }

    // The final policy's evaluation rollouts serve the summary and the figures.
    let learned = match final_paths {
        Some(paths) => paths,
        None => parts.evaluator.skill_paths(parts.learner.policy())?,
    };
    let summary = summarise(&layer, k, &parts, metrics.rows(), &learned)?;
    summary.write(&out.summary())?;
    figures::write_all(
        &out,
        &layer,
        &parts.learner,
        &parts.evaluator,
        &learned,
        &parts.random_paths,
        metrics.rows(),
    )?;
    metrics.figures(&out.figures())?;
    freeze(&layer, k, config.hold(k), &opts.out, &parts, metrics.rows())?;
    Ok(RunOutcome::Finished(Box::new(summary)))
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
    hold: Option<usize>,
    run_dir: &Path,
    parts: &Parts,
    rows: &[EpochMetrics],
) -> Result<(), RunError> {
    let _span = tracing::info_span!("freeze", layer = k).entered();
    let policy = parts.learner.policy();
    let meta = FrozenMeta {
        layer: k,
        obs_dim: layer.env.obs_dim(),
        skill_dim: layer.skills.prior().input_dim(),
        action_dim: policy.action_dim(),
        skill_length: layer.skills.length,
        hold,
        state_norm: layer.skills.state_norm,
        unit_skills: matches!(layer.skills.prior(), SkillPrior::Sphere { .. }),
        hidden: layer.sac.hidden.clone(),
        log_std: layer.sac.log_std(),
        policy_version: rows.last().map_or(0, |r| r.policy_version),
    };
    let entry =
        FrozenLayer::new(meta, &policy.weights()?)?.freeze_into(&RunDir::new(run_dir).frozen())?;
    tracing::info!(
        layer = k,
        checksum = format!("{:016x}", entry.checksum),
        bytes = entry.bytes,
        "frozen"
    );
    Ok(())
}

/// The run's `summary.json`: its top layer's numbers and one entry per layer.
pub fn write_run_summary(run: &RunDir, count: usize) -> Result<Summary, RunError> {
    let layers = (1..=count)
        .map(|k| Summary::read(&run.layer(k, count).summary()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut top = layers
        .last()
        .cloned()
        .ok_or_else(|| RunError::Layer("the run has no layers".into()))?;
    top.layers = layers.iter().map(LayerSummary::from).collect();
    top.write(&run.summary())?;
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
    let sampled = parts
        .evaluator
        .sampled_skill_paths(parts.learner.policy())?;
    let mut also = Vec::new();
    for (part, selector) in config.also_selectors()? {
        also.push(
            parts
                .evaluator
                .for_part(selector)
                .part_coverage(part, parts.learner.policy())?,
        );
    }
    let (grid, discrete) = match prior {
        SkillPrior::Continuous { .. } | SkillPrior::Sphere { .. } => {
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
        mean_final_distance: Some(mean_final_distance(paths)),
        random_mean_final_distance: Some(mean_final_distance(&parts.random_paths)),
        sampled_coverage: Some(parts.evaluator.coverage(&sampled)),
        sampled_mean_final_distance: Some(mean_final_distance(&sampled)),
        final_spread: Some(final_position_spread(paths).0),
        random_final_spread: Some(final_position_spread(&parts.random_paths).0),
        also,
        skills_final_min_distance: discrete,
        layers: Vec::new(),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Evaluations run beside the next epoch's training, on a copy of the policy: every
    /// row's coverage is that of the policy its epoch ended with (its checkpoint), not of
    /// one trained further.
    #[test]
    fn every_epochs_coverage_is_that_of_the_policy_it_ended_with() {
        let tmp = tempfile::tempdir().unwrap();
        let sets = [
            "train.epochs=4",
            "checkpoint.every=1",
            "checkpoint.keep=4",
            "collect.steps_per_epoch=200",
            "sac.steps=32",
            "discriminator.steps=8",
        ];
        let config = Config::from_toml("", &sets.map(String::from)).unwrap();
        let opts = RunOptions::new(tmp.path().join("run"));
        train(Some(config.clone()), &opts, &mut |_, _| {}).unwrap();

        let out = RunDir::new(&opts.out).layer(1, 1);
        let rows = MetricsLog::open(&out, true).unwrap().rows().to_vec();
        let stack = frozen_stack(&config, &opts.out, 1, None).unwrap();
        let evaluator = Evaluator::new(&config, stack.clone()).unwrap();
        let mut learner = Learner::new(
            &config,
            config.env.obs_dim(),
            stack.action_dim(config.env.action_dim()),
            1,
        )
        .unwrap();
        let mut coverages = Vec::new();
        for row in rows.iter().filter(|r| r.epoch >= 1) {
            let snap = Snapshot::read(&out.checkpoints().epoch(row.epoch)).unwrap();
            learner.restore(&snap).unwrap();
            let paths = evaluator.skill_paths(learner.policy()).unwrap();
            assert_eq!(
                row.coverage,
                Some(evaluator.coverage(&paths)),
                "epoch {}",
                row.epoch
            );
            coverages.extend(row.coverage);
        }
        assert_eq!(coverages.len(), 4, "{rows:?}");
        coverages.dedup();
        assert!(
            coverages.len() > 1,
            "the epochs' coverages differ, so a later policy's would be caught"
        );
    }

    /// Two nav layers (T = 10, then 4) of one short epoch each, collecting
    /// `steps_per_epoch` base steps: the config text and its `--set`s.
    pub(crate) fn two_short_layers(steps_per_epoch: usize) -> (&'static str, Vec<String>) {
        let layers = "[[layers]]\nskill_length = 10\nepisode_length = 10\nepochs = 1\n\
                      [[layers]]\nskill_length = 4\nepisode_length = 4\nepochs = 1\n";
        let sets = [
            format!("collect.steps_per_epoch={steps_per_epoch}"),
            "sac.steps=8".into(),
            "discriminator.steps=4".into(),
        ];
        (layers, sets.to_vec())
    }

    /// Layer 2 holding layer 1's 10-step skills 5 steps (`hold = 5`): an epoch of 200 base
    /// steps is 40 of its decisions, counted as 200 base steps; its frozen blob says it holds
    /// 5, and a config whose layer 2 does not hold refuses to run it.
    #[test]
    fn a_layer_that_holds_counts_its_base_steps_and_freezes_its_hold() {
        let tmp = tempfile::tempdir().unwrap();
        let (layers, sets) = two_short_layers(200);
        let config = Config::from_toml(&format!("{layers}hold = 5\n"), &sets).unwrap();
        let opts = RunOptions::new(tmp.path().join("run"));
        train(Some(config.clone()), &opts, &mut |_, _| {}).unwrap();
        let run = RunDir::new(&opts.out);
        let rows = MetricsLog::open(&run.layer(2, 2), true)
            .unwrap()
            .rows()
            .to_vec();
        assert_eq!(rows.last().map(|r| r.env_steps), Some(200), "{rows:?}");
        assert_eq!(config.layer(2).collect.steps_per_epoch, 40);
        let frozen = load_frozen(&run.frozen(), 2).unwrap();
        assert_eq!((frozen[0].meta.hold, frozen[1].meta.hold), (None, Some(5)));
        let (_, stack) = frozen_layer(&config, &opts.out, 2).unwrap();
        assert_eq!(stack.base_steps_per_decision(), 5);
        let unheld = Config::from_toml(layers, &sets).unwrap();
        let e = frozen_layer(&unheld, &opts.out, 2).unwrap_err().to_string();
        assert!(e.contains("layer 2") && e.contains("hold 5"), "{e}");
    }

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
