//! A task with no task training (`strata eval task`): at every decision the skill the frozen
//! layer's discriminator names for the episode's current goal from where the body is
//! (`z = (phi(g) - phi(s)) / |phi(g) - phi(s)|` for METRA's unit skills, where `g` is what the
//! discriminator sees now with the goal's part moved to the goal: the block's position on
//! FetchPush, whose discriminator sees the gripper's too), measured from the skill's kept
//! origin, held `task.skill_length` base steps, on the same evaluation episodes
//! a task learner is scored on; beside it uniformly random skills (what a manager does before
//! it learns) and, where asked for, the best of 64 random skills per episode, each held for
//! the whole episode (the skills' reach: what one well-chosen skill per episode can do). The
//! first is what a manager on these skills can reach by reading the goal alone: a ceiling it
//! should come near, or a sign that the skills cannot do the task.
//! The discriminator lives in the layer's checkpoints, not in its frozen blob: a run that
//! keeps only frozen layers (a task run's `skills/`, a test fixture) gets the random skills
//! alone.

use super::{Evaluation, TaskRunError, best_episodes, run_episodes, skills_stack};
use crate::goals::{Aimer, ORACLE_SKILLS};
use crate::run::run_config;
use serde::Serialize;
use std::ops::Range;
use std::path::Path;
use strata_actor::env;
use strata_actor::task::{TaskEnv, TaskError};
use strata_core::env::Selector;
use strata_core::task::TaskConfig;
use strata_core::{Rng, RunDir};

/// Streams of the random skills' choices and of the oracle's, apart from the task learner's.
const RANDOM_STREAM: u64 = 305;
const ORACLE_STREAM: u64 = 306;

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
    /// Where asked for: the best of [`ORACLE_SKILLS`] random skills (the same ones for every
    /// episode), each held for the whole episode and tried from its start: what the skills
    /// can reach with one well-chosen skill per episode.
    pub oracle: Option<Evaluation>,
}

/// Where the task's goal sits in what the discriminator sees: the first run of `goal_dim`
/// numbers that is the achieved goal at reset and along a few random steps (all of `sees` on a
/// nav body, whose discriminator sees `"obs"`; the block's three of the gripper's and the
/// block's six on FetchPush). `None`: the goal is nowhere in it.
fn goal_slot(config: &TaskConfig, sees: &Selector) -> Result<Option<Range<usize>>, TaskRunError> {
    let goal_dim = config.goal_dim();
    if sees.dim() < goal_dim {
        return Ok(None);
    }
    let mut env = env::build(&config.env).map_err(TaskError::from)?;
    let mut rng = Rng::new(0);
    env.reset(&mut rng);
    let m = env.action_dim();
    let mut slots: Vec<Range<usize>> = (0..=sees.dim() - goal_dim)
        .map(|j| j..j + goal_dim)
        .collect();
    for step in 0..4 {
        if step > 0 {
            let action: Vec<f32> = (0..m).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
            env.step(&action);
        }
        let (seen, achieved) = (env::select(sees, env.as_ref()), env.features());
        slots.retain(|slot| seen[slot.clone()] == achieved[..goal_dim]);
    }
    Ok(slots.into_iter().next())
}

/// The controllers on `config`'s evaluation episodes with layer `layer` (default: the top)
/// of the skills run in `skills`; the oracle (64 times an evaluation's steps) where `oracle`.
pub fn zero_shot(
    config: &TaskConfig,
    skills: &Path,
    layer: Option<usize>,
    oracle: bool,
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
    let slot = match &aimer {
        Some(aimer) => {
            let slot = goal_slot(config, &aimer.sees)?.ok_or_else(|| {
                fail(format!(
                    "layer {k}'s discriminator sees {} numbers, none of them the task's goal \
                     coordinates (the environment's first part, {}); it cannot name a skill for \
                     a goal",
                    aimer.sees.dim(),
                    config.goal_dim()
                ))
            })?;
            // Under state normalisation the origin is kept in the goal's coordinates only.
            if aimer.state_norm() && slot.len() < aimer.sees.dim() {
                return Err(fail(format!(
                    "layer {k}'s discriminator normalises states and sees more than the goal \
                     ({} numbers against {}): its skill's origin is not kept in what it sees",
                    aimer.sees.dim(),
                    slot.len()
                )));
            }
            slot
        }
        None => 0..0,
    };
    let mut env = TaskEnv::new(config, stack.clone())?;
    let decision_steps = stack.base_steps_per_decision();
    let aimed = aimer
        .map(|aimer| {
            run_episodes(config, &mut env, |env, _| {
                // The goal is where the body is with the goal's part moved to the goal.
                let here = env.select(&aimer.sees);
                let mut goal: Vec<f64> = here.iter().map(|&x| f64::from(x)).collect();
                for (to, &g) in goal[slot.clone()].iter_mut().zip(env.goal()) {
                    *to = f64::from(g);
                }
                let origin = if aimer.state_norm() {
                    env.skill_origin()
                } else {
                    here.clone()
                };
                let z = aimer.name(&[goal], &[here], &origin)?;
                Ok(z.into_iter().next().unwrap_or_default())
            })
        })
        .transpose()?;
    let mut rng = Rng::stream(config.seed, RANDOM_STREAM);
    let m = env.action_dim();
    let random = run_episodes(config, &mut env, |_, _| {
        Ok((0..m).map(|_| rng.uniform_in(-1.0, 1.0)).collect())
    })?;
    let oracle = oracle
        .then(|| {
            let mut rng = Rng::stream(config.seed, ORACLE_STREAM);
            let skills: Vec<Vec<f32>> = (0..ORACLE_SKILLS)
                .map(|_| (0..m).map(|_| rng.uniform_in(-1.0, 1.0)).collect())
                .collect();
            best_episodes(config, &mut env, ORACLE_SKILLS, |_, _, t| {
                Ok(skills[t].clone())
            })
        })
        .transpose()?;
    Ok(ZeroShotReport {
        layer: k,
        episodes: config.train.eval_episodes,
        decision_steps,
        aimed,
        random,
        oracle,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use strata_core::env::PartSpec;

    fn slot(config: &str, sees: PartSpec) -> Option<Range<usize>> {
        let config = TaskConfig::from_toml(config, &[]).unwrap();
        let sees = Selector::new("discriminator.obs", &sees, &config.env).unwrap();
        goal_slot(&config, &sees).unwrap()
    }

    #[test]
    fn the_goal_is_found_in_whatever_part_of_the_discriminators_view_holds_it() {
        let fetch = "[env]\nkind = \"fetch_push\"\n[task]\nkind = \"fetch\"\n";
        let seen = |names: &[&str]| PartSpec::Many(names.iter().map(|&n| n.into()).collect());
        assert_eq!(
            slot(fetch, seen(&["gripper_pos", "object_pos"])),
            Some(3..6)
        );
        assert_eq!(
            slot(fetch, seen(&["object_pos", "gripper_pos"])),
            Some(0..3)
        );
        assert_eq!(slot(fetch, seen(&["gripper_pos"])), None);
        let nav = "[env]\nkind = \"nav\"\n[task]\nkind = \"goal\"\ngoal = [0.5, 0.5]\n";
        assert_eq!(slot(nav, "obs".into()), Some(0..2));
    }
}
