//! `nav`: point navigation in `n` dimensions ("2dNav" in the thesis).
//!
//! `p' = clip(p + delta * a, -box, box)` per coordinate, `a in [-1, 1]^n`; with
//! `unbounded = true` there is no clip. The observation is the position.

use super::{EnvError, Environment, check_state};
use strata_core::Rng;
use strata_core::env::NavConfig;

pub struct Nav {
    config: NavConfig,
    pos: Vec<f32>,
}

impl Nav {
    pub fn new(config: NavConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let pos = config.start_point();
        Ok(Self { config, pos })
    }

    fn clip(&self, x: f32) -> f32 {
        if self.config.unbounded {
            x
        } else {
            x.clamp(-self.config.box_size, self.config.box_size)
        }
    }
}

impl Environment for Nav {
    fn obs_dim(&self) -> usize {
        self.config.dim
    }

    fn action_dim(&self) -> usize {
        self.config.dim
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        let spread = self.config.start_spread;
        let start = self.config.start_point();
        self.pos = start
            .iter()
            .map(|&s| {
                if spread > 0.0 {
                    self.clip(s + rng.uniform_in(-spread, spread))
                } else {
                    s
                }
            })
            .collect();
        self.pos.clone()
    }

    fn step(&mut self, action: &[f32]) -> Vec<f32> {
        for i in 0..self.pos.len() {
            let a = action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0);
            self.pos[i] = self.clip(self.pos[i] + self.config.delta * a);
        }
        self.pos.clone()
    }

    fn observe(&self) -> Vec<f32> {
        self.pos.clone()
    }

    fn features(&self) -> Vec<f32> {
        self.pos.clone()
    }

    fn state(&self) -> Vec<f64> {
        self.pos.iter().map(|&p| p as f64).collect()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, self.config.dim)?;
        self.pos = state.iter().map(|&p| p as f32).collect();
        Ok(())
    }

    fn bounds(&self) -> Option<Vec<(f32, f32)>> {
        (!self.config.unbounded)
            .then(|| vec![(-self.config.box_size, self.config.box_size); self.config.dim])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_scale_by_delta_and_clip_at_the_box() {
        let mut env = Nav::new(NavConfig::default()).unwrap();
        let mut rng = Rng::new(0);
        assert_eq!(env.reset(&mut rng), vec![0.0, 0.0]);
        let obs = env.step(&[1.0, -0.5]);
        assert!((obs[0] - 0.1).abs() < 1e-6 && (obs[1] + 0.05).abs() < 1e-6);
        // Out-of-range actions are clipped to [-1, 1].
        let obs = env.step(&[30.0, 0.0]);
        assert!((obs[0] - 0.2).abs() < 1e-6);
        for _ in 0..50 {
            env.step(&[1.0, 1.0]);
        }
        assert_eq!(env.features(), vec![1.0, 1.0]);
    }

    #[test]
    fn unbounded_does_not_clip_and_start_spread_is_respected() {
        let cfg = NavConfig {
            dim: 3,
            unbounded: true,
            start: vec![0.5, 0.0, 0.0],
            start_spread: 0.2,
            ..Default::default()
        };
        let mut env = Nav::new(cfg).unwrap();
        let mut rng = Rng::new(3);
        for _ in 0..20 {
            let s = env.reset(&mut rng);
            assert!((s[0] - 0.5).abs() <= 0.2 && s[1].abs() <= 0.2);
        }
        for _ in 0..30 {
            env.step(&[1.0, 0.0, 0.0]);
        }
        assert!(env.features()[0] > 3.0);
    }

    #[test]
    fn impossible_values_are_rejected() {
        assert!(
            Nav::new(NavConfig {
                delta: 0.0,
                ..Default::default()
            })
            .is_err()
        );
        assert!(
            Nav::new(NavConfig {
                delta: -1.0,
                ..Default::default()
            })
            .is_err()
        );
        assert!(
            Nav::new(NavConfig {
                dim: 0,
                ..Default::default()
            })
            .is_err()
        );
        assert!(
            Nav::new(NavConfig {
                start: vec![0.0],
                ..Default::default()
            })
            .is_err()
        );
    }
}
