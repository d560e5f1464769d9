//! The `Checkpointable` seam: every stateful part of the learner (networks, optimiser
//! moments, replay, RNG streams, schedules, the in-process actor) writes itself into a
//! [`Snapshot`] and reads itself back, so a resumed run continues bit for bit.
//!
//! ```text
//! let mut snap = Snapshot::default();
//! learner.save(&mut snap);            // tensors under names, small state as JSON
//! snap.write(dir)?;                   // tensors.safetensors + state.json
//! learner.restore(&Snapshot::read(dir)?)?;
//! ```

use candle_core::{Device, Tensor};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::collections::HashMap;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("checkpoint {path}: {message}")]
    Corrupt { path: String, message: String },
    #[error("checkpoint is missing `{0}`")]
    Missing(String),
    #[error("checkpoint entry `{name}`: {message}")]
    Mismatch { name: String, message: String },
    #[error("writing checkpoint {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

pub trait Checkpointable {
    fn save(&self, snap: &mut Snapshot) -> Result<(), SnapshotError>;
    fn restore(&mut self, snap: &Snapshot) -> Result<(), SnapshotError>;
}

#[derive(Default)]
pub struct Snapshot {
    pub tensors: HashMap<String, Tensor>,
    pub state: serde_json::Map<String, serde_json::Value>,
}

const TENSORS: &str = "tensors.safetensors";
const STATE: &str = "state.json";

impl Snapshot {
    pub fn put_tensor(&mut self, name: impl Into<String>, t: &Tensor) -> Result<(), SnapshotError> {
        self.tensors.insert(name.into(), t.copy()?);
        Ok(())
    }

    pub fn tensor(&self, name: &str) -> Result<&Tensor, SnapshotError> {
        self.tensors
            .get(name)
            .ok_or_else(|| SnapshotError::Missing(name.into()))
    }

    pub fn put<T: Serialize>(&mut self, name: &str, value: &T) -> Result<(), SnapshotError> {
        let v = serde_json::to_value(value).map_err(|e| SnapshotError::Mismatch {
            name: name.into(),
            message: e.to_string(),
        })?;
        self.state.insert(name.into(), v);
        Ok(())
    }

    pub fn get<T: DeserializeOwned>(&self, name: &str) -> Result<T, SnapshotError> {
        let v = self
            .state
            .get(name)
            .ok_or_else(|| SnapshotError::Missing(name.into()))?;
        serde_json::from_value(v.clone()).map_err(|e| SnapshotError::Mismatch {
            name: name.into(),
            message: e.to_string(),
        })
    }

    /// Write into `dir` (which must exist).
    pub fn write(&self, dir: &Path) -> Result<(), SnapshotError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| SnapshotError::Io { path, source }
        };
        let tensors_path = dir.join(TENSORS);
        candle_core::safetensors::save(&self.tensors, &tensors_path)?;
        let state = serde_json::to_string(&self.state).map_err(|e| SnapshotError::Mismatch {
            name: STATE.into(),
            message: e.to_string(),
        })?;
        std::fs::write(dir.join(STATE), state).map_err(io(&dir.join(STATE)))?;
        Ok(())
    }

    pub fn read(dir: &Path) -> Result<Self, SnapshotError> {
        let corrupt = |path: &Path, message: String| SnapshotError::Corrupt {
            path: path.display().to_string(),
            message,
        };
        let tensors_path = dir.join(TENSORS);
        let tensors = candle_core::safetensors::load(&tensors_path, &Device::Cpu)
            .map_err(|e| corrupt(&tensors_path, e.to_string()))?;
        let state_path = dir.join(STATE);
        let text = std::fs::read_to_string(&state_path)
            .map_err(|e| corrupt(&state_path, e.to_string()))?;
        let state = serde_json::from_str(&text).map_err(|e| corrupt(&state_path, e.to_string()))?;
        Ok(Self { tensors, state })
    }
}

/// Copy a saved tensor into a var after checking its shape.
pub fn restore_var(
    snap: &Snapshot,
    name: &str,
    var: &candle_core::Var,
) -> Result<(), SnapshotError> {
    let t = snap.tensor(name)?;
    if t.dims() != var.as_tensor().dims() {
        return Err(SnapshotError::Mismatch {
            name: name.into(),
            message: format!(
                "shape {:?}, the model has {:?}",
                t.dims(),
                var.as_tensor().dims()
            ),
        });
    }
    var.set(t)?;
    Ok(())
}
