//! `strata up` (a local coordinator in the foreground) and `strata run ...` (its client).

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use strata_coordinator::server::{Binaries, ServeOptions, serve};
use strata_proto::v1::members_client::MembersClient;
use strata_proto::v1::runs_client::RunsClient;
use strata_proto::v1::{
    self, FetchWeightsRequest, GetLogsRequest, ListRunsRequest, RunId, RunState, StartRunRequest,
    WatchRunRequest,
};
use strata_proto::weights;
use tonic::transport::Channel;

#[derive(Args)]
pub struct UpArgs {
    /// Actor processes of a run that does not ask for a number.
    #[arg(long, default_value_t = 2)]
    actors: u32,
    /// Registry, run configs, logs and run directories live here.
    #[arg(long, default_value = "strata-data")]
    data_dir: PathBuf,
    /// Address to serve gRPC on (port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: SocketAddr,
}

/// Start a coordinator here and serve until Ctrl-C or SIGTERM, which stop every run with a
/// checkpoint.
pub fn up(args: UpArgs) -> Result<()> {
    let bins =
        Binaries::beside_current_exe().context("locating strata-learner and strata-actor")?;
    let opts = ServeOptions {
        data_dir: args.data_dir.clone(),
        listen: args.listen,
        bins,
        default_actors: args.actors,
    };
    let data_dir = args.data_dir.display().to_string();
    let runtime = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    runtime
        .block_on(serve(
            opts,
            |addr| {
                // Scripts (and the tests) read the address from this first line.
                println!("strata coordinator listening on {addr} (data dir {data_dir}); Ctrl-C stops it and its runs");
            },
            shutdown_signal(),
        ))
        .with_context(|| format!("coordinator on {} with data dir {}", args.listen, args.data_dir.display()))?;
    eprintln!("coordinator stopped");
    Ok(())
}

async fn shutdown_signal() {
    crate::preamble::shutdown_signal().await;
    eprintln!("stopping every run (each learner checkpoints first)");
}

#[derive(Args)]
pub struct RunArgs {
    /// The coordinator's URL (default: $STRATA_COORDINATOR, else http://127.0.0.1:50051).
    #[arg(long, global = true)]
    coordinator: Option<String>,
    /// Print JSON (one object; `watch` prints one per event) instead of text.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: RunCommand,
}

#[derive(Subcommand)]
enum RunCommand {
    /// Start a run from a config, as `strata train` reads it.
    Start {
        config: PathBuf,
        /// Override a config key, e.g. --set train.epochs=20 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Shown in listings; default the config's file name.
        #[arg(long)]
        name: Option<String>,
        /// Actor processes; default the coordinator's (`strata up --actors`).
        #[arg(long)]
        actors: Option<u32>,
        /// Start from this run's frozen layers (with --layers) and train the layers above.
        #[arg(long, value_name = "ID", requires = "layers")]
        from_run: Option<i64>,
        /// How many of --from-run's frozen layers to build on.
        #[arg(long, requires = "from_run")]
        layers: Option<u32>,
    },
    /// Stop a run: its learner checkpoints, then everything stops. Waits until it has.
    Stop { id: i64 },
    /// Every run, or those in the given states.
    List {
        /// e.g. --state running (repeatable).
        #[arg(long = "state")]
        states: Vec<String>,
    },
    /// A run's state, progress, rates, processes, last metrics and checkpoint.
    Status { id: i64 },
    /// Follow a run's progress and events until it ends.
    Watch { id: i64 },
    /// The tail of a run's process logs.
    Logs {
        id: i64,
        /// Only the learner's or only the actors' logs.
        #[arg(long)]
        role: Option<String>,
        /// Bytes from the end of each log.
        #[arg(long, default_value_t = 64 << 10)]
        tail: u64,
    },
    /// Forget a finished run (its run directory stays).
    Delete { id: i64 },
    /// Download the policy of the run's latest checkpoint (safetensors, names as the actors'
    /// policy has them), verified against its checksum.
    Export {
        id: i64,
        #[arg(long)]
        out: PathBuf,
    },
}

const DEFAULT_COORDINATOR: &str = "http://127.0.0.1:50051";

fn coordinator_url(flag: Option<String>) -> String {
    let url = flag
        .or_else(|| std::env::var("STRATA_COORDINATOR").ok())
        .unwrap_or_else(|| DEFAULT_COORDINATOR.into());
    if url.contains("://") {
        url
    } else {
        format!("http://{url}")
    }
}

pub fn run(args: RunArgs) -> Result<()> {
    let url = coordinator_url(args.coordinator);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(url.clone())
            .with_context(|| format!("`{url}` is not a coordinator URL"))?
            .connect_timeout(Duration::from_secs(5))
            .connect()
            .await
            .with_context(|| format!("no coordinator at {url} (start one with `strata up`, or pass --coordinator URL)"))?;
        command(channel, args.command, args.json).await
    })
}

/// A gRPC error as the user should read it: the server's message, not tonic's wrapping.
fn status(e: tonic::Status) -> anyhow::Error {
    anyhow::anyhow!("{} ({:?})", e.message(), e.code())
}

async fn command(channel: Channel, command: RunCommand, json: bool) -> Result<()> {
    let client = &mut RunsClient::new(channel.clone());
    match command {
        RunCommand::Start {
            config,
            set,
            name,
            actors,
            from_run,
            layers,
        } => {
            let text = std::fs::read_to_string(&config)
                .with_context(|| format!("reading {}", config.display()))?;
            let name = name.unwrap_or_else(|| {
                config
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .unwrap_or("run")
                    .to_string()
            });
            let request = StartRunRequest {
                name,
                config_toml: text,
                overrides: set,
                actors: actors.unwrap_or(0),
                from_run: from_run.unwrap_or(0),
                from_layers: layers.unwrap_or(0),
            };
            let run = client
                .start_run(request)
                .await
                .map_err(status)?
                .into_inner();
            match json {
                true => println!("{}", run_json(&run)),
                false => println!(
                    "started run {} ({}) in {}; follow it with: strata run watch {}",
                    run.id, run.name, run.out_dir, run.id
                ),
            }
        }
        RunCommand::Stop { id } => {
            client.stop_run(RunId { id }).await.map_err(status)?;
            let start = Instant::now();
            let run = loop {
                let run = client
                    .get_run(RunId { id })
                    .await
                    .map_err(status)?
                    .into_inner();
                if is_over(&run) {
                    break run;
                }
                if start.elapsed() > Duration::from_secs(60) {
                    bail!("run {id} is still {} after 60 s", state_name(run.state));
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            };
            match json {
                true => println!("{}", run_json(&run)),
                false => println!(
                    "run {id} {} after epoch {}{}",
                    state_name(run.state),
                    run.epoch,
                    checkpoint_note(&run)
                ),
            }
        }
        RunCommand::List { states } => {
            let states = states
                .iter()
                .map(|s| parse_state(s))
                .collect::<Result<Vec<_>>>()?;
            let runs = client
                .list_runs(ListRunsRequest { states })
                .await
                .map_err(status)?
                .into_inner()
                .runs;
            if json {
                println!("{}", Value::Array(runs.iter().map(run_json).collect()));
            } else {
                println!(
                    "{:>4}  {:<24} {:<10} {:>11} {:>10} {:>7}",
                    "ID", "NAME", "STATE", "EPOCH", "ENV STEPS", "ACTORS"
                );
                for r in &runs {
                    let actors = r.members.iter().filter(|m| m.role == "actor").count();
                    println!(
                        "{:>4}  {:<24} {:<10} {:>11} {:>10} {:>7}",
                        r.id,
                        r.name,
                        state_name(r.state),
                        format!("{}/{}", r.epoch, r.epochs),
                        r.env_steps,
                        actors
                    );
                }
            }
        }
        RunCommand::Status { id } => {
            let run = client
                .get_run(RunId { id })
                .await
                .map_err(status)?
                .into_inner();
            match json {
                true => println!("{}", run_json(&run)),
                false => print_status(&run),
            }
        }
        RunCommand::Watch { id } => watch(client, id, json).await?,
        RunCommand::Logs { id, role, tail } => {
            let logs = client
                .get_logs(GetLogsRequest {
                    id,
                    role: role.unwrap_or_default(),
                    tail_bytes: tail,
                })
                .await
                .map_err(status)?
                .into_inner()
                .logs;
            if json {
                println!("{}", Value::Array(logs.iter().map(|l| json!({"role": l.role, "slot": l.slot, "path": l.path, "text": l.text})).collect()));
            } else {
                for l in &logs {
                    println!("==> {} {} ({}) <==\n{}", l.role, l.slot, l.path, l.text);
                }
            }
        }
        RunCommand::Delete { id } => {
            client.delete_run(RunId { id }).await.map_err(status)?;
            match json {
                true => println!("{}", json!({"id": id, "deleted": true})),
                false => println!("deleted run {id} (its run directory stays)"),
            }
        }
        RunCommand::Export { id, out } => {
            let mut members = MembersClient::new(channel);
            let blob = weights::fetch(
                &mut members,
                FetchWeightsRequest {
                    run_id: id,
                    layer: 0,
                    frozen: false,
                },
                3,
            )
            .await
            .with_context(|| format!("downloading the weights of run {id}"))?;
            // Whole or not at all: a reader never sees half a file.
            let partial = out.with_extension("partial");
            std::fs::write(&partial, &blob.bytes)
                .and_then(|()| std::fs::rename(&partial, &out))
                .with_context(|| format!("writing {}", out.display()))?;
            let report = json!({"id": id, "path": out.display().to_string(), "bytes": blob.bytes.len(), "checksum": format!("{:016x}", blob.checksum), "policy_version": blob.policy_version, "epoch": blob.epoch});
            match json {
                true => println!("{report}"),
                false => println!(
                    "wrote the policy of run {id} (epoch {}, version {}, {} bytes) to {}",
                    blob.epoch,
                    blob.policy_version,
                    blob.bytes.len(),
                    out.display()
                ),
            }
        }
    }
    Ok(())
}

/// Follow the run's events: a progress bar over its epochs, other events as lines.
/// Exits non-zero when the run fails.
async fn watch(client: &mut RunsClient<Channel>, id: i64, json: bool) -> Result<()> {
    let mut events = client
        .watch_run(WatchRunRequest { id, after_event: 0 })
        .await
        .map_err(status)?
        .into_inner();
    let bar = if json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} epoch {pos}/{len} {msg} [{elapsed}]")
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    let mut last = None;
    while let Some(event) = events.message().await.map_err(status)? {
        if json {
            let run = event.run.as_ref().map(run_json).unwrap_or(Value::Null);
            println!(
                "{}",
                json!({"number": event.number, "at": event.at, "kind": event.kind, "detail": event.detail, "run": run})
            );
        } else if bar.is_hidden() {
            // Not a terminal: one plain line per event.
            println!("{} {}", event.kind, event.detail);
        } else if event.kind == "epoch" {
            if let Some(r) = &event.run {
                bar.set_length(r.epochs);
                bar.set_position(r.epoch);
            }
            bar.set_message(format!(
                "{} ({:.0} env steps/s)",
                event.detail,
                event.run.as_ref().map_or(0.0, |r| r.env_steps_per_s)
            ));
        } else {
            bar.println(format!("{} {}", event.kind, event.detail));
        }
        last = event.run;
    }
    bar.finish_and_clear();
    let Some(run) = last else {
        bail!("run {id} has no events")
    };
    if !json {
        println!(
            "run {id} {}{}",
            state_name(run.state),
            if run.reason.is_empty() {
                String::new()
            } else {
                format!(": {}", run.reason)
            }
        );
        if !run.summary_json.is_empty() {
            println!("{}", run.summary_json);
        }
    }
    if run.state == RunState::Failed as i32 {
        bail!("run {id} failed");
    }
    Ok(())
}

fn is_over(run: &v1::Run) -> bool {
    [RunState::Stopped, RunState::Succeeded, RunState::Failed]
        .iter()
        .any(|&s| run.state == s as i32)
}

fn state_name(state: i32) -> &'static str {
    RunState::try_from(state)
        .map(|s| s.as_str_name())
        .unwrap_or("UNKNOWN")
}

fn parse_state(s: &str) -> Result<i32> {
    match RunState::from_str_name(&s.to_uppercase()) {
        Some(RunState::Unspecified) | None => {
            bail!("--state {s}: not one of pending, running, stopping, stopped, succeeded, failed")
        }
        Some(state) => Ok(state as i32),
    }
}

fn checkpoint_note(run: &v1::Run) -> String {
    if run.last_checkpoint.is_empty() {
        String::new()
    } else {
        format!("; last checkpoint {}", run.last_checkpoint)
    }
}

fn parse_json(text: &str) -> Value {
    if text.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(text).unwrap_or_else(|_| Value::String(text.into()))
    }
}

fn run_json(run: &v1::Run) -> Value {
    json!({
        "id": run.id,
        "name": run.name,
        "state": state_name(run.state),
        "reason": run.reason,
        "out_dir": run.out_dir,
        "layer": run.layer,
        "layers": run.layers,
        "frozen": run.frozen.iter().map(|f| json!({"layer": f.layer, "checksum": format!("{:016x}", f.checksum), "bytes": f.bytes, "version": f.version, "summary": parse_json(&f.summary_json)})).collect::<Vec<_>>(),
        "epoch": run.epoch,
        "epochs": run.epochs,
        "env_steps": run.env_steps,
        "env_steps_per_s": run.env_steps_per_s,
        "updates_per_s": run.updates_per_s,
        "policy_lag": run.policy_lag,
        "learner_restarts": run.learner_restarts,
        "members": run.members.iter().map(|m| json!({"role": m.role, "slot": m.slot, "pid": m.pid})).collect::<Vec<_>>(),
        "last_checkpoint": run.last_checkpoint,
        "metrics": parse_json(&run.metrics_json),
        "summary": parse_json(&run.summary_json),
        "created_at": run.created_at,
        "updated_at": run.updated_at,
    })
}

fn print_status(run: &v1::Run) {
    let processes: Vec<String> = run
        .members
        .iter()
        .map(|m| format!("{} {} (pid {})", m.role, m.slot, m.pid))
        .collect();
    println!("run {} ({})", run.id, run.name);
    println!(
        "  state        {}{}",
        state_name(run.state),
        if run.reason.is_empty() {
            String::new()
        } else {
            format!(": {}", run.reason)
        }
    );
    println!("  layer        {}/{}", run.layer, run.layers.max(1));
    for f in &run.frozen {
        let s = parse_json(&f.summary_json);
        let get = |k: &str| s.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
        println!(
            "    layer {} frozen: coverage {} (random {}), log q {:.3}, reward {:.3}, {} env steps; version {}, checksum {:016x}",
            f.layer,
            get("coverage"),
            get("random_coverage"),
            get("final_log_q"),
            get("final_intrinsic_reward"),
            get("env_steps"),
            f.version,
            f.checksum
        );
    }
    println!("  epoch        {}/{}", run.epoch, run.epochs);
    println!(
        "  env steps    {} ({:.0}/s)",
        run.env_steps, run.env_steps_per_s
    );
    println!("  updates/s    {:.0}", run.updates_per_s);
    println!("  policy lag   {}", run.policy_lag);
    println!("  restarts     {} (learner)", run.learner_restarts);
    println!(
        "  processes    {}",
        if processes.is_empty() {
            "none".into()
        } else {
            processes.join(", ")
        }
    );
    println!(
        "  checkpoint   {}",
        if run.last_checkpoint.is_empty() {
            "none yet"
        } else {
            &run.last_checkpoint
        }
    );
    println!("  run dir      {}", run.out_dir);
    if let Value::Object(m) = parse_json(&run.metrics_json) {
        let shown = [
            "log_q",
            "intrinsic_reward",
            "alpha",
            "critic_loss",
            "coverage",
        ];
        let line: Vec<String> = shown
            .iter()
            .filter_map(|k| {
                m.get(*k)
                    .and_then(Value::as_f64)
                    .map(|v| format!("{k} {v:.4}"))
            })
            .collect();
        println!("  last epoch   {}", line.join(", "));
    }
    if !run.summary_json.is_empty() {
        println!("  summary      {}", run.summary_json);
    }
}
