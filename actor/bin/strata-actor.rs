//! `strata-actor`: one rollout process of a distributed run. It steps `--envs`
//! environments with batched policy inference, sends transition batches to the learner
//! over shared memory, and applies the newest policy weights between batches.

#[path = "../../cli/src/preamble.rs"]
mod preamble;

use anyhow::{Context, Result, bail};
use clap::Parser;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use strata_actor::hierarchy::{FrozenDir, FrozenLayer};
use strata_actor::transport::shm::{ShmConfig, ShmError, TransitionPublisher, WeightsSubscriber};
use strata_actor::{Collector, Config, FrozenStack, Policy, Rng, RolloutConfig};
use strata_proto::v1::{FetchWeightsRequest, FrozenLayer as FrozenLayerInfo};
use strata_proto::weights::fetch_blocking;

#[derive(Parser)]
#[command(
    name = "strata-actor",
    version,
    about = "A rollout process of a distributed strata run"
)]
struct Args {
    /// The run's TOML config (the same file the learner reads).
    #[arg(long, required_unless_present = "coordinator")]
    config: Option<PathBuf>,
    /// Override a config key (repeatable; use the learner's overrides).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Run id: names the shared-memory streams of the run.
    #[arg(long, required_unless_present = "coordinator")]
    run: Option<u64>,
    #[arg(long, default_value_t = 1)]
    layer: u32,
    /// This actor's id in the run: its random streams and its counters at the learner.
    #[arg(long)]
    actor: u32,
    /// Environments stepped together (at most; as many as divide the layer's actor batch).
    #[arg(long, default_value_t = 8)]
    envs: usize,
    /// Actor processes the streams admit (as the learner's --max-actors).
    #[arg(long, default_value_t = 16)]
    max_actors: usize,
    /// Seconds to wait for a learner (absent or behind) before exiting.
    #[arg(long, default_value_t = 30)]
    learner_timeout: u64,
    /// The coordinator that launched this actor: it assigns config and streams; heartbeats
    /// go there.
    #[arg(long, requires = "run_id", conflicts_with_all = ["config", "set", "run", "layer", "max_actors"])]
    coordinator: Option<String>,
    /// The coordinator's id of the run.
    #[arg(long, requires = "coordinator")]
    run_id: Option<i64>,
    /// Standalone: the run directory whose `frozen/` holds the layers below --layer.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "coordinator")]
    frozen: Option<PathBuf>,
}

fn main() -> Result<()> {
    preamble::init();
    let args = Args::parse();
    let stop = preamble::stop_on_signal()?;
    let member = match (&args.coordinator, args.run_id) {
        (Some(url), Some(id)) => Some(preamble::join(url, id, "actor", args.actor, &stop)?),
        _ => None,
    };
    let (config, run, layer, max_actors, seed_stream) = match &member {
        Some(m) => {
            let a = &m.assignment;
            (
                Config::from_toml(&a.config_toml, &[]).context("the coordinator's config")?,
                a.stream_id,
                a.layer,
                a.max_actors as usize,
                a.seed_stream,
            )
        }
        None => {
            let path = args.config.as_ref().context("--config is required")?;
            let config = Config::load(path, &args.set)
                .with_context(|| format!("loading {}", path.display()))?;
            (
                config,
                args.run.context("--run is required")?,
                args.layer,
                args.max_actors,
                Rng::actor_stream(args.actor, 0, args.max_actors as u64),
            )
        }
    };
    config.validate()?;
    if layer == 0 || layer as usize > config.num_layers() {
        bail!(
            "layer {layer} does not exist; the config has {} layers",
            config.num_layers()
        );
    }
    let below = layer as usize - 1;
    // The frozen layers this layer acts through, each checked against its registered checksum.
    let frozen = match (&member, &args.frozen) {
        (Some(m), _) => m
            .assignment
            .frozen
            .iter()
            .map(|f| {
                download_frozen(
                    args.coordinator.as_deref().unwrap_or_default(),
                    args.run_id.unwrap_or_default(),
                    f,
                )
            })
            .collect::<Result<Vec<_>>>()?,
        (None, Some(dir)) => FrozenDir::new(dir).load(below)?,
        (None, None) => Vec::new(),
    };
    if frozen.len() != below {
        bail!(
            "layer {layer} acts through {below} frozen layers; {} were given",
            frozen.len()
        );
    }
    if !frozen.is_empty() {
        let listed: Vec<String> = frozen
            .iter()
            .map(|f| {
                format!(
                    "{} (version {}, T = {})",
                    f.meta.layer, f.meta.policy_version, f.meta.skill_length
                )
            })
            .collect();
        eprintln!(
            "actor {}: layer {layer} acts through frozen layers {}, checksums verified",
            args.actor,
            listed.join(", ")
        );
    }
    let env = config.env.build()?;
    let stack = Arc::new(FrozenStack::new(
        frozen,
        config.hierarchy.lower_actions,
        env.obs_dim(),
        env.action_dim(),
    )?);
    let config = config.layer(layer as usize);
    // As many environments as divide the layer's batch, up to --envs.
    let batch = config.collect.actor_batch;
    let envs = (1..=args.envs.min(batch))
        .rev()
        .find(|n| batch.is_multiple_of(*n))
        .context("--envs must be at least 1")?;
    let timeout = Duration::from_secs(args.learner_timeout);
    // A send waits up to 5 s for a learner that is behind (backpressure), then drops the
    // batch: that bounds what a SIGKILLed learner costs. The actor exits only once no
    // learner has been there for --learner-timeout.
    let shm = ShmConfig {
        send_timeout: timeout.min(Duration::from_secs(5)),
        ..ShmConfig::for_run(&config, run, layer, max_actors)
    };
    let prior = config.skills.prior();
    let mut collector = Collector::new(
        &config.env,
        envs,
        stack,
        prior,
        RolloutConfig::new(&config)?,
        Rng::stream(config.seed, seed_stream),
    )?;
    let dims = (
        collector.obs_dim(),
        prior.input_dim(),
        collector.action_dim(),
        config.disc_selector()?.dim(),
    );
    let policy = Policy::new(
        dims.0 + dims.1,
        dims.2,
        &config.sac.hidden,
        (config.sac.log_std_min, config.sac.log_std_max),
        1.0,
        &mut Rng::new(0),
    )?;
    let mut weights = WeightsSubscriber::new(&shm)?;
    // A restarted actor is a new stream for the learner, whatever its id.
    let incarnation = (std::process::id() as u64) << 32
        ^ std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos() as u64)
            .unwrap_or(0);
    let mut out = TransitionPublisher::new(&shm, args.actor, incarnation, dims, stop.clone())?;

    // Act only with the learner's policy: wait for its first weights.
    let start = Instant::now();
    let mut version = loop {
        if let Some((v, w)) = weights.latest()? {
            policy.set_weights(&w)?;
            break v;
        }
        if stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        if start.elapsed() > timeout {
            bail!("no policy weights from a learner of run {run} layer {layer} within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let (mut sent, mut lost, mut learner_seen) = (0u64, 0u64, Instant::now());
    while !stop.load(Ordering::SeqCst) {
        if let Some((v, w)) = weights.latest()? {
            policy.set_weights(&w)?;
            version = v;
        }
        let batch = tracing::info_span!("collect")
            .in_scope(|| collector.collect(&policy, config.collect.actor_batch, version))?;
        match out.send(&batch) {
            Ok(()) => (sent, learner_seen) = (sent + 1, Instant::now()),
            Err(ShmError::Undelivered(_)) => (lost, learner_seen) = (lost + 1, Instant::now()),
            Err(ShmError::NoLearner(_)) if learner_seen.elapsed() < timeout => lost += 1,
            Err(ShmError::NoLearner(_)) => {
                eprintln!(
                    "actor {}: no learner for {timeout:?}; exiting after {sent} batches ({lost} lost)",
                    args.actor
                );
                return Ok(());
            }
            Err(ShmError::Aborted) => break,
            Err(e) => return Err(e.into()),
        }
    }
    eprintln!(
        "actor {}: stopped after {sent} batches ({lost} lost)",
        args.actor
    );
    Ok(())
}

/// A frozen layer from the coordinator, refused unless its bytes carry the registered checksum.
fn download_frozen(url: &str, run_id: i64, f: &FrozenLayerInfo) -> Result<FrozenLayer> {
    let _span = tracing::info_span!("download_frozen", layer = f.layer).entered();
    let blob = fetch_blocking(
        url,
        FetchWeightsRequest {
            run_id,
            layer: f.layer,
            frozen: true,
        },
        3,
    )
    .with_context(|| format!("downloading frozen layer {}", f.layer))?;
    Ok(FrozenLayer::from_blob(
        f.layer as usize,
        &blob.bytes,
        f.checksum,
    )?)
}
