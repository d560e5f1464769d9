//! The composability check (thesis section 5.2.4): a state-normalised skill `z` should move
//! the agent by about the same displacement `s_T - s0` from any start state.
//!
//! Every skill of a grid runs from every start state (the layer's mean actions, lower
//! layers as configured); per skill, the spread of its displacements across starts is
//! `sqrt(mean_s |d_s - mean d|^2)`. The score is the mean of that over skills divided by
//! the mean displacement length: 0 when every start gives the same displacement.

use crate::run::{RunError, frozen_skills};
use serde::Serialize;
use std::path::Path;
use strata_actor::rollout::{SkillRollouts, Starts};
use strata_actor::{Environment, env};
use strata_core::{EnvConfig, Rng};

/// A file of points (start states, goals) that cannot be read as one.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum PointsError {
    #[error("line {line}: `{token}` is not a number")]
    NotANumber { line: usize, token: String },
    #[error("line {line}: {found} numbers, expected {dim}")]
    Length {
        line: usize,
        found: usize,
        dim: usize,
    },
    #[error("line {line}: not finite")]
    NotFinite { line: usize },
    #[error("no points in the file")]
    Empty,
}

const COMPOSABILITY_STREAM: u64 = 301;

#[derive(Clone, Debug, Serialize)]
pub struct SkillSpread {
    pub z: Vec<f32>,
    /// Mean displacement over the starts.
    pub mean_displacement: Vec<f64>,
    /// Root-mean-square distance of the displacements from their mean.
    pub std: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Composability {
    /// Mean over skills of `std`, divided by `mean_displacement_length`.
    pub spread: f64,
    pub layer: usize,
    pub starts: Vec<Vec<f64>>,
    pub mean_displacement_length: f64,
    /// Base steps each rollout took.
    pub base_steps: usize,
    pub skills: Vec<SkillSpread>,
}

/// The built-in start states: the environment's reset state with its first two coordinates
/// moved over a 3 x 3 grid spanning half its bounds (or +-1 where it has none), so most
/// starts lie far from the training start.
pub fn default_starts(env: &mut dyn Environment, seed: u64) -> Vec<Vec<f64>> {
    env.reset(&mut Rng::stream(seed, COMPOSABILITY_STREAM));
    let base = env.state();
    let bounds = env.bounds();
    let dims = base.len().min(2);
    let offsets = [-0.5f32, 0.0, 0.5];
    let mut starts = vec![base.clone()];
    let grid: Vec<Vec<f32>> = if dims == 2 {
        offsets
            .iter()
            .flat_map(|&y| offsets.iter().map(move |&x| vec![x, y]))
            .collect()
    } else {
        offsets.iter().map(|&x| vec![x]).collect()
    };
    for g in grid {
        let mut s = base.clone();
        for (i, o) in g.iter().enumerate() {
            let (lo, hi) = bounds
                .as_ref()
                .and_then(|b| b.get(i).copied())
                .unwrap_or((-2.0, 2.0));
            s[i] = (0.5 * (lo + hi) + o * 0.5 * (hi - lo)) as f64;
        }
        if !starts.contains(&s) {
            starts.push(s);
        }
    }
    starts
}

/// Read points (start states, goals), one per line, whitespace-separated numbers; `#` starts
/// a comment.
pub fn read_points(text: &str, dim: usize) -> Result<Vec<Vec<f64>>, PointsError> {
    let mut starts = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let s = line
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>().map_err(|_| PointsError::NotANumber {
                    line: line_no,
                    token: t.into(),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        if s.len() != dim {
            return Err(PointsError::Length {
                line: line_no,
                found: s.len(),
                dim,
            });
        }
        if s.iter().any(|v| !v.is_finite()) {
            return Err(PointsError::NotFinite { line: line_no });
        }
        starts.push(s);
    }
    if starts.is_empty() {
        return Err(PointsError::Empty);
    }
    Ok(starts)
}

/// Evaluate frozen layer `layer` (default: the run's top) of the run in `run_dir`.
pub fn evaluate(
    run_dir: &Path,
    layer: Option<usize>,
    starts: Option<Vec<Vec<f64>>>,
) -> Result<Composability, RunError> {
    let config = crate::run::run_config(run_dir)?;
    let (k, top, stack) = frozen_skills(&config, run_dir, layer)?;
    let layer_config = config.layer(k);
    let mut env = env::build(&config.env)?;
    let starts = match starts {
        Some(s) => s,
        None if matches!(config.env, EnvConfig::Nav(_) | EnvConfig::Maze(_)) => {
            default_starts(env.as_mut(), config.seed)
        }
        None => {
            return Err(RunError::Layer(format!(
                "the built-in start states move a nav or maze position; give --starts FILE for {}",
                config.env.kind()
            )));
        }
    };
    let part = config.coverage_selector()?;
    let prior = layer_config.skills.prior();
    let mut skills = prior.grid();
    if skills.is_empty() {
        skills = prior.evaluation_set(16, &mut Rng::stream(config.seed, COMPOSABILITY_STREAM));
    }
    let rollouts = SkillRollouts::of_layer(&layer_config, &stack, top.policy(), &part);
    // One rollout per (skill, start) pair, all stepped together.
    let pairs: Vec<(usize, usize)> = (0..skills.len())
        .flat_map(|z| (0..starts.len()).map(move |s| (z, s)))
        .collect();
    let zs: Vec<Vec<f32>> = pairs.iter().map(|&(z, _)| skills[z].clone()).collect();
    let states: Vec<Vec<f64>> = pairs.iter().map(|&(_, s)| starts[s].clone()).collect();
    let paths = rollouts.paths(
        &zs,
        Starts::States(&states),
        None,
        &mut Rng::stream(config.seed, COMPOSABILITY_STREAM + 1),
    )?;
    let displacement = |p: &Vec<Vec<f32>>| -> Vec<f64> {
        let (first, last) = (&p[0], &p[p.len() - 1]);
        first
            .iter()
            .zip(last)
            .map(|(a, b)| (b - a) as f64)
            .collect()
    };
    let per_skill = starts.len();
    let (mut std_sum, mut length_sum) = (0.0, 0.0);
    let mut details = Vec::new();
    for (zi, z) in skills.iter().enumerate() {
        let ds: Vec<Vec<f64>> = paths[zi * per_skill..(zi + 1) * per_skill]
            .iter()
            .map(displacement)
            .collect();
        let dim = ds[0].len();
        let mean: Vec<f64> = (0..dim)
            .map(|j| ds.iter().map(|d| d[j]).sum::<f64>() / per_skill as f64)
            .collect();
        let var = ds
            .iter()
            .map(|d| {
                d.iter()
                    .zip(&mean)
                    .map(|(a, m)| (a - m).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / per_skill as f64;
        std_sum += var.sqrt();
        length_sum += ds
            .iter()
            .map(|d| d.iter().map(|x| x * x).sum::<f64>().sqrt())
            .sum::<f64>();
        details.push(SkillSpread {
            z: z.clone(),
            mean_displacement: mean,
            std: var.sqrt(),
        });
    }
    let mean_length = length_sum / (skills.len() * per_skill) as f64;
    let mean_std = std_sum / skills.len() as f64;
    Ok(Composability {
        spread: if mean_length > 0.0 {
            mean_std / mean_length
        } else {
            0.0
        },
        layer: k,
        starts,
        mean_displacement_length: mean_length,
        base_steps: paths[0].len() - 1,
        skills: details,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use strata_actor::env::Nav;
    use strata_core::env::NavConfig;

    #[test]
    fn default_starts_span_the_box_and_files_are_checked() {
        let mut env = Nav::new(NavConfig::default()).unwrap();
        let starts = default_starts(&mut env, 1);
        assert_eq!(starts.len(), 9, "{starts:?}");
        assert!(starts.contains(&vec![0.0, 0.0]) && starts.contains(&vec![-0.5, 0.5]));
        assert_eq!(
            read_points("0 0\n# far away\n0.9 -0.9  \n\n", 2).unwrap(),
            vec![vec![0.0, 0.0], vec![0.9, -0.9]]
        );
        let e = read_points("0 0 0\n", 2).unwrap_err().to_string();
        assert!(e.contains("line 1: 3 numbers"), "{e}");
        let e = read_points("0 x\n", 2).unwrap_err().to_string();
        assert!(e.contains("`x`"), "{e}");
        assert_eq!(read_points("", 2), Err(PointsError::Empty));
    }
}
