//! `strata bench`: the median wall time of a default nav2d epoch and its phases, as JSON.

use anyhow::{Context, Result};
use std::path::PathBuf;
use strata_learner::run::{RunOptions, RunOutcome};
use strata_learner::{Config, train};

#[derive(clap::Args)]
pub struct BenchArgs {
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
    if v.is_empty() { 0.0 } else if v.len() % 2 == 1 { v[v.len() / 2] } else { 0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2]) }
}

pub fn run(args: BenchArgs) -> Result<()> {
    let mut set = args.set.clone();
    set.push(format!("train.epochs={}", args.epochs));
    // Coverage evaluation is not part of an epoch of the algorithm; time it apart.
    set.push(format!("eval.every={}", args.epochs));
    let config = match &args.config {
        Some(p) => Config::load(p, &set)?,
        None => Config::from_toml("", &set)?,
    };
    let dir = std::env::temp_dir().join(format!("strata-bench-{}", std::process::id()));
    let opts = RunOptions { out: dir.clone(), resume: false, stop_after: None, stop: Default::default() };
    let mut rows = Vec::new();
    let outcome = train(Some(config), &opts, &mut |m, _| rows.push(m.clone())).context("benchmark run");
    let _ = std::fs::remove_dir_all(&dir);
    let RunOutcome::Finished(_) = outcome? else { anyhow::bail!("benchmark run stopped early") };
    let col = |f: fn(&strata_learner::EpochMetrics) -> f64| median(rows.iter().map(f).collect());
    let report = serde_json::json!({
        "benchmark": "nav2d_epoch",
        "config": args.config.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "built-in defaults".into()),
        "epochs": rows.len(),
        "threads": std::env::var("RAYON_NUM_THREADS").unwrap_or_default(),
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
