//! The MuJoCo environments: reward-free Fetch and Shadow Hand (gymnasium-robotics 1.4.2) and
//! the Ant and HalfCheetah bodies (gymnasium 1.4.0, v5), stepped through mujoco-rs.
//!
//! Each environment reproduces its Python original's action scaling, physics substeps, reset
//! and observation vector; what they leave out is the goal and the reward. The model files come
//! from the PyPI wheels that actor/build.rs fetched into `.deps` (`STRATA_DEPS_DIR` at run time
//! points elsewhere).

mod fetch;
mod hand;
mod locomotion;
pub mod render;

pub use fetch::Fetch;
pub use hand::HandReach;
pub use locomotion::Locomotion;

use super::EnvError;
use mujoco_rs::mujoco_c::{mjtState, mjtWarning};
use mujoco_rs::prelude::*;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Once};
use strata_core::env::EnvConfig;

/// Which models folder a model lives in.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Assets {
    Robotics,
    Gymnasium,
}

/// The MuJoCo library's version (`3.17.0`), as the library itself reports it.
pub fn version() -> &'static str {
    mujoco_rs::mujoco_version()
}

/// Where the fetched dependencies live: `STRATA_DEPS_DIR` at run time, else the folder the
/// build fetched them into.
fn deps_dir() -> PathBuf {
    std::env::var_os("STRATA_DEPS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("STRATA_DEPS_DIR")))
}

fn model_path(assets: Assets, file: &str) -> PathBuf {
    let sub = match assets {
        Assets::Robotics => env!("STRATA_ROBOTICS_ASSETS"),
        Assets::Gymnasium => env!("STRATA_GYMNASIUM_ASSETS"),
    };
    deps_dir().join(sub).join(file)
}

static LOG_HOOK: Once = Once::new();

/// MuJoCo's messages go to tracing (and no MUJOCO_LOG.TXT is written).
fn route_mujoco_log() {
    fn handler(message: &MjLogMessage) {
        use std::sync::atomic::{AtomicU64, Ordering};
        // Told at the 1st, 2nd, 4th, 8th, ... message, with the count: a simulation that warns
        // every step costs a few log lines.
        static TOLD: AtomicU64 = AtomicU64::new(0);
        let level = message.level();
        let told = || TOLD.fetch_add(1, Ordering::Relaxed) + 1;
        match level {
            MjtLogLevel::mjLOG_ERROR | MjtLogLevel::mjLOG_WARNING => {
                let n = told();
                if !n.is_power_of_two() {
                    return;
                }
                if level == MjtLogLevel::mjLOG_ERROR {
                    tracing::error!(target: "mujoco", messages = n, "{}", message.subject())
                } else {
                    tracing::warn!(target: "mujoco", messages = n, "{}", message.subject())
                }
            }
            // Timings (model compile time, ...).
            _ => tracing::debug!(target: "mujoco", "{}", message.subject()),
        }
    }
    // SAFETY: the first model load passes through here before any simulation exists.
    LOG_HOOK.call_once(|| unsafe { set_log_handler(handler) });
}

/// Loads a model by path (its includes and meshes resolve relative to it); the error says how
/// to get the files when they are missing.
pub(crate) fn load_model(assets: Assets, file: &str) -> Result<MjModel, EnvError> {
    route_mujoco_log();
    let path = model_path(assets, file);
    if !path.is_file() {
        return Err(EnvError::ModelMissing { path });
    }
    MjModel::from_xml(&path).map_err(|source| EnvError::ModelLoad { path, source })
}

/// A simulation's data, with the model it shares.
pub type MujocoData = MjData<Arc<MjModel>>;

/// One simulation: a model and its data, plus
/// the bookkeeping every environment needs.
pub(crate) struct Sim {
    pub data: MujocoData,
    substeps: usize,
    /// MuJoCo's count of bad-state warnings when the episode started (see [`Sim::diverged`]).
    bad_states: i32,
    /// The state before the last physics substep, when a step was the last thing done.
    /// Observations read quantities `mj_step` computed before integrating (positions one
    /// substep old, as in the Python originals), so restoring exactly means redoing that substep.
    before_last_substep: Option<Vec<f64>>,
}

/// What the robotics originals' reset restores after `mj_resetData`: time, qpos and qvel of
/// the settled start pose.
pub(crate) struct Start {
    time: f64,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
}

/// Everything `mj_step` integrates; restoring it continues an episode exactly.
const STATE: u32 = mjtState::mjSTATE_INTEGRATION as u32;

impl Sim {
    pub fn new(model: Arc<MjModel>, substeps: usize) -> Self {
        Self {
            data: MjData::new(model),
            substeps,
            bad_states: 0,
            before_last_substep: None,
        }
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    pub fn start_here(&self) -> Start {
        Start {
            time: self.data.time(),
            qpos: self.data.qpos().to_vec(),
            qvel: self.data.qvel().to_vec(),
        }
    }

    /// `mj_resetData`, then `start` (the caller finishes the reset and runs `mj_forward`).
    pub fn reset_to(&mut self, start: &Start) {
        self.data.reset();
        self.data.set_time(start.time);
        self.data.qpos_mut().copy_from_slice(&start.qpos);
        self.data.qvel_mut().copy_from_slice(&start.qvel);
    }

    fn id(&self, kind: MjtObjBase, what: &str, name: &str) -> Result<usize, EnvError> {
        self.model().name_to_id(kind, name).ok_or_else(|| {
            EnvError::ModelMismatch(format!("the MuJoCo model has no {what} named {name:?}"))
        })
    }

    pub fn site(&self, name: &str) -> Result<usize, EnvError> {
        self.id(MjtObjBase::mjOBJ_SITE, "site", name)
    }

    pub fn body(&self, name: &str) -> Result<usize, EnvError> {
        self.id(MjtObjBase::mjOBJ_BODY, "body", name)
    }

    pub fn joint(&self, name: &str) -> Result<usize, EnvError> {
        self.id(MjtObjBase::mjOBJ_JOINT, "joint", name)
    }

    /// Address of a joint's first entry in `qpos`.
    pub fn qpos_adr(&self, joint: usize) -> usize {
        self.model().jnt_qposadr()[joint] as usize
    }

    pub fn qvel_adr(&self, joint: usize) -> usize {
        self.model().jnt_dofadr()[joint] as usize
    }

    /// The environment step: `substeps` physics steps.
    pub fn step(&mut self) {
        for i in 0..self.substeps {
            if i + 1 == self.substeps {
                self.before_last_substep = Some(self.data.state(STATE).into_vec());
            }
            let start = TIMING.load(Ordering::Relaxed).then(std::time::Instant::now);
            self.data.step();
            if let Some(start) = start {
                PHYSICS_NANOS.fetch_add(start.elapsed().as_nanos() as u64, Ordering::Relaxed);
                PHYSICS_STEPS.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    pub fn timestep(&self) -> f64 {
        self.model().ffi().opt.timestep
    }

    /// Seconds of simulated time per environment step.
    pub fn dt(&self) -> f64 {
        self.substeps as f64 * self.timestep()
    }

    fn bad_state_warnings(&self) -> i32 {
        let w = &self.data.ffi().warning;
        [
            mjtWarning::mjWARN_BADQPOS,
            mjtWarning::mjWARN_BADQVEL,
            mjtWarning::mjWARN_BADQACC,
        ]
        .iter()
        .map(|&k| w[k as usize].number)
        .sum()
    }

    /// Start counting divergence afresh (at every reset, after the reset's `mj_forward`).
    pub fn mark_episode_start(&mut self) {
        self.bad_states = self.bad_state_warnings();
        self.before_last_substep = None;
    }

    /// The physics diverged this episode: MuJoCo met a NaN or huge position, velocity or
    /// acceleration (and reset its state, so the episode no longer follows from its actions).
    pub fn diverged(&self) -> bool {
        self.bad_state_warnings() != self.bad_states
    }

    /// Linear and angular velocity of a site (world frame), as gymnasium-robotics computes
    /// them: the site Jacobian times `qvel`.
    pub fn site_velocity(&self, site: usize) -> ([f64; 3], [f64; 3]) {
        let (jacp, jacr) = self.data.jac_site(true, true, site);
        let qvel = self.data.qvel();
        let nv = qvel.len();
        let mul = |j: &[f64]| -> [f64; 3] {
            std::array::from_fn(|r| (0..nv).map(|c| j[r * nv + c] * qvel[c]).sum())
        };
        (mul(&jacp), mul(&jacr))
    }

    /// `[1, state before the last substep]` after a step, `[0, state]` after a reset.
    pub fn state(&self) -> Vec<f64> {
        match &self.before_last_substep {
            Some(before) => std::iter::once(1.0).chain(before.iter().copied()).collect(),
            None => std::iter::once(0.0)
                .chain(self.data.state(STATE).iter().copied())
                .collect(),
        }
    }

    /// Restores [`Sim::state`]; true when it redid a last substep, so the caller redoes what
    /// its step does after the physics.
    pub fn set_state(&mut self, state: &[f64]) -> Result<bool, EnvError> {
        super::check_state(state, 1 + self.model().state_size(STATE))?;
        let (stepped, physics) = (state[0] == 1.0, &state[1..]);
        self.data
            .set_state(physics, STATE)
            .map_err(EnvError::Restore)?;
        self.data.forward();
        self.mark_episode_start();
        if stepped {
            self.before_last_substep = Some(physics.to_vec());
            self.data.step();
        }
        Ok(stepped)
    }

    /// Controls from a normalised action: `[-1, 1]` spans each actuator's control range.
    pub fn set_ctrl_from_normalised(&mut self, action: &[f32]) {
        let ranges: Vec<[f64; 2]> = self.model().actuator_ctrlrange().to_vec();
        for ((c, a), [lo, hi]) in self.data.ctrl_mut().iter_mut().zip(action).zip(ranges) {
            let a = (*a as f64).clamp(-1.0, 1.0);
            *c = (0.5 * (hi + lo) + a * 0.5 * (hi - lo)).clamp(lo, hi);
        }
    }
}

/// Physics steps per environment step, for the MuJoCo environments.
pub fn substeps(config: &EnvConfig) -> Option<usize> {
    match config {
        EnvConfig::Nav(_) | EnvConfig::Maze(_) | EnvConfig::Pendulum(_) => None,
        EnvConfig::Ant(_) | EnvConfig::HalfCheetah(_) => Some(locomotion::SUBSTEPS),
        EnvConfig::HandReach(_) => Some(hand::SUBSTEPS),
        _ => Some(fetch::SUBSTEPS),
    }
}

static TIMING: AtomicBool = AtomicBool::new(false);
static PHYSICS_NANOS: AtomicU64 = AtomicU64::new(0);
static PHYSICS_STEPS: AtomicU64 = AtomicU64::new(0);

/// Times every `mj_step` of every environment in the process while it lives (benchmarks:
/// the raw physics rate on exactly the states an actor visits).
pub struct PhysicsTimer(());

impl PhysicsTimer {
    pub fn start() -> Self {
        PHYSICS_NANOS.store(0, Ordering::Relaxed);
        PHYSICS_STEPS.store(0, Ordering::Relaxed);
        TIMING.store(true, Ordering::Relaxed);
        Self(())
    }

    /// `mj_step` calls per second of time spent inside `mj_step`.
    pub fn steps_per_s(&self) -> f64 {
        PHYSICS_STEPS.load(Ordering::Relaxed) as f64
            / (PHYSICS_NANOS.load(Ordering::Relaxed) as f64 * 1e-9)
    }
}

impl Drop for PhysicsTimer {
    fn drop(&mut self) {
        TIMING.store(false, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests;
