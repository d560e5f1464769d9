//! `strata bench`: the median wall time of a default nav2d epoch and its phases;
//! `strata bench transport`: transitions per second through shared memory and, for
//! comparison, over gRPC; `strata bench cluster`: a run with learner and actor processes;
//! `strata bench env`: MuJoCo environment steps per second of one actor. All print JSON.

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use clap::builder::PossibleValue;
use std::path::PathBuf;
use std::sync::LazyLock;
use std::sync::{Arc, Barrier};
use std::time::Instant;
use strata_actor::env::mujoco::{PhysicsTimer, substeps};
use strata_actor::{Collector, RolloutConfig, acting_policy};
use strata_core::{Config, EnvKind, EpochMetrics, Rng, RunDir};
use strata_learner::run::{RunOptions, RunOutcome, frozen_layer};
use strata_learner::train;
use strata_transport::grpc::{self, GrpcInbox};
use strata_transport::intake::Intake;
use strata_transport::shm::{self, ShmConfig, TransitionPublisher};
use strata_transport::{TransitionBatch, TransitionSink, TransitionSource};

/// A MuJoCo environment kind, as `--envs` names it.
#[derive(Clone, Copy)]
struct MujocoEnv(EnvKind);

static MUJOCO_ENVS: LazyLock<Vec<MujocoEnv>> = LazyLock::new(|| {
    EnvKind::ALL
        .into_iter()
        .filter(|k| k.is_mujoco())
        .map(MujocoEnv)
        .collect()
});

impl ValueEnum for MujocoEnv {
    fn value_variants<'a>() -> &'a [Self] {
        &MUJOCO_ENVS
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.0.as_str()))
    }
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    #[command(subcommand)]
    target: Option<Target>,
    #[command(flatten)]
    epoch: EpochArgs,
}

#[derive(clap::Subcommand)]
enum Target {
    /// Transitions per second from several publishers to one learner, over iceoryx2 and gRPC.
    Transport(TransportArgs),
    /// End to end: env steps/s and SAC updates/s of a nav2d run with learner and actor processes.
    Cluster(ClusterArgs),
    /// Environment steps per second of one actor (batched policy inference included) beside
    /// the raw MuJoCo physics rate of the same model.
    Env(EnvArgs),
}

#[derive(clap::Args)]
pub struct EnvArgs {
    /// Environment kinds to measure.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "fetch_push,hand_reach,ant"
    )]
    envs: Vec<MujocoEnv>,
    /// Environments per actor, one measurement each.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    num_envs: Vec<usize>,
    /// Seconds per measurement (at least).
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Threads stepping the environments (`collect.env_threads`).
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

#[derive(clap::Args)]
pub struct ClusterArgs {
    /// Actor counts to measure, one run each.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    actors: Vec<usize>,
    /// Epochs per run.
    #[arg(long, default_value_t = 10)]
    epochs: usize,
    /// Config to run (default: the built-in defaults, as configs/nav2d.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

#[derive(clap::Args, Clone)]
pub struct TransportArgs {
    /// Transitions per batch.
    #[arg(long, default_value_t = 1024)]
    batch: usize,
    #[arg(long, default_value_t = 32)]
    obs_dim: usize,
    #[arg(long, default_value_t = 4)]
    skill_dim: usize,
    #[arg(long, default_value_t = 8)]
    action_dim: usize,
    /// Publisher counts to measure, one measurement each.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    publishers: Vec<usize>,
    /// Batches per measurement (split over the publishers).
    #[arg(long, default_value_t = 2000)]
    batches: usize,
    /// Batches per gRPC measurement (it is slower; split over the publishers).
    #[arg(long, default_value_t = 400)]
    grpc_batches: usize,
    /// Run one end only, for a measurement between processes or containers: `learner`
    /// takes `--publishers` (one count) publishers' batches over `--carrier` and prints the
    /// rate; `publishers` sends them (slots from `--first-actor`).
    #[arg(long, value_enum, default_value_t = End::Both)]
    end: End,
    #[arg(long, value_enum, default_value_t = CarrierArg::Shm)]
    carrier: CarrierArg,
    /// The shared-memory streams' run id (both ends must agree).
    #[arg(long, default_value_t = 1)]
    run: u64,
    /// The learner end's gRPC address.
    #[arg(long, default_value = "0.0.0.0:50060")]
    listen: std::net::SocketAddr,
    /// The publishers' learner, over gRPC.
    #[arg(long, default_value = "http://127.0.0.1:50060")]
    learner_url: String,
    /// The publishers' first actor slot.
    #[arg(long, default_value_t = 0)]
    first_actor: u32,
    /// The actor slots the learner end admits (every publisher of every publishers end).
    #[arg(long, default_value_t = 4)]
    slots: usize,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum End {
    Both,
    Learner,
    Publishers,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum CarrierArg {
    Shm,
    Grpc,
}

#[derive(clap::Args)]
pub struct EpochArgs {
    /// Config to time (default: the built-in nav2d defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Epochs to time (the first is counted too: there is no warm-up state to hide).
    #[arg(long, default_value_t = 20)]
    epochs: usize,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        0.0
    } else if v.len() % 2 == 1 {
        v[v.len() / 2]
    } else {
        0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    match args.target {
        Some(Target::Transport(t)) => transport(t),
        Some(Target::Cluster(c)) => cluster(c),
        Some(Target::Env(e)) => env_rates(e),
        None => epoch(args.epoch),
    }
}

fn epoch(args: EpochArgs) -> Result<()> {
    let mut set = args.set.clone();
    set.push(format!("train.epochs={}", args.epochs));
    // Coverage evaluation is not part of an epoch of the algorithm; time it apart.
    set.push(format!("eval.every={}", args.epochs));
    let config = match &args.config {
        Some(p) => Config::load(p, &set)?,
        None => Config::from_toml("", &set)?,
    };
    let learner_threads = config.learner_threads;
    let dir = std::env::temp_dir().join(format!("strata-bench-{}", std::process::id()));
    let opts = RunOptions::new(dir.clone());
    let mut rows = Vec::new();
    let outcome =
        train(Some(config), &opts, &mut |m, _| rows.push(m.clone())).context("benchmark run");
    let _ = std::fs::remove_dir_all(&dir);
    let RunOutcome::Finished(_) = outcome? else {
        anyhow::bail!("benchmark run stopped early")
    };
    let col = |f: fn(&EpochMetrics) -> f64| median(rows.iter().map(f).collect());
    let report = serde_json::json!({
        "benchmark": "nav2d_epoch",
        "config": args.config.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "built-in defaults".into()),
        "epochs": rows.len(),
        "learner_threads": learner_threads,
        "median_epoch_s": col(|m| m.time_epoch),
        "median_collect_s": col(|m| m.time_collect),
        "median_discriminator_s": col(|m| m.time_disc),
        "median_reward_s": col(|m| m.time_reward),
        "median_sac_s": col(|m| m.time_sac),
        "eval_s_once": rows.last().map(|m| m.time_eval).unwrap_or(0.0),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// A batch with valid done flags and steps_left, as an actor would send (the discriminator
/// seeing the whole observation, as without a filter).
fn synthetic_batch(args: &TransportArgs) -> TransitionBatch {
    let mut b = TransitionBatch::new(args.obs_dim, args.skill_dim, args.action_dim, args.obs_dim);
    for i in 0..args.batch {
        let v = i as f32 * 1e-3;
        let (obs, next) = (vec![v; args.obs_dim], vec![v + 1e-3; args.obs_dim]);
        b.push(
            &obs,
            &vec![0.5; args.skill_dim],
            &vec![-0.5; args.action_dim],
            &next,
            [&obs, &next],
            20 - i % 20,
        );
    }
    b
}

fn transport(args: TransportArgs) -> Result<()> {
    if args.publishers.contains(&0) {
        bail!("--publishers: counts must be at least 1");
    }
    let carrier = match args.carrier {
        CarrierArg::Shm => Carrier::Shm,
        CarrierArg::Grpc => Carrier::Grpc,
    };
    let batches = match carrier {
        Carrier::Shm => args.batches,
        Carrier::Grpc => args.grpc_batches,
    };
    let publishers = args.publishers[0];
    let per_publisher = (batches / publishers).max(1);
    let config = ShmConfig {
        max_actors: args.slots,
        max_batch: args.batch,
        receive_timeout: std::time::Duration::from_secs(300),
        send_timeout: std::time::Duration::from_secs(60),
        ..ShmConfig::new(args.run, 0)
    };
    match args.end {
        End::Both => {}
        End::Learner => {
            let (mut learner, _) = learner_end(&args, carrier, &config, Some(args.listen))?;
            let expected = per_publisher * publishers;
            let seconds = receive(&mut learner, expected, args.batch)?;
            let s = learner.stats();
            // The first batch starts the clock: it is left out.
            let result = rate(
                publishers,
                s.batches - 1,
                s.transitions - args.batch as u64,
                seconds,
                &args,
            );
            println!(
                "{}",
                serde_json::json!({"benchmark": "transport", "end": "learner", "result": result})
            );
            return Ok(());
        }
        End::Publishers => {
            let threads = publisher_threads(
                &args,
                carrier,
                &config,
                &args.learner_url,
                publishers,
                per_publisher,
                None,
            );
            for t in threads {
                t.join()
                    .map_err(|_| anyhow::anyhow!("publisher thread panicked"))?
                    .context("a publisher")?;
            }
            return Ok(());
        }
    }
    let report = serde_json::json!({
        "benchmark": "transport",
        "batch": args.batch,
        "dims": {"obs": args.obs_dim, "skill": args.skill_dim, "action": args.action_dim},
        "iceoryx2": {
            "note": "publishers are threads with their own iceoryx2 nodes; the learner validates and decodes every batch into a TransitionBatch",
            "results": shm_rates(&args)?,
        },
        "grpc": {
            "note": "publishers are threads with their own gRPC stream over loopback (credit-based backpressure, as the actors stream); the learner validates and decodes every batch into a TransitionBatch",
            "results": grpc_rates(&args)?,
        },
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn rate(
    publishers: usize,
    batches: u64,
    transitions: u64,
    seconds: f64,
    args: &TransportArgs,
) -> serde_json::Value {
    let row_bytes = 4 * (3 * args.obs_dim + args.skill_dim + args.action_dim + 2);
    serde_json::json!({
        "publishers": publishers,
        "batches": batches,
        "seconds": seconds,
        "transitions_per_s": transitions as f64 / seconds,
        "gb_per_s": (transitions * row_bytes as u64) as f64 / seconds / 1e9,
    })
}

/// What carries the batches of a transport measurement.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Carrier {
    Shm,
    Grpc,
}

fn shm_rates(args: &TransportArgs) -> Result<Vec<serde_json::Value>> {
    rates(args, Carrier::Shm, args.batches)
}

fn grpc_rates(args: &TransportArgs) -> Result<Vec<serde_json::Value>> {
    rates(args, Carrier::Grpc, args.grpc_batches)
}

/// The learner's end of a measurement: an intake over shared memory, or over gRPC streams
/// served on `listen` (loopback, any port, when None); with the gRPC URL.
fn learner_end(
    args: &TransportArgs,
    carrier: Carrier,
    config: &ShmConfig,
    listen: Option<std::net::SocketAddr>,
) -> Result<(Intake, String)> {
    let dims = dims(args);
    Ok(match carrier {
        Carrier::Shm => (shm::subscriber(config, dims)?, String::new()),
        Carrier::Grpc => {
            let listen = listen.unwrap_or(std::net::SocketAddr::from(([127, 0, 0, 1], 0)));
            let inbox = GrpcInbox::serve(config, listen, None)?;
            let url = format!("http://{}", inbox.local_addr());
            let intake = Intake::new(
                config.expected(dims),
                config.max_actors,
                args.batch,
                config.receive_timeout,
                vec![Box::new(inbox)],
            );
            (intake, url)
        }
    })
}

fn dims(args: &TransportArgs) -> (usize, usize, usize, usize) {
    (args.obs_dim, args.skill_dim, args.action_dim, args.obs_dim)
}

type Publisher = std::thread::JoinHandle<Result<()>>;

/// `publishers` threads, each an actor sink in its own slot from `--first-actor`, sending
/// `per_publisher` batches once `ready` lets them go.
fn publisher_threads(
    args: &TransportArgs,
    carrier: Carrier,
    config: &ShmConfig,
    url: &str,
    publishers: usize,
    per_publisher: usize,
    ready: Option<Arc<Barrier>>,
) -> Vec<Publisher> {
    let dims = dims(args);
    (0..publishers)
        .map(|k| {
            let (config, ready, batch) = (config.clone(), ready.clone(), synthetic_batch(args));
            let (url, actor) = (url.to_string(), args.first_actor + k as u32);
            std::thread::spawn(move || -> Result<()> {
                let incarnation = std::process::id() as u64;
                let mut sink: Box<dyn TransitionSink> = match carrier {
                    Carrier::Shm => Box::new(TransitionPublisher::new(
                        &config,
                        actor,
                        incarnation,
                        dims,
                        Default::default(),
                    )?),
                    Carrier::Grpc => Box::new(
                        grpc::connect(&url, &config, actor, incarnation, dims, Default::default())?
                            .0,
                    ),
                };
                if let Some(ready) = ready {
                    ready.wait();
                }
                for _ in 0..per_publisher {
                    sink.send(&batch)?;
                }
                Ok(())
            })
        })
        .collect()
}

/// Take `batches` batches; the seconds from the first one's arrival to the last one's.
fn receive(learner: &mut Intake, batches: usize, batch: usize) -> Result<f64> {
    learner.next_transitions(batch).context("the learner")?;
    let start = Instant::now();
    for _ in 1..batches {
        learner.next_transitions(batch).context("the learner")?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let stats = learner.stats();
    if stats.gaps + stats.rejected + stats.duplicates > 0 {
        bail!("transport lost or refused batches: {stats:?}");
    }
    Ok(seconds)
}

/// Transitions per second from each count of publishers to one learner in this process, as
/// the run processes do it: actors' sinks, the learner's intake (validation, sequence checks,
/// decode).
fn rates(args: &TransportArgs, carrier: Carrier, batches: usize) -> Result<Vec<serde_json::Value>> {
    let mut results = Vec::new();
    for &publishers in &args.publishers {
        let id = publishers as u64 | if carrier == Carrier::Grpc { 0x80 } else { 0 };
        let config = ShmConfig {
            max_actors: publishers,
            max_batch: args.batch,
            ..ShmConfig::new((std::process::id() as u64) << 8 | id, 0)
        };
        let (mut learner, url) = learner_end(args, carrier, &config, None)?;
        let per_publisher = (batches / publishers).max(1);
        let ready = Arc::new(Barrier::new(publishers + 1));
        let one = TransportArgs {
            first_actor: 0,
            ..args.clone()
        };
        let threads = publisher_threads(
            &one,
            carrier,
            &config,
            &url,
            publishers,
            per_publisher,
            Some(ready.clone()),
        );
        ready.wait();
        let received = receive(&mut learner, per_publisher * publishers, args.batch);
        // A publisher's error explains a learner that waited in vain: report it first.
        for t in threads {
            t.join()
                .map_err(|_| anyhow::anyhow!("publisher thread panicked"))?
                .context("a publisher")?;
        }
        let seconds = received?;
        let stats = learner.stats();
        results.push(rate(
            publishers,
            stats.batches - 1,
            stats.transitions - args.batch as u64,
            seconds,
            args,
        ));
    }
    Ok(results)
}

/// Kills the process when dropped, so a failed measurement leaves nothing running.
struct Process(std::process::Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn cluster(args: ClusterArgs) -> Result<()> {
    let mut set = args.set.clone();
    set.extend([
        format!("train.epochs={}", args.epochs),
        format!("eval.every={}", args.epochs),
    ]);
    let mut config = match &args.config {
        Some(p) => Config::load(p, &set)?,
        None => Config::from_toml("", &set)?,
    };
    for layer in config.layers.iter_mut().flatten() {
        layer.epochs = Some(args.epochs);
    }
    let layers = config.num_layers();
    let bins = strata_coordinator::server::Binaries::beside_current_exe()?;
    let tmp = std::env::temp_dir().join(format!("strata-bench-cluster-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let config_path = tmp.join("cluster.toml");
    std::fs::write(&config_path, config.to_toml()?)?;
    let mut results = Vec::new();
    for &actors in &args.actors {
        let out = tmp.join(format!("run-{actors}"));
        // Layer after layer, as the coordinator schedules them: each on the layers frozen below.
        for k in 1..=layers {
            let run = ((std::process::id() as u64) << 8 | actors as u64).to_string();
            let layer = k.to_string();
            let common = |extra: &[&str]| -> Vec<String> {
                [
                    "--config",
                    &config_path.display().to_string(),
                    "--run",
                    &run,
                    "--layer",
                    &layer,
                ]
                .iter()
                .chain(extra)
                .map(|s| s.to_string())
                .collect()
            };
            let quiet = || std::process::Stdio::null();
            let out_arg = out.display().to_string();
            let mut learner = Process(
                std::process::Command::new(&bins.learner)
                    .args(common(&["--out", &out_arg]))
                    .stdout(quiet())
                    .stderr(quiet())
                    .spawn()
                    .with_context(|| format!("starting {}", bins.learner.display()))?,
            );
            // Actors of an upper layer read the frozen layers the learners below wrote.
            let frozen: &[&str] = if k > 1 { &["--frozen", &out_arg] } else { &[] };
            let _actors: Vec<Process> = (0..actors)
                .map(|a| {
                    std::process::Command::new(&bins.actor)
                        .args(common(&[&["--actor", &a.to_string()], frozen].concat()))
                        .stdout(quiet())
                        .stderr(quiet())
                        .spawn()
                        .map(Process)
                })
                .collect::<Result<_, _>>()
                .with_context(|| format!("starting {}", bins.actor.display()))?;
            let status = learner.0.wait()?;
            if !status.success() {
                bail!("the learner of layer {k} with {actors} actors {status}");
            }
            let text = std::fs::read_to_string(RunDir::new(&out).layer(k, layers).metrics())?;
            let mut lines = text.lines();
            let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
            let rows: Vec<Vec<f64>> = lines
                .map(|l| {
                    l.split(',')
                        .map(|v| v.parse().unwrap_or(f64::NAN))
                        .collect()
                })
                .collect();
            let column = |name: &str| -> Result<Vec<f64>> {
                let i = header
                    .iter()
                    .position(|h| *h == name)
                    .with_context(|| format!("metrics.csv has no {name}"))?;
                Ok(rows.iter().map(|r| r[i]).collect())
            };
            let epoch_s = median(column("time_epoch_s")?);
            let sac_per_epoch =
                column("sac_steps")?.last().copied().unwrap_or(0.0) / rows.len().max(1) as f64;
            let env_steps_per_epoch =
                column("env_steps")?.last().copied().unwrap_or(0.0) / rows.len().max(1) as f64;
            results.push(serde_json::json!({
                "actors": actors,
                "layer": k,
                "epochs": rows.len(),
                "median_epoch_s": epoch_s,
                "env_steps_per_epoch": env_steps_per_epoch,
                "env_steps_per_s": env_steps_per_epoch / epoch_s,
                "updates_per_s": sac_per_epoch / epoch_s,
                "median_policy_lag": median(column("policy_lag")?),
                "collect_only_env_steps_per_s": collect_rate(&config, k, &out)?,
            }));
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
    let report = serde_json::json!({
        "benchmark": "cluster",
        "config": args.config.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "built-in defaults".into()),
        "set": args.set,
        "note": "one strata-learner and N strata-actor processes (8 environments each) over iceoryx2, layer after layer; env_steps_per_s: base-environment steps per second of wall time from the learner's metrics.csv (the whole pipeline, learner included); collect_only_env_steps_per_s: one actor's 8 environments collecting through the frozen layers below, in this process, without a learner",
        "results": results,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// Base-environment steps per second that one actor with 8 environments collects for layer
/// `k` of the run in `run_dir`, all lower-layer inference included (policy: the layer's own,
/// frozen at the end of its training).
fn collect_rate(config: &Config, k: usize, run_dir: &std::path::Path) -> Result<f64> {
    let layer = config.layer(k);
    let (policy, stack) = frozen_layer(config, run_dir, k)?;
    let rollout = RolloutConfig::new(&layer)?;
    let per_decision = stack.base_steps_per_decision();
    let mut collector = Collector::new(
        &layer.env,
        8,
        stack,
        layer.skills.prior(),
        rollout,
        Rng::new(7),
    )?;
    let decisions = (20_000 / per_decision).max(8).next_multiple_of(8);
    let start = Instant::now();
    collector.collect(policy.policy(), decisions, 0)?;
    Ok((decisions * per_decision) as f64 / start.elapsed().as_secs_f64())
}

/// Per environment and actor size: the env steps/s of one [`Collector`] (one
/// batched forward of a (256, 256) policy per step, d = 2 skills held 50 steps, episodes of
/// 50) and the physics steps/s that makes over the raw rate. The raw rate is `mj_step` calls
/// per second of time spent inside `mj_step` during the one-environment run: the same model,
/// policy and states, nothing else counted; it is one thread's, so with `--threads` > 1 the
/// fraction can pass 1.
fn env_rates(args: EnvArgs) -> Result<()> {
    let mut results = Vec::new();
    for &MujocoEnv(kind) in &args.envs {
        let mut config = Config {
            env: kind.default_config(),
            ..Config::default()
        };
        config.skills.length = 50;
        config.skills.episode_length = 50;
        config.sac.hidden = vec![256, 256];
        config.collect.env_threads = args.threads;
        config.validate()?;
        let substeps =
            substeps(&config.env).with_context(|| format!("{kind} is not a MuJoCo environment"))?;
        let rate = |n: usize| -> Result<f64> {
            let prior = config.skills.prior();
            let mut collector = Collector::new(
                &config.env,
                n,
                Default::default(),
                prior,
                RolloutConfig::new(&config)?,
                Rng::new(7),
            )?;
            let policy = acting_policy(&config, collector.obs_dim(), collector.action_dim())?;
            let start = Instant::now();
            let mut steps = 0;
            while start.elapsed().as_secs_f64() < args.seconds {
                steps += collector.collect(&policy, (n * 50).max(200), 0)?.len();
            }
            Ok(steps as f64 / start.elapsed().as_secs_f64())
        };
        let timer = PhysicsTimer::start();
        let one = rate(1)?;
        let raw = timer.steps_per_s();
        drop(timer);
        let mut sizes = serde_json::Map::new();
        for &n in &args.num_envs {
            let r = if n == 1 { one } else { rate(n)? };
            let fraction = r * substeps as f64 / raw;
            sizes.insert(
                n.to_string(),
                serde_json::json!({ "env_steps_per_s": r, "physics_fraction": fraction }),
            );
        }
        results.push(serde_json::json!({
            "env": kind.as_str(),
            "substeps": substeps,
            "raw_physics_steps_per_s": raw,
            "num_envs": sizes,
        }));
    }
    println!(
        "{}",
        serde_json::to_string_pretty(
            &serde_json::json!({ "benchmark": "env", "env_threads": args.threads, "results": results })
        )?
    );
    Ok(())
}
