//! Zero-shot goal reaching (`strata eval goals`): for each goal `g`, a point in what the
//! layer's discriminator sees, the skill the discriminator names for it runs from the start
//! state (its mean actions, lower layers as configured); it succeeds when it ends within
//! `radius` of `g`, and arrives when it comes within `radius` at any base step. Continuous
//! skills: `z = E[tanh(u)]`, `u ~ N(mu(x_g), sigma^2 I)`, with `x_g = g - s` under state
//! normalisation (`g` otherwise); discrete: the argmax of the logits; METRA (unit skills):
//! `z = (phi(x_g) - phi(x_s)) / |phi(x_g) - phi(x_s)|`, the direction in which the skill's
//! reward grows fastest toward the goal. With `reaim = K` the skill is named again from the
//! state reached every K base steps (LSD's and METRA's zero-shot protocol): `z` changes, and
//! the state origin the policy and `phi` measure from stays the attempt's start (a new origin
//! at every re-aim shows the policy a moving body as one at rest: on Ant, 14 % of goals
//! reached against 83 %). Two baselines on the same goals, start and number of steps: a random
//! `z ~ p(z)` per goal, and the best of 64 sampled `z` per goal (an oracle that tries every
//! one and keeps the closest), each held for the whole attempt.

use crate::checkpoint;
use crate::discriminator::{Discriminator, tanh_gaussian_mean};
use crate::run::{RunError, frozen_skills};
use crate::snapshot::Checkpointable;
use serde::Serialize;
use std::path::Path;
use strata_actor::Environment;
use strata_actor::env;
use strata_actor::rollout::{Reaim, SkillRollouts, Starts};
use strata_actor::state_norm::normalise;
use strata_core::config::limits;
use strata_core::env::{EnvConfig, Selector};
use strata_core::{Config, Rng, RunDir, SkillPrior};

const GOALS_STREAM: u64 = 501;
/// Skills the oracle tries for every goal.
pub const ORACLE_SKILLS: usize = 64;

/// Where the goals come from.
pub enum Goals {
    Given(Vec<Vec<f64>>),
    /// This many, uniform in the box the environment's first part stays in.
    Sample(usize),
    /// This many, at a distance uniform in `[near, far]` from the start in a uniformly drawn
    /// direction (any environment).
    Around {
        count: usize,
        near: f64,
        far: f64,
    },
}

/// How an attempt runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attempt {
    /// Reached: within this distance of the goal.
    pub radius: f64,
    /// Name the skill again every this many base steps (`None`: once, at the start).
    pub reaim: Option<usize>,
    /// Base steps of the whole attempt (`None`: one skill of the layer).
    pub steps: Option<usize>,
}

/// How often one way of choosing skills reached its goals.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Reaching {
    /// Ended within the radius.
    pub success_rate: f64,
    /// Came within the radius at some base step.
    pub arrival_rate: f64,
    pub mean_final_distance: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct GoalResult {
    pub goal: Vec<f64>,
    /// The skill the discriminator names for it from the start, and where the attempt ended.
    pub z: Vec<f32>,
    /// Every skill the attempt ran, one per re-aim (`z` first).
    pub aims: Vec<Vec<f32>>,
    pub reached: Vec<f32>,
    pub distance: f64,
    /// The closest the attempt came.
    pub closest: f64,
    pub random_distance: f64,
    pub oracle_distance: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct GoalReport {
    pub layer: usize,
    pub radius: f64,
    /// Base steps each attempt took.
    pub base_steps: usize,
    /// Base steps between re-aims (`None`: one skill per attempt).
    pub reaim: Option<usize>,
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

/// `finals` and `closest` hold one distance per goal.
fn reaching(finals: &[f64], closest: &[f64], radius: f64) -> Reaching {
    let n = finals.len().max(1) as f64;
    let within = |d: &[f64]| d.iter().filter(|&&d| d <= radius).count() as f64 / n;
    Reaching {
        success_rate: within(finals),
        arrival_rate: within(closest),
        mean_final_distance: finals.iter().sum::<f64>() / n,
    }
}

/// The base steps of an attempt and between re-aims, checked against the layer's decisions
/// (`per_decision` base steps each).
fn attempt_steps(
    attempt: &Attempt,
    skill_steps: usize,
    per_decision: usize,
) -> Result<(usize, usize), RunError> {
    let steps = attempt.steps.unwrap_or(skill_steps);
    let every = attempt.reaim.unwrap_or(steps);
    for (flag, n) in [("--steps", steps), ("--reaim", every)] {
        if n == 0 || !n.is_multiple_of(per_decision) {
            return Err(RunError::Layer(format!(
                "{flag} {n}: must be a positive multiple of the layer's decision, \
                 {per_decision} base steps"
            )));
        }
    }
    if steps > limits::STEPS_PER_EPOCH {
        return Err(RunError::Layer(format!(
            "--steps {steps} is more than the limit, {}",
            limits::STEPS_PER_EPOCH
        )));
    }
    if every > steps {
        return Err(RunError::Layer(format!(
            "--reaim {every} is longer than the attempt, {steps} base steps"
        )));
    }
    Ok((steps, every))
}

/// A frozen layer's discriminator as a controller: the skill it names for a goal from a
/// state.
pub struct Aimer {
    disc: Discriminator,
    prior: SkillPrior,
    sigma: f64,
    state_norm: bool,
    /// What the discriminator sees: goals and states are points of it.
    pub sees: Selector,
}

impl Aimer {
    /// Layer `k`'s discriminator at the layer's last checkpoint (the one it was frozen with).
    pub fn load(config: &Config, run_dir: &Path, k: usize) -> Result<Self, RunError> {
        let layer = config.layer(k);
        let sees = layer.disc_selector()?;
        let mut disc = Discriminator::of_config(&layer, sees.dim(), &mut Rng::new(0))?;
        let (_, snap) = checkpoint::load_latest(
            &RunDir::new(run_dir)
                .layer(k, config.num_layers())
                .checkpoints(),
        )?;
        disc.restore(&snap)?;
        Ok(Self {
            disc,
            prior: layer.skills.prior(),
            sigma: layer.discriminator.sigma,
            state_norm: layer.skills.state_norm,
            sees,
        })
    }

    /// Whether goals and states are measured from the skill's origin.
    pub fn state_norm(&self) -> bool {
        self.state_norm
    }

    /// The skill named for each goal from the state `current[i]`, both measured from the
    /// skill's origin `origin` under state normalisation.
    pub fn name(
        &self,
        goals: &[Vec<f64>],
        current: &[Vec<f32>],
        origin: &[f32],
    ) -> candle_core::Result<Vec<Vec<f32>>> {
        let (n, dim) = (goals.len(), origin.len());
        let inputs: Vec<f32> = goals
            .iter()
            .map(|g| g.iter().map(|&g| g as f32).collect::<Vec<f32>>())
            .chain(current.iter().cloned())
            .flat_map(|x| normalise(&x, origin, self.state_norm))
            .collect();
        let out = self.disc.output_rows(&inputs, 2 * n, dim)?;
        let prior = self.prior;
        let width = prior.input_dim();
        let (at_goal, at_state) = out.split_at(n * width);
        Ok(at_goal
            .chunks_exact(width)
            .zip(at_state.chunks_exact(width))
            .map(|(row, here)| match prior {
                SkillPrior::Sphere { .. } => {
                    let toward: Vec<f32> = row.iter().zip(here).map(|(g, s)| g - s).collect();
                    prior.skill_of_action(&toward)
                }
                SkillPrior::Continuous { .. } => row
                    .iter()
                    .map(|&mu| tanh_gaussian_mean(mu as f64, self.sigma) as f32)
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
            .collect())
    }
}

/// Where each rollout ended (what `sees` sees) and the closest it came to its goal.
struct Ends {
    at: Vec<Vec<f32>>,
    closest: Vec<f64>,
}

/// Rollouts of `skills` from `start`, each measured against its goal; `reaim` names them anew
/// on the way.
fn roll(
    rollouts: &SkillRollouts,
    sees: &Selector,
    skills: &[Vec<f32>],
    start: &[f64],
    goals: &[Vec<f64>],
    lower_rng: &mut Rng,
    reaim: Option<Reaim>,
) -> Result<Ends, RunError> {
    let n = skills.len();
    let mut ends = Ends {
        at: vec![Vec::new(); n],
        closest: vec![f64::INFINITY; n],
    };
    rollouts.visit_aimed(
        skills,
        Starts::States(&vec![start.to_vec(); n]),
        None,
        lower_rng,
        reaim,
        &mut |i, env: &dyn Environment| {
            let at = env::select(sees, env);
            ends.closest[i] = ends.closest[i].min(distance(&at, &goals[i]));
            ends.at[i] = at;
        },
    )?;
    Ok(ends)
}

/// Evaluate frozen layer `layer` (default: the run's top) of the run in `run_dir` on `goals`.
pub fn evaluate(
    run_dir: &Path,
    layer: Option<usize>,
    goals: Goals,
    attempt: Attempt,
) -> Result<GoalReport, RunError> {
    let radius = attempt.radius;
    if !(radius > 0.0 && radius.is_finite()) {
        return Err(RunError::Layer(format!(
            "--radius must be positive, got {radius}"
        )));
    }
    let config = crate::run::run_config(run_dir)?;
    let (k, top, stack) = frozen_skills(&config, run_dir, layer)?;
    let layer_config = config.layer(k);
    let aimer = Aimer::load(&config, run_dir, k)?;
    let sees = aimer.sees.clone();
    let dim = sees.dim();
    let per_decision = stack.base_steps_per_decision();
    let (steps, every) = attempt_steps(
        &attempt,
        layer_config.skills.length * per_decision,
        per_decision,
    )?;

    let prior = layer_config.skills.prior();

    let mut start_env = env::build(&config.env)?;
    start_env.reset(&mut Rng::stream(config.seed, GOALS_STREAM));
    let start_state = start_env.state();
    let start = env::select(&sees, start_env.as_ref());
    let mut rng = Rng::stream(config.seed, GOALS_STREAM + 1);
    let goals = match goals {
        Goals::Given(g) => g,
        Goals::Sample(n) => sample_goals(&layer_config, start_env.as_ref(), n, &mut rng)?,
        Goals::Around { count, near, far } => goals_around(&start, count, near, far, &mut rng)?,
    };
    if let Some(g) = goals.iter().find(|g| g.len() != dim) {
        return Err(RunError::Layer(format!(
            "a goal has {} coordinates; the discriminator sees {dim}",
            g.len()
        )));
    }
    let n = goals.len();
    let name = |current: &[Vec<f32>]| aimer.name(&goals, current, &start);
    let mut rollouts = SkillRollouts::of_layer(&layer_config, &stack, top.policy(), &sees);
    rollouts.decisions = steps / per_decision;
    let mut lower_rng = Rng::stream(config.seed, GOALS_STREAM + 2);

    // The named skills, named again from where they got to every `every` base steps.
    let first = name(&vec![start.clone(); n])?;
    let mut aims: Vec<Vec<Vec<f32>>> = first.iter().map(|z| vec![z.clone()]).collect();
    let mut aim = |envs: &[Box<dyn Environment>]| {
        let current: Vec<Vec<f32>> = envs[..n]
            .iter()
            .map(|e| env::select(&sees, e.as_ref()))
            .collect();
        let skills = name(&current)?;
        for (a, z) in aims.iter_mut().zip(&skills) {
            a.push(z.clone());
        }
        Ok(skills)
    };
    let reaim = (every < steps).then_some(Reaim {
        every: every / per_decision,
        aim: &mut aim,
    });
    let named = roll(
        &rollouts,
        &sees,
        &first,
        &start_state,
        &goals,
        &mut lower_rng,
        reaim,
    )?;

    // The baselines hold one skill each for the whole attempt.
    let random_z: Vec<Vec<f32>> = goals.iter().map(|_| prior.sample(&mut rng)).collect();
    let random = roll(
        &rollouts,
        &sees,
        &random_z,
        &start_state,
        &goals,
        &mut lower_rng,
        None,
    )?;
    let oracle_z = prior.evaluation_set(ORACLE_SKILLS, &mut rng);
    let paths = rollouts.paths(
        &oracle_z,
        Starts::States(&vec![start_state; oracle_z.len()]),
        None,
        &mut lower_rng,
    )?;
    // Per goal: the best final distance of the 64 skills, and the closest any came.
    let (oracle_final, oracle_closest): (Vec<f64>, Vec<f64>) = goals
        .iter()
        .map(|g| {
            paths
                .iter()
                .fold((f64::INFINITY, f64::INFINITY), |(f, c), p| {
                    let end = p.last().map_or(f64::INFINITY, |e| distance(e, g));
                    let near = p
                        .iter()
                        .map(|x| distance(x, g))
                        .fold(f64::INFINITY, f64::min);
                    (f.min(end), c.min(near))
                })
        })
        .unzip();

    let results: Vec<GoalResult> = (0..n)
        .zip(aims)
        .map(|(i, aims)| GoalResult {
            goal: goals[i].clone(),
            z: first[i].clone(),
            aims,
            reached: named.at[i].clone(),
            distance: distance(&named.at[i], &goals[i]),
            closest: named.closest[i],
            random_distance: distance(&random.at[i], &goals[i]),
            oracle_distance: oracle_final[i],
        })
        .collect();
    let finals: Vec<f64> = results.iter().map(|r| r.distance).collect();
    let random_finals: Vec<f64> = results.iter().map(|r| r.random_distance).collect();
    Ok(GoalReport {
        layer: k,
        radius,
        base_steps: steps,
        reaim: attempt.reaim,
        start,
        discriminator: reaching(&finals, &named.closest, radius),
        random: reaching(&random_finals, &random.closest, radius),
        oracle: reaching(&oracle_final, &oracle_closest, radius),
        goals: results,
    })
}

/// `count` goals around `start`: a direction uniform on the sphere of its dimension and a
/// distance uniform in `[near, far]`.
fn goals_around(
    start: &[f32],
    count: usize,
    near: f64,
    far: f64,
    rng: &mut Rng,
) -> Result<Vec<Vec<f64>>, RunError> {
    if !(near >= 0.0 && near <= far && far.is_finite()) {
        return Err(RunError::Layer(format!(
            "--within {near},{far}: wants 0 <= NEAR <= FAR, both finite"
        )));
    }
    let sphere = SkillPrior::Sphere { dim: start.len() };
    Ok((0..count)
        .map(|_| {
            let direction = sphere.sample(rng);
            let r = near + (far - near) * rng.uniform();
            start
                .iter()
                .zip(&direction)
                .map(|(&s, &u)| s as f64 + r * u as f64)
                .collect()
        })
        .collect())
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
