//! A task on a reward-free environment, as its learner sees it: `[task]`'s extrinsic reward,
//! arrival and time limit, with actions that are base actions (flat SAC) or skills `z` of a
//! frozen stack, each held for the stack's skill length and its rewards summed.
//!
//! ```text
//! obs = env.reset(rng)                       // [s, goal] for goal tasks, s otherwise
//! (obs, step) = env.step(a, rng)             // step.reward: summed over the base steps of a
//! ```

use crate::env::{self, EnvError, Environment};
use crate::hierarchy::{FrozenStack, Origin, Stepping};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use strata_core::Rng;
use strata_core::config::ConfigError;
use strata_core::env::{FetchTask, Selector};
use strata_core::task::{ArrivalGoals, GoalReward, GoalSource, Observe, TaskConfig, TaskKind};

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

/// gymnasium-robotics's Fetch reward at distance `d` from the goal: sparse `-(d > 0.05)`,
/// dense `-d`.
fn fetch_reward(d: f64, reward: GoalReward) -> f64 {
    match reward {
        GoalReward::Sparse => -f64::from(u8::from(d > FETCH_THRESHOLD)),
        GoalReward::Dense => -d,
    }
}

/// Euclidean distance between two points of the same width.
pub fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Where an episode of `ant_goal`, `ant_multi_goals` or `half_cheetah_goal` stands.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct ArrivalState {
    /// Draws the episode's later goals (seeded from the reset's stream).
    rng: Rng,
    /// Goals given so far, the current one included.
    given: usize,
    reached: usize,
    /// Base steps since the current goal was given.
    on_goal: usize,
    /// The last goal was reached: the episode ends in a terminal.
    finished: bool,
    /// The last goal's time ran out: the episode ends (a time limit).
    expired: bool,
}

impl ArrivalState {
    fn new(rng: &mut Rng) -> Self {
        Self {
            rng: Rng::new(rng.next_u64()),
            given: 1,
            reached: 0,
            on_goal: 0,
            finished: false,
            expired: false,
        }
    }

    /// The reward of one base step that ends at `at`; the next goal replaces `goal` where
    /// this one is reached or its time is up.
    fn base_step(&mut self, g: &ArrivalGoals, at: &[f32], goal: &mut Vec<f32>) -> f64 {
        if self.finished || self.expired {
            return 0.0;
        }
        self.on_goal += 1;
        let arrived = distance(at, goal) <= g.radius;
        self.reached += usize::from(arrived);
        if arrived || self.on_goal >= g.steps {
            if self.given == g.count {
                (self.finished, self.expired) = (arrived, !arrived);
            } else {
                *goal = goal_around(at, g.range, &mut self.rng);
                self.given += 1;
                self.on_goal = 0;
            }
        }
        if arrived { g.reward } else { 0.0 }
    }
}

/// A point uniform in `[-range, range]` around `at` in every coordinate.
pub fn goal_around(at: &[f32], range: f64, rng: &mut Rng) -> Vec<f32> {
    let r = range as f32;
    at.iter().map(|&x| x + rng.uniform_in(-r, r)).collect()
}

/// How a goal task's transitions read for another goal (hindsight relabelling): where the
/// goal sits in the learner's observation, and the reward and terminal a decision earns
/// toward a goal from where each of its base steps ended (a manager's held skill earns what
/// its base steps would have, as the task pays them).
#[derive(Clone, Debug, PartialEq)]
pub struct GoalRelabel {
    kind: TaskKind,
    reward: GoalReward,
    radius: f64,
    arrival_reward: f64,
    goal_dim: usize,
}

impl GoalRelabel {
    /// `None` for tasks with no goal, or several per episode (`ant_multi_goals`).
    pub fn of(config: &TaskConfig) -> Option<Self> {
        let t = &config.task;
        if !t.kind.has_goal() || t.kind == TaskKind::AntMultiGoals {
            return None;
        }
        Some(Self {
            kind: t.kind,
            reward: t.reward,
            radius: t.radius(),
            arrival_reward: t.arrival_goals().map_or(0.0, |g| g.reward),
            goal_dim: config.goal_dim(),
        })
    }

    pub fn goal_dim(&self) -> usize {
        self.goal_dim
    }

    /// Show `goal` in `obs` (the learner's observation, the goal last), whose achieved
    /// goal is `achieved`: as it is, or relative to `achieved` for the arrival kinds.
    pub fn set_goal(&self, obs: &mut [f32], achieved: &[f32], goal: &[f32]) {
        let at = obs.len() - self.goal_dim;
        for (i, o) in obs[at..].iter_mut().enumerate() {
            *o = if self.kind.arrival_goals() {
                goal[i] - achieved[i]
            } else {
                goal[i]
            };
        }
    }

    /// The reward and terminal of a decision toward `goal` whose base steps ended at `path`
    /// (the achieved goal after each, in order): their rewards summed up to the first that
    /// arrives, which ends the episode there, as [`TaskEnv::step`] pays them.
    pub fn decision_reward(&self, path: &[f32], goal: &[f32]) -> (f32, bool) {
        let mut total = 0.0;
        for at in path.chunks(self.goal_dim) {
            let (reward, terminal) = self.reward(at, goal);
            total += reward;
            if terminal {
                return (total, true);
            }
        }
        (total, false)
    }

    /// The reward and terminal of one base step that ends at `achieved`, for `goal`.
    pub fn reward(&self, achieved: &[f32], goal: &[f32]) -> (f32, bool) {
        let d = distance(achieved, goal);
        let (reward, terminal) = match (self.kind, self.reward) {
            (TaskKind::Fetch, reward) => (fetch_reward(d, reward), false),
            (TaskKind::Goal, GoalReward::Sparse) => {
                (f64::from(u8::from(d <= self.radius)), d <= self.radius)
            }
            (TaskKind::Goal, GoalReward::Dense) => (-d, d <= self.radius),
            _ if d <= self.radius => (self.arrival_reward, true),
            _ => (0.0, false),
        };
        (reward as f32, terminal)
    }
}

/// Everything needed to continue an episode exactly (checkpoints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskEnvState {
    env: Vec<f64>,
    obs: Vec<f32>,
    goal: Vec<f32>,
    t: usize,
    /// Absent in task checkpoints written before the arrival kinds.
    #[serde(default)]
    arrival: Option<ArrivalState>,
    /// Absent in task checkpoints written before managers held skills for K steps.
    #[serde(default)]
    origin: Origin,
}

pub struct TaskEnv {
    /// One environment (a slice, as the frozen stack steps several).
    envs: Vec<Box<dyn Environment>>,
    stack: Arc<FrozenStack>,
    config: TaskConfig,
    goals: Option<GoalSource>,
    /// `ant_goal`, `ant_multi_goals`, `half_cheetah_goal`: their goals, and where the episode
    /// stands with them.
    arrival_goals: Option<ArrivalGoals>,
    arrival: Option<ArrivalState>,
    /// Where the top frozen layer's skill started (kept for its skill length).
    origin: Origin,
    /// Width of the goal part: the first of the environment's parts.
    goal_dim: usize,
    obs: Vec<f32>,
    goal: Vec<f32>,
    /// Base steps into the episode.
    t: usize,
    /// The achieved goal after each base step of the last decision.
    path: Vec<f32>,
}

impl TaskEnv {
    /// `stack`: the frozen skills the learner acts through (empty: base actions).
    pub fn new(config: &TaskConfig, stack: Arc<FrozenStack>) -> Result<Self, TaskError> {
        let env = env::build(&config.env)?;
        let goal_dim = config.goal_dim();
        let goals = match config.task.kind {
            TaskKind::Goal => Some(config.task.goal_source(goal_dim)?),
            _ => None,
        };
        let obs = env.observe();
        Ok(Self {
            envs: vec![env],
            stack,
            config: config.clone(),
            goals,
            arrival_goals: config.task.arrival_goals(),
            arrival: None,
            origin: Origin::default(),
            goal_dim,
            obs,
            goal: Vec::new(),
            t: 0,
            path: Vec::new(),
        })
    }

    /// What the learner sees: the base observation, and the goal for goal and Fetch tasks
    /// (relative to the body for the Ant and cheetah goal kinds, whose observation leaves the
    /// body's position out).
    pub fn obs_dim(&self) -> usize {
        let goal = if self.config.task.kind.has_goal() {
            self.goal_dim
        } else {
            0
        };
        match self.config.task.observe {
            Observe::All => self.envs[0].obs_dim() + goal,
            Observe::Goal => goal,
        }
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

    /// What `selector` sees of the body now.
    pub fn select(&self, selector: &Selector) -> Vec<f32> {
        env::select(selector, self.envs[0].as_ref())
    }

    /// Where the goal was measured after each base step of the last decision, in order.
    pub fn path(&self) -> &[f32] {
        &self.path
    }

    /// Base steps one decision takes at most (1 without frozen skills).
    pub fn base_steps_per_decision(&self) -> usize {
        self.stack.base_steps_per_decision()
    }

    /// Where the top frozen layer's next skill is measured from, in the goal's coordinates:
    /// the kept origin, or (a new skill) where the body is.
    pub fn skill_origin(&self) -> Vec<f32> {
        match self.stack.kept_origin(&self.origin, 0) {
            Some(at) => at[..self.goal_dim].to_vec(),
            None => self.achieved(),
        }
    }

    fn observation(&self) -> Vec<f32> {
        let body: &[f32] = match self.config.task.observe {
            Observe::All => &self.obs,
            Observe::Goal => &[],
        };
        if self.arrival_goals.is_none() {
            return body.iter().chain(&self.goal).copied().collect();
        }
        let at = self.achieved();
        let toward = self.goal.iter().zip(&at).map(|(g, a)| g - a);
        body.iter().copied().chain(toward).collect()
    }

    /// A new episode (and goal); its first observation.
    pub fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        self.obs = self.envs[0].reset(rng);
        self.arrival = None;
        self.origin.clear();
        self.goal = match (&self.goals, self.arrival_goals) {
            (None, Some(g)) => {
                let mut state = ArrivalState::new(rng);
                let goal = goal_around(&self.achieved(), g.range, &mut state.rng);
                self.arrival = Some(state);
                goal
            }
            (None, None) => match self.config.env.fetch_task() {
                Some(task) if self.config.task.kind == TaskKind::Fetch => {
                    fetch_goal(task, &self.envs[0].features(), rng)
                }
                _ => Vec::new(),
            },
            (Some(GoalSource::Fixed(g)), _) => g.iter().map(|&x| x as f32).collect(),
            (Some(GoalSource::List(list)), _) => list[rng.below(list.len())]
                .iter()
                .map(|&x| x as f32)
                .collect(),
            (Some(GoalSource::Box { low, high }), _) => low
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
        let (goal, arrival, arrival_goals) =
            (&mut self.goal, &mut self.arrival, &self.arrival_goals);
        let (path, goal_dim) = (&mut self.path, self.goal_dim);
        path.clear();
        let radius = task.radius();
        let mut on_base_step = |_: usize, base_action: &[f32], env: &dyn Environment| {
            let after = env.features();
            step.base_steps += 1;
            path.extend_from_slice(&after[..goal_dim]);
            step.reward += match (task.kind, task.reward) {
                (TaskKind::AntGoal | TaskKind::AntMultiGoals | TaskKind::HalfCheetahGoal, _) => {
                    match (arrival.as_mut(), arrival_goals) {
                        (Some(state), Some(g)) => state.base_step(g, &after[..goal.len()], goal),
                        _ => 0.0,
                    }
                }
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
                    fetch_reward(d, reward)
                }
                (TaskKind::Goal, reward) => {
                    let d = distance(&after[..goal.len()], goal);
                    // Arrival counts once; later base steps of the same skill add nothing.
                    let arrived = d <= radius && !step.success;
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
        self.stack.step(&mut at, action, &mut self.origin)?;
        let [obs] = obs;
        self.obs = obs;
        self.t += step.base_steps;
        // Arrival ends a goal task's episode, and reaching the last goal an arrival kind's;
        // a Fetch episode runs to its time limit.
        let (mut finished, mut expired) = (false, false);
        if let (Some(state), Some(g)) = (&self.arrival, &self.arrival_goals) {
            step.success = state.reached == g.count;
            (finished, expired) = (state.finished, state.expired);
        }
        step.terminated = step.success && task.kind == TaskKind::Goal || finished || step.unhealthy;
        let diverged = self.envs[0].diverged() || self.obs.iter().any(|v| !v.is_finite());
        step.truncated = !step.terminated && (self.t >= task.episode_length || expired || diverged);
        Ok((self.observation(), step))
    }

    pub fn state(&self) -> TaskEnvState {
        TaskEnvState {
            env: self.envs[0].state(),
            obs: self.obs.clone(),
            goal: self.goal.clone(),
            t: self.t,
            arrival: self.arrival.clone(),
            origin: self.origin.clone(),
        }
    }

    pub fn restore(&mut self, state: TaskEnvState) -> Result<(), EnvError> {
        self.envs[0].set_state(&state.env)?;
        (self.obs, self.goal, self.t, self.arrival, self.origin) =
            (state.obs, state.goal, state.t, state.arrival, state.origin);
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

    /// Relabelled, a decision earns its base steps' rewards: FetchPush's -1 for each base
    /// step whose object ended farther than 0.05 m from the goal; a sparse nav goal 1, and
    /// the end, at the first base step within the radius, even if a later one leaves it.
    #[test]
    fn a_relabelled_decision_earns_what_each_of_its_base_steps_would_have() {
        let fetch = TaskConfig::from_toml(
            "[env]\nkind = \"fetch_push\"\n[task]\nkind = \"fetch\"\n",
            &[],
        )
        .unwrap();
        let relabel = GoalRelabel::of(&fetch).unwrap();
        let goal = [1.0, 0.5, 0.4];
        // 0.2, 0.04 and 0.1 m from the goal.
        let path = [1.2, 0.5, 0.4, 1.04, 0.5, 0.4, 1.0, 0.6, 0.4];
        assert_eq!(relabel.decision_reward(&path, &goal), (-2.0, false));
        assert_eq!(relabel.decision_reward(&path[3..6], &goal), (0.0, false));
        let nav = nav_task("");
        let relabel = GoalRelabel::of(&nav.config).unwrap();
        let passing = [0.1, 0.0, 0.29, 0.0, 0.5, 0.0];
        assert_eq!(relabel.decision_reward(&passing, &[0.3, 0.0]), (1.0, true));
        assert_eq!(relabel.decision_reward(&passing, &[0.0, 0.3]), (0.0, false));
        // A flat decision is one base step: its path is where it ended.
        let mut env = nav_task("");
        let mut rng = Rng::new(1);
        env.reset(&mut rng);
        env.step(&[1.0, 0.0], &mut rng).unwrap();
        assert_eq!(env.path(), &env.achieved()[..]);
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
    fn multi_goals_pay_each_arrival_once_and_move_on_when_a_goal_times_out() {
        let g = ArrivalGoals {
            range: 7.5,
            radius: 3.0,
            reward: 2.5,
            count: 3,
            steps: 50,
        };
        let mut state = ArrivalState::new(&mut Rng::new(1));
        let mut goal = vec![5.0, 0.0];
        // 4 m away: nothing; 3 m away: arrival, 2.5, and a new goal within 7.5 of (2, 0).
        assert_eq!(state.base_step(&g, &[1.0, 0.0], &mut goal), 0.0);
        assert_eq!(state.base_step(&g, &[2.0, 0.0], &mut goal), 2.5);
        assert_eq!((state.given, state.reached, state.on_goal), (2, 1, 0));
        assert!(
            goal[0] >= -5.5 && goal[0] <= 9.5 && goal[1].abs() <= 7.5,
            "{goal:?}"
        );
        // Put the second goal out of reach: 49 steps pay nothing and keep it, the 50th
        // gives the third (and last) goal without a reward.
        goal = vec![100.0, 100.0];
        for _ in 0..49 {
            assert_eq!(state.base_step(&g, &[2.0, 0.0], &mut goal), 0.0);
        }
        assert_eq!((state.given, goal.clone()), (2, vec![100.0, 100.0]));
        assert_eq!(state.base_step(&g, &[2.0, 0.0], &mut goal), 0.0);
        assert_eq!((state.given, state.reached), (3, 1));
        // Reaching the last goal finishes the episode; nothing is paid after it.
        let last = goal.clone();
        assert_eq!(state.base_step(&g, &last, &mut goal), 2.5);
        assert!(state.finished && !state.expired);
        assert_eq!(state.base_step(&g, &last, &mut goal), 0.0);
        assert_eq!(state.reached, 2);
    }

    fn arrival_task(env: &str, task: &str) -> TaskEnv {
        let config =
            TaskConfig::from_toml(&format!("[env]\nkind = \"{env}\"\n[task]\n{task}"), &[])
                .unwrap();
        TaskEnv::new(&config, Arc::default()).unwrap()
    }

    #[test]
    fn ant_goals_are_drawn_around_the_torso_and_shown_relative_to_it() {
        let mut env = arrival_task("ant", "kind = \"ant_goal\"\n");
        let mut rng = Rng::new(4);
        let mut far = 0;
        for _ in 0..20 {
            let obs = env.reset(&mut rng);
            let (at, goal) = (env.achieved(), env.goal().to_vec());
            assert_eq!(obs.len(), 105 + 2);
            assert!((0..2).all(|i| (goal[i] - at[i]).abs() <= 20.0), "{goal:?}");
            assert!((0..2).all(|i| (obs[105 + i] - (goal[i] - at[i])).abs() < 1e-6));
            far += usize::from(distance(&at, &goal) > 10.0);
        }
        assert!(far >= 5, "spread over the box: {far} of 20 beyond 10 m");
        // Observing the goal alone: the same relative goal, nothing of the body.
        let mut env = arrival_task("ant", "kind = \"ant_goal\"\nobserve = \"goal\"\n");
        let obs = env.reset(&mut rng);
        let (at, goal) = (env.achieved(), env.goal().to_vec());
        assert_eq!((env.obs_dim(), obs.len()), (2, 2));
        assert!((0..2).all(|i| (obs[i] - (goal[i] - at[i])).abs() < 1e-6));
        // A goal within the radius from the start: the first step arrives, pays 10, ends
        // the episode in a terminal.
        let mut env = arrival_task("ant", "kind = \"ant_goal\"\ngoal_range = 0.5\n");
        env.reset(&mut rng);
        let (_, step) = env.step(&[0.0; 8], &mut rng).unwrap();
        assert_eq!(
            (step.reward, step.success, step.terminated, step.truncated),
            (10.0, true, true, false)
        );
        // Out of reach, the time limit truncates (no terminal) and nothing is paid.
        let mut env = arrival_task(
            "ant",
            "kind = \"ant_goal\"\nradius = 0.01\nepisode_length = 3\n",
        );
        env.reset(&mut rng);
        let steps: Vec<TaskStep> = (0..3)
            .map(|_| env.step(&[0.0; 8], &mut rng).unwrap().1)
            .collect();
        assert!(
            steps
                .iter()
                .all(|s| s.reward == 0.0 && !s.success && !s.terminated)
        );
        assert_eq!(
            steps.iter().map(|s| s.truncated).collect::<Vec<_>>(),
            [false, false, true]
        );
    }

    #[test]
    fn ant_multi_goals_follow_one_another_and_end_with_the_last() {
        // Every goal within the radius: one arrival per base step, 2.5 each, the fourth ends
        // the episode.
        let mut env = arrival_task("ant", "kind = \"ant_multi_goals\"\ngoal_range = 0.5\n");
        let mut rng = Rng::new(2);
        env.reset(&mut rng);
        let mut goals = vec![env.goal().to_vec()];
        for i in 0..4 {
            let (_, step) = env.step(&[0.0; 8], &mut rng).unwrap();
            assert_eq!(step.reward, 2.5);
            assert_eq!(step.terminated, i == 3, "step {i}");
            assert_eq!(step.success, i == 3, "all four reached at the end");
            goals.push(env.goal().to_vec());
        }
        assert!(goals.windows(2).take(3).all(|w| w[0] != w[1]), "{goals:?}");
        // Out of reach: the goal changes after every 2 base steps, and the third's time
        // running out ends the episode as a time limit.
        let mut env = arrival_task(
            "ant",
            "kind = \"ant_multi_goals\"\nradius = 0.01\ngoals_per_episode = 3\ngoal_steps = 2\n",
        );
        env.reset(&mut rng);
        let mut seen = vec![env.goal().to_vec()];
        for i in 1..=6 {
            let (_, step) = env.step(&[0.0; 8], &mut rng).unwrap();
            assert_eq!((step.reward, step.terminated), (0.0, false));
            assert_eq!(step.truncated, i == 6, "step {i}");
            seen.push(env.goal().to_vec());
        }
        let changed: Vec<bool> = seen.windows(2).map(|w| w[0] != w[1]).collect();
        assert_eq!(changed, [false, true, false, true, false, false]);
    }

    #[test]
    fn a_cheetah_goal_is_on_the_x_axis_within_its_range() {
        let mut env = arrival_task("half_cheetah", "kind = \"half_cheetah_goal\"\n");
        let mut rng = Rng::new(5);
        let mut beyond_30 = 0;
        for _ in 0..20 {
            let obs = env.reset(&mut rng);
            let (x, goal) = (env.achieved()[0], env.goal()[0]);
            assert_eq!(obs.len(), 17 + 1);
            assert!((goal - x).abs() <= 60.0 && (obs[17] - (goal - x)).abs() < 1e-6);
            beyond_30 += usize::from((goal - x).abs() > 30.0);
        }
        assert!(beyond_30 >= 5, "{beyond_30} of 20 beyond 30 m");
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
