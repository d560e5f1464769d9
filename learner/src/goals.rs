//! Zero-shot goal reaching (`strata eval goals`): for each goal `g`, a point in what the
//! layer's discriminator sees, the skill the discriminator names for it runs once from the
//! start state (its mean actions, lower layers as configured); it succeeds when it ends
//! within `radius` of `g`. Continuous skills: `z = E[tanh(u)]`, `u ~ N(mu(x_g), sigma^2 I)`,
//! with `x_g = g - s0` under state normalisation (`g` otherwise); discrete: the argmax of
//! the logits; METRA (unit skills): `z = (phi(x_g) - phi(x_0)) / |phi(x_g) - phi(x_0)|`,
//! the direction in which the skill's reward grows fastest toward the goal. Two baselines on
//! the same goals and start: a random `z ~ p(z)` per goal, and the best of 64 sampled `z` per goal (an oracle that tries every one and keeps the closest).

use crate::checkpoint;
use crate::discriminator::{Discriminator, tanh_gaussian_mean};
use crate::run::{RunError, frozen_skills};
use crate::snapshot::Checkpointable;
use serde::Serialize;
use std::path::Path;
use strata_actor::env;
use strata_actor::rollout::{SkillRollouts, Starts};
use strata_actor::state_norm::normalise;
use strata_core::env::EnvConfig;
use strata_core::{Config, Rng, RunDir, SkillPrior};

const GOALS_STREAM: u64 = 501;
/// Skills the oracle tries for every goal.
pub const ORACLE_SKILLS: usize = 64;

/// Where the goals come from.
pub enum Goals {
    Given(Vec<Vec<f64>>),
    /// This many, uniform in the box the environment's first part stays in.
    Sample(usize),
}

/// Success rate and mean final distance of one way of choosing skills.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Reaching {
    pub success_rate: f64,
    pub mean_final_distance: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct GoalResult {
    pub goal: Vec<f64>,
    /// The skill the discriminator names, and where it ended.
    pub z: Vec<f32>,
    pub reached: Vec<f32>,
    pub distance: f64,
    pub random_distance: f64,
    pub oracle_distance: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct GoalReport {
    pub layer: usize,
    pub radius: f64,
    /// Base steps each rollout took.
    pub base_steps: usize,
    /// What the discriminator sees of the start state.
    pub start: Vec<f32>,
    pub discriminator: Reaching,
    pub random: Reaching,
    pub oracle: Reaching,
    pub goals: Vec<GoalResult>,
}

fn distance(a: &[f32], g: &[f64]) -> f64 {
    a.iter()
        .zip(g)
        .map(|(&a, g)| (a as f64 - g).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn reaching(distances: &[f64], radius: f64) -> Reaching {
    let n = distances.len().max(1) as f64;
    Reaching {
        success_rate: distances.iter().filter(|&&d| d <= radius).count() as f64 / n,
        mean_final_distance: distances.iter().sum::<f64>() / n,
    }
}

/// Evaluate frozen layer `layer` (default: the run's top) of the run in `run_dir` on `goals`.
pub fn evaluate(
    run_dir: &Path,
    layer: Option<usize>,
    goals: Goals,
    radius: f64,
) -> Result<GoalReport, RunError> {
    if !(radius > 0.0 && radius.is_finite()) {
        return Err(RunError::Layer(format!(
            "--radius must be positive, got {radius}"
        )));
    }
    let config = crate::run::run_config(run_dir)?;
    let (k, top, stack) = frozen_skills(&config, run_dir, layer)?;
    let layer_config = config.layer(k);
    let sees = layer_config.disc_selector()?;
    let dim = sees.dim();

    // The discriminator at the layer's last checkpoint (the one it was frozen with).
    let d = &layer_config.discriminator;
    let prior = layer_config.skills.prior();
    let mut disc = Discriminator::of_config(&layer_config, dim, &mut Rng::new(0))?;
    let (_, snap) = checkpoint::load_latest(
        &RunDir::new(run_dir)
            .layer(k, config.num_layers())
            .checkpoints(),
    )?;
    disc.restore(&snap)?;

    let mut start_env = env::build(&config.env)?;
    start_env.reset(&mut Rng::stream(config.seed, GOALS_STREAM));
    let start_state = start_env.state();
    let start = env::select(&sees, start_env.as_ref());
    let mut rng = Rng::stream(config.seed, GOALS_STREAM + 1);
    let goals = match goals {
        Goals::Given(g) => g,
        Goals::Sample(n) => sample_goals(&layer_config, start_env.as_ref(), n, &mut rng)?,
    };
    if let Some(g) = goals.iter().find(|g| g.len() != dim) {
        return Err(RunError::Layer(format!(
            "a goal has {} coordinates; the discriminator sees {dim}",
            g.len()
        )));
    }

    // The discriminator's skill for each goal; the last row is the start itself.
    let norm = layer_config.skills.state_norm;
    let inputs: Vec<f32> = goals
        .iter()
        .map(|g| g.iter().map(|&g| g as f32).collect::<Vec<f32>>())
        .chain([start.clone()])
        .flat_map(|g| normalise(&g, &start, norm))
        .collect();
    let out = disc.output_rows(&inputs, goals.len() + 1, dim)?;
    let (out, phi_start) = out.split_at(goals.len() * prior.input_dim());
    let named: Vec<Vec<f32>> = out
        .chunks_exact(prior.input_dim())
        .map(|row| match prior {
            SkillPrior::Sphere { .. } => {
                let toward: Vec<f32> = row.iter().zip(phi_start).map(|(g, s)| g - s).collect();
                prior.skill_of_action(&toward)
            }
            SkillPrior::Continuous { .. } => row
                .iter()
                .map(|&mu| tanh_gaussian_mean(mu as f64, d.sigma) as f32)
                .collect(),
            SkillPrior::Discrete { count } => {
                let best = row
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .map_or(0, |(i, _)| i);
                (0..count).map(|i| f32::from(u8::from(i == best))).collect()
            }
        })
        .collect();
    let random: Vec<Vec<f32>> = goals.iter().map(|_| prior.sample(&mut rng)).collect();
    let oracle = prior.evaluation_set(ORACLE_SKILLS, &mut rng);

    let rollouts = SkillRollouts::of_layer(&layer_config, &stack, top.policy(), &sees);
    let skills: Vec<Vec<f32>> = named
        .iter()
        .chain(&random)
        .chain(&oracle)
        .cloned()
        .collect();
    let starts = vec![start_state; skills.len()];
    let paths = rollouts.paths(
        &skills,
        Starts::States(&starts),
        None,
        &mut Rng::stream(config.seed, GOALS_STREAM + 2),
    )?;
    let ends: Vec<&Vec<f32>> = paths.iter().filter_map(|p| p.last()).collect();
    let n = goals.len();
    let (ends_named, ends_random, ends_oracle) = (&ends[..n], &ends[n..2 * n], &ends[2 * n..]);
    let results: Vec<GoalResult> = goals
        .iter()
        .enumerate()
        .map(|(i, g)| GoalResult {
            goal: g.clone(),
            z: named[i].clone(),
            reached: ends_named[i].clone(),
            distance: distance(ends_named[i], g),
            random_distance: distance(ends_random[i], g),
            oracle_distance: ends_oracle
                .iter()
                .map(|e| distance(e, g))
                .fold(f64::INFINITY, f64::min),
        })
        .collect();
    let of =
        |f: fn(&GoalResult) -> f64| reaching(&results.iter().map(f).collect::<Vec<_>>(), radius);
    Ok(GoalReport {
        layer: k,
        radius,
        base_steps: paths.first().map_or(0, |p| p.len().saturating_sub(1)),
        start,
        discriminator: of(|r| r.distance),
        random: of(|r| r.random_distance),
        oracle: of(|r| r.oracle_distance),
        goals: results,
    })
}

/// `n` goals uniform in the box the environment's first part stays in, where the
/// discriminator sees that part (a nav or maze position).
fn sample_goals(
    config: &Config,
    env: &dyn strata_actor::Environment,
    n: usize,
    rng: &mut Rng,
) -> Result<Vec<Vec<f64>>, RunError> {
    let point_env = matches!(config.env, EnvConfig::Nav(_) | EnvConfig::Maze(_));
    let sees_position = config.disc_selector()? == config.coverage_selector()?
        || config.discriminator.obs.names() == ["obs"];
    let bounds = match env.bounds() {
        Some(b) if point_env && sees_position => b,
        _ => {
            return Err(RunError::Layer(format!(
                "goals are sampled in a nav or maze box the discriminator sees; give --goals \
                 FILE for {}",
                config.env.kind()
            )));
        }
    };
    Ok((0..n)
        .map(|_| {
            bounds
                .iter()
                .map(|&(lo, hi)| rng.uniform_in(lo, hi) as f64)
                .collect()
        })
        .collect())
}
