//! Environments: the reward-free MDPs skills are discovered in.
//!
//! ```text
//! let mut obs = env.reset(&mut rng);
//! loop { obs = env.step(&action); }   // action in [-1, 1]^action_dim
//! ```
//! Actions are always normalised to `[-1, 1]`; each environment scales them to its
//! own range (a nav step is `delta * a`). That makes a layer-`k` policy, whose action
//! is a lower layer's skill in `[-1, 1]^d`, just another user of the same trait.

mod maze;
pub mod mujoco;
mod nav;
mod select;

pub use maze::{Maze, MazeConfig, MazeLayout, Wall};
pub use mujoco::{
    AntConfig, Fetch, FetchConfig, FetchTask, HalfCheetahConfig, HandReach, HandReachConfig,
    Locomotion,
};
pub use nav::{Nav, NavConfig};
pub use select::{Part, PartSpec, Selector};

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("invalid environment config: {0}")]
    Config(String),
    #[error("maze layout {source_name}, line {line}: {message}")]
    Layout {
        source_name: String,
        line: usize,
        message: String,
    },
    #[error("reading maze layout {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("environment state has {got} numbers, expected {expected}")]
    State { got: usize, expected: usize },
    #[error("`{key}`: {message}")]
    Select { key: String, message: String },
    /// A MuJoCo model that is missing, does not load, or lacks what the environment needs.
    #[error("{0}")]
    Model(String),
}

/// A reward-free, seedable environment. Randomness (start states) comes from the
/// caller's [`Rng`], so a rollout is determined by the seed of the stream it is given.
pub trait Environment: Send {
    fn obs_dim(&self) -> usize;
    fn action_dim(&self) -> usize;
    /// Start a new episode and return its first observation.
    fn reset(&mut self, rng: &mut Rng) -> Vec<f32>;
    /// Apply a normalised action (`[-1, 1]^action_dim`, clipped if outside) and return the next observation.
    fn step(&mut self, action: &[f32]) -> Vec<f32>;
    /// The current observation (what `reset` and `step` return).
    fn observe(&self) -> Vec<f32>;
    /// The named parts of the state ([`EnvConfig::parts`], in that order), observed or not:
    /// what discriminator filters and the coverage metric choose from.
    fn features(&self) -> Vec<f32>;
    /// The physics diverged since the last reset (a NaN or exploding state): the episode's
    /// transitions no longer follow from its actions.
    fn diverged(&self) -> bool {
        false
    }
    /// Everything needed to continue the episode exactly (for checkpoints).
    fn state(&self) -> Vec<f64>;
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError>;
    /// The box the first part stays in, per coordinate, if there is one (for figures).
    fn bounds(&self) -> Option<Vec<(f32, f32)>> {
        None
    }
    /// Wall segments to draw, if any.
    fn walls(&self) -> Vec<Wall> {
        Vec::new()
    }
}

/// Which environment to build, as written in a config's `[env]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EnvConfig {
    Nav(NavConfig),
    Maze(MazeConfig),
    FetchReach(FetchConfig),
    FetchPush(FetchConfig),
    FetchSlide(FetchConfig),
    FetchPickAndPlace(FetchConfig),
    HandReach(HandReachConfig),
    Ant(AntConfig),
    HalfCheetah(HalfCheetahConfig),
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig::Nav(NavConfig::default())
    }
}

impl EnvConfig {
    /// Check the values before anything is built; the error names the offending key.
    pub fn validate(&self) -> Result<(), EnvError> {
        match self {
            EnvConfig::Nav(c) => c.validate(),
            EnvConfig::Maze(c) => c.validate().and_then(|_| c.load_layout().map(|_| ())),
            EnvConfig::Ant(c) => mujoco::check_reset_noise(c.reset_noise),
            EnvConfig::HalfCheetah(c) => mujoco::check_reset_noise(c.reset_noise),
            EnvConfig::FetchReach(_)
            | EnvConfig::FetchPush(_)
            | EnvConfig::FetchSlide(_)
            | EnvConfig::FetchPickAndPlace(_)
            | EnvConfig::HandReach(_) => Ok(()),
        }
    }

    pub fn build(&self) -> Result<Box<dyn Environment>, EnvError> {
        Ok(match self {
            EnvConfig::Nav(c) => Box::new(Nav::new(c.clone())?),
            EnvConfig::Maze(c) => Box::new(Maze::new(c.clone())?),
            EnvConfig::HandReach(_) => Box::new(HandReach::new()?),
            EnvConfig::Ant(c) => Box::new(Locomotion::ant(c)?),
            EnvConfig::HalfCheetah(c) => Box::new(Locomotion::half_cheetah(c)?),
            _ => Box::new(Fetch::new(
                self.fetch_task()
                    .ok_or_else(|| EnvError::Config("not a Fetch task".into()))?,
            )?),
        })
    }

    pub(crate) fn fetch_task(&self) -> Option<FetchTask> {
        match self {
            EnvConfig::FetchReach(_) => Some(FetchTask::Reach),
            EnvConfig::FetchPush(_) => Some(FetchTask::Push),
            EnvConfig::FetchSlide(_) => Some(FetchTask::Slide),
            EnvConfig::FetchPickAndPlace(_) => Some(FetchTask::PickAndPlace),
            _ => None,
        }
    }

    /// The `kind` as written in the config.
    pub fn kind(&self) -> &'static str {
        match self {
            EnvConfig::Nav(_) => "nav",
            EnvConfig::Maze(_) => "maze",
            EnvConfig::FetchReach(_) => "fetch_reach",
            EnvConfig::FetchPush(_) => "fetch_push",
            EnvConfig::FetchSlide(_) => "fetch_slide",
            EnvConfig::FetchPickAndPlace(_) => "fetch_pick_and_place",
            EnvConfig::HandReach(_) => "hand_reach",
            EnvConfig::Ant(_) => "ant",
            EnvConfig::HalfCheetah(_) => "half_cheetah",
        }
    }

    /// The observation's length, known without building the environment (or loading a model).
    pub fn obs_dim(&self) -> usize {
        match self {
            EnvConfig::Nav(c) => c.dim,
            EnvConfig::Maze(_) => 2,
            EnvConfig::HandReach(_) => HandReach::OBS_DIM,
            EnvConfig::Ant(c) => Locomotion::ant_obs_dim(c.contact_forces),
            EnvConfig::HalfCheetah(_) => Locomotion::HALF_CHEETAH_OBS_DIM,
            _ => self.fetch_task().map_or(0, FetchTask::obs_dim),
        }
    }

    /// The named parts of [`Environment::features`], in order. The first is what coverage
    /// counts cells of unless `eval.part` says otherwise.
    pub fn parts(&self) -> Vec<Part> {
        let part = |name, dim| Part { name, dim };
        match self {
            EnvConfig::Nav(c) => vec![part("position", c.dim)],
            EnvConfig::Maze(_) => vec![part("position", 2)],
            EnvConfig::FetchReach(_) => vec![part("achieved_goal", 3), part("gripper_pos", 3)],
            EnvConfig::HandReach(_) => vec![part("fingertips", 15)],
            EnvConfig::Ant(_) => vec![part("xy", 2)],
            EnvConfig::HalfCheetah(_) => vec![part("x", 1)],
            _ => vec![
                part("achieved_goal", 3),
                part("gripper_pos", 3),
                part("object_pos", 3),
            ],
        }
    }
}

pub(crate) fn check_state(state: &[f64], expected: usize) -> Result<(), EnvError> {
    if state.len() != expected {
        return Err(EnvError::State {
            got: state.len(),
            expected,
        });
    }
    Ok(())
}
