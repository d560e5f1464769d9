//! The skill explorer's seam: the dashboard asks for one frozen skill's rollout, and
//! whatever links the environments and the networks (the `strata` binaries) answers. The
//! coordinator itself links neither MuJoCo nor candle.

use serde::Serialize;
use std::path::Path;
use strata_core::SkillPath;

/// One rollout to make.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutRequest {
    /// The frozen layer (default: the top one).
    pub layer: Option<usize>,
    /// The skill, as the user gave it (checked against the layer's prior by the explorer).
    pub z: Vec<f64>,
    /// A state to start in instead of the run's evaluation start.
    pub start: Option<Vec<f64>>,
    /// How many rendered frames to return, evenly spaced from the start to the end (MuJoCo
    /// environments only; 0: none).
    pub frames: usize,
    /// The frames' size in pixels.
    pub size: (u32, u32),
}

/// The rollout: the path of the run's coverage part, and rendered frames.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rollout {
    #[serde(flatten)]
    pub path: SkillPath,
    /// The base step each frame shows.
    pub frame_steps: Vec<usize>,
    /// PNG files.
    #[serde(skip)]
    pub frames: Vec<Vec<u8>>,
}

#[derive(Debug, thiserror::Error)]
pub enum ExploreError {
    /// The request cannot be rolled out: a bad `z` or start, a layer that does not exist or
    /// is not frozen yet.
    #[error("{0}")]
    Invalid(String),
    /// The run or its files are missing.
    #[error("{0}")]
    NotFound(String),
    /// Something failed here (rendering, a corrupt checkpoint).
    #[error("{0}")]
    Failed(String),
}

/// Rolls frozen skills out of run directories. Called on a blocking thread.
pub trait Explorer: Send + Sync {
    fn rollout(&self, run_dir: &Path, request: &RolloutRequest) -> Result<Rollout, ExploreError>;
}
