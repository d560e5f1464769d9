//! One skill's path (`strata eval rollout`, and the dashboard's skill explorer): frozen
//! layer `k`'s policy holds the skill `z` for the layer's skill length, with its mean
//! actions and the lower layers as configured, from the run's evaluation start (or a given
//! state). The path is the coverage part (`eval.part`) of every base state, start included,
//! so that the same `z` always draws the same path.

use crate::run::{RunError, frozen_skills};
use std::path::Path;
use strata_actor::env::mujoco::render::{Frame, RenderError, Renderer};
use strata_actor::env::{self, select};
use strata_actor::rollout::{SkillRollouts, Starts};
use strata_core::env::EnvConfig;
use strata_core::{Rng, SkillPath, SkillPrior};

const EXPLORE_STREAM: u64 = 601;

/// A skill's path and what it takes to draw its frames.
#[derive(Clone, Debug, PartialEq)]
pub struct SkillRollout {
    pub path: SkillPath,
    /// The environment's state at every point of the path.
    pub states: Vec<Vec<f64>>,
    /// The environment the skill ran in.
    pub env: EnvConfig,
}

impl SkillRollout {
    /// `count` rendered frames of the path, evenly spaced from its start to its end, each
    /// with the base step it shows (MuJoCo environments only).
    pub fn frames(
        &self,
        count: usize,
        size: (u32, u32),
    ) -> Result<Vec<(usize, Frame)>, RenderError> {
        if count == 0 || self.states.is_empty() {
            return Ok(Vec::new());
        }
        let last = self.states.len() - 1;
        let mut steps: Vec<usize> = (0..count)
            .map(|i| {
                if count == 1 {
                    last
                } else {
                    i * last / (count - 1)
                }
            })
            .collect();
        steps.dedup();
        let mut renderer = Renderer::new(&self.env, size.0, size.1)?;
        steps
            .into_iter()
            .map(|t| Ok((t, renderer.frame(&self.states[t])?)))
            .collect()
    }
}

/// `z` as layer `prior`'s policy takes it, or why it cannot be: its length, a value that is
/// not finite, outside `[-1, 1]` for continuous skills, not one-hot for discrete ones, zero
/// for sphere skills (scaled to unit length otherwise).
pub fn check_skill(prior: SkillPrior, z: &[f64]) -> Result<Vec<f32>, String> {
    let dim = prior.input_dim();
    if z.len() != dim {
        return Err(format!(
            "z has {} values; the layer's skills have {dim}",
            z.len()
        ));
    }
    if let Some(v) = z.iter().find(|v| !v.is_finite()) {
        return Err(format!("z holds {v}, which is not a number"));
    }
    let z32: Vec<f32> = z.iter().map(|&v| v as f32).collect();
    match prior {
        SkillPrior::Continuous { .. } => match z.iter().find(|v| v.abs() > 1.0) {
            Some(v) => Err(format!("z holds {v}; continuous skills lie in [-1, 1]")),
            None => Ok(z32),
        },
        SkillPrior::Sphere { .. } => {
            let norm = z.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm < 1e-9 {
                return Err("z is zero; sphere skills are directions".into());
            }
            Ok(z.iter().map(|&v| (v / norm) as f32).collect())
        }
        SkillPrior::Discrete { .. } => {
            let ones = z.iter().filter(|&&v| v == 1.0).count();
            let zeros = z.iter().filter(|&&v| v == 0.0).count();
            if ones == 1 && ones + zeros == dim {
                Ok(z32)
            } else {
                Err("z must be one-hot (one 1, the rest 0) for discrete skills".into())
            }
        }
    }
}

/// The path of skill `z` of frozen layer `layer` (default: the top one) of the run in
/// `run_dir`, from `start` (a state of the environment) or the run's evaluation start.
pub fn skill_path(
    run_dir: &Path,
    layer: Option<usize>,
    z: &[f64],
    start: Option<&[f64]>,
) -> Result<SkillRollout, RunError> {
    let config = crate::run::run_config(run_dir)?;
    let (k, top, stack) = frozen_skills(&config, run_dir, layer)?;
    let layer_config = config.layer(k);
    let z = check_skill(layer_config.skills.prior(), z).map_err(RunError::Layer)?;
    let mut env = env::build(&config.env)?;
    env.reset(&mut Rng::stream(config.seed, EXPLORE_STREAM));
    let start = match start {
        Some(s) => {
            let dim = env.state().len();
            if s.len() != dim || s.iter().any(|v| !v.is_finite()) {
                return Err(RunError::Layer(format!(
                    "the start state must be {dim} finite numbers, got {s:?}"
                )));
            }
            s.to_vec()
        }
        None => env.state(),
    };
    let part = layer_config.coverage_selector()?;
    let rollouts = SkillRollouts::of_layer(&layer_config, &stack, top.policy(), &part);
    let (mut path, mut states) = (Vec::new(), Vec::new());
    rollouts.visit(
        std::slice::from_ref(&z),
        Starts::States(std::slice::from_ref(&start)),
        None,
        &mut Rng::stream(config.seed, EXPLORE_STREAM + 1),
        &mut |_, env| {
            path.push(select(&part, env));
            states.push(env.state());
        },
    )?;
    let names = match &layer_config.eval.part {
        Some(spec) => spec.names().to_vec(),
        None => config
            .env
            .parts()
            .first()
            .map(|p| vec![p.name.to_string()])
            .unwrap_or_default(),
    };
    Ok(SkillRollout {
        path: SkillPath {
            layer: k,
            z,
            start,
            part: names,
            path,
            bounds: env.bounds(),
            walls: env
                .walls()
                .iter()
                .map(|w| [w.x0, w.y0, w.x1, w.y1])
                .collect(),
        },
        states,
        env: config.env.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skills_are_checked_against_their_prior() {
        let box2 = SkillPrior::Continuous { dim: 2 };
        assert_eq!(check_skill(box2, &[0.5, -1.0]), Ok(vec![0.5, -1.0]));
        for (z, says) in [
            (vec![0.5], "has 1 values"),
            (vec![0.5, f64::NAN], "not a number"),
            (vec![0.5, 1.5], "[-1, 1]"),
        ] {
            let e = check_skill(box2, &z).unwrap_err();
            assert!(e.contains(says), "{z:?}: {e}");
        }
        let sphere = SkillPrior::Sphere { dim: 2 };
        assert_eq!(check_skill(sphere, &[3.0, 4.0]), Ok(vec![0.6, 0.8]));
        assert!(
            check_skill(sphere, &[0.0, 0.0])
                .unwrap_err()
                .contains("zero")
        );
        let one_hot = SkillPrior::Discrete { count: 3 };
        assert_eq!(
            check_skill(one_hot, &[0.0, 1.0, 0.0]),
            Ok(vec![0.0, 1.0, 0.0])
        );
        assert!(
            check_skill(one_hot, &[0.5, 0.5, 0.0])
                .unwrap_err()
                .contains("one-hot")
        );
    }
}
