//! `strata run ...`: the client of a coordinator (`strata up`).

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use strata_cli::process::Ended;
use strata_core::{Config, LayerSummary, Summary};
use strata_proto::auth::{Channel, ClientAuth, Token};
use strata_proto::convert::short_name;
use strata_proto::json::{role_name, run_json, state_name};
use strata_proto::v1::runs_client::RunsClient;
use strata_proto::v1::{
    self, DeleteRunRequest, ExportFiguresRequest, ExportWeightsRequest, GetLogsRequest,
    GetRunRequest, ListRunsRequest, RunState, StartRunRequest, StopRunRequest, WatchRunRequest,
};
use strata_proto::weights;

#[derive(Args)]
pub struct RunArgs {
    /// The coordinator's URL.
    #[arg(
        long,
        global = true,
        env = "STRATA_COORDINATOR",
        default_value = "http://127.0.0.1:50051"
    )]
    coordinator: String,
    #[command(flatten)]
    auth: AuthArgs,
    /// Print JSON (one object; `watch` prints one per event) instead of text.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: RunCommand,
}

/// How to call a coordinator that asks for a token or serves TLS.
#[derive(Args)]
pub struct AuthArgs {
    /// A file holding the coordinator's bearer token (else $STRATA_TOKEN).
    #[arg(long, global = true, env = "STRATA_TOKEN_FILE", value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// The CA certificate (PEM) to trust for an https:// coordinator.
    #[arg(long, global = true, env = "STRATA_TLS_CA", value_name = "FILE")]
    tls_ca: Option<PathBuf>,
    /// The name to check the coordinator's certificate against, if not the URL's host.
    #[arg(long, global = true, env = "STRATA_TLS_DOMAIN", value_name = "NAME")]
    tls_domain: Option<String>,
}

impl AuthArgs {
    fn client(&self) -> Result<ClientAuth> {
        Ok(ClientAuth {
            token: Token::from_file_or_env(self.token_file.as_deref())?,
            tls_ca: self.tls_ca.clone(),
            tls_domain: self.tls_domain.clone(),
        })
    }
}

/// A run's state, as `--state` names it.
#[derive(Clone, Copy, ValueEnum)]
enum State {
    Pending,
    Running,
    Stopping,
    Stopped,
    Succeeded,
    Failed,
}

impl From<State> for RunState {
    fn from(s: State) -> Self {
        match s {
            State::Pending => RunState::Pending,
            State::Running => RunState::Running,
            State::Stopping => RunState::Stopping,
            State::Stopped => RunState::Stopped,
            State::Succeeded => RunState::Succeeded,
            State::Failed => RunState::Failed,
        }
    }
}

/// What a process of a run does, as `--role` names it.
#[derive(Clone, Copy, ValueEnum)]
enum Role {
    Learner,
    Actor,
}

impl From<Role> for v1::Role {
    fn from(r: Role) -> Self {
        match r {
            Role::Learner => v1::Role::Learner,
            Role::Actor => v1::Role::Actor,
        }
    }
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
        /// Only runs in this state (repeatable).
        #[arg(long = "state", value_enum)]
        states: Vec<State>,
    },
    /// A run's state, progress, rates, processes, last metrics and checkpoint.
    Status { id: i64 },
    /// Follow a run's progress and events until it ends; the exit code is the run's (0
    /// succeeded, 1 failed, 3 stopped).
    Watch { id: i64 },
    /// The tail of a run's process logs.
    Logs {
        id: i64,
        /// Only the learner's or only the actors' logs.
        #[arg(long, value_enum)]
        role: Option<Role>,
        /// Bytes from the end of each log.
        #[arg(long, default_value_t = 64 << 10)]
        tail: u64,
    },
    /// Forget a finished run (its run directory stays).
    Delete { id: i64 },
    /// Download the policy of the run's latest checkpoint (safetensors, names as the actors'
    /// policy has them), verified against its checksum, and the run's figures beside it
    /// (each layer's PNGs and, for MuJoCo runs, its skills' rendered frames).
    Export {
        id: i64,
        #[arg(long)]
        out: PathBuf,
        /// Where the figures go, as DIR/layer-K/NAME (default: OUT's name without its
        /// extension, plus `-figures`).
        #[arg(long, value_name = "DIR", conflicts_with = "no_figures")]
        figures: Option<PathBuf>,
        /// The policy alone.
        #[arg(long)]
        no_figures: bool,
    },
}

pub fn run(args: RunArgs) -> Result<Ended> {
    connected(&args.coordinator, &args.auth, |channel| {
        command(channel, args.command, args.json)
    })
}

#[derive(Args)]
pub struct HealthArgs {
    /// The coordinator's URL.
    #[arg(
        long,
        env = "STRATA_COORDINATOR",
        default_value = "http://127.0.0.1:50051"
    )]
    coordinator: String,
    /// The service to ask about; empty: the server as a whole.
    #[arg(long, default_value = "strata.v1.Runs")]
    service: String,
    #[command(flatten)]
    auth: AuthArgs,
}

/// Ask the coordinator's `grpc.health.v1` service (for container health checks): exit 0
/// when SERVING, 1 otherwise or when it does not answer.
pub fn health(args: HealthArgs) -> Result<Ended> {
    use tonic_health::pb::health_check_response::ServingStatus;
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    connected(&args.coordinator, &args.auth, |channel| async move {
        let reply = HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: args.service.clone(),
            })
            .await
            .map_err(status)?;
        let serving = reply.into_inner().status();
        println!("{}", serving.as_str_name());
        anyhow::ensure!(
            serving == ServingStatus::Serving,
            "`{}` is {}",
            args.service,
            serving.as_str_name()
        );
        Ok(Ended::Finished)
    })
}

/// Connect to the coordinator at `url` (a bare `host:port` is taken as http) and run `then`.
fn connected<F, Fut>(url: &str, auth: &AuthArgs, then: F) -> Result<Ended>
where
    F: FnOnce(Channel) -> Fut,
    Fut: std::future::Future<Output = Result<Ended>>,
{
    let url = if url.contains("://") {
        url.to_string()
    } else {
        format!("http://{url}")
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let channel = auth
            .client()?
            .connect(&url, Duration::from_secs(5))
            .await
            .map_err(|e| anyhow::anyhow!("{}", e.message()))
            .with_context(|| {
                format!(
                    "no coordinator at {url} (start one with `strata up`, or pass --coordinator \
                     URL)"
                )
            })?;
        then(channel).await
    })
}

/// A gRPC error as the user should read it: the server's message, not tonic's wrapping.
fn status(e: tonic::Status) -> anyhow::Error {
    anyhow::anyhow!("{} ({:?})", e.message(), e.code())
}

async fn command(channel: Channel, command: RunCommand, json: bool) -> Result<Ended> {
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
            // Loaded here, where the files it names (a maze layout) are the user's to read:
            // the coordinator gets the resolved config and opens no path of it.
            let text = Config::load(&config, &set)
                .and_then(|c| c.to_toml())
                .with_context(|| format!("loading {}", config.display()))?;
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
                overrides: Vec::new(),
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
            client
                .stop_run(StopRunRequest { id })
                .await
                .map_err(status)?;
            let start = Instant::now();
            let run = loop {
                let run = client
                    .get_run(GetRunRequest { id })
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
                .into_iter()
                .map(|s| RunState::from(s) as i32)
                .collect();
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
                    let actors = r
                        .members
                        .iter()
                        .filter(|m| m.role == v1::Role::Actor as i32)
                        .count();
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
                .get_run(GetRunRequest { id })
                .await
                .map_err(status)?
                .into_inner();
            match json {
                true => println!("{}", run_json(&run)),
                false => print_status(&run),
            }
        }
        RunCommand::Watch { id } => return watch(client, id, json).await,
        RunCommand::Logs { id, role, tail } => {
            let request = GetLogsRequest {
                id,
                role: role.map_or(v1::Role::Unspecified, v1::Role::from) as i32,
                tail_bytes: tail,
            };
            let logs = client
                .get_logs(request)
                .await
                .map_err(status)?
                .into_inner()
                .logs;
            if json {
                let logs = logs.iter().map(|l| {
                    json!({"role": role_name(l.role), "slot": l.slot, "path": l.path, "text": l.text})
                });
                println!("{}", Value::Array(logs.collect()));
            } else {
                for l in &logs {
                    println!(
                        "==> {} {} ({}) <==\n{}",
                        role_name(l.role),
                        l.slot,
                        l.path,
                        l.text
                    );
                }
            }
        }
        RunCommand::Delete { id } => {
            client
                .delete_run(DeleteRunRequest { id })
                .await
                .map_err(status)?;
            match json {
                true => println!("{}", json!({"id": id, "deleted": true})),
                false => println!("deleted run {id} (its run directory stays)"),
            }
        }
        RunCommand::Export {
            id,
            out,
            figures,
            no_figures,
        } => {
            let request = weights::WeightsRequest::Export(ExportWeightsRequest {
                id,
                layer: 0,
                frozen: false,
            });
            let blob = weights::fetch(&channel, &request, 3)
                .await
                .with_context(|| format!("downloading the weights of run {id}"))?;
            // Whole or not at all: a reader never sees half a file.
            let partial = out.with_extension("partial");
            std::fs::write(&partial, &blob.bytes)
                .and_then(|()| std::fs::rename(&partial, &out))
                .with_context(|| format!("writing {}", out.display()))?;
            let figures_dir = (!no_figures).then(|| {
                figures.unwrap_or_else(|| {
                    let stem = out.file_stem().unwrap_or_default().to_string_lossy();
                    out.with_file_name(format!("{stem}-figures"))
                })
            });
            let written = match &figures_dir {
                Some(dir) => export_figures(client, id, dir).await?,
                None => Vec::new(),
            };
            let report = json!({
                "id": id,
                "path": out.display().to_string(),
                "bytes": blob.bytes.len(),
                "checksum": format!("{:016x}", blob.checksum),
                "policy_version": blob.policy_version,
                "epoch": blob.epoch,
                "figures_dir": figures_dir.as_ref().map(|d| d.display().to_string()),
                "figures": written,
            });
            match json {
                true => println!("{report}"),
                false => {
                    println!(
                        "wrote the policy of run {id} (epoch {}, version {}, {} bytes) to {}",
                        blob.epoch,
                        blob.policy_version,
                        blob.bytes.len(),
                        out.display()
                    );
                    if let Some(dir) = &figures_dir {
                        println!("and {} figures to {}", written.len(), dir.display());
                    }
                }
            }
        }
    }
    Ok(Ended::Finished)
}

/// Writes run `id`'s figures under `dir` as `layer-K/NAME`; the names written.
async fn export_figures(
    client: &mut RunsClient<Channel>,
    id: i64,
    dir: &std::path::Path,
) -> Result<Vec<String>> {
    let mut stream = client
        .export_figures(ExportFiguresRequest { id, layer: 0 })
        .await
        .map_err(status)?
        .into_inner();
    let mut written = Vec::new();
    while let Some(file) = stream.message().await.map_err(status)? {
        // The names come from the coordinator: plain parts only, nothing outside `dir`.
        let plain = file.name.split('/').all(|part| {
            !part.is_empty()
                && !part.starts_with('.')
                && part
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
        });
        if !plain {
            bail!("the coordinator sent a figure named {:?}", file.name);
        }
        let name = format!("layer-{}/{}", file.layer, file.name);
        let path = dir.join(&name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        std::fs::write(&path, &file.data).with_context(|| format!("writing {}", path.display()))?;
        written.push(name);
    }
    Ok(written)
}

/// Follow the run's events: a progress bar over its epochs, other events as lines. Ends as
/// the run did: an error when it failed, `Stopped` when it was stopped.
async fn watch(client: &mut RunsClient<Channel>, id: i64, json: bool) -> Result<Ended> {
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
            .context("the progress bar's template")?,
    );
    let mut last = None;
    while let Some(event) = events.message().await.map_err(status)? {
        let kind = v1::run_event::Kind::try_from(event.kind)
            .map(|k| short_name(k.as_str_name(), "KIND_"))
            .unwrap_or_else(|_| "unknown".into());
        if json {
            let run = event.run.as_ref().map(run_json).unwrap_or(Value::Null);
            let at = event.time.map_or(0, |t| t.seconds);
            println!(
                "{}",
                json!({"number": event.number, "at": at, "kind": kind, "detail": event.detail, "run": run})
            );
        } else if bar.is_hidden() {
            // Not a terminal: one plain line per event.
            println!("{kind} {}", event.detail);
        } else if kind == "epoch" {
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
            bar.println(format!("{kind} {}", event.detail));
        }
        last = event.run;
    }
    bar.finish_and_clear();
    let Some(run) = last else {
        bail!("run {id} has no events")
    };
    if !json {
        let reason = if run.reason.is_empty() {
            String::new()
        } else {
            format!(": {}", run.reason)
        };
        println!("run {id} {}{reason}", state_name(run.state));
        if let Some(summary) = &run.summary {
            println!("{}", Summary::from(summary).to_json()?);
        }
    }
    match RunState::try_from(run.state) {
        Ok(RunState::Failed) => bail!("run {id} failed"),
        Ok(RunState::Stopped) => Ok(Ended::Stopped),
        _ => Ok(Ended::Finished),
    }
}

fn is_over(run: &v1::Run) -> bool {
    [RunState::Stopped, RunState::Succeeded, RunState::Failed]
        .iter()
        .any(|&s| run.state == s as i32)
}

fn checkpoint_note(run: &v1::Run) -> String {
    if run.last_checkpoint.is_empty() {
        String::new()
    } else {
        format!("; last checkpoint {}", run.last_checkpoint)
    }
}

fn print_status(run: &v1::Run) {
    let processes: Vec<String> = run
        .members
        .iter()
        .map(|m| match m.host.as_str() {
            "" => format!("{} {} (waiting for a worker)", role_name(m.role), m.slot),
            host => {
                let stream = match m.transport.as_str() {
                    "" => String::new(),
                    t => format!(", {t}, {} of {} batches taken", m.batches, m.batches_sent),
                };
                format!(
                    "{} {} (pid {} on {host}{stream})",
                    role_name(m.role),
                    m.slot,
                    m.pid
                )
            }
        })
        .collect();
    let reason = if run.reason.is_empty() {
        String::new()
    } else {
        format!(": {}", run.reason)
    };
    println!("run {} ({})", run.id, run.name);
    println!("  state        {}{reason}", state_name(run.state));
    println!("  layer        {}/{}", run.layer, run.layers.max(1));
    for f in &run.frozen {
        let s = f
            .summary
            .as_ref()
            .map(LayerSummary::from)
            .unwrap_or_default();
        println!(
            "    layer {} frozen: coverage {} (random {}), log q {:.3}, reward {:.3}, {} env \
             steps; version {}, checksum {:016x}",
            f.layer,
            s.coverage,
            s.random_coverage,
            s.final_log_q,
            s.final_intrinsic_reward,
            s.env_steps,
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
    let processes = if processes.is_empty() {
        "none".into()
    } else {
        processes.join(", ")
    };
    println!("  processes    {processes}");
    let checkpoint = if run.last_checkpoint.is_empty() {
        "none yet"
    } else {
        &run.last_checkpoint
    };
    println!("  checkpoint   {checkpoint}");
    println!("  run dir      {}", run.out_dir);
    if let Some(m) = &run.metrics {
        let coverage = m
            .coverage
            .map(|c| format!(", coverage {c}"))
            .unwrap_or_default();
        println!(
            "  last epoch   log_q {:.4}, intrinsic_reward {:.4}, alpha {:.4}, critic_loss \
             {:.4}{coverage}",
            m.log_q, m.intrinsic_reward, m.alpha, m.critic_loss
        );
    }
    if let Some(summary) = &run.summary {
        let text = serde_json::to_string(&Summary::from(summary)).unwrap_or_default();
        println!("  summary      {text}");
    }
}
