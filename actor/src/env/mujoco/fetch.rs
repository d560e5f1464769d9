//! Fetch (gymnasium-robotics 1.4.2, the `-v4` environments on the mujoco bindings), reward-free.
//!
//! A mocap body welded to the gripper moves it: action `a in [-1, 1]^4`, the gripper's target
//! moves by `0.05 * a[0..3]` m per step with a fixed orientation, `a[3]` opens or closes the
//! fingers (position actuators, control = finger position + `a[3]`; zero where the task blocks
//! the gripper). 20 physics substeps per step. Reset: the settled start pose, the object placed
//! uniformly within `obj_range` of the gripper but at least 0.1 m from it. The observation is
//! gymnasium-robotics's `observation` entry, in its order:
//!
//! ```text
//! grip_pos 3 | object_pos 3 | object_rel_pos 3 | gripper_state 2 | object_rot 3 (euler)
//! | object_velp 3 (relative to the gripper) | object_velr 3 | grip_velp 3 | gripper_vel 2
//! ```
//! (25 numbers; Reach has no object: grip_pos, gripper_state, grip_velp, gripper_vel = 10).
//! Velocities are per step (times dt = 0.04 s), as there.

use super::{Assets, Sim, Start, load_model};
use crate::env::{EnvError, Environment};
use mujoco_rs::mujoco_c::{mjtBias, mjtEq};
use mujoco_rs::prelude::*;
use std::sync::Arc;
use strata_core::Rng;
use strata_core::env::FetchTask;

/// One task's constants, copied from its gymnasium-robotics class.
struct Task {
    model: &'static str,
    slides: [f64; 3],
    /// Initial pose of the object's free joint (None: no object).
    object: Option<[f64; 7]>,
    block_gripper: bool,
    gripper_extra_height: f64,
    obj_range: f64,
}

/// The constants of `task`.
fn constants(task: FetchTask) -> Task {
    let object = |x, y, z| Some([x, y, z, 1.0, 0.0, 0.0, 0.0]);
    match task {
        FetchTask::Reach => Task {
            model: "fetch/reach.xml",
            slides: [0.4049, 0.48, 0.0],
            object: None,
            block_gripper: true,
            gripper_extra_height: 0.2,
            obj_range: 0.15,
        },
        FetchTask::Push => Task {
            model: "fetch/push.xml",
            slides: [0.405, 0.48, 0.0],
            object: object(1.25, 0.53, 0.4),
            block_gripper: true,
            gripper_extra_height: 0.0,
            obj_range: 0.15,
        },
        FetchTask::Slide => Task {
            model: "fetch/slide.xml",
            slides: [0.05, 0.48, 0.0],
            object: object(1.7, 1.1, 0.41),
            block_gripper: true,
            gripper_extra_height: -0.02,
            obj_range: 0.1,
        },
        FetchTask::PickAndPlace => Task {
            model: "fetch/pick_and_place.xml",
            slides: [0.405, 0.48, 0.0],
            object: object(1.25, 0.53, 0.4),
            block_gripper: false,
            gripper_extra_height: 0.2,
            obj_range: 0.15,
        },
    }
}

pub(super) const SUBSTEPS: usize = 20;
/// The end effector's fixed orientation, added to the gripper's quaternion every step (as the
/// original does).
const GRIPPER_QUAT: [f64; 4] = [1.0, 0.0, 1.0, 0.0];

/// The ids a step needs, looked up once.
struct Ids {
    grip: usize,
    object_site: Option<usize>,
    object_joint_qpos: Option<usize>,
    /// qpos / qvel addresses of the two finger joints (the last two `robot*` joints).
    fingers: [(usize, usize); 2],
    mocap: usize,
    /// The body welded to the mocap.
    welded: usize,
}

pub struct Fetch {
    task: FetchTask,
    pub(super) sim: Sim,
    ids: Ids,
    initial: Start,
    initial_gripper_xpos: [f64; 3],
    obj_range: f64,
    block_gripper: bool,
}

impl Fetch {
    pub fn new(task: FetchTask) -> Result<Self, EnvError> {
        let t = constants(task);
        let mut model = load_model(Assets::Robotics, t.model)?;
        // reset_mocap_welds: the weld pulls the gripper onto the mocap, no offset.
        // SAFETY: writes numbers into the model's own equality array before any data exists.
        unsafe {
            for (ty, data) in model
                .eq_type()
                .to_vec()
                .into_iter()
                .zip(model.eq_data_mut().iter_mut())
            {
                if ty == mjtEq::mjEQ_WELD {
                    data[..7].copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
                }
            }
        }
        let mut sim = Sim::new(Arc::new(model), SUBSTEPS);
        let ids = Self::ids(&sim, t.object.is_some())?;
        for (name, value) in ["robot0:slide0", "robot0:slide1", "robot0:slide2"]
            .iter()
            .zip(t.slides)
        {
            let adr = sim.qpos_adr(sim.joint(name)?);
            sim.data.qpos_mut()[adr] = value;
        }
        if let (Some(pose), Some(adr)) = (t.object, ids.object_joint_qpos) {
            sim.data.qpos_mut()[adr..adr + 7].copy_from_slice(&pose);
        }
        sim.data.forward();
        // Move the end effector into position and let it settle, as _env_setup does.
        let grip = sim.data.site_xpos()[ids.grip];
        let offset = [-0.498, 0.005, -0.431 + t.gripper_extra_height];
        sim.data.mocap_pos_mut()[ids.mocap] = std::array::from_fn(|i| grip[i] + offset[i]);
        sim.data.mocap_quat_mut()[ids.mocap] = GRIPPER_QUAT;
        for _ in 0..10 {
            sim.step();
        }
        let initial_gripper_xpos = sim.data.site_xpos()[ids.grip];
        let initial = sim.start_here();
        let mut env = Self {
            task,
            sim,
            ids,
            initial,
            initial_gripper_xpos,
            obj_range: t.obj_range,
            block_gripper: t.block_gripper,
        };
        env.reset(&mut Rng::new(0));
        Ok(env)
    }

    fn ids(sim: &Sim, has_object: bool) -> Result<Ids, EnvError> {
        let m = sim.model();
        let robot_joints: Vec<usize> = (0..m.ffi().njnt as usize)
            .filter(|&j| {
                m.id_to_name(MjtObjBase::mjOBJ_JOINT, j)
                    .is_some_and(|n| n.starts_with("robot"))
            })
            .collect();
        let [.., a, b] = robot_joints[..] else {
            return Err(EnvError::ModelMismatch(
                "the Fetch model has fewer than two robot joints".into(),
            ));
        };
        let mocap_body = sim.body("robot0:mocap")?;
        let mocap = usize::try_from(m.body_mocapid()[mocap_body])
            .map_err(|_| EnvError::ModelMismatch("robot0:mocap is not a mocap body".into()))?;
        let weld = (0..m.ffi().neq as usize)
            .find(|&i| {
                m.eq_type()[i] == mjtEq::mjEQ_WELD
                    && (m.eq_obj1id()[i] as usize == mocap_body
                        || m.eq_obj2id()[i] as usize == mocap_body)
            })
            .ok_or_else(|| {
                EnvError::ModelMismatch("the Fetch model has no weld on robot0:mocap".into())
            })?;
        let (o1, o2) = (m.eq_obj1id()[weld] as usize, m.eq_obj2id()[weld] as usize);
        let welded = if o1 == mocap_body { o2 } else { o1 };
        let (object_site, object_joint_qpos) = if has_object {
            (
                Some(sim.site("object0")?),
                Some(sim.qpos_adr(sim.joint("object0:joint")?)),
            )
        } else {
            (None, None)
        };
        Ok(Ids {
            grip: sim.site("robot0:grip")?,
            object_site,
            object_joint_qpos,
            fingers: [
                (sim.qpos_adr(a), sim.qvel_adr(a)),
                (sim.qpos_adr(b), sim.qvel_adr(b)),
            ],
            mocap,
            welded,
        })
    }

    pub fn task(&self) -> FetchTask {
        self.task
    }

    pub fn gripper_pos(&self) -> [f64; 3] {
        self.sim.data.site_xpos()[self.ids.grip]
    }

    pub fn object_pos(&self) -> Option<[f64; 3]> {
        self.ids.object_site.map(|s| self.sim.data.site_xpos()[s])
    }

    fn set_action(&mut self, action: &[f32]) {
        let a: Vec<f64> = (0..4)
            .map(|i| action.get(i).map_or(0.0, |&v| (v as f64).clamp(-1.0, 1.0)))
            .collect();
        let gripper = if self.block_gripper { 0.0 } else { a[3] };
        // ctrl_set_action: position actuators take a target relative to the current finger position.
        let ctrl: Vec<f64> = {
            let (m, qpos) = (self.sim.model(), self.sim.data.qpos());
            (0..m.ffi().nu as usize)
                .map(|i| {
                    if m.actuator_biastype()[i] == mjtBias::mjBIAS_NONE {
                        gripper
                    } else {
                        qpos[m.jnt_qposadr()[m.actuator_trnid()[i][0] as usize] as usize] + gripper
                    }
                })
                .collect()
        };
        self.sim.data.ctrl_mut().copy_from_slice(&ctrl);
        // mocap_set_action: restart the mocap at the welded body, then displace it.
        let (pos, quat) = (
            self.sim.data.xpos()[self.ids.welded],
            self.sim.data.xquat()[self.ids.welded],
        );
        self.sim.data.mocap_pos_mut()[self.ids.mocap] =
            std::array::from_fn(|i| pos[i] + 0.05 * a[i]);
        self.sim.data.mocap_quat_mut()[self.ids.mocap] =
            std::array::from_fn(|i| quat[i] + GRIPPER_QUAT[i]);
    }

    fn block_fingers(&mut self) {
        if self.block_gripper {
            for (q, _) in self.ids.fingers {
                self.sim.data.qpos_mut()[q] = 0.0;
            }
            self.sim.data.forward();
        }
    }
}

/// Rotation matrix (row-major) to the XYZ Euler angles of gymnasium-robotics's `mat2euler`.
fn mat2euler(m: &[f64; 9]) -> [f64; 3] {
    let at = |r: usize, c: usize| m[3 * r + c];
    let cy = (at(2, 2) * at(2, 2) + at(1, 2) * at(1, 2)).sqrt();
    if cy > f64::EPSILON * 4.0 {
        [
            -at(1, 2).atan2(at(2, 2)),
            -(-at(0, 2)).atan2(cy),
            -at(0, 1).atan2(at(0, 0)),
        ]
    } else {
        [0.0, -(-at(0, 2)).atan2(cy), -(-at(1, 0)).atan2(at(1, 1))]
    }
}

impl Environment for Fetch {
    fn mujoco_data(&mut self) -> Option<&mut super::MujocoData> {
        Some(&mut self.sim.data)
    }

    fn obs_dim(&self) -> usize {
        self.task.obs_dim()
    }

    fn action_dim(&self) -> usize {
        4
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        // The mocap returns to its model default until the first step moves it onto the gripper.
        self.sim.reset_to(&self.initial);
        if let Some(adr) = self.ids.object_joint_qpos {
            let g = self.initial_gripper_xpos;
            let mut xy = [g[0], g[1]];
            while ((xy[0] - g[0]).powi(2) + (xy[1] - g[1]).powi(2)).sqrt() < 0.1 {
                let r = self.obj_range as f32;
                xy = [
                    g[0] + rng.uniform_in(-r, r) as f64,
                    g[1] + rng.uniform_in(-r, r) as f64,
                ];
            }
            self.sim.data.qpos_mut()[adr..adr + 2].copy_from_slice(&xy);
        }
        self.sim.data.forward();
        self.sim.mark_episode_start();
        self.observe()
    }

    fn step(&mut self, action: &[f32]) -> Vec<f32> {
        self.set_action(action);
        self.sim.step();
        self.block_fingers();
        self.observe()
    }

    fn observe(&self) -> Vec<f32> {
        let d = &self.sim.data;
        let dt = self.sim.dt();
        let grip = self.gripper_pos();
        let (grip_velp, _) = self.sim.site_velocity(self.ids.grip);
        let grip_velp = grip_velp.map(|v| v * dt);
        let gripper_state = self.ids.fingers.map(|(q, _)| d.qpos()[q]);
        let gripper_vel = self.ids.fingers.map(|(_, v)| d.qvel()[v] * dt);
        let mut obs: Vec<f64> = Vec::with_capacity(self.obs_dim());
        obs.extend(grip);
        if let Some(site) = self.ids.object_site {
            let pos = d.site_xpos()[site];
            let (velp, velr) = self.sim.site_velocity(site);
            obs.extend(pos);
            obs.extend((0..3).map(|i| pos[i] - grip[i]));
            obs.extend(gripper_state);
            obs.extend(mat2euler(&d.site_xmat()[site]));
            obs.extend((0..3).map(|i| velp[i] * dt - grip_velp[i]));
            obs.extend(velr.map(|v| v * dt));
        } else {
            obs.extend(gripper_state);
        }
        obs.extend(grip_velp);
        obs.extend(gripper_vel);
        obs.into_iter().map(|v| v as f32).collect()
    }

    /// achieved_goal (the object, or the gripper in Reach), gripper_pos, object_pos.
    fn features(&self) -> Vec<f32> {
        let grip = self.gripper_pos();
        let f: Vec<f64> = match self.object_pos() {
            Some(object) => [object, grip, object].concat(),
            None => [grip, grip].concat(),
        };
        f.into_iter().map(|v| v as f32).collect()
    }

    fn diverged(&self) -> bool {
        self.sim.diverged()
    }

    fn state(&self) -> Vec<f64> {
        self.sim.state()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        if self.sim.set_state(state)? {
            self.block_fingers();
        }
        Ok(())
    }
}
