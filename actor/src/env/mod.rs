//! Environments: the reward-free MDPs skills are discovered in.
//!
//! ```text
//! let mut env = env::build(&config.env)?;
//! let mut obs = env.reset(&mut rng);
//! loop { obs = env.step(&action); }   // action in [-1, 1]^action_dim
//! ```
//! Actions are always normalised to `[-1, 1]`; each environment scales them to its
//! own range (a nav step is `delta * a`). That makes a layer-`k` policy, whose action
//! is a lower layer's skill in `[-1, 1]^d`, just another user of the same trait. What each
//! environment is (its settings, shapes and parts) is described in `strata_core::env`.

mod maze;
pub mod mujoco;
mod nav;
mod pendulum;

pub use maze::Maze;
pub use mujoco::{Fetch, HandReach, Locomotion};
pub use nav::Nav;
pub use pendulum::Pendulum;

use std::path::PathBuf;
use strata_core::Rng;
use strata_core::env::{EnvConfig, EnvConfigError, FetchTask, Selector, Wall};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(transparent)]
    Config(#[from] EnvConfigError),
    #[error("environment state has {got} numbers, expected {expected}")]
    State { got: usize, expected: usize },
    #[error(
        "MuJoCo model {} not found. The build of the strata-actor crate fetches the models from \
         PyPI into .deps (delete .deps/*/.complete and run `cargo build` again to re-fetch), or \
         set STRATA_DEPS_DIR to a folder laid out the same way",
        path.display()
    )]
    ModelMissing { path: PathBuf },
    #[error("loading MuJoCo model {}: {source}", path.display())]
    ModelLoad {
        path: PathBuf,
        source: ::mujoco_rs::error::MjModelError,
    },
    /// A model that loads but lacks what the environment needs.
    #[error("{0}")]
    ModelMismatch(String),
    #[error("restoring a MuJoCo state: {0}")]
    Restore(#[source] ::mujoco_rs::error::MjDataError),
}

/// A reward-free, seedable environment. Randomness (start states) comes from the
/// caller's [`Rng`], so a rollout is determined by the seed of the stream it is given.
pub trait Environment: Send {
    fn obs_dim(&self) -> usize;
    fn action_dim(&self) -> usize;
    /// Start a new episode and return its first observation.
    fn reset(&mut self, rng: &mut Rng) -> Vec<f32>;
    /// Apply a normalised action (`[-1, 1]^action_dim`, clipped if outside) and return the
    /// next observation.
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
    /// The MuJoCo data behind the environment, for rendering ([`mujoco::render`]); `None`
    /// for the environments that are not MuJoCo scenes.
    fn mujoco_data(&mut self) -> Option<&mut mujoco::MujocoData> {
        None
    }
}

/// The environment `config` describes.
pub fn build(config: &EnvConfig) -> Result<Box<dyn Environment>, EnvError> {
    Ok(match config {
        EnvConfig::Nav(c) => Box::new(Nav::new(c.clone())?),
        EnvConfig::Maze(c) => Box::new(Maze::new(c.clone())?),
        EnvConfig::FetchReach(_) => Box::new(Fetch::new(FetchTask::Reach)?),
        EnvConfig::FetchPush(_) => Box::new(Fetch::new(FetchTask::Push)?),
        EnvConfig::FetchSlide(_) => Box::new(Fetch::new(FetchTask::Slide)?),
        EnvConfig::FetchPickAndPlace(_) => Box::new(Fetch::new(FetchTask::PickAndPlace)?),
        EnvConfig::HandReach(_) => Box::new(HandReach::new()?),
        EnvConfig::Ant(c) => Box::new(Locomotion::ant(c)?),
        EnvConfig::HalfCheetah(c) => Box::new(Locomotion::half_cheetah(c)?),
        EnvConfig::Pendulum(c) => Box::new(Pendulum::new(c)?),
    })
}

/// What `selector` sees of `env`'s current state.
pub fn select(selector: &Selector, env: &dyn Environment) -> Vec<f32> {
    selector.apply(&env.observe(), &env.features())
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

#[cfg(test)]
mod tests {
    use super::*;
    use strata_core::EnvKind;

    /// The coordinator checks configs against these descriptions without building anything.
    #[test]
    fn every_environment_matches_its_description() {
        for kind in EnvKind::ALL {
            let config = kind.default_config();
            let mut env = build(&config).unwrap();
            assert_eq!(env.obs_dim(), config.obs_dim(), "{kind}");
            assert_eq!(env.action_dim(), config.action_dim(), "{kind}");
            assert_eq!(
                env.reset(&mut Rng::new(1)).len(),
                config.obs_dim(),
                "{kind}"
            );
            let parts: usize = config.parts().iter().map(|p| p.dim).sum();
            assert_eq!(env.features().len(), parts, "{kind}");
        }
    }
}
