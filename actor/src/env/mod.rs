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
mod nav;

pub use maze::{Maze, MazeConfig, MazeLayout, Wall};
pub use nav::{Nav, NavConfig};

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("invalid environment config: {0}")]
    Config(String),
    #[error("maze layout {source_name}, line {line}: {message}")]
    Layout { source_name: String, line: usize, message: String },
    #[error("reading maze layout {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("environment state has {got} numbers, expected {expected}")]
    State { got: usize, expected: usize },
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
    /// The coordinates coverage is measured in (the x-y of a maze, all of a nav position).
    fn position(&self) -> Vec<f32>;
    /// Everything needed to continue the episode exactly (for checkpoints).
    fn state(&self) -> Vec<f32>;
    fn set_state(&mut self, state: &[f32]) -> Result<(), EnvError>;
    /// The box that positions stay in, per coverage coordinate, if there is one (for figures).
    fn bounds(&self) -> Option<Vec<(f32, f32)>>;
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
        }
    }

    pub fn build(&self) -> Result<Box<dyn Environment>, EnvError> {
        Ok(match self {
            EnvConfig::Nav(c) => Box::new(Nav::new(c.clone())?),
            EnvConfig::Maze(c) => Box::new(Maze::new(c.clone())?),
        })
    }
}

pub(crate) fn check_state(state: &[f32], expected: usize) -> Result<(), EnvError> {
    if state.len() != expected {
        return Err(EnvError::State { got: state.len(), expected });
    }
    Ok(())
}
