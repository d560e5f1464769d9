//! `strata bench`: the median wall time of a default nav2d epoch and its phases, and
//! `strata bench transport`: transitions per second through shared memory. Both print JSON.

use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use std::sync::{Arc, Barrier};
use std::time::Instant;
use strata_actor::TransitionBatch;
use strata_actor::transport::TransitionSource;
use strata_actor::transport::shm::{ShmConfig, TransitionPublisher, TransitionSubscriber};
use strata_learner::run::{RunOptions, RunOutcome};
use strata_learner::{Config, train};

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
    /// Transitions per second over iceoryx2 from several publishers to one learner.
    Transport(TransportArgs),
}

#[derive(clap::Args)]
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
    if v.is_empty() { 0.0 } else if v.len() % 2 == 1 { v[v.len() / 2] } else { 0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2]) }
}

pub fn run(args: BenchArgs) -> Result<()> {
    match args.target {
        Some(Target::Transport(t)) => transport(t),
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

/// A batch with valid done flags and steps_left, as an actor would send.
fn synthetic_batch(args: &TransportArgs) -> TransitionBatch {
    let mut b = TransitionBatch::new(args.obs_dim, args.skill_dim, args.action_dim);
    for i in 0..args.batch {
        let v = i as f32 * 1e-3;
        b.push(&vec![v; args.obs_dim], &vec![0.5; args.skill_dim], &vec![-0.5; args.action_dim], &vec![v + 1e-3; args.obs_dim], 20 - i % 20);
    }
    b
}

fn transport(args: TransportArgs) -> Result<()> {
    let dims = (args.obs_dim, args.skill_dim, args.action_dim);
    let mut results = Vec::new();
    for &publishers in &args.publishers {
        if publishers == 0 {
            bail!("--publishers: counts must be at least 1");
        }
        let run = (std::process::id() as u64) << 8 | publishers as u64;
        let config = ShmConfig { max_actors: publishers, max_batch: args.batch, ..ShmConfig::new(run, 0) };
        let mut learner = TransitionSubscriber::new(&config, dims)?;
        let per_publisher = (args.batches / publishers).max(1);
        let ready = Arc::new(Barrier::new(publishers + 1));
        let threads: Vec<_> = (0..publishers)
            .map(|actor| {
                let (config, ready, batch) = (config.clone(), ready.clone(), synthetic_batch(&args));
                std::thread::spawn(move || -> Result<()> {
                    let mut publisher = TransitionPublisher::new(&config, actor as u32, std::process::id() as u64, dims, Default::default())?;
                    ready.wait();
                    for _ in 0..per_publisher {
                        publisher.send(&batch)?;
                    }
                    Ok(())
                })
            })
            .collect();
        ready.wait();
        let start = Instant::now();
        for _ in 0..per_publisher * publishers {
            learner.next_transitions(args.batch)?;
        }
        let seconds = start.elapsed().as_secs_f64();
        for t in threads {
            t.join().map_err(|_| anyhow::anyhow!("publisher thread panicked"))??;
        }
        let stats = learner.stats();
        if stats.gaps + stats.rejected + stats.duplicates > 0 {
            bail!("transport lost or refused batches: {stats:?}");
        }
        let transitions = stats.transitions as f64;
        let row_bytes = 4 * (2 * args.obs_dim + args.skill_dim + args.action_dim + 2);
        results.push(serde_json::json!({
            "publishers": publishers,
            "batches": stats.batches,
            "seconds": seconds,
            "transitions_per_s": transitions / seconds,
            "gb_per_s": transitions * row_bytes as f64 / seconds / 1e9,
        }));
    }
    let report = serde_json::json!({
        "benchmark": "transport_iceoryx2",
        "batch": args.batch,
        "dims": {"obs": args.obs_dim, "skill": args.skill_dim, "action": args.action_dim},
        "note": "publishers are threads with their own iceoryx2 nodes; the learner decodes every batch into a TransitionBatch",
        "results": results,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
