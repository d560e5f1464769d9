//! A task with no task training (`strata eval task`): at every decision the skill the frozen
//! layer's discriminator names for the episode's current goal from where the body is
//! (`z = (phi(g) - phi(s)) / |phi(g) - phi(s)|` for METRA's unit skills), measured from the
//! skill's kept origin, held `task.skill_length` base steps, on the same evaluation episodes
//! a task learner is scored on; beside it uniformly random skills (what a manager does before
//! it learns). The first is what a manager on these skills can reach by reading the goal
//! alone: a ceiling it should come near, or a sign that the skills cannot do the task.
//! The discriminator lives in the layer's checkpoints, not in its frozen blob: a run that
//! keeps only frozen layers (a task run's `skills/`, a test fixture) gets the random skills
//! alone.

use super::{Evaluation, TaskRunError, run_episodes, skills_stack};
use crate::goals::Aimer;
use crate::run::run_config;
use serde::Serialize;
use std::path::Path;
use strata_actor::env;
use strata_actor::task::{TaskEnv, TaskError};
use strata_core::env::Selector;
use strata_core::task::TaskConfig;
use strata_core::{Rng, RunDir};

/// Stream of the random skills' choices, apart from the task learner's.
const RANDOM_STREAM: u64 = 305;

#[derive(Clone, Debug, Serialize)]
pub struct ZeroShotReport {
    pub layer: usize,
    pub episodes: usize,
    /// Base steps each skill is held.
    pub decision_steps: usize,
    /// The discriminator's skill for the current goal, at every decision; `None` where the
    /// run keeps no checkpoint of the layer (its discriminator).
    pub aimed: Option<Evaluation>,
    /// A uniformly random skill at every decision.
    pub random: Evaluation,
}

/// Whether `sees` is the goal's coordinates (the first part of the features), as a
/// discriminator on `"obs"` of a nav body is: the same numbers along a few random steps.
fn sees_the_goal(config: &TaskConfig, sees: &Selector) -> Result<bool, TaskRunError> {
    let goal_dim = config.goal_dim();
    if sees.dim() != goal_dim {
        return Ok(false);
    }
    let mut env = env::build(&config.env).map_err(TaskError::from)?;
    let mut rng = Rng::new(0);
    env.reset(&mut rng);
    let m = env.action_dim();
    for _ in 0..3 {
        let action: Vec<f32> = (0..m).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
        env.step(&action);
        if env::select(sees, env.as_ref()) != env.features()[..goal_dim] {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Both controllers on `config`'s evaluation episodes with layer `layer` (default: the top)
/// of the skills run in `skills`.
pub fn zero_shot(
    config: &TaskConfig,
    skills: &Path,
    layer: Option<usize>,
) -> Result<ZeroShotReport, TaskRunError> {
    let fail = |message: String| TaskRunError::Skills {
        run: skills.to_path_buf(),
        message,
    };
    if !config.task.kind.has_goal() {
        return Err(fail(format!(
            "a zero-shot controller aims the skills at a goal; the {:?} task has none",
            config.task.kind
        )));
    }
    let (stack, k) = skills_stack(config, skills, layer)?;
    let run = run_config(skills)?;
    let kept = RunDir::new(skills)
        .layer(k, run.num_layers())
        .checkpoints()
        .root()
        .exists();
    let aimer = kept.then(|| Aimer::load(&run, skills, k)).transpose()?;
    if let Some(aimer) = &aimer
        && !sees_the_goal(config, &aimer.sees)?
    {
        return Err(fail(format!(
            "layer {k}'s discriminator sees other numbers ({}) than the task's goal \
             coordinates (the environment's first part, {}); it cannot name a skill for a goal",
            aimer.sees.dim(),
            config.goal_dim()
        )));
    }
    let mut env = TaskEnv::new(config, stack.clone())?;
    let decision_steps = stack.base_steps_per_decision();
    let aimed = aimer
        .map(|aimer| {
            run_episodes(config, &mut env, |env, _| {
                let goal: Vec<f64> = env.goal().iter().map(|&g| f64::from(g)).collect();
                let z = aimer.name(&[goal], &[env.achieved()], &env.skill_origin())?;
                Ok(z.into_iter().next().unwrap_or_default())
            })
        })
        .transpose()?;
    let mut rng = Rng::stream(config.seed, RANDOM_STREAM);
    let m = env.action_dim();
    let random = run_episodes(config, &mut env, |_, _| {
        Ok((0..m).map(|_| rng.uniform_in(-1.0, 1.0)).collect())
    })?;
    Ok(ZeroShotReport {
        layer: k,
        episodes: config.train.eval_episodes,
        decision_steps,
        aimed,
        random,
    })
}
