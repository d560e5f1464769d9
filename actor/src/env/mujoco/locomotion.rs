//! The locomotion bodies of gymnasium 1.4.0, as its v5 environments build them, reward-free
//! and never terminated (an Ant that flips over stays in its episode: termination is part of a
//! task's reward design, not of the body). 5 physics substeps per step; the action is the
//! control (`[-1, 1]` = the actuators' control range). Reset: `qpos0 + U(-0.1, 0.1)` and
//! `0.1 * N(0, 1)` velocities.
//!
//! - `ant`: observation `qpos[2..]` (13), `qvel` (14) and, with `contact_forces` (v5's
//!   default), the external contact forces `cfrc_ext` of bodies 1.. clipped to `[-1, 1]` (78) =
//!   105. The torso x-y (`qpos[0..2]`) is left out of it, as in v5, and is the part `xy`;
//!   `body_xy` is the torso body's frame (a substep behind), for the Ant-v5 reward.
//! - `half_cheetah`: observation `qpos[1..]` (8) and `qvel` (9) = 17; the x position is `x`.

use super::{Assets, Sim, load_model};
use crate::env::{EnvError, Environment};
use std::sync::Arc;
use strata_core::Rng;
use strata_core::env::{AntConfig, HalfCheetahConfig};

pub(super) const SUBSTEPS: usize = 5;

/// Ant or HalfCheetah, with gymnasium's v5 reset and step.
pub struct Locomotion {
    pub(super) sim: Sim,
    body: Body,
    reset_noise: f64,
}

#[derive(Clone, Copy)]
enum Body {
    Ant { contact_forces: bool },
    HalfCheetah,
}

impl Locomotion {
    const HALF_CHEETAH_OBS_DIM: usize = 17;

    pub fn ant(config: &AntConfig) -> Result<Self, EnvError> {
        config.validate()?;
        Self::new(
            "ant.xml",
            Body::Ant {
                contact_forces: config.contact_forces,
            },
            config.reset_noise,
        )
    }

    pub fn half_cheetah(config: &HalfCheetahConfig) -> Result<Self, EnvError> {
        config.validate()?;
        Self::new("half_cheetah.xml", Body::HalfCheetah, config.reset_noise)
    }

    fn new(file: &str, body: Body, reset_noise: f64) -> Result<Self, EnvError> {
        let mut env = Self {
            sim: Sim::new(Arc::new(load_model(Assets::Gymnasium, file)?), SUBSTEPS),
            body,
            reset_noise,
        };
        env.reset(&mut Rng::new(0));
        Ok(env)
    }

    fn ant_obs_dim(contact_forces: bool) -> usize {
        13 + 14 + if contact_forces { 78 } else { 0 }
    }
}

impl Environment for Locomotion {
    fn mujoco_data(&mut self) -> Option<&mut super::MujocoData> {
        Some(&mut self.sim.data)
    }

    fn obs_dim(&self) -> usize {
        match self.body {
            Body::Ant { contact_forces } => Self::ant_obs_dim(contact_forces),
            Body::HalfCheetah => Self::HALF_CHEETAH_OBS_DIM,
        }
    }

    fn action_dim(&self) -> usize {
        self.sim.model().ffi().nu as usize
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        let d = &mut self.sim.data;
        d.reset();
        let noise = self.reset_noise as f32;
        let qpos0: Vec<f64> = d.model().qpos0().to_vec();
        for (q, q0) in d.qpos_mut().iter_mut().zip(qpos0) {
            *q = q0 + rng.uniform_in(-noise, noise) as f64;
        }
        for v in d.qvel_mut() {
            *v = self.reset_noise * rng.normal() as f64;
        }
        d.forward();
        self.sim.mark_episode_start();
        self.observe()
    }

    fn step(&mut self, action: &[f32]) -> Vec<f32> {
        self.sim.set_ctrl_from_normalised(action);
        self.sim.step();
        // cfrc_ext is only computed on demand (gymnasium does the same after every step).
        self.sim.data.rne_post_constraint();
        self.observe()
    }

    /// The original's observation: the position without the x(-y) the part holds.
    fn observe(&self) -> Vec<f32> {
        let d = &self.sim.data;
        let mut obs: Vec<f64> = match self.body {
            Body::Ant { .. } => d.qpos()[2..].to_vec(),
            Body::HalfCheetah => d.qpos()[1..].to_vec(),
        };
        obs.extend_from_slice(d.qvel());
        if let Body::Ant {
            contact_forces: true,
        } = self.body
        {
            obs.extend(
                d.cfrc_ext()[1..]
                    .iter()
                    .flatten()
                    .map(|f| f.clamp(-1.0, 1.0)),
            );
        }
        obs.into_iter().map(|v| v as f32).collect()
    }

    /// Ant: the torso's x-y, then its body frame's x-y (`xpos`, computed at the start of the
    /// last substep, which gymnasium's Ant-v5 reward differentiates); HalfCheetah: its x.
    fn features(&self) -> Vec<f32> {
        let q = self.sim.data.qpos();
        match self.body {
            Body::Ant { .. } => {
                let torso = self.sim.data.xpos()[1];
                [q[0], q[1], torso[0], torso[1]]
                    .iter()
                    .map(|&v| v as f32)
                    .collect()
            }
            Body::HalfCheetah => vec![q[0] as f32],
        }
    }

    fn diverged(&self) -> bool {
        self.sim.diverged()
    }

    fn state(&self) -> Vec<f64> {
        self.sim.state()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        if self.sim.set_state(state)? {
            self.sim.data.rne_post_constraint();
        }
        Ok(())
    }
}
