//! `strata`: discover skills without rewards.
//!
//! `strata train --config configs/nav2d.toml` runs a whole job in this process;
//! `strata up` starts a local coordinator and `strata run ...` talks to it;
//! `strata bench` times the pieces of an epoch and prints JSON.

mod bench;
mod cluster;
mod task;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use strata_actor::env;
use strata_cli::process::{self, ENVIRONMENT, EXIT_CODES, Ended};
use strata_cli::up::{UpArgs, up};
use strata_core::{Config, EpochMetrics, RunDir};
use strata_learner::composability;
use strata_learner::goals::{self, Goals};
use strata_learner::run::Progress;
use strata_learner::{RunOptions, RunOutcome};

#[derive(Parser)]
#[command(
    name = "strata",
    version,
    about = "Unsupervised hierarchical skill discovery (cDIAYN)",
    after_help = format!("{ENVIRONMENT}\n  STRATA_COORDINATOR  the coordinator `strata run` talks to\n\n{EXIT_CODES}")
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train skills in this process (the embedded default; no cluster needed).
    #[command(after_help = format!("{ENVIRONMENT}\n\n{EXIT_CODES}"))]
    Train(TrainArgs),
    /// Start a local coordinator (gRPC) in the foreground; Ctrl-C stops it and its runs.
    Up(UpArgs),
    /// Take learner or actor jobs from a coordinator started with `--workers` (one worker
    /// per container or host; SIGTERM stops its job with a checkpoint).
    Worker(strata_cli::worker::WorkerArgs),
    /// Start, stop, list, inspect and follow runs on a coordinator.
    Run(cluster::RunArgs),
    /// Ask a coordinator's gRPC health service; exit 0 when it serves (container health
    /// checks).
    Health(cluster::HealthArgs),
    /// Time one default epoch's phases, or the transport (`strata bench transport`); print
    /// JSON.
    Bench(bench::BenchArgs),
    /// Learn a task with a reward (`[task]`) on a run's frozen skills, or flat SAC.
    #[command(after_help = format!("{ENVIRONMENT}\n\n{EXIT_CODES}"))]
    Task(task::TaskArgs),
    /// Evaluate a finished run's frozen skills.
    #[command(subcommand)]
    Eval(EvalCommand),
}

#[derive(clap::Args)]
struct TrainArgs {
    /// The run's TOML config.
    #[arg(long, required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// Override a config key, e.g. --set sac.lr=1e-3 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Seed of the run (same as --set seed=N).
    #[arg(long)]
    seed: Option<u64>,
    /// Run directory; default runs/<config name>-seed<N>.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory from its latest checkpoint.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "set", "seed", "out"])]
    resume: Option<PathBuf>,
    /// Stop, resumably, once this many epochs are done in total (exit code 3).
    #[arg(long, value_name = "EPOCHS")]
    stop_after: Option<usize>,
    /// No progress bar (one log line per epoch instead).
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args)]
struct GoalsArgs {
    /// The run directory (`strata train --out`, or a cluster run's directory).
    run_dir: PathBuf,
    /// The frozen layer to evaluate (default: the top one).
    #[arg(long)]
    layer: Option<usize>,
    /// Goals, one per line, whitespace-separated coordinates of what the discriminator
    /// sees (default: --sample 64).
    #[arg(long, value_name = "FILE", conflicts_with = "sample")]
    goals: Option<PathBuf>,
    /// Sample this many goals uniformly in the nav or maze box (or, with --within, around
    /// the start).
    #[arg(long, value_name = "N")]
    sample: Option<usize>,
    /// Sample the goals at a distance uniform in [NEAR, FAR] from the start, in a uniform
    /// direction (any environment; the Ant's torso: --within 5,15).
    #[arg(long, value_name = "NEAR,FAR", conflicts_with = "goals")]
    within: Option<String>,
    /// A goal is reached when the attempt ends within this distance of it (and arrives
    /// when it comes within it at any base step).
    #[arg(long, default_value_t = 0.1)]
    radius: f64,
    /// Name the skill again from the state reached every K base steps (the papers'
    /// zero-shot protocol; default: one skill for the whole attempt).
    #[arg(long, value_name = "K")]
    reaim: Option<usize>,
    /// Base steps of the whole attempt (default: the layer's skill length).
    #[arg(long, value_name = "N")]
    steps: Option<usize>,
    /// Print JSON: {"discriminator": {"success_rate", "arrival_rate",
    /// "mean_final_distance"}, "random", "oracle", "goals": [...], ...}.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Run a grid of skills from many start states and report how much their displacements
    /// s_T - s0 differ across starts (0: a skill moves the same way from anywhere).
    Composability {
        /// The run directory (`strata train --out`, or a cluster run's directory).
        run_dir: PathBuf,
        /// The frozen layer to evaluate (default: the top one).
        #[arg(long)]
        layer: Option<usize>,
        /// Start states, one per line, whitespace-separated coordinates of the environment's
        /// state (default: a built-in 3 x 3 grid over half the box and the training start).
        #[arg(long, value_name = "FILE")]
        starts: Option<PathBuf>,
        /// Print JSON: {"spread": ..., "skills": [...], ...}.
        #[arg(long)]
        json: bool,
    },
    /// Coverage of a layer's evaluation skills, each held for --steps base steps (another
    /// layer's or a manager's horizon), against uniformly random actions for as many steps.
    Coverage {
        /// The run directory (`strata train --out`, or a cluster run's directory).
        run_dir: PathBuf,
        /// The frozen layer to evaluate (default: the top one).
        #[arg(long)]
        layer: Option<usize>,
        /// Base steps each skill is held (a multiple of one decision's; default: the
        /// layer's skill length, as its summary.json counts it).
        #[arg(long, value_name = "N")]
        steps: Option<usize>,
        /// Print JSON: {"layer", "decisions", "base_steps", "rollouts", "coverage",
        /// "random_coverage", "coverage_ratio", "mean_final_distance", ...}.
        #[arg(long)]
        json: bool,
    },
    /// Zero-shot goal reaching: for each goal, run the skill the discriminator names for it
    /// from the start, beside a random skill and the best of 64 sampled skills.
    Goals(GoalsArgs),
    /// A goal task with no task training: at every decision the skill the discriminator
    /// names for the current goal (the ceiling of a manager that reads the goal), beside
    /// random skills, on the task's evaluation episodes.
    Task(task::ZeroShotArgs),
    /// Roll one skill out: the frozen policy holds `z` for its skill length (mean actions)
    /// from the run's evaluation start, and the path of `eval.part` is printed.
    Rollout {
        /// The run directory (`strata train --out`, or a cluster run's directory).
        run_dir: PathBuf,
        /// The frozen layer to roll out (default: the top one).
        #[arg(long)]
        layer: Option<usize>,
        /// The skill, comma-separated (`0.5,-0.3`; a sphere skill is scaled to unit length).
        #[arg(long, allow_hyphen_values = true)]
        z: String,
        /// Start in this state (comma-separated) instead of the run's evaluation start.
        #[arg(long, allow_hyphen_values = true)]
        start: Option<String>,
        /// Print JSON: {"layer", "z", "start", "part", "path": [[...], ...]} (and "frames":
        /// the files written).
        #[arg(long)]
        json: bool,
        /// Render this many frames of the rollout, evenly spaced from start to end (MuJoCo
        /// environments), into --frames-dir as frame-STEP.png.
        #[arg(long, value_name = "N", requires = "frames_dir")]
        frames: Option<usize>,
        #[arg(long, value_name = "DIR", requires = "frames")]
        frames_dir: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    process::init();
    process::exit(match Cli::parse().command {
        Command::Train(args) => train(args),
        Command::Task(args) => task::task(args),
        Command::Up(args) => up(args),
        Command::Worker(args) => strata_cli::worker::worker(args),
        Command::Run(args) => cluster::run(args),
        Command::Health(args) => cluster::health(args),
        Command::Bench(args) => bench::run(args).map(|()| Ended::Finished),
        Command::Eval(EvalCommand::Composability {
            run_dir,
            layer,
            starts,
            json,
        }) => evaluate_composability(&run_dir, layer, starts, json).map(|()| Ended::Finished),
        Command::Eval(EvalCommand::Rollout {
            run_dir,
            layer,
            z,
            start,
            json,
            frames,
            frames_dir,
        }) => {
            let frames = frames.zip(frames_dir);
            rollout(&run_dir, layer, &z, start.as_deref(), frames, json).map(|()| Ended::Finished)
        }
        Command::Eval(EvalCommand::Coverage {
            run_dir,
            layer,
            steps,
            json,
        }) => held_coverage(&run_dir, layer, steps, json).map(|()| Ended::Finished),
        Command::Eval(EvalCommand::Goals(args)) => evaluate_goals(args).map(|()| Ended::Finished),
        Command::Eval(EvalCommand::Task(args)) => {
            task::evaluate_zero_shot(args).map(|()| Ended::Finished)
        }
    })
}

/// The points (start states, goals) of a file a user named, each as wide as `dim` says for
/// the run in `run_dir`.
fn read_points(
    path: &Path,
    run_dir: &Path,
    dim: impl Fn(&Config) -> Result<usize>,
) -> Result<Vec<Vec<f64>>> {
    let text = strata_core::fs::read_regular_text(path, 16 << 20)
        .with_context(|| format!("reading {}", path.display()))?;
    let config = Config::load(&RunDir::new(run_dir).config(), &[])
        .with_context(|| format!("{} is not a run directory", run_dir.display()))?;
    composability::read_points(&text, dim(&config)?).with_context(|| path.display().to_string())
}

/// Comma-separated numbers, as `--z` and `--start` take them.
fn numbers(flag: &str, text: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .with_context(|| format!("{flag}: {v:?} is not a number"))
        })
        .collect()
}

fn rollout(
    run_dir: &Path,
    layer: Option<usize>,
    z: &str,
    start: Option<&str>,
    frames: Option<(usize, PathBuf)>,
    json: bool,
) -> Result<()> {
    let z = numbers("--z", z)?;
    let start = start.map(|s| numbers("--start", s)).transpose()?;
    let rolled = strata_learner::explore::skill_path(run_dir, layer, &z, start.as_deref())
        .with_context(|| format!("rolling out a skill of {}", run_dir.display()))?;
    let mut written = Vec::new();
    if let Some((count, dir)) = &frames {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (step, frame) in rolled
            .frames(*count, (320, 240))
            .context("rendering the rollout")?
        {
            let file = dir.join(format!("frame-{step:04}.png"));
            std::fs::write(&file, frame.png()?)
                .with_context(|| format!("writing {}", file.display()))?;
            written.push(file.display().to_string());
        }
    }
    let path = rolled.path;
    if json {
        let mut value = serde_json::to_value(&path)?;
        if frames.is_some() {
            value["frames"] = serde_json::json!(written);
        }
        println!("{value}");
        return Ok(());
    }
    if !written.is_empty() {
        println!("{} frames written", written.len());
    }
    println!(
        "layer {}, z {:?}: {} base steps of {}",
        path.layer,
        path.z,
        path.path.len().saturating_sub(1),
        path.part.join("+")
    );
    for p in &path.path {
        let p: Vec<String> = p.iter().map(|v| format!("{v:.4}")).collect();
        println!("  {}", p.join(" "));
    }
    Ok(())
}

fn evaluate_goals(args: GoalsArgs) -> Result<()> {
    let GoalsArgs {
        run_dir,
        layer,
        goals,
        sample,
        within,
        radius,
        reaim,
        steps,
        json,
    } = args;
    let run_dir = run_dir.as_path();
    let goals = match (goals, within) {
        // The goals live in what the named layer's discriminator sees.
        (Some(path), _) => Goals::Given(read_points(&path, run_dir, |c| {
            Ok(c.layer(layer.unwrap_or(c.num_layers()))
                .disc_selector()?
                .dim())
        })?),
        (None, Some(within)) => {
            let range: Vec<f64> = within
                .split(',')
                .map(|v| v.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .ok()
                .filter(|r: &Vec<f64>| r.len() == 2)
                .with_context(|| format!("--within {within:?}: wants NEAR,FAR, two numbers"))?;
            Goals::Around {
                count: sample.unwrap_or(64),
                near: range[0],
                far: range[1],
            }
        }
        (None, None) => Goals::Sample(sample.unwrap_or(64)),
    };
    let attempt = goals::Attempt {
        radius,
        reaim,
        steps,
    };
    let report = goals::evaluate(run_dir, layer, goals, attempt)
        .with_context(|| format!("goals of {}", run_dir.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let aim = report
        .reaim
        .map_or(String::new(), |k| format!(", re-aimed every {k}"));
    println!(
        "layer {}: {} goals, reached within {} after {} base steps from the start{aim}",
        report.layer,
        report.goals.len(),
        report.radius,
        report.base_steps
    );
    for (name, r) in [
        ("the discriminator's skill", &report.discriminator),
        ("a random skill", &report.random),
        ("the best of 64 skills", &report.oracle),
    ] {
        println!(
            "  {name:<26} success {:.2}  arrived {:.2}  mean final distance {:.3}",
            r.success_rate, r.arrival_rate, r.mean_final_distance
        );
    }
    Ok(())
}

fn held_coverage(
    run_dir: &Path,
    layer: Option<usize>,
    steps: Option<usize>,
    json: bool,
) -> Result<()> {
    let held = strata_learner::eval::held_coverage(run_dir, layer, steps)
        .with_context(|| format!("coverage of {}", run_dir.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&held)?);
        return Ok(());
    }
    let c = &held.coverage;
    println!(
        "layer {}: {} skills held {} base steps ({} decisions)\n\
         coverage {} cells of {}, random actions {} ({:.2}x)\n\
         mean final distance {:.3}, random actions {:.3}",
        held.layer,
        held.rollouts,
        held.base_steps,
        held.decisions,
        c.coverage,
        c.part,
        c.random_coverage,
        c.coverage_ratio,
        c.mean_final_distance,
        c.random_mean_final_distance
    );
    Ok(())
}

fn evaluate_composability(
    run_dir: &Path,
    layer: Option<usize>,
    starts: Option<PathBuf>,
    json: bool,
) -> Result<()> {
    let starts = match starts {
        Some(path) => Some(read_points(&path, run_dir, |c| {
            Ok(env::build(&c.env)?.state().len())
        })?),
        None => None,
    };
    let report = composability::evaluate(run_dir, layer, starts)
        .with_context(|| format!("composability of {}", run_dir.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "layer {}: {} skills x {} start states, {} base steps each",
        report.layer,
        report.skills.len(),
        report.starts.len(),
        report.base_steps
    );
    println!(
        "mean displacement length {:.3}",
        report.mean_displacement_length
    );
    println!(
        "spread {:.4}  (mean over skills of the displacements' spread across starts / mean \
         displacement length)",
        report.spread
    );
    for s in &report.skills {
        let z: Vec<String> = s.z.iter().map(|v| format!("{v:+.2}")).collect();
        let d: Vec<String> = s
            .mean_displacement
            .iter()
            .map(|v| format!("{v:+.3}"))
            .collect();
        println!(
            "  z [{}]  mean displacement [{}]  spread {:.4}",
            z.join(" "),
            d.join(" "),
            s.std
        );
    }
    Ok(())
}

/// A flag the first Ctrl-C sets (the run stops after its current `unit`, with a checkpoint);
/// a second one exits at once.
fn stop_on_ctrl_c(unit: &'static str) -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        // Ignore write errors: stderr may be a pipe that the same Ctrl-C just closed.
        let _ = writeln!(
            std::io::stderr(),
            "\nstopping after this {unit} (checkpoint kept; Ctrl-C again to abort now)"
        );
    })
    .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

fn train(args: TrainArgs) -> Result<Ended> {
    let TrainArgs {
        config,
        mut set,
        seed,
        out,
        resume,
        stop_after,
        quiet,
    } = args;
    let (config, out, resuming) = match (resume, config) {
        (Some(dir), _) => (None, dir, true),
        (None, Some(path)) => {
            if let Some(s) = seed {
                set.push(format!("seed={s}"));
            }
            let c =
                Config::load(&path, &set).with_context(|| format!("loading {}", path.display()))?;
            let name = path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("run")
                .to_string();
            let out =
                out.unwrap_or_else(|| PathBuf::from("runs").join(format!("{name}-seed{}", c.seed)));
            (Some(c), out, false)
        }
        // clap requires --config unless --resume.
        (None, None) => anyhow::bail!("strata train needs --config FILE or --resume DIR"),
    };
    let stop = stop_on_ctrl_c("epoch")?;
    let opts = RunOptions {
        out: out.clone(),
        resume: resuming,
        stop_after,
        stop,
        layer: None,
    };

    let bar = ProgressBar::hidden();
    if !quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template("{bar:30} epoch {pos}/{len} {msg} [{elapsed} < {eta}]")
                .context("the progress bar's template")?,
        );
    }
    let mut on_epoch = |m: &EpochMetrics, at: Progress| {
        bar.set_length(at.epochs as u64);
        bar.set_position(m.epoch as u64);
        let cov = m
            .coverage
            .map(|c| format!(" coverage {c}"))
            .unwrap_or_default();
        let layer = if at.layers > 1 {
            format!("layer {}/{} ", at.layer, at.layers)
        } else {
            String::new()
        };
        let msg = format!(
            "{layer}log q {:.2} reward {:.2}{cov}",
            m.log_q, m.intrinsic_reward
        );
        if quiet || bar.is_hidden() {
            let _ = writeln!(
                std::io::stderr(),
                "epoch {}/{} {msg} ({:.2} s)",
                m.epoch,
                at.epochs,
                m.time_epoch
            );
        }
        bar.set_message(msg);
    };
    let outcome = strata_learner::train(config, &opts, &mut on_epoch)
        .with_context(|| format!("run {}", out.display()));
    bar.finish_and_clear();
    match outcome? {
        RunOutcome::Finished(summary) => {
            println!("{}", summary.to_json()?);
            eprintln!("run finished: {}", out.display());
            Ok(Ended::Finished)
        }
        RunOutcome::Stopped { epoch } => {
            eprintln!(
                "stopped after epoch {epoch}; continue with: strata train --resume {}",
                out.display()
            );
            Ok(Ended::Stopped)
        }
    }
}
