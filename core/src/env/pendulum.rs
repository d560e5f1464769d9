//! `pendulum`: gymnasium's `Pendulum-v1` (classic control), its dynamics exactly, so that
//! SAC can be checked against libraries that report results on it. The state is the angle
//! `theta` (0 upright) and the angular velocity; a step of `dt = 0.05` s applies the torque
//! `u = 2 a` (the action `a` in `[-1, 1]`, gymnasium's `[-2, 2]` N m):
//! `theta_dot' = clip(theta_dot + (3 g / (2 l) sin(theta) + 3 / (m l^2) u) dt, -8, 8)`,
//! `theta' = theta + theta_dot' dt`, `m = l = 1`. The observation is
//! `[cos theta, sin theta, theta_dot]`; an episode starts at `theta ~ U(-pi, pi)`,
//! `theta_dot ~ U(-1, 1)`.

use super::EnvConfigError;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PendulumConfig {
    /// Gravity, m/s^2 (gymnasium's `g`).
    pub g: f64,
}

impl Default for PendulumConfig {
    fn default() -> Self {
        Self { g: 10.0 }
    }
}

impl PendulumConfig {
    pub fn validate(&self) -> Result<(), EnvConfigError> {
        if !(self.g >= 0.0 && self.g.is_finite()) {
            return Err(EnvConfigError::invalid(
                "env.g",
                format!("must be >= 0 and finite, got {}", self.g),
            ));
        }
        Ok(())
    }
}
