//! The settings and shapes of the MuJoCo environments (stepped in `strata-actor`): reward-free
//! Fetch and HandReach (gymnasium-robotics 1.4.2) and the Ant and HalfCheetah bodies
//! (gymnasium 1.4.0, v5).

use super::EnvConfigError;
use serde::{Deserialize, Serialize};

/// Fetch's settings have no knobs yet: the four tasks are as gymnasium-robotics defines them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FetchConfig {}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FetchTask {
    Reach,
    Push,
    Slide,
    PickAndPlace,
}

impl FetchTask {
    /// Every task but Reach moves an object.
    pub fn has_object(self) -> bool {
        self != FetchTask::Reach
    }

    /// 25 numbers with an object, 10 without (gymnasium-robotics's `observation` entry).
    pub fn obs_dim(self) -> usize {
        if self.has_object() { 25 } else { 10 }
    }
}

/// Gripper motion (3) and fingers (1).
pub(super) const FETCH_ACTION_DIM: usize = 4;

/// HandReach has no settings: absolute control, the original's fixed start pose.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandReachConfig {}

/// 24 joint positions, 24 joint velocities, 5 fingertip positions.
pub(super) const HAND_REACH_OBS_DIM: usize = 63;
pub(super) const HAND_REACH_ACTION_DIM: usize = 20;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AntConfig {
    /// Include the clipped contact forces in the observation (v5 default).
    pub contact_forces: bool,
    /// Scale of the reset noise on positions (uniform) and velocities (normal).
    pub reset_noise: f64,
}

impl Default for AntConfig {
    fn default() -> Self {
        Self {
            contact_forces: true,
            reset_noise: 0.1,
        }
    }
}

impl AntConfig {
    pub fn validate(&self) -> Result<(), EnvConfigError> {
        check_reset_noise(self.reset_noise)
    }
}

/// `qpos[2..]` (13) and `qvel` (14), and with contact forces `cfrc_ext` of bodies 1.. (78).
pub(super) fn ant_obs_dim(contact_forces: bool) -> usize {
    13 + 14 + if contact_forces { 78 } else { 0 }
}

pub(super) const ANT_ACTION_DIM: usize = 8;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HalfCheetahConfig {
    /// Scale of the reset noise on positions (uniform) and velocities (normal).
    pub reset_noise: f64,
}

impl Default for HalfCheetahConfig {
    fn default() -> Self {
        Self { reset_noise: 0.1 }
    }
}

impl HalfCheetahConfig {
    pub fn validate(&self) -> Result<(), EnvConfigError> {
        check_reset_noise(self.reset_noise)
    }
}

/// `qpos[1..]` (8) and `qvel` (9).
pub(super) const HALF_CHEETAH_OBS_DIM: usize = 17;
pub(super) const HALF_CHEETAH_ACTION_DIM: usize = 6;

fn check_reset_noise(noise: f64) -> Result<(), EnvConfigError> {
    if noise >= 0.0 && noise.is_finite() {
        Ok(())
    } else {
        Err(EnvConfigError::invalid(
            "env.reset_noise",
            format!("must be >= 0, got {noise}"),
        ))
    }
}
