//! A task config (`strata task --config TASK.toml`): an extrinsic reward, a success test and
//! an episode length on one of the reward-free environments, and the budget and SAC settings
//! of the learner that solves it, flat or on frozen skills. Unknown keys are refused and
//! [`TaskConfig::validate`]'s errors name the key, as for a skill config.
//!
//! ```toml
//! [env]
//! kind = "maze"
//! [task]
//! kind = "goal"          # reach `goal` (or one of `goals`, or a point of [goal_low, goal_high])
//! goal = [3.5, 0.5]
//! radius = 0.1
//! reward = "sparse"      # 1 on arrival, which ends the episode; "dense": -distance each step
//! episode_length = 200   # base-environment steps
//! [train]
//! steps = 100000         # base-environment steps of training, the budget compared
//! ```
//!
//! Counts in `[train]` other than `steps` and `eval_every` are in the learner's own decisions:
//! base steps for flat SAC, skills for a manager on frozen skills (`--skills`).

use crate::config::{
    AlphaConfig, AlphaScheduleKind, CheckpointConfig, ConfigError, LogStdBound, SacConfig, invalid,
    limits, positive, read_config_file, table_with_overrides,
};
use crate::env::EnvConfig;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskConfig {
    pub seed: u64,
    /// As a skill config's: threads the SAC update's independent pieces run on.
    pub learner_threads: usize,
    /// With `--skills`, the skills' run must have been trained on this same environment.
    pub env: EnvConfig,
    pub task: TaskSpec,
    pub train: TaskTrainConfig,
    /// The learner's SAC; the defaults are Stable-Baselines3's (gamma 0.99, (256, 256),
    /// batch 256, a buffer of 1M, learning rate 3e-4, the log-std clipped to [-20, 2], so that
    /// the untrained actor's std is near 1). `sac.steps` is the gradient steps of
    /// each training round (SB3's `gradient_steps`); the critics see no skill clock
    /// (`critic_time` must be false) and the policy is not published (`publish_every` 0).
    pub sac: SacConfig,
    /// The temperature: learned, from 1.0, towards `-action_dim` (SB3's `ent_coef = "auto"`).
    pub alpha: AlphaConfig,
    /// Checkpoints, counted in evaluations (one every `train.eval_every` base steps).
    pub checkpoint: CheckpointConfig,
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            learner_threads: 1,
            env: EnvConfig::default(),
            task: TaskSpec::default(),
            train: TaskTrainConfig::default(),
            sac: SacConfig {
                hidden: vec![256, 256],
                lr: 3e-4,
                gamma: 0.99,
                tau: 0.005,
                steps: 1,
                batch_size: 256,
                buffer_size: 1_000_000,
                log_std_min: -20.0,
                log_std_max: 2.0,
                log_std_bound: LogStdBound::Clip,
                actor_init_scale: 1.0,
                critic_time: false,
                publish_every: 0,
            },
            alpha: AlphaConfig {
                schedule: AlphaScheduleKind::Learned,
                initial: 1.0,
                ..AlphaConfig::default()
            },
            checkpoint: CheckpointConfig { every: 1, keep: 3 },
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Bring the environment's first part (a nav or maze position) within `radius` of a goal.
    Goal,
    /// gymnasium's `Pendulum-v1` reward: `-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)`, from the
    /// state before the step and the torque; no success, no termination.
    Pendulum,
    /// gymnasium's `HalfCheetah-v5` reward: the forward velocity of the torso's x over a step
    /// (`dt = 0.05` s) minus `0.1 |a|^2`; no success, no termination.
    HalfCheetah,
    /// gymnasium's `Ant-v5` reward: the torso's forward x velocity, 1 while healthy (torso
    /// height in `[0.2, 1.0]`), minus `0.5 |a|^2` and `5e-4 |contact forces|^2`; the episode
    /// terminates when the Ant is unhealthy. Needs `env.contact_forces` (v5's default).
    Ant,
    /// gymnasium-robotics's Fetch tasks: its goal sampling (around the initial gripper, on
    /// the table or, for PickAndPlace, in the air half the time), `distance_threshold = 0.05`
    /// (`radius` is not used), sparse `-(d > 0.05)` or dense `-d` per step, success when the
    /// episode ends within the threshold; no termination (50-step episodes there).
    Fetch,
    /// LSD's AntGoal: one goal per episode, uniform in `[-goal_range, goal_range]^2` around
    /// the torso's start; `arrival_reward` (10) on the step the torso comes within `radius`
    /// (3 m), which ends the episode (a terminal). Sparse: nothing else is paid.
    AntGoal,
    /// LSD's and METRA's AntMultiGoals: `goals_per_episode` (4) goals one after another, each
    /// uniform within `goal_range` (7.5 m) of the torso where it is given; `arrival_reward`
    /// (2.5) for each reached within `radius` (3 m); the next goal comes on arrival or after
    /// `goal_steps` (50) base steps, and the episode ends with the last goal's.
    AntMultiGoals,
    /// LSD's CheetahGoal: one goal on the x axis per episode, uniform within `goal_range`
    /// (60 m) of the start; `arrival_reward` (10) within `radius` (3 m), which ends the episode.
    HalfCheetahGoal,
}

impl TaskKind {
    /// The kinds whose goals are drawn around the body and paid on arrival; their learner
    /// sees the goal relative to the body (the observation leaves the body's position out).
    pub fn arrival_goals(self) -> bool {
        matches!(
            self,
            TaskKind::AntGoal | TaskKind::AntMultiGoals | TaskKind::HalfCheetahGoal
        )
    }

    /// Whether episodes have a goal the learner is shown and evaluations report success
    /// and the final distance to it.
    pub fn has_goal(self) -> bool {
        matches!(self, TaskKind::Goal | TaskKind::Fetch) || self.arrival_goals()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalReward {
    /// 1 on the step that arrives, and the episode ends there; 0 otherwise.
    Sparse,
    /// `-distance` to the goal after every step; arriving still ends the episode.
    Dense,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskSpec {
    pub kind: TaskKind,
    /// Base-environment steps before an episode is cut (a time limit, not a terminal: the
    /// critics bootstrap through it, as SB3 and gymnasium's `truncated` do).
    pub episode_length: usize,
    /// Goal tasks: one fixed goal,
    pub goal: Option<Vec<f64>>,
    /// or one of these drawn uniformly for each episode,
    pub goals: Option<Vec<Vec<f64>>>,
    /// or a point drawn uniformly from the box `[goal_low, goal_high]` for each episode.
    pub goal_low: Option<Vec<f64>>,
    pub goal_high: Option<Vec<f64>>,
    /// Arrival: the distance to the goal is at most this (`goal`: 0.1; the Ant and cheetah
    /// goal kinds: 3 m).
    pub radius: Option<f64>,
    pub reward: GoalReward,
    /// `ant_goal`, `ant_multi_goals`, `half_cheetah_goal`: goals are drawn uniformly within
    /// this distance, per coordinate, of the body where they are given (20, 7.5, 60 m).
    pub goal_range: Option<f64>,
    /// The same kinds: the reward for each goal reached (10, 2.5, 10).
    pub arrival_reward: Option<f64>,
    /// `ant_multi_goals`: goals per episode (4).
    pub goals_per_episode: Option<usize>,
    /// `ant_multi_goals`: base steps each goal is given before the next comes (50).
    pub goal_steps: Option<usize>,
    /// A manager holds each skill for this many steps of the top frozen layer (LSD's and
    /// METRA's K, base steps over a one-layer run) instead of the layer's own skill length;
    /// flat SAC ignores it.
    pub skill_length: Option<usize>,
    /// What the learner sees besides the goal: `"all"`, the base observation; `"goal"`,
    /// nothing else (a manager whose skills carry the body decides from the goal alone).
    pub observe: Observe,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Observe {
    #[default]
    All,
    Goal,
}

/// The goals of `ant_goal`, `ant_multi_goals` and `half_cheetah_goal`, with their kind's
/// defaults filled in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArrivalGoals {
    pub range: f64,
    pub radius: f64,
    pub reward: f64,
    pub count: usize,
    /// Base steps a goal is given; the episode's length for a one-goal kind.
    pub steps: usize,
}

impl Default for TaskSpec {
    fn default() -> Self {
        Self {
            kind: TaskKind::Goal,
            episode_length: 200,
            goal: None,
            goals: None,
            goal_low: None,
            goal_high: None,
            radius: None,
            reward: GoalReward::Sparse,
            goal_range: None,
            arrival_reward: None,
            goals_per_episode: None,
            goal_steps: None,
            skill_length: None,
            observe: Observe::All,
        }
    }
}

/// Where an episode's goal comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum GoalSource {
    Fixed(Vec<f64>),
    List(Vec<Vec<f64>>),
    Box { low: Vec<f64>, high: Vec<f64> },
}

impl TaskSpec {
    /// Arrival radius, with the kind's default.
    pub fn radius(&self) -> f64 {
        self.radius
            .unwrap_or(if self.kind.arrival_goals() { 3.0 } else { 0.1 })
    }

    /// The arrival goals of the Ant and cheetah goal kinds (`None` for the others).
    pub fn arrival_goals(&self) -> Option<ArrivalGoals> {
        let (range, reward, count, steps) = match self.kind {
            TaskKind::AntGoal => (20.0, 10.0, 1, self.episode_length),
            TaskKind::AntMultiGoals => (7.5, 2.5, 4, 50),
            TaskKind::HalfCheetahGoal => (60.0, 10.0, 1, self.episode_length),
            _ => return None,
        };
        let multi = self.kind == TaskKind::AntMultiGoals;
        Some(ArrivalGoals {
            range: self.goal_range.unwrap_or(range),
            radius: self.radius(),
            reward: self.arrival_reward.unwrap_or(reward),
            count: if multi {
                self.goals_per_episode.unwrap_or(count)
            } else {
                count
            },
            steps: if multi {
                self.goal_steps.unwrap_or(steps)
            } else {
                steps
            },
        })
    }

    /// The goals of a goal task whose goals have `dim` coordinates.
    pub fn goal_source(&self, dim: usize) -> Result<GoalSource, ConfigError> {
        let named = [
            self.goal.is_some(),
            self.goals.is_some(),
            self.goal_low.is_some() || self.goal_high.is_some(),
        ];
        if named.iter().filter(|&&n| n).count() != 1 {
            return Err(invalid(
                "task.goal",
                "a goal task names exactly one of task.goal, task.goals, or \
                 task.goal_low with task.goal_high",
            ));
        }
        let width = |key: &str, g: &[f64]| {
            if g.len() == dim {
                Ok(())
            } else {
                Err(invalid(
                    key,
                    format!(
                        "has {} coordinates; the environment's goal space has {dim}",
                        g.len()
                    ),
                ))
            }
        };
        if let Some(g) = &self.goal {
            width("task.goal", g)?;
            return Ok(GoalSource::Fixed(g.clone()));
        }
        if let Some(list) = &self.goals {
            if list.is_empty() {
                return Err(invalid("task.goals", "is empty"));
            }
            at_most_count("task.goals", list.len())?;
            for g in list {
                width("task.goals", g)?;
            }
            return Ok(GoalSource::List(list.clone()));
        }
        match (&self.goal_low, &self.goal_high) {
            (Some(low), Some(high)) => {
                width("task.goal_low", low)?;
                width("task.goal_high", high)?;
                if low.iter().zip(high).any(|(l, h)| l > h) {
                    return Err(invalid("task.goal_low", "is above task.goal_high"));
                }
                Ok(GoalSource::Box {
                    low: low.clone(),
                    high: high.clone(),
                })
            }
            (None, _) => Err(invalid("task.goal_low", "task.goal_high needs it")),
            (_, None) => Err(invalid("task.goal_high", "task.goal_low needs it")),
        }
    }
}

fn at_most_count(key: &str, n: usize) -> Result<(), ConfigError> {
    if n > limits::EVAL_ROLLOUTS {
        return Err(invalid(
            key,
            format!(
                "{n} entries is more than the limit, {}",
                limits::EVAL_ROLLOUTS
            ),
        ));
    }
    Ok(())
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskTrainConfig {
    /// Base-environment steps of training: the budget that flat SAC and a manager on skills
    /// share.
    pub steps: u64,
    /// Decisions with uniformly random actions before the policy acts and SAC trains
    /// (SB3's `learning_starts`).
    pub learning_starts: usize,
    /// A training round (`sac.steps` gradient steps) after every this many decisions (SB3's
    /// `train_freq`).
    pub train_every: usize,
    /// Whether the critics bootstrap through `task.episode_length` (SB3's
    /// `handle_timeout_termination`); off, the time limit ends the return as a terminal does,
    /// which a manager needs where its episode is a single decision: the state its skill
    /// ends in is then never one it acts from, and nothing anchors a bootstrap there.
    pub bootstrap_time_limit: bool,
    /// Evaluate (and count an epoch) every this many base-environment steps.
    pub eval_every: u64,
    /// Episodes of the deterministic policy per evaluation.
    pub eval_episodes: usize,
    /// Hindsight experience replay on goal tasks (SB3's `HerReplayBuffer`): `"future"`
    /// relabels a sampled transition, with probability `her_goals / (her_goals + 1)`, with
    /// the goal achieved at the end of a transition drawn uniformly from the rest of its
    /// episode (itself included), and recomputes its reward and terminal for that goal (a
    /// manager's decision from where each of its base steps ended).
    pub her: Her,
    /// Relabelled goals per real one (SB3's `n_sampled_goal`).
    pub her_goals: usize,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Her {
    #[default]
    Off,
    /// SB3's `goal_selection_strategy = "future"`.
    Future,
}

impl Default for TaskTrainConfig {
    fn default() -> Self {
        Self {
            steps: 100_000,
            learning_starts: 100,
            train_every: 1,
            bootstrap_time_limit: true,
            eval_every: 5_000,
            eval_episodes: 10,
            her: Her::Off,
            her_goals: 4,
        }
    }
}

impl TaskConfig {
    /// Parse TOML text with overrides, then validate. A maze layout must be built in or
    /// inline (see [`Self::load`]).
    pub fn from_toml(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let config = Self::parse(text, overrides)?;
        config.validate()?;
        Ok(config)
    }

    /// The keys a task file leaves out of `[sac]`, `[alpha]`, `[task]`, `[train]` and
    /// `[checkpoint]` take the task's defaults (SB3's for SAC), not those the skill learner's
    /// sections default to on their own.
    fn parse(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let given = table_with_overrides(text, overrides)?;
        let mut table = toml::Table::try_from(Self::default())?;
        for (key, value) in given {
            match (table.get_mut(&key), value) {
                (Some(toml::Value::Table(defaults)), toml::Value::Table(set)) if key != "env" => {
                    defaults.extend(set)
                }
                (_, value) => {
                    table.insert(key, value);
                }
            }
        }
        toml::Value::Table(table)
            .try_into()
            .map_err(ConfigError::Parse)
    }

    /// A task file with overrides: a maze layout file it names is read into it.
    pub fn load(path: &std::path::Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = read_config_file(path)?;
        let mut config = Self::parse(&text, overrides)?;
        config.env.inline_files()?;
        config.validate()?;
        Ok(config)
    }

    pub fn to_toml(&self) -> Result<String, ConfigError> {
        Ok(toml::to_string(self)?)
    }

    /// The width of a goal (the environment's first part).
    pub fn goal_dim(&self) -> usize {
        self.env.parts().first().map_or(0, |p| p.dim)
    }

    /// The keys of the Ant and cheetah goal kinds: only on those kinds, and possible there.
    fn validate_arrival_goals(&self) -> Result<(), ConfigError> {
        let t = &self.task;
        let only = |key: &str, given: bool, fits: bool, kinds: &str| {
            if given && !fits {
                return Err(invalid(
                    key,
                    format!("only the {kinds} tasks have it, not {:?}", t.kind),
                ));
            }
            Ok(())
        };
        let arrival = "ant_goal, ant_multi_goals and half_cheetah_goal";
        only(
            "task.goal_range",
            t.goal_range.is_some(),
            t.kind.arrival_goals(),
            arrival,
        )?;
        only(
            "task.arrival_reward",
            t.arrival_reward.is_some(),
            t.kind.arrival_goals(),
            arrival,
        )?;
        let multi = t.kind == TaskKind::AntMultiGoals;
        only(
            "task.goals_per_episode",
            t.goals_per_episode.is_some(),
            multi,
            "ant_multi_goals",
        )?;
        only(
            "task.goal_steps",
            t.goal_steps.is_some(),
            multi,
            "ant_multi_goals",
        )?;
        let Some(g) = t.arrival_goals() else {
            return Ok(());
        };
        if !(g.range > 0.0 && g.range.is_finite()) {
            return Err(invalid(
                "task.goal_range",
                format!("must be positive, got {}", g.range),
            ));
        }
        if !g.reward.is_finite() {
            return Err(invalid(
                "task.arrival_reward",
                format!("must be finite, got {}", g.reward),
            ));
        }
        positive("task.goals_per_episode", g.count)?;
        positive("task.goal_steps", g.steps)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.env.validate()?;
        let t = &self.task;
        positive("task.episode_length", t.episode_length)?;
        if t.episode_length > limits::STEPS_PER_EPOCH {
            return Err(invalid(
                "task.episode_length",
                format!("is more than the limit, {}", limits::STEPS_PER_EPOCH),
            ));
        }
        if !(t.radius() > 0.0 && t.radius().is_finite()) {
            return Err(invalid(
                "task.radius",
                format!("must be positive, got {}", t.radius()),
            ));
        }
        self.validate_arrival_goals()?;
        if let Some(k) = t.skill_length {
            positive("task.skill_length", k)?;
        }
        if t.observe == Observe::Goal && !t.kind.has_goal() {
            return Err(invalid(
                "task.observe",
                format!("\"goal\" needs a task with a goal, not {:?}", t.kind),
            ));
        }
        match t.kind {
            TaskKind::Goal => {
                self.task.goal_source(self.goal_dim())?;
            }
            TaskKind::Pendulum
            | TaskKind::HalfCheetah
            | TaskKind::Ant
            | TaskKind::Fetch
            | TaskKind::AntGoal
            | TaskKind::AntMultiGoals
            | TaskKind::HalfCheetahGoal => {
                let (name, wanted, fits) = match t.kind {
                    TaskKind::Pendulum => (
                        "pendulum",
                        "\"pendulum\"",
                        matches!(self.env, EnvConfig::Pendulum(_)),
                    ),
                    TaskKind::HalfCheetah => (
                        "half_cheetah",
                        "\"half_cheetah\"",
                        matches!(self.env, EnvConfig::HalfCheetah(_)),
                    ),
                    TaskKind::Ant => (
                        "ant",
                        "\"ant\" with contact_forces = true",
                        matches!(&self.env, EnvConfig::Ant(a) if a.contact_forces),
                    ),
                    TaskKind::AntGoal | TaskKind::AntMultiGoals => (
                        if t.kind == TaskKind::AntGoal {
                            "ant_goal"
                        } else {
                            "ant_multi_goals"
                        },
                        "\"ant\"",
                        matches!(self.env, EnvConfig::Ant(_)),
                    ),
                    TaskKind::HalfCheetahGoal => (
                        "half_cheetah_goal",
                        "\"half_cheetah\"",
                        matches!(self.env, EnvConfig::HalfCheetah(_)),
                    ),
                    _ => (
                        "fetch",
                        "one of the fetch_* kinds",
                        self.env.fetch_task().is_some(),
                    ),
                };
                if !fits {
                    return Err(invalid(
                        "task.kind",
                        format!(
                            "the {name} task needs env.kind = {wanted}, not \"{}\"",
                            self.env.kind()
                        ),
                    ));
                }
                if t.goal.is_some() || t.goals.is_some() || t.goal_low.is_some() {
                    let why = if t.kind.arrival_goals() {
                        format!("the {name} task draws its goals itself (task.goal_range)")
                    } else {
                        format!("the {name} task has no goal")
                    };
                    return Err(invalid("task.goal", why));
                }
            }
        }
        let r = &self.train;
        if r.steps == 0 {
            return Err(invalid("train.steps", "must be at least 1, got 0"));
        }
        if r.steps > limits::TASK_STEPS {
            return Err(invalid(
                "train.steps",
                format!("{} is more than the limit, {}", r.steps, limits::TASK_STEPS),
            ));
        }
        positive("train.train_every", r.train_every)?;
        positive("train.her_goals", r.her_goals)?;
        if r.her == Her::Future && !(t.kind.has_goal() && t.kind != TaskKind::AntMultiGoals) {
            return Err(invalid(
                "train.her",
                format!(
                    "relabels one goal per episode: the goal, fetch, ant_goal and \
                     half_cheetah_goal tasks, not {:?}",
                    t.kind
                ),
            ));
        }
        positive("train.eval_episodes", r.eval_episodes)?;
        at_most_count("train.eval_episodes", r.eval_episodes)?;
        if r.eval_every == 0 {
            return Err(invalid("train.eval_every", "must be at least 1, got 0"));
        }
        if r.steps.div_ceil(r.eval_every) > limits::EPOCHS as u64 {
            return Err(invalid(
                "train.eval_every",
                format!(
                    "gives more than {} evaluations of train.steps",
                    limits::EPOCHS
                ),
            ));
        }
        self.sac.validate()?;
        positive("sac.steps", self.sac.steps)?;
        if self.sac.critic_time {
            return Err(invalid(
                "sac.critic_time",
                "a task's critics see no skill clock; leave it false",
            ));
        }
        if self.sac.publish_every != 0 {
            return Err(invalid(
                "sac.publish_every",
                "a task learner acts in its own process and publishes nothing",
            ));
        }
        self.alpha.validate()?;
        // The replay, full: `[obs, goal]` twice, the action, the reward and the terminal.
        let row = 2 * (self.env.obs_dim() + self.goal_dim()) + self.env.action_dim() + 2;
        let rows = (self.sac.buffer_size as u64).min(r.steps);
        let bytes = rows * row as u64 * 4;
        if bytes > limits::MEMORY_BYTES {
            return Err(invalid(
                "sac.buffer_size",
                format!(
                    "a replay of {rows} transitions would need {:.1} GiB, more than the {} GiB \
                     limit",
                    bytes as f64 / (1u64 << 30) as f64,
                    limits::MEMORY_BYTES >> 30
                ),
            ));
        }
        positive("learner_threads", self.learner_threads)?;
        positive("checkpoint.every", self.checkpoint.every)?;
        positive("checkpoint.keep", self.checkpoint.keep)
    }
}

/// One evaluation of a task learner: a `metrics.csv` row. Everything but `time_s` is a
/// deterministic function of config and seed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TaskMetrics {
    pub epoch: usize,
    /// Base-environment steps of training so far.
    pub env_steps: u64,
    /// The learner's decisions so far (base steps, or skills).
    pub decisions: u64,
    pub sac_steps: u64,
    /// Mean return of the evaluation episodes (the deterministic policy).
    pub eval_return: f64,
    /// Evaluation episodes that reached the goal (goal tasks).
    pub success_rate: Option<f64>,
    /// Mean distance to the goal where the evaluation episodes ended (goal tasks).
    pub final_distance: Option<f64>,
    /// Mean return of the training episodes that ended since the last evaluation.
    pub train_return: Option<f64>,
    pub train_episodes: u64,
    /// Means over the epoch's SAC updates (0 before training starts).
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha: f64,
    pub entropy: f64,
    pub q: f64,
    pub time_s: f64,
}

impl TaskMetrics {
    pub const COLUMNS: [&str; 15] = [
        "epoch",
        "env_steps",
        "decisions",
        "sac_steps",
        "return",
        "success_rate",
        "final_distance",
        "train_return",
        "train_episodes",
        "critic_loss",
        "actor_loss",
        "alpha",
        "entropy",
        "q",
        "time_s",
    ];

    pub fn csv_header() -> String {
        Self::COLUMNS.join(",")
    }

    /// The row's line; a value the task does not have is left empty.
    pub fn to_csv_row(&self) -> String {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
        [
            self.epoch.to_string(),
            self.env_steps.to_string(),
            self.decisions.to_string(),
            self.sac_steps.to_string(),
            format!("{:.6}", self.eval_return),
            opt(self.success_rate),
            opt(self.final_distance),
            opt(self.train_return),
            self.train_episodes.to_string(),
            format!("{:.6}", self.critic_loss),
            format!("{:.6}", self.actor_loss),
            format!("{:.6}", self.alpha),
            format!("{:.6}", self.entropy),
            format!("{:.6}", self.q),
            format!("{:.6}", self.time_s),
        ]
        .join(",")
    }
}

/// What a task learner acted with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum TaskLearnerKind {
    /// Plain SAC on base actions.
    Flat,
    /// A manager choosing layer `layer`'s skills of the run in `run`.
    Skills { run: String, layer: usize },
}

/// A task run's `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSummary {
    pub learner: TaskLearnerKind,
    pub seed: u64,
    pub env_steps: u64,
    pub epochs: usize,
    /// The last evaluation's.
    pub final_return: f64,
    pub final_success_rate: Option<f64>,
    pub best_success_rate: Option<f64>,
    /// Training steps at the first evaluation with a success rate of at least 0.5.
    pub env_steps_to_success_50: Option<u64>,
}

impl TaskSummary {
    pub fn new(learner: TaskLearnerKind, seed: u64, rows: &[TaskMetrics]) -> Self {
        let last = rows.last();
        Self {
            learner,
            seed,
            env_steps: last.map_or(0, |m| m.env_steps),
            epochs: rows.len(),
            final_return: last.map_or(0.0, |m| m.eval_return),
            final_success_rate: last.and_then(|m| m.success_rate),
            best_success_rate: rows.iter().filter_map(|m| m.success_rate).reduce(f64::max),
            env_steps_to_success_50: rows
                .iter()
                .find(|m| m.success_rate.is_some_and(|s| s >= 0.5))
                .map(|m| m.env_steps),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error(text: &str) -> String {
        TaskConfig::from_toml(text, &[]).unwrap_err().to_string()
    }

    #[test]
    fn a_goal_task_parses_with_sb3s_defaults() {
        let c = TaskConfig::from_toml("[task]\ngoal = [0.5, 0.5]\n", &[]).unwrap();
        assert_eq!(
            c.task.goal_source(2).unwrap(),
            GoalSource::Fixed(vec![0.5, 0.5])
        );
        assert_eq!((c.sac.gamma, c.sac.batch_size), (0.99, 256));
        let log_std = c.sac.log_std();
        assert_eq!(
            (log_std.min, log_std.max, log_std.bound),
            (-20.0, 2.0, LogStdBound::Clip)
        );
        assert_eq!(c.alpha.schedule, AlphaScheduleKind::Learned);
        let back = TaskConfig::from_toml(&c.to_toml().unwrap(), &[]).unwrap();
        assert_eq!(back, c);
        // A key given in [sac] leaves the others at the task's defaults.
        let c =
            TaskConfig::from_toml("[task]\ngoal = [0.5, 0.5]\n[sac]\nlr = 1e-3\n", &[]).unwrap();
        assert_eq!(
            (c.sac.lr, c.sac.gamma, c.sac.hidden),
            (1e-3, 0.99, vec![256, 256])
        );
    }

    #[test]
    fn the_ant_and_cheetah_goal_kinds_take_lsds_numbers_unless_told() {
        let spec = |env: &str, task: &str| {
            TaskConfig::from_toml(&format!("[env]\nkind = \"{env}\"\n[task]\n{task}"), &[])
                .unwrap()
                .task
        };
        let ant = spec("ant", "kind = \"ant_goal\"\n");
        let g = ant.arrival_goals().unwrap();
        assert_eq!(
            (g.range, g.radius, g.reward, g.count, g.steps),
            (20.0, 3.0, 10.0, 1, 200)
        );
        let g = spec("ant", "kind = \"ant_multi_goals\"\n")
            .arrival_goals()
            .unwrap();
        assert_eq!(
            (g.range, g.radius, g.reward, g.count, g.steps),
            (7.5, 3.0, 2.5, 4, 50)
        );
        let g = spec(
            "half_cheetah",
            "kind = \"half_cheetah_goal\"\nradius = 1.0\ngoal_range = 30.0\n",
        )
        .arrival_goals()
        .unwrap();
        assert_eq!((g.range, g.radius, g.reward, g.count), (30.0, 1.0, 10.0, 1));
        let nav = spec("nav", "goal = [0.5, 0.5]\n");
        assert_eq!((nav.radius(), nav.arrival_goals()), (0.1, None));
    }

    #[test]
    fn the_shipped_task_configs_load() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut count = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().to_string();
            if name.starts_with("task-") && name.ends_with(".toml") {
                TaskConfig::load(&path, &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
                count += 1;
            }
        }
        assert!(count >= 6, "{count} task configs");
    }

    #[test]
    fn bad_tasks_are_refused_by_key() {
        for (text, key) in [
            ("[task]\n", "task.goal"),
            ("[task]\ngoal = [0.5]\n", "task.goal"),
            (
                "[task]\ngoal = [0.5, 0.5]\ngoals = [[0.1, 0.1]]\n",
                "task.goal",
            ),
            ("[task]\ngoals = []\n", "task.goals"),
            ("[task]\ngoal_low = [0.0, 0.0]\n", "task.goal_high"),
            (
                "[task]\ngoal_low = [1.0, 0.0]\ngoal_high = [0.0, 1.0]\n",
                "task.goal_low",
            ),
            ("[task]\ngoal = [0.5, 0.5]\nradius = 0\n", "task.radius"),
            ("[task]\nkind = \"pendulum\"\n", "task.kind"),
            ("[task]\nkind = \"fetch\"\n", "task.kind"),
            (
                "[task]\ngoal = [0.5, 0.5]\n[train]\nsteps = 0\n",
                "train.steps",
            ),
            (
                "[task]\ngoal = [0.5, 0.5]\n[sac]\ncritic_time = true\n",
                "sac.critic_time",
            ),
            (
                "[task]\ngoal = [0.5, 0.5]\nepisode_length = 0\n",
                "task.episode_length",
            ),
            ("[task]\nkind = \"ant_goal\"\n", "task.kind"),
            (
                "[env]\nkind = \"ant\"\n[task]\nkind = \"half_cheetah_goal\"\n",
                "task.kind",
            ),
            (
                "[env]\nkind = \"ant\"\n[task]\nkind = \"ant_goal\"\ngoal_range = 0\n",
                "task.goal_range",
            ),
            (
                "[env]\nkind = \"ant\"\n[task]\nkind = \"ant_goal\"\ngoal = [1.0, 1.0]\n",
                "task.goal",
            ),
            (
                "[env]\nkind = \"ant\"\n[task]\nkind = \"ant_goal\"\ngoal_steps = 10\n",
                "task.goal_steps",
            ),
            (
                "[env]\nkind = \"ant\"\n[task]\nkind = \"ant_multi_goals\"\n\
                 goals_per_episode = 0\n",
                "task.goals_per_episode",
            ),
            (
                "[env]\nkind = \"ant\"\n[task]\nkind = \"ant_multi_goals\"\n\
                 arrival_reward = nan\n",
                "task.arrival_reward",
            ),
            (
                "[task]\ngoal = [0.5, 0.5]\narrival_reward = 1.0\n",
                "task.arrival_reward",
            ),
            (
                "[task]\ngoal = [0.5, 0.5]\nskill_length = 0\n",
                "task.skill_length",
            ),
            (
                "[env]\nkind = \"pendulum\"\n[task]\nkind = \"pendulum\"\nobserve = \"goal\"\n",
                "task.observe",
            ),
            (
                "[env]\nkind = \"pendulum\"\n[task]\nkind = \"pendulum\"\n\
                 [train]\nher = \"future\"\n",
                "train.her",
            ),
            (
                "[env]\nkind = \"ant\"\n[task]\nkind = \"ant_multi_goals\"\n\
                 [train]\nher = \"future\"\n",
                "train.her",
            ),
            (
                "[task]\ngoal = [0.5, 0.5]\n[train]\nher = \"future\"\nher_goals = 0\n",
                "train.her_goals",
            ),
        ] {
            let e = error(text);
            assert!(e.contains(&format!("`{key}`")), "{text:?}: {e}");
        }
        let goal = vec!["0.5"; 64].join(", ");
        let e = error(&format!(
            "[env]\ndim = 64\n[task]\ngoal = [{goal}]\n[train]\nsteps = 100000000\n\
             [sac]\nbuffer_size = 100000000\n"
        ));
        assert!(e.contains("`sac.buffer_size`") && e.contains("GiB"), "{e}");
        let e = error("[task]\ngoal = [0.5, 0.5]\ncolour = 1\n");
        assert!(e.contains("unknown field `colour`"), "{e}");
        let e = error("[env]\nkind = \"pendulum\"\n[task]\nkind = \"pendulum\"\ngoal = [1.0]\n");
        assert!(e.contains("no goal"), "{e}");
    }
}
