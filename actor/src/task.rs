//! A task on a reward-free environment, as its learner sees it: `[task]`'s extrinsic reward,
//! arrival and time limit, with actions that are base actions (flat SAC) or skills `z` of a
//! frozen stack, each held for the stack's skill length and its rewards summed.
//!
//! ```text
//! obs = env.reset(rng)                       // [s, goal] for goal tasks, s otherwise
//! (obs, step) = env.step(a, rng)             // step.reward: summed over the base steps of a
//! ```

use crate::env::{self, EnvError, Environment};
use crate::hierarchy::{FrozenStack, Stepping};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use strata_core::Rng;
use strata_core::config::ConfigError;
use strata_core::task::{GoalReward, GoalSource, TaskConfig, TaskKind};

#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("the frozen skills' policy: {0}")]
    Policy(#[from] candle_core::Error),
}

/// What one decision did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TaskStep {
    /// The task's reward, summed over the decision's base steps.
    pub reward: f64,
    /// The goal was reached during the decision.
    pub success: bool,
    /// The episode ended in a terminal state (arrival): the critics do not bootstrap.
    pub terminated: bool,
    /// The episode hit its time limit (or its physics diverged): it ends, but the critics
    /// bootstrap through it.
    pub truncated: bool,
    /// Base-environment steps the decision took.
    pub base_steps: usize,
}

/// gymnasium's `Pendulum-v1` reward from the state before a step (`features`: the angle in
/// `[-pi, pi)` and the angular velocity) and the normalised action (torque `2 a`).
pub fn pendulum_reward(features: &[f32], action: &[f32]) -> f64 {
    let (theta, theta_dot) = (features[0] as f64, features[1] as f64);
    let u = 2.0 * action.first().map_or(0.0, |a| a.clamp(-1.0, 1.0) as f64);
    -(theta * theta + 0.1 * theta_dot * theta_dot + 0.001 * u * u)
}

/// gymnasium's `HalfCheetah-v5` reward from the torso's x before and after a step and the
/// action: forward velocity minus `0.1 |a|^2`.
pub fn half_cheetah_reward(x_before: f32, x_after: f32, action: &[f32]) -> f64 {
    const DT: f64 = 0.05;
    let ctrl: f64 = action.iter().map(|&a| (a as f64).powi(2)).sum();
    (x_after as f64 - x_before as f64) / DT - 0.1 * ctrl
}

fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Everything needed to continue an episode exactly (checkpoints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskEnvState {
    env: Vec<f64>,
    obs: Vec<f32>,
    goal: Vec<f32>,
    t: usize,
}

pub struct TaskEnv {
    /// One environment (a slice, as the frozen stack steps several).
    envs: Vec<Box<dyn Environment>>,
    stack: Arc<FrozenStack>,
    config: TaskConfig,
    goals: Option<GoalSource>,
    /// Width of the goal part: the first of the environment's parts.
    goal_dim: usize,
    obs: Vec<f32>,
    goal: Vec<f32>,
    /// Base steps into the episode.
    t: usize,
}

impl TaskEnv {
    /// `stack`: the frozen skills the learner acts through (empty: base actions).
    pub fn new(config: &TaskConfig, stack: Arc<FrozenStack>) -> Result<Self, TaskError> {
        let env = env::build(&config.env)?;
        let goal_dim = config.goal_dim();
        let goals = match config.task.kind {
            TaskKind::Goal => Some(config.task.goal_source(goal_dim)?),
            TaskKind::Pendulum | TaskKind::HalfCheetah => None,
        };
        let obs = env.observe();
        Ok(Self {
            envs: vec![env],
            stack,
            config: config.clone(),
            goals,
            goal_dim,
            obs,
            goal: Vec::new(),
            t: 0,
        })
    }

    /// What the learner sees: the base observation, and the goal for goal tasks.
    pub fn obs_dim(&self) -> usize {
        self.envs[0].obs_dim() + self.goals.as_ref().map_or(0, |_| self.goal_dim)
    }

    /// A base action, or the skill of the top frozen layer.
    pub fn action_dim(&self) -> usize {
        self.stack.action_dim(self.envs[0].action_dim())
    }

    /// Base steps one decision takes.
    pub fn steps_per_decision(&self) -> usize {
        self.stack.base_steps_per_decision()
    }

    pub fn goal(&self) -> &[f32] {
        &self.goal
    }

    /// The position the goal is measured against.
    pub fn achieved(&self) -> Vec<f32> {
        self.envs[0].features()[..self.goal_dim].to_vec()
    }

    fn observation(&self) -> Vec<f32> {
        self.obs.iter().chain(&self.goal).copied().collect()
    }

    /// A new episode (and goal); its first observation.
    pub fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        self.obs = self.envs[0].reset(rng);
        self.goal = match &self.goals {
            None => Vec::new(),
            Some(GoalSource::Fixed(g)) => g.iter().map(|&x| x as f32).collect(),
            Some(GoalSource::List(list)) => list[rng.below(list.len())]
                .iter()
                .map(|&x| x as f32)
                .collect(),
            Some(GoalSource::Box { low, high }) => low
                .iter()
                .zip(high)
                .map(|(&l, &h)| rng.uniform_in(l as f32, h as f32))
                .collect(),
        };
        self.t = 0;
        self.observation()
    }

    /// One decision: `action` in `[-1, 1]^action_dim`; `rng` samples the frozen layers'
    /// actions where they sample (`hierarchy.lower_actions`).
    pub fn step(
        &mut self,
        action: &[f32],
        rng: &mut Rng,
    ) -> Result<(Vec<f32>, TaskStep), TaskError> {
        let task = &self.config.task;
        let mut step = TaskStep::default();
        let mut before = self.envs[0].features();
        let goal = &self.goal;
        let mut on_base_step = |_: usize, base_action: &[f32], env: &dyn Environment| {
            let after = env.features();
            step.base_steps += 1;
            step.reward += match (task.kind, task.reward) {
                (TaskKind::Pendulum, _) => pendulum_reward(&before, base_action),
                (TaskKind::HalfCheetah, _) => half_cheetah_reward(before[0], after[0], base_action),
                (TaskKind::Goal, reward) => {
                    let d = distance(&after[..goal.len()], goal);
                    // Arrival counts once; later base steps of the same skill add nothing.
                    let arrived = d <= task.radius && !step.success;
                    step.success |= arrived;
                    match reward {
                        GoalReward::Sparse => f64::from(u8::from(arrived)),
                        GoalReward::Dense if step.success && !arrived => 0.0,
                        GoalReward::Dense => -d,
                    }
                }
            };
            before = after;
        };
        let mut obs = [std::mem::take(&mut self.obs)];
        let mut at = Stepping {
            envs: &mut self.envs,
            obs: &mut obs,
            rng,
            threads: 1,
            on_base_step: &mut on_base_step,
        };
        self.stack.step(&mut at, action)?;
        let [obs] = obs;
        self.obs = obs;
        self.t += step.base_steps;
        step.terminated = step.success;
        let diverged = self.envs[0].diverged() || self.obs.iter().any(|v| !v.is_finite());
        step.truncated = !step.terminated && (self.t >= task.episode_length || diverged);
        Ok((self.observation(), step))
    }

    pub fn state(&self) -> TaskEnvState {
        TaskEnvState {
            env: self.envs[0].state(),
            obs: self.obs.clone(),
            goal: self.goal.clone(),
            t: self.t,
        }
    }

    pub fn restore(&mut self, state: TaskEnvState) -> Result<(), EnvError> {
        self.envs[0].set_state(&state.env)?;
        (self.obs, self.goal, self.t) = (state.obs, state.goal, state.t);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nav_task(extra: &str) -> TaskEnv {
        let config = TaskConfig::from_toml(
            &format!("[env]\nkind = \"nav\"\n[task]\ngoal = [0.3, 0.0]\nradius = 0.05\n{extra}"),
            &[],
        )
        .unwrap();
        TaskEnv::new(&config, Arc::default()).unwrap()
    }

    #[test]
    fn a_sparse_goal_pays_once_on_arrival_and_ends_the_episode() {
        let mut env = nav_task("episode_length = 5\n");
        let mut rng = Rng::new(1);
        assert_eq!(env.reset(&mut rng), [0.0, 0.0, 0.3, 0.0]);
        let (_, first) = env.step(&[1.0, 0.0], &mut rng).unwrap();
        assert_eq!(
            (first.reward, first.success, first.terminated),
            (0.0, false, false)
        );
        env.step(&[1.0, 0.0], &mut rng).unwrap();
        let (obs, third) = env.step(&[1.0, 0.0], &mut rng).unwrap();
        assert!((obs[0] - 0.3).abs() < 1e-6, "{obs:?}");
        assert_eq!(
            (third.reward, third.success, third.terminated),
            (1.0, true, true)
        );
    }

    #[test]
    fn the_time_limit_truncates_without_a_terminal() {
        let mut env = nav_task("episode_length = 2\nreward = \"dense\"\n");
        let mut rng = Rng::new(1);
        env.reset(&mut rng);
        let (_, a) = env.step(&[0.0, 1.0], &mut rng).unwrap();
        assert!((a.reward + (0.09f64 + 0.01).sqrt()).abs() < 1e-6, "{a:?}");
        assert!(!a.truncated);
        let (_, b) = env.step(&[0.0, 1.0], &mut rng).unwrap();
        assert_eq!((b.truncated, b.terminated), (true, false));
    }

    #[test]
    fn the_pendulum_reward_is_gymnasiums() {
        // gymnasium: -(angle_normalize(th)^2 + 0.1 thdot^2 + 0.001 u^2), u = 2 a.
        let r = pendulum_reward(&[0.5, -2.0], &[0.25]);
        assert!((r + (0.25 + 0.4 + 0.00025)).abs() < 1e-7, "{r}");
        assert_eq!(
            pendulum_reward(&[0.0, 0.0], &[3.0]),
            -0.004,
            "the torque is clipped"
        );
    }
}
