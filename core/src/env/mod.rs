//! What an environment is, as a config describes it: its kind and settings, the lengths of
//! its observation and action, and the named parts of its state, all known without building
//! it (no MuJoCo model is loaded here). The environments themselves live in `strata-actor`,
//! which checks that each one it builds matches its description.

mod maze;
mod mujoco;
mod nav;
mod pendulum;
mod select;

pub use maze::{MazeConfig, MazeLayout, Wall};
pub use mujoco::{AntConfig, FetchConfig, FetchTask, HalfCheetahConfig, HandReachConfig};
pub use nav::NavConfig;
pub use pendulum::PendulumConfig;
pub use select::{Part, PartSpec, Selector};

use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum EnvConfigError {
    /// An impossible value, named by its config key.
    #[error("`{key}`: {message}")]
    Invalid { key: String, message: String },
    #[error("maze layout {source_name}, line {line}: {message}")]
    Layout {
        source_name: String,
        line: usize,
        message: String,
    },
    #[error("reading maze layout {path}: {source}")]
    LayoutIo {
        path: String,
        source: std::io::Error,
    },
}

impl EnvConfigError {
    pub(crate) fn invalid(key: &str, message: impl Into<String>) -> Self {
        Self::Invalid {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Which environment to build, as written in a config's `[env]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EnvConfig {
    Nav(NavConfig),
    Maze(MazeConfig),
    FetchReach(FetchConfig),
    FetchPush(FetchConfig),
    FetchSlide(FetchConfig),
    FetchPickAndPlace(FetchConfig),
    HandReach(HandReachConfig),
    Ant(AntConfig),
    HalfCheetah(HalfCheetahConfig),
    Pendulum(PendulumConfig),
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig::Nav(NavConfig::default())
    }
}

/// The environment kinds, as `kind =` names them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EnvKind {
    Nav,
    Maze,
    FetchReach,
    FetchPush,
    FetchSlide,
    FetchPickAndPlace,
    HandReach,
    Ant,
    HalfCheetah,
    Pendulum,
}

impl EnvKind {
    pub const ALL: [EnvKind; 10] = [
        Self::Nav,
        Self::Maze,
        Self::FetchReach,
        Self::FetchPush,
        Self::FetchSlide,
        Self::FetchPickAndPlace,
        Self::HandReach,
        Self::Ant,
        Self::HalfCheetah,
        Self::Pendulum,
    ];

    /// The name `kind =` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Nav => "nav",
            Self::Maze => "maze",
            Self::FetchReach => "fetch_reach",
            Self::FetchPush => "fetch_push",
            Self::FetchSlide => "fetch_slide",
            Self::FetchPickAndPlace => "fetch_pick_and_place",
            Self::HandReach => "hand_reach",
            Self::Ant => "ant",
            Self::HalfCheetah => "half_cheetah",
            Self::Pendulum => "pendulum",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Stepped by MuJoCo (its model files must be present to build it).
    pub fn is_mujoco(self) -> bool {
        !matches!(self, Self::Nav | Self::Maze | Self::Pendulum)
    }

    /// The environment with every setting at its default.
    pub fn default_config(self) -> EnvConfig {
        match self {
            Self::Nav => EnvConfig::Nav(NavConfig::default()),
            Self::Maze => EnvConfig::Maze(MazeConfig::default()),
            Self::FetchReach => EnvConfig::FetchReach(FetchConfig::default()),
            Self::FetchPush => EnvConfig::FetchPush(FetchConfig::default()),
            Self::FetchSlide => EnvConfig::FetchSlide(FetchConfig::default()),
            Self::FetchPickAndPlace => EnvConfig::FetchPickAndPlace(FetchConfig::default()),
            Self::HandReach => EnvConfig::HandReach(HandReachConfig::default()),
            Self::Ant => EnvConfig::Ant(AntConfig::default()),
            Self::HalfCheetah => EnvConfig::HalfCheetah(HalfCheetahConfig::default()),
            Self::Pendulum => EnvConfig::Pendulum(PendulumConfig::default()),
        }
    }
}

impl std::fmt::Display for EnvKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl EnvConfig {
    pub fn kind(&self) -> EnvKind {
        match self {
            EnvConfig::Nav(_) => EnvKind::Nav,
            EnvConfig::Maze(_) => EnvKind::Maze,
            EnvConfig::FetchReach(_) => EnvKind::FetchReach,
            EnvConfig::FetchPush(_) => EnvKind::FetchPush,
            EnvConfig::FetchSlide(_) => EnvKind::FetchSlide,
            EnvConfig::FetchPickAndPlace(_) => EnvKind::FetchPickAndPlace,
            EnvConfig::HandReach(_) => EnvKind::HandReach,
            EnvConfig::Ant(_) => EnvKind::Ant,
            EnvConfig::HalfCheetah(_) => EnvKind::HalfCheetah,
            EnvConfig::Pendulum(_) => EnvKind::Pendulum,
        }
    }

    /// Read the files the settings name (a maze's layout file) into the settings, so that
    /// they travel with the config and nothing downstream opens a path it was given.
    pub fn inline_files(&mut self) -> Result<(), EnvConfigError> {
        match self {
            EnvConfig::Maze(c) => c.inline_layout_file(),
            _ => Ok(()),
        }
    }

    /// Check the values before anything is built; the error names the offending key.
    pub fn validate(&self) -> Result<(), EnvConfigError> {
        match self {
            EnvConfig::Nav(c) => c.validate(),
            EnvConfig::Maze(c) => c.validate().and_then(|_| c.load_layout().map(|_| ())),
            EnvConfig::Ant(c) => c.validate(),
            EnvConfig::HalfCheetah(c) => c.validate(),
            EnvConfig::Pendulum(c) => c.validate(),
            EnvConfig::FetchReach(_)
            | EnvConfig::FetchPush(_)
            | EnvConfig::FetchSlide(_)
            | EnvConfig::FetchPickAndPlace(_)
            | EnvConfig::HandReach(_) => Ok(()),
        }
    }

    /// The Fetch task, for the four Fetch kinds.
    pub fn fetch_task(&self) -> Option<FetchTask> {
        match self {
            EnvConfig::FetchReach(_) => Some(FetchTask::Reach),
            EnvConfig::FetchPush(_) => Some(FetchTask::Push),
            EnvConfig::FetchSlide(_) => Some(FetchTask::Slide),
            EnvConfig::FetchPickAndPlace(_) => Some(FetchTask::PickAndPlace),
            _ => None,
        }
    }

    /// The observation's length.
    pub fn obs_dim(&self) -> usize {
        match self {
            EnvConfig::Nav(c) => c.dim,
            EnvConfig::Maze(_) => 2,
            EnvConfig::FetchReach(_)
            | EnvConfig::FetchPush(_)
            | EnvConfig::FetchSlide(_)
            | EnvConfig::FetchPickAndPlace(_) => self.fetch_task().map_or(0, FetchTask::obs_dim),
            EnvConfig::HandReach(_) => mujoco::HAND_REACH_OBS_DIM,
            EnvConfig::Ant(c) => mujoco::ant_obs_dim(c.contact_forces),
            EnvConfig::HalfCheetah(_) => mujoco::HALF_CHEETAH_OBS_DIM,
            EnvConfig::Pendulum(_) => 3,
        }
    }

    /// The action's length (actions are normalised to `[-1, 1]`).
    pub fn action_dim(&self) -> usize {
        match self {
            EnvConfig::Nav(c) => c.dim,
            EnvConfig::Maze(_) => 2,
            EnvConfig::FetchReach(_)
            | EnvConfig::FetchPush(_)
            | EnvConfig::FetchSlide(_)
            | EnvConfig::FetchPickAndPlace(_) => mujoco::FETCH_ACTION_DIM,
            EnvConfig::HandReach(_) => mujoco::HAND_REACH_ACTION_DIM,
            EnvConfig::Ant(_) => mujoco::ANT_ACTION_DIM,
            EnvConfig::HalfCheetah(_) => mujoco::HALF_CHEETAH_ACTION_DIM,
            EnvConfig::Pendulum(_) => 1,
        }
    }

    /// The named parts of the environment's features, in order. The first is what coverage
    /// counts cells of unless `eval.part` says otherwise.
    pub fn parts(&self) -> Vec<Part> {
        let part = |name, dim| Part { name, dim };
        match self {
            EnvConfig::Nav(c) => vec![part("position", c.dim)],
            EnvConfig::Maze(_) => vec![part("position", 2)],
            EnvConfig::FetchReach(_) => vec![part("achieved_goal", 3), part("gripper_pos", 3)],
            EnvConfig::FetchPush(_)
            | EnvConfig::FetchSlide(_)
            | EnvConfig::FetchPickAndPlace(_) => {
                vec![
                    part("achieved_goal", 3),
                    part("gripper_pos", 3),
                    part("object_pos", 3),
                ]
            }
            EnvConfig::HandReach(_) => vec![part("fingertips", 15)],
            // The torso's x-y (its free joint), and its body frame's as MuJoCo last computed
            // it (a substep behind: what gymnasium's Ant-v5 measures its velocity with).
            EnvConfig::Ant(_) => vec![part("xy", 2), part("body_xy", 2)],
            EnvConfig::HalfCheetah(_) => vec![part("x", 1)],
            // The angle in [-pi, pi) and the angular velocity.
            EnvConfig::Pendulum(_) => vec![part("state", 2)],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_round_trips_by_name_and_describes_itself() {
        for kind in EnvKind::ALL {
            assert_eq!(EnvKind::parse(kind.as_str()), Some(kind));
            let config = kind.default_config();
            assert_eq!(config.kind(), kind);
            assert!(config.obs_dim() > 0 && config.action_dim() > 0, "{kind}");
            assert!(!config.parts().is_empty(), "{kind}");
            config.validate().unwrap();
        }
        assert_eq!(EnvKind::parse("fetch_pull"), None);
    }
}
