//! `strata-actor`: one rollout process of a distributed run. It steps `--envs`
//! environments with batched policy inference, sends transition batches to the learner
//! (over shared memory when it reaches the learner's, over a gRPC stream otherwise), and
//! applies the newest policy weights between batches.

use anyhow::{Context, Result, bail};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;
use strata_actor::worker::{self, Ended};
use strata_actor::{
    Collector, FrozenLayer, FrozenStack, RolloutConfig, acting_policy, load_frozen,
};
use strata_cli::process::{self, ENVIRONMENT, EXIT_CODES};
use strata_core::{Config, Rng, RunDir};
use strata_proto::member::LearnerEndpoint;
use strata_proto::v1;
use strata_proto::weights::{WeightsRequest, fetch_blocking};
use strata_transport::shm::{self, ShmConfig, TransitionPublisher, WeightsSubscriber};
use strata_transport::{TransitionSink, WeightsSource, grpc};

#[derive(Parser)]
#[command(
    name = "strata-actor",
    version,
    about = "A rollout process of a distributed strata run",
    after_help = format!("{ENVIRONMENT}\n\n{EXIT_CODES}")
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
    /// Seconds to wait for a learner (absent or behind) before exiting; in lockstep also the
    /// longest wait for the next epoch's policy, so longer than an epoch of training.
    #[arg(long, default_value_t = 30)]
    learner_timeout: u64,
    /// The coordinator that launched this actor: it assigns config and streams; heartbeats
    /// go there.
    #[arg(
        long,
        requires = "run_id",
        conflicts_with_all = ["config", "set", "run", "layer", "max_actors"]
    )]
    coordinator: Option<String>,
    /// The coordinator's id of the run.
    #[arg(long, requires = "coordinator")]
    run_id: Option<i64>,
    /// Standalone: the run directory whose `frozen/` holds the layers below --layer.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "coordinator")]
    frozen: Option<PathBuf>,
    /// How batches and weights travel: shared memory with a learner in this process's
    /// shared-memory domain, gRPC otherwise (auto); or always one of them.
    #[arg(long, value_enum, default_value_t = Transport::Auto)]
    transport: Transport,
    /// Standalone, over gRPC: the learner's transitions address (`strata-learner` prints it).
    #[arg(long, conflicts_with = "coordinator")]
    learner_url: Option<String>,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Transport {
    Auto,
    Shm,
    Grpc,
}

/// What the actor acts for: the run's config, its streams and the layer.
struct Layer {
    config: Config,
    run: u64,
    layer: u32,
    max_actors: usize,
    seed_stream: u64,
}

fn main() -> ExitCode {
    process::init();
    process::exit(actor(Args::parse()))
}

fn actor(args: Args) -> Result<process::Ended> {
    let stop = process::stop_on_signal()?;
    let member = match (&args.coordinator, args.run_id) {
        (Some(url), Some(id)) => Some(process::join(url, id, v1::Role::Actor, args.actor, &stop)?),
        _ => None,
    };
    let Layer {
        config,
        run,
        layer,
        max_actors,
        seed_stream,
    } = match &member {
        Some(m) => {
            let a = &m.assignment;
            Layer {
                config: Config::from_toml(&a.config_toml, &[])
                    .context("the coordinator's config")?,
                run: a.stream_id,
                layer: a.layer,
                max_actors: a.max_actors as usize,
                seed_stream: a.seed_stream,
            }
        }
        None => {
            let path = args.config.as_ref().context("--config is required")?;
            Layer {
                config: Config::load(path, &args.set)
                    .with_context(|| format!("loading {}", path.display()))?,
                run: args.run.context("--run is required")?,
                layer: args.layer,
                max_actors: args.max_actors,
                seed_stream: Rng::actor_stream(args.actor, 0, args.max_actors as u64),
            }
        }
    };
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
            .map(|f| download_frozen(args.coordinator.as_deref().unwrap_or_default(), m, f))
            .collect::<Result<Vec<_>>>()?,
        (None, Some(dir)) => load_frozen(&RunDir::new(dir).frozen(), below)?,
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
    let stack = Arc::new(
        FrozenStack::new(
            frozen,
            config.hierarchy.lower_actions,
            config.env.obs_dim(),
            config.env.action_dim(),
        )?
        .holding(config.hold(layer as usize)),
    );
    let config = config.layer(layer as usize);
    // As many environments as divide the layer's batch, up to --envs.
    let batch = config.collect.actor_batch;
    let envs = (1..=args.envs.min(batch))
        .rev()
        .find(|n| batch.is_multiple_of(*n))
        .context("--envs must be at least 1")?;
    let pace = match (
        config.collect.lockstep_actors,
        config.collect.lockstep_share(args.actor as usize),
    ) {
        (0, _) => worker::Pace::Free,
        (_, Some(share)) => worker::Pace::Lockstep { share },
        (n, None) => bail!(
            "actor {}: collect.lockstep_actors = {n} takes actors 0 to {}",
            args.actor,
            n - 1
        ),
    };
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
    let policy = acting_policy(&config, dims.0, dims.2)?;
    // A restarted actor is a new stream for the learner, whatever its id.
    let incarnation = (std::process::id() as u64) << 32
        ^ std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos() as u64)
            .unwrap_or(0);
    let grpc_url = match args.transport {
        Transport::Shm => None,
        _ => match (&member, &args.learner_url) {
            (Some(m), _) => {
                let Some(learner) = learner_endpoint(m, timeout, &stop)? else {
                    return Ok(process::Ended::Stopped);
                };
                let here = shm::domain().context("this process's shared-memory domain")?;
                (args.transport == Transport::Grpc || learner.shm_domain != here)
                    .then_some(learner.url)
            }
            (None, Some(url)) => Some(url.clone()),
            // Standalone, the learner is on this host unless its URL is given.
            (None, None) if args.transport == Transport::Auto => None,
            (None, None) => bail!("--transport grpc without a coordinator needs --learner-url"),
        },
    };
    let (mut weights, mut out): (Box<dyn WeightsSource>, Box<dyn TransitionSink>) = match &grpc_url
    {
        Some(url) => {
            let (sink, weights) =
                grpc::connect(url, &shm, args.actor, incarnation, dims, stop.clone())?;
            (Box::new(weights), Box::new(sink))
        }
        None => (
            Box::new(WeightsSubscriber::new(&shm)?),
            Box::new(TransitionPublisher::new(
                &shm,
                args.actor,
                incarnation,
                dims,
                stop.clone(),
            )?),
        ),
    };
    let transport = if grpc_url.is_some() { "grpc" } else { "shm" };
    eprintln!(
        "actor {}: {transport}{}",
        args.actor,
        grpc_url
            .as_deref()
            .map(|u| format!(" to {u}"))
            .unwrap_or_default()
    );
    if let Some(m) = &member {
        m.heartbeats
            .describe(|who| who.transport = transport.into());
    }
    let mut last_told = std::time::Instant::now();
    let report = worker::run(
        &mut collector,
        &policy,
        weights.as_mut(),
        out.as_mut(),
        batch,
        pace,
        timeout,
        &stop,
        &mut |produced| {
            // The coordinator hears it with the next heartbeat (about once a second).
            if let Some(m) = &member
                && last_told.elapsed() >= Duration::from_secs(1)
            {
                m.heartbeats.describe(|who| who.batches_sent = produced);
                last_told = std::time::Instant::now();
            }
        },
    )
    .with_context(|| format!("actor {} of run {run} layer {layer}", args.actor))?;
    let batches = format!("{} batches ({} lost)", report.sent, report.lost);
    match report.ended {
        Ended::LearnerGone => {
            eprintln!(
                "actor {}: no learner for {timeout:?}; exiting after {batches}",
                args.actor
            );
            Ok(process::Ended::Finished)
        }
        Ended::Stopped => {
            eprintln!("actor {}: stopped after {batches}", args.actor);
            Ok(process::Ended::Stopped)
        }
    }
}

/// The learner's endpoint as the coordinator names it, once the learner has said it; None
/// when the actor is asked to stop first.
fn learner_endpoint(
    member: &process::Member,
    timeout: Duration,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Option<LearnerEndpoint>> {
    let start = std::time::Instant::now();
    loop {
        if let Some(e) = member.heartbeats.learner() {
            return Ok(Some(e));
        }
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            return Ok(None);
        }
        if start.elapsed() > timeout {
            bail!("the coordinator named no learner within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A frozen layer from the coordinator, refused unless its bytes carry the registered checksum.
fn download_frozen(
    url: &str,
    member: &process::Member,
    f: &v1::FrozenLayer,
) -> Result<FrozenLayer> {
    let _span = tracing::info_span!("download_frozen", layer = f.layer).entered();
    let request = WeightsRequest::Member(member.weights_request(f.layer, true));
    let blob = fetch_blocking(url, &request, 3)
        .with_context(|| format!("downloading frozen layer {}", f.layer))?;
    Ok(FrozenLayer::from_blob(
        f.layer as usize,
        &blob.bytes,
        f.checksum,
    )?)
}
