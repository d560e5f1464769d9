//! HandReach (gymnasium-robotics 1.4.2, `HandReach-v3`), reward-free, with absolute control as
//! the thesis used (`relative_control = False`): action `a in [-1, 1]^20` sets each actuator's
//! control to the middle of its range plus `a` times half the range. 20 physics substeps per
//! step. Reset: always the same pose (the original's `DEFAULT_INITIAL_QPOS`). Observation, in
//! the original's order: the 24 robot joint positions, their 24 velocities (not scaled), and
//! the positions of the five fingertip sites (ff, mf, rf, lf, th; 15 numbers) = 63.

use super::{Assets, Sim, Start, load_model};
use crate::env::{EnvError, Environment};
use mujoco_rs::prelude::*;
use std::sync::Arc;
use strata_core::Rng;

pub(super) const SUBSTEPS: usize = 20;
const ACTION_DIM: usize = 20;

const FINGERTIPS: [&str; 5] = [
    "robot0:S_fftip",
    "robot0:S_mftip",
    "robot0:S_rftip",
    "robot0:S_lftip",
    "robot0:S_thtip",
];

const INITIAL_QPOS: [(&str, f64); 24] = [
    ("robot0:WRJ1", -0.16514339750464327),
    ("robot0:WRJ0", -0.31973286565062153),
    ("robot0:FFJ3", 0.14340512546557435),
    ("robot0:FFJ2", 0.32028208333591573),
    ("robot0:FFJ1", 0.7126053607727917),
    ("robot0:FFJ0", 0.6705281001412586),
    ("robot0:MFJ3", 0.000246444303701037),
    ("robot0:MFJ2", 0.3152655251085491),
    ("robot0:MFJ1", 0.7659800313729842),
    ("robot0:MFJ0", 0.7323156897425923),
    ("robot0:RFJ3", 0.00038520700007378114),
    ("robot0:RFJ2", 0.36743546201985233),
    ("robot0:RFJ1", 0.7119514095008576),
    ("robot0:RFJ0", 0.6699446327514138),
    ("robot0:LFJ4", 0.0525442258033891),
    ("robot0:LFJ3", -0.13615534724474673),
    ("robot0:LFJ2", 0.39872030433433003),
    ("robot0:LFJ1", 0.7415570009679252),
    ("robot0:LFJ0", 0.704096378652974),
    ("robot0:THJ4", 0.003673823825070126),
    ("robot0:THJ3", 0.5506291436028695),
    ("robot0:THJ2", -0.014515151997119306),
    ("robot0:THJ1", -0.0015229223564485414),
    ("robot0:THJ0", -0.7894883021600622),
];

pub struct HandReach {
    pub(super) sim: Sim,
    /// (qpos, qvel) addresses of the `robot*` joints, in joint order.
    joints: Vec<(usize, usize)>,
    tips: [usize; 5],
    initial: Start,
}

impl HandReach {
    pub const OBS_DIM: usize = 63;

    pub fn new() -> Result<Self, EnvError> {
        let mut sim = Sim::new(
            Arc::new(load_model(Assets::Robotics, "hand/reach.xml")?),
            SUBSTEPS,
        );
        let m = sim.model();
        let joints: Vec<(usize, usize)> = (0..m.ffi().njnt as usize)
            .filter(|&j| {
                m.id_to_name(MjtObjBase::mjOBJ_JOINT, j)
                    .is_some_and(|n| n.starts_with("robot"))
            })
            .map(|j| (sim.qpos_adr(j), sim.qvel_adr(j)))
            .collect();
        if joints.len() != 24 || m.ffi().nu as usize != ACTION_DIM {
            return Err(EnvError::ModelMismatch(format!(
                "the hand model has {} robot joints and {} actuators, expected 24 and 20",
                joints.len(),
                m.ffi().nu
            )));
        }
        let mut tips = [0; 5];
        for (t, name) in tips.iter_mut().zip(FINGERTIPS) {
            *t = sim.site(name)?;
        }
        for (name, value) in INITIAL_QPOS {
            let adr = sim.qpos_adr(sim.joint(name)?);
            sim.data.qpos_mut()[adr] = value;
        }
        sim.data.forward();
        let initial = sim.start_here();
        let mut env = Self {
            sim,
            joints,
            tips,
            initial,
        };
        env.reset(&mut Rng::new(0));
        Ok(env)
    }

    pub fn fingertips(&self) -> Vec<f32> {
        self.tips
            .iter()
            .flat_map(|&s| self.sim.data.site_xpos()[s])
            .map(|v| v as f32)
            .collect()
    }
}

impl Environment for HandReach {
    fn mujoco_data(&mut self) -> Option<&mut super::MujocoData> {
        Some(&mut self.sim.data)
    }

    fn obs_dim(&self) -> usize {
        Self::OBS_DIM
    }

    fn action_dim(&self) -> usize {
        ACTION_DIM
    }

    /// The start pose is fixed: `rng` is not drawn from.
    fn reset(&mut self, _rng: &mut Rng) -> Vec<f32> {
        self.sim.reset_to(&self.initial);
        self.sim.data.forward();
        self.sim.mark_episode_start();
        self.observe()
    }

    fn step(&mut self, action: &[f32]) -> Vec<f32> {
        self.sim.set_ctrl_from_normalised(action);
        self.sim.step();
        self.observe()
    }

    fn observe(&self) -> Vec<f32> {
        let d = &self.sim.data;
        let mut obs: Vec<f32> = self
            .joints
            .iter()
            .map(|&(q, _)| d.qpos()[q] as f32)
            .collect();
        obs.extend(self.joints.iter().map(|&(_, v)| d.qvel()[v] as f32));
        obs.extend(self.fingertips());
        obs
    }

    fn features(&self) -> Vec<f32> {
        self.fingertips()
    }

    fn diverged(&self) -> bool {
        self.sim.diverged()
    }

    fn state(&self) -> Vec<f64> {
        self.sim.state()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.sim.set_state(state).map(|_| ())
    }
}
