//! `strata task`: learn a task with a reward, on frozen skills or flat.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;
use strata_cli::process::Ended;
use strata_core::task::TaskConfig;
use strata_learner::task::{NewTaskRun, TaskOptions, TaskOutcome, run_task, zero_shot};

#[derive(clap::Args)]
pub struct TaskArgs {
    /// The task's TOML config (`[env]`, `[task]`, `[train]`, `[sac]`, ...).
    #[arg(long, required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// Act with the frozen skills of this run directory (`strata train --out`): a SAC
    /// manager chooses a skill, held for its skill length.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "flat")]
    skills: Option<PathBuf>,
    /// The frozen layer whose skills the manager chooses (default: the top one).
    #[arg(long, requires = "skills")]
    layer: Option<usize>,
    /// Plain SAC on the environment's own actions, with the same budget (the baseline).
    #[arg(long, required_unless_present_any = ["skills", "resume"])]
    flat: bool,
    /// Override a config key, e.g. --set train.steps=20000 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Seed of the run (same as --set seed=N).
    #[arg(long)]
    seed: Option<u64>,
    /// Run directory; default runs/task-<config name>-<flat|skills>-seed<N>.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the task run in this directory from its latest checkpoint.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "set", "seed", "out", "skills", "flat"])]
    resume: Option<PathBuf>,
    /// Stop, resumably, once this many evaluations are done in total (exit code 3).
    #[arg(long, value_name = "EPOCHS")]
    stop_after: Option<usize>,
    /// No line per evaluation.
    #[arg(long)]
    quiet: bool,
}

pub fn task(args: TaskArgs) -> Result<Ended> {
    let TaskArgs {
        config,
        skills,
        layer,
        flat: _,
        mut set,
        seed,
        out,
        resume,
        stop_after,
        quiet,
    } = args;
    let (new, out) = match (resume, config) {
        (Some(dir), _) => (None, dir),
        (None, Some(path)) => {
            if let Some(s) = seed {
                set.push(format!("seed={s}"));
            }
            let config = TaskConfig::load(&path, &set)
                .with_context(|| format!("loading {}", path.display()))?;
            let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("task");
            let how = if skills.is_some() { "skills" } else { "flat" };
            let out = out.unwrap_or_else(|| {
                PathBuf::from("runs").join(format!("task-{name}-{how}-seed{}", config.seed))
            });
            let skills = skills.map(|dir| (dir, layer));
            (Some(NewTaskRun { config, skills }), out)
        }
        (None, None) => anyhow::bail!("strata task needs --config FILE or --resume DIR"),
    };
    let stop = crate::stop_on_ctrl_c("evaluation")?;
    let opts = TaskOptions {
        out: out.clone(),
        stop_after,
        stop,
    };
    let mut on_epoch = |m: &strata_core::task::TaskMetrics, epochs: usize| {
        if quiet {
            return;
        }
        let success = m
            .success_rate
            .map(|s| format!(" success {s:.2}"))
            .unwrap_or_default();
        let _ = writeln!(
            std::io::stderr(),
            "epoch {}/{epochs} env steps {} return {:.2}{success} ({:.2} s)",
            m.epoch,
            m.env_steps,
            m.eval_return,
            m.time_s
        );
    };
    match run_task(new, &opts, &mut on_epoch)
        .with_context(|| format!("task run {}", out.display()))?
    {
        TaskOutcome::Finished(summary) => {
            println!("{}", serde_json::to_string_pretty(&summary)?);
            eprintln!("task run finished: {}", out.display());
            Ok(Ended::Finished)
        }
        TaskOutcome::Stopped { epoch } => {
            eprintln!(
                "stopped after evaluation {epoch}; continue with: strata task --resume {}",
                out.display()
            );
            Ok(Ended::Stopped)
        }
    }
}

#[derive(clap::Args)]
pub struct ZeroShotArgs {
    /// The task's TOML config (a goal task: its goals, episodes and task.skill_length).
    #[arg(long)]
    config: PathBuf,
    /// The run directory whose frozen skills are aimed at the goals.
    #[arg(long, value_name = "RUN_DIR")]
    skills: PathBuf,
    /// The frozen layer (default: the top one).
    #[arg(long)]
    layer: Option<usize>,
    /// Override a config key, e.g. --set train.eval_episodes=100 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Seed of the evaluation episodes (same as --set seed=N).
    #[arg(long)]
    seed: Option<u64>,
    /// Also the best of 64 random skills per episode, each held for the whole episode and
    /// tried from its start (the skills' reach; 64 times the evaluation's steps).
    #[arg(long)]
    oracle: bool,
    /// Print JSON: {"layer", "episodes", "decision_steps", "aimed": {"return",
    /// "success_rate", "final_distance"}, "random": {...}, "oracle": {...}}; "aimed" is
    /// null where the skills run keeps no checkpoint of the layer (only frozen layers),
    /// "oracle" without --oracle.
    #[arg(long)]
    json: bool,
}

/// `strata eval task`: the skills aimed at each goal by their discriminator, with no task
/// training, beside random skills (and the best of 64 held for the whole episode).
pub fn evaluate_zero_shot(args: ZeroShotArgs) -> Result<()> {
    let ZeroShotArgs {
        config,
        skills,
        layer,
        mut set,
        seed,
        oracle,
        json,
    } = args;
    if let Some(s) = seed {
        set.push(format!("seed={s}"));
    }
    let task =
        TaskConfig::load(&config, &set).with_context(|| format!("loading {}", config.display()))?;
    let report = zero_shot(&task, &skills, layer, oracle)
        .with_context(|| format!("aiming the skills of {}", skills.display()))?;
    if report.aimed.is_none() {
        eprintln!(
            "{} keeps no checkpoint of layer {}, so no discriminator to aim with: random \
             skills only",
            skills.display(),
            report.layer
        );
    }
    if json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "layer {}, {} episodes, a skill every {} base steps",
        report.layer, report.episodes, report.decision_steps
    );
    let rows = [
        ("aimed", report.aimed.as_ref()),
        ("random", Some(&report.random)),
        ("oracle", report.oracle.as_ref()),
    ];
    for (how, e) in rows.into_iter().filter_map(|(how, e)| Some((how, e?))) {
        let success = e
            .success_rate
            .map(|s| format!("  success {s:.2}"))
            .unwrap_or_default();
        let distance = e
            .final_distance
            .map(|d| format!("  final distance {d:.2}"))
            .unwrap_or_default();
        println!("  {how:<7} return {:.2}{success}{distance}", e.ret);
    }
    Ok(())
}
