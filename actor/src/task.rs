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
use strata_core::env::FetchTask;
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
    /// A goal task's goal was reached during the decision; a Fetch task's decision ended
    /// within the threshold.
    pub success: bool,
    /// The episode ended in a terminal state (a goal task's arrival, an unhealthy Ant): the
    /// critics do not bootstrap.
    pub terminated: bool,
    /// The episode hit its time limit (or its physics diverged): it ends, but the critics
    /// bootstrap through it.
    pub truncated: bool,
    /// Base-environment steps the decision took.
    pub base_steps: usize,
    /// An Ant left its healthy height during the decision: the episode terminates.
    pub unhealthy: bool,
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

/// gymnasium's `Ant-v5` reward and health from the torso body's x (the `body_xy` part) before
/// and after a step, the observation after it (`qpos[2..]`, `qvel`, the clipped contact forces
/// of bodies 1.., as `ant` observes with `contact_forces`) and the action.
pub fn ant_reward(x_before: f32, x_after: f32, obs: &[f32], action: &[f32]) -> (f64, bool) {
    const DT: f64 = 0.05;
    let z = obs[0] as f64;
    let healthy = obs.iter().all(|v| v.is_finite()) && (0.2..=1.0).contains(&z);
    let square = |v: &[f32]| v.iter().map(|&x| (x as f64).powi(2)).sum::<f64>();
    let forward = (x_after as f64 - x_before as f64) / DT;
    let reward =
        forward + f64::from(u8::from(healthy)) - 0.5 * square(action) - 5e-4 * square(&obs[27..]);
    (reward, healthy)
}

/// gymnasium-robotics's `distance_threshold` for every Fetch task.
pub const FETCH_THRESHOLD: f64 = 0.05;

/// gymnasium-robotics's `_sample_goal` of `task`, from the features of a freshly reset Fetch
/// (achieved goal, gripper, object): the initial gripper plus `U(-target_range,
/// target_range)^3` and the target offset; with an object, on the table at the object's
/// height, or (PickAndPlace, half the time) up to 0.45 m above it.
pub fn fetch_goal(task: FetchTask, features: &[f32], rng: &mut Rng) -> Vec<f32> {
    let (range, offset_x, in_air) = match task {
        FetchTask::Reach | FetchTask::Push => (0.15, 0.0, false),
        FetchTask::Slide => (0.3, 0.4, false),
        FetchTask::PickAndPlace => (0.15, 0.0, true),
    };
    let grip = &features[3..6];
    let mut goal: Vec<f32> = grip
        .iter()
        .map(|&g| g + rng.uniform_in(-range, range))
        .collect();
    goal[0] += offset_x;
    if task != FetchTask::Reach {
        goal[2] = features[8];
        if in_air && rng.uniform() < 0.5 {
            goal[2] += rng.uniform_in(0.0, 0.45);
        }
    }
    goal
}

/// Euclidean distance between two points of the same width.
pub fn distance(a: &[f32], b: &[f32]) -> f64 {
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
            TaskKind::Pendulum | TaskKind::HalfCheetah | TaskKind::Ant | TaskKind::Fetch => None,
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

    /// Whether episodes have a goal the learner is shown.
    fn has_goal(&self) -> bool {
        matches!(self.config.task.kind, TaskKind::Goal | TaskKind::Fetch)
    }

    /// What the learner sees: the base observation, and the goal for goal and Fetch tasks.
    pub fn obs_dim(&self) -> usize {
        self.envs[0].obs_dim() + if self.has_goal() { self.goal_dim } else { 0 }
    }

    /// A base action, or the skill of the top frozen layer.
    pub fn action_dim(&self) -> usize {
        self.stack.action_dim(self.envs[0].action_dim())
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
            None => match self.config.env.fetch_task() {
                Some(task) if self.config.task.kind == TaskKind::Fetch => {
                    fetch_goal(task, &self.envs[0].features(), rng)
                }
                _ => Vec::new(),
            },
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
                (TaskKind::Ant, _) => {
                    let (reward, healthy) =
                        ant_reward(before[2], after[2], &env.observe(), base_action);
                    step.unhealthy |= !healthy;
                    reward
                }
                (TaskKind::Fetch, reward) => {
                    let d = distance(&after[..goal.len()], goal);
                    // Judged where the decision ends, as gymnasium-robotics's is_success.
                    step.success = d < FETCH_THRESHOLD;
                    match reward {
                        GoalReward::Sparse => -f64::from(u8::from(d > FETCH_THRESHOLD)),
                        GoalReward::Dense => -d,
                    }
                }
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
        // Arrival ends a goal task's episode; a Fetch episode runs to its time limit.
        step.terminated = step.success && task.kind == TaskKind::Goal || step.unhealthy;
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
    fn fetch_goals_and_rewards_are_gymnasium_roboticss() {
        let config = |env: &str| {
            TaskConfig::from_toml(
                &format!(
                    "[env]\nkind = \"{env}\"\n[task]\nkind = \"fetch\"\nepisode_length = 50\n"
                ),
                &[],
            )
            .unwrap()
        };
        let mut rng = Rng::new(3);
        let mut push = TaskEnv::new(&config("fetch_push"), Arc::default()).unwrap();
        let (mut in_air, mut pick) = (
            0,
            TaskEnv::new(&config("fetch_pick_and_place"), Arc::default()).unwrap(),
        );
        for _ in 0..20 {
            let obs = push.reset(&mut rng);
            let f = push.envs[0].features();
            let goal = push.goal().to_vec();
            assert_eq!(obs.len(), 25 + 3);
            assert_eq!(&obs[25..], &goal[..]);
            assert!(
                (0..2).all(|i| (goal[i] - f[3 + i]).abs() <= 0.15),
                "{goal:?} {f:?}"
            );
            assert_eq!(goal[2], f[8], "on the table, at the object's height");
            pick.reset(&mut rng);
            let (g, f) = (pick.goal().to_vec(), pick.envs[0].features());
            assert!(g[2] >= f[8] && g[2] <= f[8] + 0.45);
            in_air += usize::from(g[2] > f[8]);
        }
        assert!(
            (3..=17).contains(&in_air),
            "half in the air: {in_air} of 20"
        );
        // The object does not move by itself: -1 per step (sparse), no success, no terminal.
        push.reset(&mut rng);
        let (_, step) = push.step(&[0.0; 4], &mut rng).unwrap();
        let d = distance(&push.achieved(), push.goal());
        assert_eq!(
            (step.reward, step.success, step.terminated),
            (-f64::from(u8::from(d > 0.05)), d < 0.05, false)
        );
    }

    #[test]
    fn the_ant_reward_is_v5s_and_a_fallen_ant_is_unhealthy() {
        // Forward 0.1 m in 0.05 s, healthy, |a|^2 = 0.5, contact forces all 0.5 (78 of them).
        let mut obs = vec![0.0f32; 105];
        obs[0] = 0.55;
        obs[27..].fill(0.5);
        let (r, healthy) = ant_reward(1.0, 1.1, &obs, &[0.5; 2]);
        assert!(healthy);
        assert!(
            (r - (2.0 + 1.0 - 0.25 - 5e-4 * 78.0 * 0.25)).abs() < 1e-5,
            "{r}"
        );
        obs[0] = 0.15;
        assert!(!ant_reward(1.0, 1.0, &obs, &[0.0; 8]).1);

        let config = TaskConfig::from_toml(
            "[env]\nkind = \"ant\"\n[task]\nkind = \"ant\"\nepisode_length = 1000\n",
            &[],
        )
        .unwrap();
        let mut env = TaskEnv::new(&config, Arc::default()).unwrap();
        let mut rng = Rng::new(1);
        assert_eq!(env.reset(&mut rng).len(), 105);
        let (_, step) = env.step(&[0.0; 8], &mut rng).unwrap();
        // Standing still, healthy: about the healthy reward.
        assert!(
            !step.terminated && (0.5..1.5).contains(&step.reward),
            "{step:?}"
        );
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
