//! Evaluation: the coverage metric and the rollouts figures are drawn from.
//!
//! Coverage is the number of distinct cells of a grid of width `cell` visited by the
//! positions of `rollouts` evaluation rollouts (the skill grid plus random skills,
//! deterministic mean actions, `T` steps each from the start state). The baseline is
//! the same number of uniformly random-action rollouts of the same length.

use std::collections::HashSet;
use strata_actor::rollout::{random_trajectories, skill_trajectories};
use strata_actor::{EnvConfig, Policy, Rng, SkillPrior};

/// Seed-stream ids, so evaluation never disturbs training randomness.
const EVAL_SKILLS: u64 = 101;
const EVAL_STARTS: u64 = 102;
const RANDOM_POLICY: u64 = 103;

pub type Paths = Vec<Vec<Vec<f32>>>;

pub fn coverage(paths: &Paths, cell: f64) -> usize {
    let cells: HashSet<Vec<i64>> = paths.iter().flatten().map(|p| p.iter().map(|&x| (x as f64 / cell).floor() as i64).collect()).collect();
    cells.len()
}

pub struct Evaluator {
    env: EnvConfig,
    skills: Vec<Vec<f32>>,
    steps: usize,
    state_norm: bool,
    seed: u64,
    cell: f64,
}

impl Evaluator {
    pub fn new(env: EnvConfig, prior: SkillPrior, rollouts: usize, steps: usize, state_norm: bool, seed: u64, cell: f64) -> Self {
        let skills = prior.evaluation_set(rollouts, &mut Rng::stream(seed, EVAL_SKILLS));
        Self { env, skills, steps, state_norm, seed, cell }
    }

    pub fn skills(&self) -> &[Vec<f32>] {
        &self.skills
    }

    /// Deterministic rollouts of the evaluation skills, from the same start states every time.
    pub fn skill_paths(&self, policy: &Policy) -> candle_core::Result<Paths> {
        skill_trajectories(&self.env, policy, &self.skills, self.steps, self.state_norm, &mut Rng::stream(self.seed, EVAL_STARTS), None)
    }

    pub fn random_paths(&self) -> Result<Paths, strata_actor::EnvError> {
        random_trajectories(&self.env, self.skills.len(), self.steps, &mut Rng::stream(self.seed, RANDOM_POLICY))
    }

    pub fn coverage(&self, paths: &Paths) -> usize {
        coverage(paths, self.cell)
    }
}

/// Mean and minimum pairwise distance between the final positions of some paths.
pub fn final_position_spread(paths: &[Vec<Vec<f32>>]) -> (f64, f64) {
    let ends: Vec<&Vec<f32>> = paths.iter().filter_map(|p| p.last()).collect();
    let (mut sum, mut min, mut n) = (0.0, f64::INFINITY, 0usize);
    for i in 0..ends.len() {
        for j in i + 1..ends.len() {
            let d = ends[i].iter().zip(ends[j]).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>().sqrt();
            sum += d;
            min = min.min(d);
            n += 1;
        }
    }
    if n == 0 { (0.0, 0.0) } else { (sum / n as f64, min) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_counts_distinct_cells() {
        let paths = vec![vec![vec![0.05, 0.05], vec![0.06, 0.09], vec![0.15, 0.05]], vec![vec![-0.05, 0.05], vec![0.15, 0.01]]];
        // Cells (0,0), (1,0), (-1,0).
        assert_eq!(coverage(&paths, 0.1), 3);
        assert_eq!(coverage(&paths, 1.0), 2);
    }

    #[test]
    fn spread_of_final_positions() {
        let paths = vec![vec![vec![0.0, 0.0]], vec![vec![3.0, 4.0]], vec![vec![0.0, 4.0]]];
        let (mean, min) = final_position_spread(&paths);
        assert!((mean - 4.0).abs() < 1e-9 && (min - 3.0).abs() < 1e-9);
    }
}
