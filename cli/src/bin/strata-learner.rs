//! `strata-learner`: the learner process of a distributed run. It trains on the transitions
//! actor processes send over shared memory and publishes its policy back to them, with the
//! same algorithm code as `strata train`; the run directory is the same too. Launched by a
//! coordinator (`--coordinator URL --run-id ID`) it gets config, streams and run directory
//! from it; started by hand it takes them as arguments.

use anyhow::{Context, Result};
use clap::Parser;
use std::net::{IpAddr, SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;
use strata_actor::FrozenStack;
use strata_cli::process::{self, ENVIRONMENT, EXIT_CODES};
use strata_core::{Config, ConfigError, EpochMetrics, LayerDir, RunDir, Summary};
use strata_learner::remote::{RemoteActors, Tally};
use strata_learner::run::{Actors, Progress, RunError, train_with};
use strata_learner::{RunOptions, RunOutcome};
use strata_proto::auth::Token;
use strata_proto::v1::{self, LearnerProgress};
use strata_transport::grpc::GrpcInbox;
use strata_transport::shm::{self, ShmConfig};

#[derive(Parser)]
#[command(
    name = "strata-learner",
    version,
    about = "The learner process of a distributed strata run",
    after_help = format!("{ENVIRONMENT}\n\n{EXIT_CODES}")
)]
struct Args {
    /// The run's TOML config (omit with --resume).
    #[arg(long, required_unless_present_any = ["resume", "coordinator"])]
    config: Option<PathBuf>,
    /// Override a config key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Run directory, as `strata train --out`.
    #[arg(long, required_unless_present = "coordinator")]
    out: Option<PathBuf>,
    /// Continue the run in --out from its latest checkpoint.
    #[arg(long, conflicts_with_all = ["config", "set"])]
    resume: bool,
    /// Run id: names the shared-memory streams this run's actors use.
    #[arg(long, required_unless_present = "coordinator")]
    run: Option<u64>,
    /// Hierarchy layer this learner trains.
    #[arg(long, default_value_t = 1)]
    layer: u32,
    /// Actor processes the streams admit, replacements included.
    #[arg(long, default_value_t = 16)]
    max_actors: usize,
    /// Seconds without a transition before the learner gives up.
    #[arg(long, default_value_t = 30)]
    receive_timeout: u64,
    /// The coordinator that launched this learner: it assigns the rest; heartbeats go there.
    #[arg(
        long,
        requires = "run_id",
        conflicts_with_all = ["config", "set", "out", "resume", "run", "layer", "max_actors"]
    )]
    coordinator: Option<String>,
    /// The coordinator's id of the run.
    #[arg(long, requires = "coordinator")]
    run_id: Option<i64>,
    /// Where to serve gRPC transition streams for actors that cannot reach this host's shared
    /// memory (port 0 picks one). Beyond loopback it needs a token ($STRATA_TOKEN).
    #[arg(long, default_value = "127.0.0.1:0")]
    transitions_listen: SocketAddr,
    /// The host name or address actors dial for those streams (default: the listen address,
    /// or this host's address when that is a wildcard).
    #[arg(long)]
    advertise: Option<String>,
    /// Serve those streams beyond loopback without a token (a private network).
    #[arg(long)]
    allow_no_token: bool,
}

fn main() -> ExitCode {
    process::init();
    process::exit(learner(Args::parse()))
}

fn learner(args: Args) -> Result<process::Ended> {
    // SIGTERM and Ctrl-C: finish the epoch, checkpoint, stop.
    let stop = process::stop_on_signal()?;
    let member = match (&args.coordinator, args.run_id) {
        (Some(url), Some(id)) => Some(process::join(url, id, v1::Role::Learner, 0, &stop)?),
        _ => None,
    };
    let (config, out, resume, run, layer, max_actors) = match &member {
        Some(m) => {
            let a = &m.assignment;
            let config = if a.resume {
                None
            } else {
                Some(Config::from_toml(&a.config_toml, &[]).context("the coordinator's config")?)
            };
            (
                config,
                PathBuf::from(&a.out_dir),
                a.resume,
                a.stream_id,
                a.layer,
                a.max_actors as usize,
            )
        }
        None => {
            let config = match &args.config {
                Some(path) if !args.resume => Some(
                    Config::load(path, &args.set)
                        .with_context(|| format!("loading {}", path.display()))?,
                ),
                _ => None,
            };
            let out = args.out.clone().context("--out is required")?;
            (
                config,
                out,
                args.resume,
                args.run.context("--run is required")?,
                args.layer,
                args.max_actors,
            )
        }
    };
    let run_dir = RunDir::new(&out);
    let layers = match &config {
        Some(c) => c.num_layers(),
        None => Config::load(&run_dir.config(), &[])
            .with_context(|| format!("resuming {}", out.display()))?
            .num_layers(),
    };
    // Where this layer's checkpoints go (the progress reports name them).
    let layer_out = run_dir.layer(layer as usize, layers);
    let opts = RunOptions {
        out: out.clone(),
        resume,
        stop_after: None,
        stop,
        layer: Some(layer as usize),
    };

    let timeout = Duration::from_secs(args.receive_timeout);
    let token = Token::from_env()?;
    let listen = args.transitions_listen;
    if token.is_none() && !args.allow_no_token && !listen.ip().is_loopback() {
        anyhow::bail!(
            "serving gRPC transitions on {listen} needs a token ($STRATA_TOKEN): only loopback \
             is served without one, unless --allow-no-token says the network is private"
        );
    }
    let advertise = advertised(listen.ip(), args.advertise.as_deref());
    let domain = shm::domain().context("the shared-memory domain (/dev/shm, iceoryx2's root)")?;
    let tally = Tally::default();
    let counts = tally.clone();
    let actors = |config: &Config, stack: &Arc<FrozenStack>| -> Result<Box<dyn Actors>, RunError> {
        let dims = (
            config.env.obs_dim(),
            config.skills.prior().input_dim(),
            stack.action_dim(config.env.action_dim()),
            config.disc_selector()?.dim(),
        );
        let lockstep = config.collect.lockstep_actors;
        if lockstep > max_actors {
            return Err(RunError::Config(ConfigError::Invalid {
                key: "collect.lockstep_actors".into(),
                message: format!(
                    "{lockstep} actors in lockstep, but the streams admit {max_actors} \
                     (--max-actors)"
                ),
            }));
        }
        let shm = ShmConfig {
            receive_timeout: timeout,
            ..ShmConfig::for_run(config, run, layer, max_actors)
        };
        let grpc = GrpcInbox::serve(&shm, listen, token.clone())?;
        let url = format!("http://{advertise}:{}", grpc.local_addr().port());
        eprintln!("actors that cannot reach this host's shared memory stream to {url}");
        if let Some(member) = &member {
            member.heartbeats.describe(|who| {
                who.transitions_url = url;
                who.shm_domain = domain.clone();
            });
        }
        Ok(Box::new(RemoteActors::new(
            &shm,
            dims,
            1 << 16,
            Some(grpc),
            counts.clone(),
        )?))
    };
    let mut last: Option<EpochMetrics> = None;
    let mut on_epoch = |m: &EpochMetrics, at: Progress| {
        let cov = m
            .coverage
            .map(|c| format!(" coverage {c}"))
            .unwrap_or_default();
        eprintln!(
            "layer {}/{} epoch {}/{} log q {:.2} reward {:.2}{cov} ({:.2} s)",
            at.layer, at.layers, m.epoch, at.epochs, m.log_q, m.intrinsic_reward, m.time_epoch
        );
        if let Some(member) = &member {
            member
                .heartbeats
                .report(progress(&layer_out, Some(m), None, &tally));
        }
        last = Some(m.clone());
    };
    let outcome = train_with(config, &opts, &actors, &mut on_epoch)
        .with_context(|| format!("run {}", out.display()))?;
    let (summary, ended) = match &outcome {
        RunOutcome::Finished(summary) => (Some(summary.as_ref()), process::Ended::Finished),
        RunOutcome::Stopped { epoch } => {
            eprintln!("stopped after epoch {epoch}; continue with --resume");
            (None, process::Ended::Stopped)
        }
    };
    if let Some(member) = &member {
        // The final checkpoint and the summary reach the coordinator before this process ends.
        member
            .heartbeats
            .report(progress(&layer_out, last.as_ref(), summary, &tally));
        if !member.heartbeats.flush(Duration::from_secs(30)) {
            eprintln!("the coordinator did not acknowledge the final report within 30 s");
        }
    }
    if let Some(summary) = summary {
        println!("{}", summary.to_json()?);
    }
    Ok(ended)
}

/// What the coordinator hears of this learner: the epoch's metrics, the latest checkpoint,
/// the summary once finished.
fn progress(
    out: &LayerDir,
    m: Option<&EpochMetrics>,
    summary: Option<&Summary>,
    tally: &Tally,
) -> LearnerProgress {
    let checkpoints = out.checkpoints();
    // Before the first checkpoint there is none to name.
    let latest = checkpoints.latest_epoch().ok().flatten();
    LearnerProgress {
        epoch: m.map_or(0, |m| m.epoch as u64),
        env_steps: m.map_or(0, |m| m.env_steps),
        metrics: m.map(v1::EpochMetrics::from),
        checkpoint: latest
            .map(|e| checkpoints.epoch(e).root().display().to_string())
            .unwrap_or_default(),
        checkpoint_epoch: latest.unwrap_or(0) as u64,
        summary: summary.map(v1::Summary::from),
        actor_batches: tally.lock().unwrap_or_else(|e| e.into_inner()).clone(),
    }
}

/// The host actors dial: `advertise`, else the listen address, else (a wildcard) this host's
/// address as its name resolves (a container's, a pod's), else its name.
fn advertised(listen: IpAddr, advertise: Option<&str>) -> String {
    if let Some(host) = advertise {
        return host.to_string();
    }
    if !listen.is_unspecified() {
        return listen.to_string();
    }
    let Some(name) = process::host_name() else {
        return "127.0.0.1".into();
    };
    let resolved = (name.as_str(), 0)
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.find(|a| a.is_ipv4() && !a.ip().is_loopback()));
    resolved.map_or(name, |addr| addr.ip().to_string())
}
