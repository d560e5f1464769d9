//! `pendulum`: gymnasium's `Pendulum-v1` dynamics, operation for operation in f64 (see
//! `strata_core::env::PendulumConfig` for the equations). Features: `state`, the angle
//! normalised to `[-pi, pi)` and the angular velocity.

use super::{EnvError, Environment, check_state};
use std::f64::consts::PI;
use strata_core::Rng;
use strata_core::env::PendulumConfig;

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;
const DT: f64 = 0.05;
const MASS: f64 = 1.0;
const LENGTH: f64 = 1.0;

pub struct Pendulum {
    g: f64,
    theta: f64,
    theta_dot: f64,
}

/// gymnasium's `angle_normalize`: into `[-pi, pi)`.
fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Pendulum {
    pub fn new(config: &PendulumConfig) -> Result<Self, EnvError> {
        config.validate()?;
        Ok(Self {
            g: config.g,
            theta: 0.0,
            theta_dot: 0.0,
        })
    }
}

impl Environment for Pendulum {
    fn obs_dim(&self) -> usize {
        3
    }

    fn action_dim(&self) -> usize {
        1
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        self.theta = -PI + 2.0 * PI * rng.uniform();
        self.theta_dot = -1.0 + 2.0 * rng.uniform();
        self.observe()
    }

    fn step(&mut self, action: &[f32]) -> Vec<f32> {
        let a = action.first().copied().unwrap_or(0.0).clamp(-1.0, 1.0);
        let u = MAX_TORQUE * a as f64;
        let (g, l, m) = (self.g, LENGTH, MASS);
        // As gymnasium writes it, so that the f64 roundings are the same.
        let theta_dot =
            self.theta_dot + (3.0 * g / (2.0 * l) * self.theta.sin() + 3.0 / (m * l * l) * u) * DT;
        self.theta_dot = theta_dot.clamp(-MAX_SPEED, MAX_SPEED);
        self.theta += self.theta_dot * DT;
        self.observe()
    }

    fn observe(&self) -> Vec<f32> {
        vec![
            self.theta.cos() as f32,
            self.theta.sin() as f32,
            self.theta_dot as f32,
        ]
    }

    fn features(&self) -> Vec<f32> {
        vec![angle_normalize(self.theta) as f32, self.theta_dot as f32]
    }

    fn diverged(&self) -> bool {
        !(self.theta.is_finite() && self.theta_dot.is_finite())
    }

    fn state(&self) -> Vec<f64> {
        vec![self.theta, self.theta_dot]
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 2)?;
        (self.theta, self.theta_dot) = (state[0], state[1]);
        Ok(())
    }

    fn bounds(&self) -> Option<Vec<(f32, f32)>> {
        Some(vec![
            (-PI as f32, PI as f32),
            (-MAX_SPEED as f32, MAX_SPEED as f32),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// gymnasium 1.4.0's `Pendulum-v1` itself, recorded by `scripts/record_pendulum.py`: from
    /// given states, a fixed torque sequence, every state and observation.
    const RECORDED: &str = include_str!("../../tests/data/pendulum-v1.json");

    #[derive(serde::Deserialize)]
    struct Episode {
        start: [f64; 2],
        torques: Vec<f64>,
        states: Vec<[f64; 2]>,
        observations: Vec<[f32; 3]>,
    }

    #[test]
    fn the_dynamics_are_gymnasiums() {
        let episodes: Vec<Episode> = serde_json::from_str(RECORDED).unwrap();
        assert!(!episodes.is_empty());
        let mut env = Pendulum::new(&PendulumConfig::default()).unwrap();
        for (e, episode) in episodes.iter().enumerate() {
            env.set_state(&episode.start).unwrap();
            assert_eq!(
                (episode.torques.len(), episode.observations.len()),
                (episode.states.len(), episode.states.len())
            );
            for (t, ((&torque, state), obs)) in episode
                .torques
                .iter()
                .zip(&episode.states)
                .zip(&episode.observations)
                .enumerate()
            {
                let got = env.step(&[(torque / MAX_TORQUE) as f32]);
                assert_eq!((env.state().len(), got.len()), (state.len(), obs.len()));
                for (mine, theirs) in env.state().iter().zip(state) {
                    // Equal to the bit here; NumPy's sin may differ from libm's in the last bit.
                    assert!(
                        (mine - theirs).abs() <= 1e-12 * (1.0 + theirs.abs()),
                        "episode {e}, step {t}: state {:?} vs {state:?}",
                        env.state()
                    );
                }
                for (mine, theirs) in got.iter().zip(obs) {
                    assert!(
                        (mine - theirs).abs() <= 1e-6,
                        "episode {e}, step {t}: observation {got:?} vs {obs:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn resets_follow_gymnasiums_ranges_and_the_angle_wraps() {
        let mut env = Pendulum::new(&PendulumConfig::default()).unwrap();
        let mut rng = Rng::new(3);
        for _ in 0..100 {
            env.reset(&mut rng);
            let s = env.state();
            assert!(
                (-PI..PI).contains(&s[0]) && (-1.0..1.0).contains(&s[1]),
                "{s:?}"
            );
        }
        env.set_state(&[2.0 * PI + 0.5, 0.25]).unwrap();
        let f = env.features();
        assert!((f[0] - 0.5).abs() < 1e-6 && f[1] == 0.25, "{f:?}");
        assert!(Pendulum::new(&PendulumConfig { g: f64::NAN }).is_err());
    }
}
