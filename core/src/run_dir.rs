//! The run directory's layout: the one place its file names are spelled.
//!
//! ```text
//! RUN/
//!   config.toml        the fully resolved config (a resume reads it back)
//!   summary.json       the final numbers (with `layers: [...]`)
//!   provenance.json    what made it: version, commit, MuJoCo, command line, host, time
//!   frozen/            manifest.json and layer-K.safetensors per finished layer
//!   metrics.csv        one row per epoch                       \
//!   tensorboard/       the same scalars as TensorBoard events   |  a layer's own files: in
//!   checkpoints/       epoch-NNNNNN/{tensors.safetensors,       |  RUN itself for a one-layer
//!                        state.json} and `latest`               |  run, in RUN/layer-K/ (with
//!   figures/           skills.png discriminator.png ...         |  its one-layer config.toml
//!                                                              /   and summary.json) otherwise
//! ```

use crate::checksum::fnv1a;
use crate::frozen::{FrozenDir, FrozenEntry, FrozenError, MAX_BLOB_BYTES, io};
use std::path::{Path, PathBuf};

/// A run's directory (`strata train --out`, or a coordinated run's).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The run's fully resolved config.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// The run's final numbers.
    pub fn summary(&self) -> PathBuf {
        self.root.join("summary.json")
    }

    /// What made the run: strata's version and commit, MuJoCo's, the command line, host
    /// and start time.
    pub fn provenance(&self) -> PathBuf {
        self.root.join("provenance.json")
    }

    /// The run's finished layers.
    pub fn frozen(&self) -> FrozenDir {
        FrozenDir::new(self.root.join("frozen"))
    }

    /// Layer `k` of a run of `layers` layers: the run directory itself for a one-layer run,
    /// `layer-K/` inside it otherwise.
    pub fn layer(&self, k: usize, layers: usize) -> LayerDir {
        let root = if layers == 1 {
            self.root.clone()
        } else {
            self.root.join(format!("layer-{k}"))
        };
        LayerDir { root }
    }
}

/// One layer's metrics, checkpoints, figures and summary.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LayerDir {
    root: PathBuf,
}

/// The figures every layer draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Figure {
    /// Rollouts of a grid of skills.
    Skills,
    /// The discriminator's mean `z` over a grid of states.
    Discriminator,
    /// What the skills and a random policy visit.
    Coverage,
    /// The metrics per epoch.
    Curves,
}

impl Figure {
    pub const ALL: [Figure; 4] = [
        Figure::Skills,
        Figure::Discriminator,
        Figure::Coverage,
        Figure::Curves,
    ];

    pub fn file_name(self) -> &'static str {
        match self {
            Figure::Skills => "skills.png",
            Figure::Discriminator => "discriminator.png",
            Figure::Coverage => "coverage.png",
            Figure::Curves => "curves.png",
        }
    }
}

impl LayerDir {
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The layer's one-layer config (in a one-layer run, the run's own).
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    pub fn metrics(&self) -> PathBuf {
        self.root.join("metrics.csv")
    }

    pub fn tensorboard(&self) -> PathBuf {
        self.root.join("tensorboard")
    }

    pub fn summary(&self) -> PathBuf {
        self.root.join("summary.json")
    }

    pub fn figures(&self) -> PathBuf {
        self.root.join("figures")
    }

    pub fn figure(&self, figure: Figure) -> PathBuf {
        self.figures().join(figure.file_name())
    }

    pub fn checkpoints(&self) -> CheckpointsDir {
        CheckpointsDir {
            root: self.root.join("checkpoints"),
        }
    }
}

/// `checkpoints/`: one directory per kept checkpoint and `latest`, which names the newest
/// whole one.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckpointsDir {
    root: PathBuf,
}

const EPOCH_PREFIX: &str = "epoch-";
const STAGING_PREFIX: &str = ".tmp-";

impl CheckpointsDir {
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The file naming the newest whole checkpoint.
    pub fn latest_file(&self) -> PathBuf {
        self.root.join("latest")
    }

    /// Where `latest` is written before it is renamed into place.
    pub fn latest_staging(&self) -> PathBuf {
        self.root.join(".latest.tmp")
    }

    /// The epoch `latest` names; `None` before the first checkpoint (or when `latest` does
    /// not name a checkpoint directory).
    pub fn latest_epoch(&self) -> std::io::Result<Option<usize>> {
        match std::fs::read_to_string(self.latest_file()) {
            Ok(text) => Ok(Self::epoch_of(text.trim())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// The checkpoint of `epoch`.
    pub fn epoch(&self, epoch: usize) -> CheckpointDir {
        CheckpointDir {
            root: self.root.join(Self::name(epoch)),
        }
    }

    /// What `latest` holds for the checkpoint of `epoch`.
    pub fn name(epoch: usize) -> String {
        format!("{EPOCH_PREFIX}{epoch:06}")
    }

    /// The epoch a checkpoint directory's name stands for.
    pub fn epoch_of(name: &str) -> Option<usize> {
        name.strip_prefix(EPOCH_PREFIX)?.parse().ok()
    }

    /// Where the checkpoint of `epoch` is written before it is renamed into place.
    pub fn staging(&self, epoch: usize) -> PathBuf {
        self.root
            .join(format!("{STAGING_PREFIX}{}", Self::name(epoch)))
    }

    /// A half-written checkpoint a killed process left behind.
    pub fn is_staging(name: &str) -> bool {
        name.starts_with(STAGING_PREFIX)
    }
}

/// One checkpoint: every tensor in one file, everything else as JSON.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckpointDir {
    root: PathBuf,
}

/// Names inside a checkpoint that are read outside the learner that writes them.
pub mod checkpoint_names {
    /// Every network's tensors are saved as `weights/<tensor name>`.
    pub const WEIGHTS: &str = "weights/";
    /// The policy's tensor names start with this (`actor.fc1.weight`, ...).
    pub const POLICY: &str = "actor.";
    /// The learner's policy version, in the JSON state.
    pub const POLICY_VERSION: &str = "learner/version";
}

impl CheckpointDir {
    /// A checkpoint directory by its path (as a learner reports it).
    pub fn at(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn tensors(&self) -> PathBuf {
        self.root.join("tensors.safetensors")
    }

    pub fn state(&self) -> PathBuf {
        self.root.join("state.json")
    }

    /// FNV-1a of the tensors and the state, written last: a checkpoint with it is whole.
    pub fn checksums(&self) -> PathBuf {
        self.root.join("checksums.json")
    }

    /// Record the checksums of the tensors and state files as they are now.
    pub fn write_checksums(&self) -> Result<(), CheckpointFileError> {
        let mut sums = serde_json::Map::new();
        for path in [self.tensors(), self.state()] {
            let bytes = crate::fs::read_regular(&path, MAX_BLOB_BYTES).map_err(|source| {
                CheckpointFileError::Io {
                    path: path.clone(),
                    source,
                }
            })?;
            sums.insert(file_name(&path), format!("{:016x}", fnv1a(&bytes)).into());
        }
        let path = self.checksums();
        let text = serde_json::Value::Object(sums).to_string();
        std::fs::write(&path, text).map_err(|source| CheckpointFileError::Io { path, source })
    }

    /// The bytes of `path` (this checkpoint's tensors or state), checked against
    /// `checksums.json`. A checkpoint from before checksums were written has none to check.
    pub fn read_checked(&self, path: &Path) -> Result<Vec<u8>, CheckpointFileError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| CheckpointFileError::Io { path, source }
        };
        let bytes = crate::fs::read_regular(path, MAX_BLOB_BYTES).map_err(io(path))?;
        let sums_path = self.checksums();
        let sums = match crate::fs::read_regular_text(&sums_path, 1 << 16) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(bytes),
            Err(e) => return Err(io(&sums_path)(e)),
        };
        let listed = serde_json::from_str::<serde_json::Value>(&sums)
            .ok()
            .and_then(|v| v[file_name(path)].as_str().map(str::to_string))
            .and_then(|hex| u64::from_str_radix(&hex, 16).ok())
            .ok_or_else(|| CheckpointFileError::Unlisted {
                path: sums_path.clone(),
                file: file_name(path),
            })?;
        let found = fnv1a(&bytes);
        if found != listed {
            return Err(CheckpointFileError::Checksum {
                path: path.to_path_buf(),
                listed,
                found,
            });
        }
        Ok(bytes)
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// A checkpoint file that cannot be trusted.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointFileError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: checksum {found:016x}, but the checkpoint listed {listed:016x} when it was written (the file changed or is damaged)", path.display())]
    Checksum {
        path: PathBuf,
        listed: u64,
        found: u64,
    },
    #[error("{}: lists no checksum of {file}", path.display())]
    Unlisted { path: PathBuf, file: String },
}

/// Start the run in `target` (`target_layers` layers) from the first `checksums.len()` frozen
/// layers of the run in `source` (`source_layers` layers): each blob is checked against its
/// checksum and listed in `target`'s `frozen/`, and each layer's summary, metrics, config and
/// figures are copied into its layer directory, so the new run's summary lists them too.
pub fn copy_frozen(
    source: &RunDir,
    source_layers: usize,
    target: &RunDir,
    target_layers: usize,
    checksums: &[u64],
) -> Result<Vec<FrozenEntry>, FrozenError> {
    let from = source.frozen();
    let entries = from.entries()?;
    let to = target.frozen();
    let mut copied = Vec::new();
    for (i, &checksum) in checksums.iter().enumerate() {
        let k = i + 1;
        let added = to.add(k, &from.blob(from.entry(&entries, k)?)?, checksum)?;
        let (from_dir, to_dir) = (
            source.layer(k, source_layers),
            target.layer(k, target_layers),
        );
        let mut files = vec![
            (from_dir.summary(), to_dir.summary()),
            (from_dir.metrics(), to_dir.metrics()),
        ];
        // A one-layer source keeps its layer in the run directory, whose config is the run's.
        if source_layers > 1 {
            files.push((from_dir.config(), to_dir.config()));
        }
        files.extend(Figure::ALL.map(|f| (from_dir.figure(f), to_dir.figure(f))));
        for (from_file, to_file) in files {
            if !from_file.exists() {
                continue;
            }
            if let Some(parent) = to_file.parent() {
                std::fs::create_dir_all(parent).map_err(io(parent))?;
            }
            std::fs::copy(&from_file, &to_file).map_err(io(&from_file))?;
        }
        if !to_dir.summary().exists() {
            return Err(FrozenError::Stack(format!(
                "{} has no summary.json for layer {k}",
                from_dir.root().display()
            )));
        }
        copied.push(added);
    }
    Ok(copied)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_layer_lives_in_the_run_directory_and_several_in_layer_folders() {
        let run = RunDir::new("/r");
        assert_eq!(run.layer(1, 1).root(), Path::new("/r"));
        assert_eq!(
            run.layer(2, 3).summary(),
            Path::new("/r/layer-2/summary.json")
        );
        let checkpoints = run.layer(1, 1).checkpoints();
        assert_eq!(
            checkpoints.epoch(42).tensors(),
            Path::new("/r/checkpoints/epoch-000042/tensors.safetensors")
        );
        assert_eq!(
            CheckpointsDir::epoch_of(&CheckpointsDir::name(42)),
            Some(42)
        );
        assert!(CheckpointsDir::is_staging(
            checkpoints
                .staging(3)
                .file_name()
                .unwrap()
                .to_str()
                .unwrap()
        ));
    }
}
