//! The `Checkpointable` seam: every stateful part of the learner (networks, optimiser
//! moments, replay, RNG streams, schedules, the in-process actor) writes itself into a
//! [`Snapshot`] and reads itself back, so a resumed run continues bit for bit.
//!
//! ```text
//! let mut snap = Snapshot::default();
//! learner.save(&mut snap);            // tensors under names, small state as JSON
//! snap.write(dir)?;                   // a CheckpointDir: its tensors file and JSON state
//! learner.restore(&Snapshot::read(dir)?)?;
//! ```

use candle_core::{Device, Tensor};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::collections::HashMap;
use std::path::PathBuf;
use strata_core::run_dir::CheckpointDir;

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("checkpoint {}: {source}", path.display())]
    Tensors {
        path: PathBuf,
        source: candle_core::Error,
    },
    #[error("checkpoint {}: {source}", path.display())]
    State {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("checkpoint {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint {}", .0)]
    File(#[from] strata_core::run_dir::CheckpointFileError),
    /// A tensor holding NaN or infinity: the run diverged before it was saved.
    #[error("checkpoint {}: tensor `{name}` holds non-finite values", path.display())]
    NonFinite { path: PathBuf, name: String },
    #[error("checkpoint is missing `{0}`")]
    Missing(String),
    #[error("checkpoint entry `{name}`: {source}")]
    Entry {
        name: String,
        source: serde_json::Error,
    },
    /// An entry that does not fit what restores it (a shape, a capacity, an environment).
    #[error("checkpoint entry `{name}`: {message}")]
    Mismatch { name: String, message: String },
    /// An entry its part refused (the in-process actor's environments, say).
    #[error("checkpoint entry `{name}`: {source}")]
    Restore {
        name: String,
        source: Box<dyn std::error::Error + Send + Sync>,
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
        let v = serde_json::to_value(value).map_err(|source| SnapshotError::Entry {
            name: name.into(),
            source,
        })?;
        self.state.insert(name.into(), v);
        Ok(())
    }

    pub fn get<T: DeserializeOwned>(&self, name: &str) -> Result<T, SnapshotError> {
        let v = self
            .state
            .get(name)
            .ok_or_else(|| SnapshotError::Missing(name.into()))?;
        serde_json::from_value(v.clone()).map_err(|source| SnapshotError::Entry {
            name: name.into(),
            source,
        })
    }

    /// Write into `dir` (which must exist).
    pub fn write(&self, dir: &CheckpointDir) -> Result<(), SnapshotError> {
        let path = dir.tensors();
        candle_core::safetensors::save(&self.tensors, &path)
            .map_err(|source| SnapshotError::Tensors { path, source })?;
        let path = dir.state();
        let state = serde_json::to_string(&self.state).map_err(|source| SnapshotError::State {
            path: path.clone(),
            source,
        })?;
        std::fs::write(&path, state).map_err(|source| SnapshotError::Io { path, source })?;
        Ok(dir.write_checksums()?)
    }

    /// Read `dir` back: each file checked against the checksums written with it, every
    /// float tensor finite.
    pub fn read(dir: &CheckpointDir) -> Result<Self, SnapshotError> {
        let path = dir.tensors();
        let bytes = dir.read_checked(&path)?;
        let tensors =
            candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|source| {
                SnapshotError::Tensors {
                    path: path.clone(),
                    source,
                }
            })?;
        for (name, t) in &tensors {
            if t.dtype().is_float() && !all_finite(t)? {
                return Err(SnapshotError::NonFinite {
                    path,
                    name: name.clone(),
                });
            }
        }
        let path = dir.state();
        let text = dir.read_checked(&path)?;
        let state = serde_json::from_slice(&text)
            .map_err(|source| SnapshotError::State { path, source })?;
        Ok(Self { tensors, state })
    }
}

fn all_finite(t: &Tensor) -> Result<bool, SnapshotError> {
    let flat = t.flatten_all()?;
    Ok(match t.dtype() {
        candle_core::DType::F32 => flat.to_vec1::<f32>()?.iter().all(|v| v.is_finite()),
        _ => flat
            .to_dtype(candle_core::DType::F64)?
            .to_vec1::<f64>()?
            .iter()
            .all(|v| v.is_finite()),
    })
}

/// A saved tensor, after checking it has the shape `dims` the model has.
pub fn shaped_tensor<'a>(
    snap: &'a Snapshot,
    name: &str,
    dims: &[usize],
) -> Result<&'a Tensor, SnapshotError> {
    let t = snap.tensor(name)?;
    if t.dims() != dims {
        return Err(SnapshotError::Mismatch {
            name: name.into(),
            message: format!("shape {:?}, the model has {dims:?}", t.dims()),
        });
    }
    Ok(t)
}

/// Copy a saved tensor into a var after checking its shape.
pub fn restore_var(
    snap: &Snapshot,
    name: &str,
    var: &candle_core::Var,
) -> Result<(), SnapshotError> {
    var.set(shaped_tensor(snap, name, var.as_tensor().dims())?)?;
    Ok(())
}
