//! Evaluation: the coverage metric and the rollouts figures are drawn from.
//!
//! Coverage is the number of distinct cells of a grid of width `cell` visited by the
//! coverage part (`eval.part`: a nav position, Fetch's achieved goal, Ant's x-y, ...) of the
//! base-environment states of `rollouts` evaluation rollouts (the skill grid plus random
//! skills, deterministic mean actions, `T` decisions each from the start state, every base
//! step of the frozen layers below counted). The baseline is the same number of rollouts
//! of uniformly random base actions, as many base steps long.

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use strata_actor::env::Environment;
use strata_actor::rollout::{RolloutError, SkillRollouts, Starts, random_trajectories};
use strata_actor::task::distance;
use strata_actor::{EnvError, FrozenStack};
use strata_core::Rng;
use strata_core::config::{Config, ConfigError};
use strata_core::env::{EnvConfig, Selector};
use strata_core::summary::PartCoverage;
use strata_nn::Policy;

/// Seed-stream ids, so evaluation never disturbs training randomness.
const EVAL_SKILLS: u64 = 101;
const EVAL_STARTS: u64 = 102;
const RANDOM_POLICY: u64 = 103;
const EVAL_LOWER: u64 = 104;
const EVAL_SAMPLED: u64 = 105;

pub type Paths = Vec<Vec<Vec<f32>>>;

pub fn coverage(paths: &Paths, cell: f64) -> usize {
    let cells: HashSet<Vec<i64>> = paths
        .iter()
        .flatten()
        .map(|p| {
            p.iter()
                .map(|&x| (x as f64 / cell).floor() as i64)
                .collect()
        })
        .collect();
    cells.len()
}

/// Evaluates one layer: its skills run through the frozen layers below it, and coverage
/// counts the base-environment positions of every base step.
pub struct Evaluator {
    env: EnvConfig,
    stack: Arc<FrozenStack>,
    skills: Vec<Vec<f32>>,
    decisions: usize,
    state_norm: bool,
    seed: u64,
    cell: f64,
    /// What coverage counts cells of (`eval.part`).
    part: Selector,
    /// The rollouts' environments, built once and reset for every evaluation.
    envs: Mutex<Vec<Box<dyn Environment>>>,
    /// Threads that step them (`collect.env_threads`).
    threads: usize,
}

impl Evaluator {
    /// `config` is the layer's own (see [`Config::layer`]); `stack` the frozen layers below it.
    pub fn new(config: &Config, stack: Arc<FrozenStack>) -> Result<Self, ConfigError> {
        let skills = config.skills.prior().evaluation_set(
            config.eval.rollouts,
            &mut Rng::stream(config.seed, EVAL_SKILLS),
        );
        let part = config.coverage_selector()?;
        Ok(Self {
            env: config.env.clone(),
            stack,
            skills,
            decisions: config.skills.length,
            state_norm: config.skills.state_norm,
            seed: config.seed,
            cell: config.eval.cell,
            part,
            envs: Mutex::new(Vec::new()),
            threads: config.collect.env_threads,
        })
    }

    pub fn skills(&self) -> &[Vec<f32>] {
        &self.skills
    }

    /// The same evaluation (skills, starts, streams) recording another part of the states.
    pub fn for_part(&self, part: Selector) -> Self {
        Self {
            env: self.env.clone(),
            stack: self.stack.clone(),
            skills: self.skills.clone(),
            decisions: self.decisions,
            state_norm: self.state_norm,
            seed: self.seed,
            cell: self.cell,
            part,
            envs: Mutex::new(Vec::new()),
            threads: self.threads,
        }
    }

    /// Base steps of one rollout: the layer's skill length times what each decision costs.
    pub fn base_steps(&self) -> usize {
        self.decisions * self.stack.base_steps_per_decision()
    }

    /// Rollouts of `policy`'s skills (the layer's skill length each) through the frozen stack.
    pub fn rollouts<'a>(&'a self, policy: &'a Policy) -> SkillRollouts<'a> {
        SkillRollouts {
            env: &self.env,
            stack: &self.stack,
            policy,
            decisions: self.decisions,
            state_norm: self.state_norm,
            part: &self.part,
            pool: Some(&self.envs),
            threads: self.threads,
        }
    }

    /// The lower layers' stream for evaluation rollouts (a fresh copy each time).
    pub fn lower_rng(&self) -> Rng {
        Rng::stream(self.seed, EVAL_LOWER)
    }

    /// Deterministic rollouts of the evaluation skills, from the same start states every time.
    pub fn skill_paths(&self, policy: &Policy) -> Result<Paths, RolloutError> {
        self.rollouts(policy).paths(
            &self.skills,
            Starts::Reset(&mut Rng::stream(self.seed, EVAL_STARTS)),
            None,
            &mut self.lower_rng(),
        )
    }

    /// The same rollouts with actions sampled from the policy instead of its mean (what
    /// the skills do while they collect).
    pub fn sampled_skill_paths(&self, policy: &Policy) -> Result<Paths, RolloutError> {
        self.rollouts(policy).paths(
            &self.skills,
            Starts::Reset(&mut Rng::stream(self.seed, EVAL_STARTS)),
            Some(&mut Rng::stream(self.seed, EVAL_SAMPLED)),
            &mut self.lower_rng(),
        )
    }

    /// Uniformly random base actions for as many base steps as a skill takes.
    pub fn random_paths(&self) -> Result<Paths, EnvError> {
        random_trajectories(
            &self.env,
            &self.part,
            self.skills.len(),
            self.base_steps(),
            &mut Rng::stream(self.seed, RANDOM_POLICY),
        )
    }

    pub fn coverage(&self, paths: &Paths) -> usize {
        coverage(paths, self.cell)
    }

    /// `policy`'s coverage and travel against the random baseline's, named `part`.
    pub fn part_coverage(
        &self,
        part: String,
        policy: &Policy,
    ) -> Result<PartCoverage, RolloutError> {
        let (skills, random) = (self.skill_paths(policy)?, self.random_paths()?);
        let (coverage, random_coverage) = (self.coverage(&skills), self.coverage(&random));
        Ok(PartCoverage {
            part,
            coverage,
            random_coverage,
            coverage_ratio: coverage as f64 / random_coverage.max(1) as f64,
            mean_final_distance: mean_final_distance(&skills),
            random_mean_final_distance: mean_final_distance(&random),
        })
    }
}

/// Coverage of a frozen layer's evaluation skills, each held for `steps` base steps: the
/// horizon of another layer (a layer above, or a manager), so that layers are compared at the
/// same horizon rather than each at its own skill length.
#[derive(Clone, Debug, serde::Serialize)]
pub struct HeldCoverage {
    pub layer: usize,
    /// The layer's decisions per rollout (`steps` / the base steps of one decision).
    pub decisions: usize,
    pub base_steps: usize,
    pub rollouts: usize,
    /// Of `eval.part`, as the run's summary counts coverage.
    #[serde(flatten)]
    pub coverage: PartCoverage,
}

/// [`HeldCoverage`] of layer `layer` (default: the top) of the run in `run_dir`, held for
/// `steps` base steps (default: its skill length); the run's own evaluation skills, starts and
/// random baseline, as its `summary.json` counts them.
pub fn held_coverage(
    run_dir: &std::path::Path,
    layer: Option<usize>,
    steps: Option<usize>,
) -> Result<HeldCoverage, crate::run::RunError> {
    use crate::run::{RunError, frozen_skills, run_config};
    let config = run_config(run_dir)?;
    let (k, top, stack) = frozen_skills(&config, run_dir, layer)?;
    let mut layer_config = config.layer(k);
    let per_decision = stack.base_steps_per_decision();
    if let Some(steps) = steps {
        if steps == 0 || steps % per_decision != 0 {
            return Err(RunError::Layer(format!(
                "--steps {steps}: a decision of layer {k} is {per_decision} base steps; give a \
                 positive multiple of it"
            )));
        }
        layer_config.skills.length = steps / per_decision;
    }
    let evaluator = Evaluator::new(&layer_config, stack)?;
    let part = match &config.eval.part {
        Some(spec) => spec.names().join("+"),
        None => config
            .env
            .parts()
            .first()
            .map_or_else(String::new, |p| p.name.to_string()),
    };
    Ok(HeldCoverage {
        layer: k,
        decisions: layer_config.skills.length,
        base_steps: evaluator.base_steps(),
        rollouts: evaluator.skills().len(),
        coverage: evaluator.part_coverage(part, top.policy())?,
    })
}

/// Mean distance of each path's last point from its first.
pub fn mean_final_distance(paths: &[Vec<Vec<f32>>]) -> f64 {
    let distances: Vec<f64> = paths
        .iter()
        .filter_map(|p| Some(distance(p.first()?, p.last()?)))
        .collect();
    distances.iter().sum::<f64>() / distances.len().max(1) as f64
}

/// Mean and minimum pairwise distance between the final positions of some paths.
pub fn final_position_spread(paths: &[Vec<Vec<f32>>]) -> (f64, f64) {
    let ends: Vec<&Vec<f32>> = paths.iter().filter_map(|p| p.last()).collect();
    let (mut sum, mut min, mut n) = (0.0, f64::INFINITY, 0usize);
    for i in 0..ends.len() {
        for j in i + 1..ends.len() {
            let d = distance(ends[i], ends[j]);
            sum += d;
            min = min.min(d);
            n += 1;
        }
    }
    if n == 0 {
        (0.0, 0.0)
    } else {
        (sum / n as f64, min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use strata_core::config::LogStd;

    /// Rollouts in reused (reset) environments are those of freshly built ones, for nav and
    /// for MuJoCo's FetchPush, whose model compiles in every build.
    #[test]
    fn evaluation_rollouts_in_reused_environments_equal_fresh_ones() {
        let fetch = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../configs/fetch-push.toml"
        ))
        .unwrap();
        for (toml, sets) in [
            ("", vec!["eval.rollouts=6".to_string()]),
            (
                fetch.as_str(),
                vec!["eval.rollouts=3".into(), "skills.length=5".into()],
            ),
        ] {
            let config = Config::from_toml(toml, &sets).unwrap();
            let stack = Arc::new(
                FrozenStack::new(
                    Vec::new(),
                    config.hierarchy.lower_actions,
                    config.env.obs_dim(),
                    config.env.action_dim(),
                )
                .unwrap(),
            );
            let input = config.env.obs_dim() + config.skills.prior().input_dim();
            let policy = Policy::new(
                input,
                config.env.action_dim(),
                &[16],
                LogStd::default(),
                1.0,
                &mut Rng::new(3),
            )
            .unwrap();
            let evaluator = Evaluator::new(&config, stack.clone()).unwrap();
            let first = evaluator.skill_paths(&policy).unwrap();
            let again = evaluator.skill_paths(&policy).unwrap();
            let fresh = Evaluator::new(&config, stack)
                .unwrap()
                .skill_paths(&policy)
                .unwrap();
            assert_eq!(first, again, "{}", config.env.kind().as_str());
            assert_eq!(first, fresh, "{}", config.env.kind().as_str());
            assert_eq!(evaluator.envs.lock().unwrap().len(), config.eval.rollouts);
        }
    }

    #[test]
    fn coverage_counts_distinct_cells() {
        let paths = vec![
            vec![vec![0.05, 0.05], vec![0.06, 0.09], vec![0.15, 0.05]],
            vec![vec![-0.05, 0.05], vec![0.15, 0.01]],
        ];
        // Cells (0,0), (1,0), (-1,0).
        assert_eq!(coverage(&paths, 0.1), 3);
        assert_eq!(coverage(&paths, 1.0), 2);
    }

    #[test]
    fn spread_of_final_positions() {
        let paths = vec![
            vec![vec![0.0, 0.0]],
            vec![vec![3.0, 4.0]],
            vec![vec![0.0, 4.0]],
        ];
        let (mean, min) = final_position_spread(&paths);
        assert!((mean - 4.0).abs() < 1e-9 && (min - 3.0).abs() < 1e-9);
    }

    /// HandReach's pose diversity: each end point is the whole 15-number pose (5 fingertips
    /// x 3), and only the ends count, wherever the paths went on the way.
    #[test]
    fn pose_spread_compares_whole_end_poses() {
        let pose = |moved: [f32; 3]| {
            let mut p = vec![0.5f32; 15];
            p[6..9].copy_from_slice(&moved);
            p
        };
        let paths = vec![
            vec![pose([9.0, 9.0, 9.0]), pose([0.5, 0.5, 0.5])],
            vec![pose([0.5, 0.5, 0.5]), pose([0.53, 0.54, 0.5])],
        ];
        let (mean, min) = final_position_spread(&paths);
        assert!((mean - 0.05).abs() < 1e-6 && (min - 0.05).abs() < 1e-6);
        let travelled = mean_final_distance(&paths);
        let expected = ((8.5f64 * 8.5 * 3.0).sqrt() + 0.05) / 2.0;
        assert!((travelled - expected).abs() < 1e-5, "{travelled}");
    }

    /// At a layer's own skill length the held coverage is its summary's; layer 1 held for
    /// layer 2's 40 base steps is compared with as many random steps as layer 2 was; a
    /// horizon that is not a whole number of decisions is refused, naming the decision.
    #[test]
    fn held_coverage_is_the_summary_s_at_the_skill_length_and_counts_the_held_steps() {
        let tmp = tempfile::tempdir().unwrap();
        let (layers, sets) = crate::run::tests::two_short_layers(400);
        let config = Config::from_toml(layers, &sets).unwrap();
        let opts = crate::run::RunOptions::new(tmp.path().join("run"));
        crate::run::train(Some(config), &opts, &mut |_, _| {}).unwrap();
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(opts.out.join("summary.json")).unwrap())
                .unwrap();
        let of = |l: usize, key: &str| summary["layers"][l][key].as_u64().unwrap() as usize;
        for (layer, i) in [(Some(1), 0), (None, 1)] {
            let held = held_coverage(&opts.out, layer, None).unwrap();
            assert_eq!(
                (held.coverage.coverage, held.coverage.random_coverage),
                (of(i, "coverage"), of(i, "random_coverage")),
                "{held:?}"
            );
        }
        let held = held_coverage(&opts.out, Some(1), Some(40)).unwrap();
        assert_eq!((held.decisions, held.base_steps), (40, 40));
        assert_eq!(held.coverage.random_coverage, of(1, "random_coverage"));
        let e = held_coverage(&opts.out, Some(2), Some(15))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--steps 15") && e.contains("10 base steps"),
            "{e}"
        );
    }
}
