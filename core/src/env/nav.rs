//! `nav`: point navigation in `n` dimensions ("2dNav" in the thesis).
//!
//! `p' = clip(p + delta * a, -box, box)` per coordinate, `a in [-1, 1]^n`; with
//! `unbounded = true` there is no clip. The observation is the position.

use super::EnvConfigError;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavConfig {
    /// Number of dimensions n (observation and action both have n).
    pub dim: usize,
    /// Largest step per coordinate: an action of 1 moves by `delta`.
    pub delta: f32,
    /// Positions are clipped to `[-box, box]` per coordinate.
    #[serde(rename = "box")]
    pub box_size: f32,
    /// No clipping at all.
    pub unbounded: bool,
    /// Start position; the origin when empty.
    pub start: Vec<f32>,
    /// Start uniformly in `start +- start_spread` per coordinate (0: always at `start`).
    pub start_spread: f32,
}

impl Default for NavConfig {
    fn default() -> Self {
        Self {
            dim: 2,
            delta: 0.1,
            box_size: 1.0,
            unbounded: false,
            start: Vec::new(),
            start_spread: 0.0,
        }
    }
}

impl NavConfig {
    pub fn validate(&self) -> Result<(), EnvConfigError> {
        let bad = |key: &str, message: String| Err(EnvConfigError::invalid(key, message));
        if self.dim == 0 {
            return bad("env.dim", "must be at least 1".into());
        }
        if !(self.delta > 0.0 && self.delta.is_finite()) {
            return bad(
                "env.delta",
                format!("must be positive and finite, got {}", self.delta),
            );
        }
        if !(self.unbounded || self.box_size > 0.0 && self.box_size.is_finite()) {
            return bad(
                "env.box",
                format!("must be positive and finite, got {}", self.box_size),
            );
        }
        if !self.start.is_empty() && self.start.len() != self.dim {
            return bad(
                "env.start",
                format!(
                    "has {} coordinates, env.dim is {}",
                    self.start.len(),
                    self.dim
                ),
            );
        }
        if !(self.start_spread >= 0.0 && self.start_spread.is_finite()) {
            return bad(
                "env.start_spread",
                format!("must be >= 0, got {}", self.start_spread),
            );
        }
        if !self.unbounded && self.start.iter().any(|s| s.abs() > self.box_size) {
            return bad("env.start", "lies outside the box".into());
        }
        Ok(())
    }

    /// Where episodes start (before `start_spread`).
    pub fn start_point(&self) -> Vec<f32> {
        if self.start.is_empty() {
            vec![0.0; self.dim]
        } else {
            self.start.clone()
        }
    }
}
