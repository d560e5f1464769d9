//! Checkpoint directories: `checkpoints/epoch-NNNNNN/` written to a temporary name and
//! renamed into place, then `checkpoints/latest` is replaced the same way. A crash at
//! any point leaves the previous checkpoint intact and `latest` pointing at a whole one.

use crate::snapshot::{Snapshot, SnapshotError};
use std::path::{Path, PathBuf};
use strata_core::run_dir::{CheckpointDir, CheckpointsDir};

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("no checkpoint in {0} (the run stopped before its first checkpoint)")]
    None(PathBuf),
    #[error("checkpoint {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("`latest` in {0} does not name a checkpoint directory")]
    BadLatest(PathBuf),
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Write `snap` as the checkpoint of `epoch`, make it `latest`, and keep the newest `keep`.
pub fn save(
    dir: &CheckpointsDir,
    epoch: usize,
    snap: &Snapshot,
    keep: usize,
) -> Result<CheckpointDir, CheckpointError> {
    let root = dir.root();
    std::fs::create_dir_all(root).map_err(io(root))?;
    let tmp = dir.staging(epoch);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir(&tmp).map_err(io(&tmp))?;
    snap.write(&CheckpointDir::at(&tmp))?;
    let done = dir.epoch(epoch);
    if done.root().exists() {
        std::fs::remove_dir_all(done.root()).map_err(io(done.root()))?;
    }
    std::fs::rename(&tmp, done.root()).map_err(io(done.root()))?;
    let latest_tmp = dir.latest_staging();
    std::fs::write(&latest_tmp, CheckpointsDir::name(epoch)).map_err(io(&latest_tmp))?;
    std::fs::rename(&latest_tmp, dir.latest_file()).map_err(io(root))?;
    prune(dir, keep)?;
    Ok(done)
}

fn epochs(dir: &CheckpointsDir) -> Result<Vec<usize>, CheckpointError> {
    let root = dir.root();
    let mut found: Vec<usize> = std::fs::read_dir(root)
        .map_err(io(root))?
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(CheckpointsDir::epoch_of))
        .collect();
    found.sort_unstable();
    Ok(found)
}

/// Drop old checkpoints, and half-written ones a killed process left behind.
fn prune(dir: &CheckpointsDir, keep: usize) -> Result<(), CheckpointError> {
    let root = dir.root();
    for entry in std::fs::read_dir(root)
        .map_err(io(root))?
        .filter_map(|e| e.ok())
    {
        if entry
            .file_name()
            .to_str()
            .is_some_and(CheckpointsDir::is_staging)
        {
            let p = entry.path();
            std::fs::remove_dir_all(&p).map_err(io(&p))?;
        }
    }
    let all = epochs(dir)?;
    for &e in all.iter().take(all.len().saturating_sub(keep)) {
        let old = dir.epoch(e);
        std::fs::remove_dir_all(old.root()).map_err(io(old.root()))?;
    }
    Ok(())
}

/// The checkpoint `latest` names, with its epoch. When it does not read back whole (a
/// checksum, a non-finite tensor, a missing file) the newest older one that does is used,
/// and a warning says so; so is the newest checkpoint directory when `latest` is gone.
pub fn load_latest(dir: &CheckpointsDir) -> Result<(usize, Snapshot), CheckpointError> {
    let latest = dir.latest_file();
    let kept = if dir.root().exists() {
        epochs(dir)?
    } else {
        Vec::new()
    };
    let named = if latest.exists() {
        Some(
            dir.latest_epoch()
                .map_err(io(&latest))?
                .ok_or_else(|| CheckpointError::BadLatest(dir.root().to_path_buf()))?,
        )
    } else {
        None
    };
    let Some(newest) = named.or(kept.last().copied()) else {
        return Err(CheckpointError::None(dir.root().to_path_buf()));
    };
    if named.is_none() {
        tracing::warn!(
            epoch = newest,
            "`latest` is missing; using the newest checkpoint directory"
        );
    }
    let mut first_error = None;
    let candidates =
        std::iter::once(newest).chain(kept.iter().rev().copied().filter(|&e| e < newest));
    for epoch in candidates {
        match Snapshot::read(&dir.epoch(epoch)) {
            Ok(snap) => {
                if let Some(e) = &first_error {
                    tracing::warn!(
                        epoch,
                        newest,
                        error = %e,
                        "the newest checkpoint is damaged; resuming from an older one"
                    );
                }
                return Ok((epoch, snap));
            }
            Err(e) => {
                tracing::warn!(epoch, error = %e, "checkpoint does not read back");
                first_error.get_or_insert(e);
            }
        }
    }
    Err(first_error
        .map(CheckpointError::from)
        .unwrap_or_else(|| CheckpointError::None(dir.root().to_path_buf())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};
    use strata_core::RunDir;

    #[test]
    fn keeps_the_newest_and_rejects_corruption_by_name() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::new(tmp.path()).layer(1, 1).checkpoints();
        for epoch in [10, 20, 30, 40] {
            let mut snap = Snapshot::default();
            snap.put_tensor("w", &Tensor::new(&[epoch as f32], &Device::Cpu).unwrap())
                .unwrap();
            snap.put("epoch", &epoch).unwrap();
            save(&dir, epoch, &snap, 2).unwrap();
        }
        assert_eq!(epochs(&dir).unwrap(), vec![30, 40]);
        std::fs::create_dir(dir.staging(50)).unwrap();
        save(&dir, 45, &Snapshot::default(), 2).unwrap();
        assert!(
            !dir.staging(50).exists(),
            "half-written checkpoints are removed"
        );
        assert_eq!(epochs(&dir).unwrap(), vec![40, 45]);
        std::fs::remove_dir_all(dir.epoch(45).root()).unwrap();
        std::fs::write(dir.latest_file(), "epoch-000040").unwrap();
        let (epoch, snap) = load_latest(&dir).unwrap();
        assert_eq!(epoch, 40);
        assert_eq!(
            snap.tensor("w").unwrap().to_vec1::<f32>().unwrap(),
            vec![40.0]
        );
        std::fs::write(dir.epoch(40).tensors(), b"garbage").unwrap();
        let e = load_latest(&dir).err().unwrap().to_string();
        assert!(
            e.contains("epoch-000040") && e.contains("tensors.safetensors"),
            "{e}"
        );
        let empty = tempfile::tempdir().unwrap();
        let none = RunDir::new(empty.path()).layer(1, 1).checkpoints();
        assert!(matches!(load_latest(&none), Err(CheckpointError::None(_))));
    }

    fn saved(dir: &CheckpointsDir, epoch: usize, value: f32) {
        let mut snap = Snapshot::default();
        snap.put_tensor("w", &Tensor::new(&[value, 1.0], &Device::Cpu).unwrap())
            .unwrap();
        save(dir, epoch, &snap, 5).unwrap();
    }

    #[test]
    fn a_damaged_or_non_finite_latest_falls_back_to_the_previous_good_checkpoint() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::new(tmp.path()).layer(1, 1).checkpoints();
        saved(&dir, 1, 1.0);
        saved(&dir, 2, 2.0);
        // One flipped bit in the tensors (a safetensors file still, so only the checksum
        // can tell).
        let path = dir.epoch(2).tensors();
        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0x01;
        std::fs::write(&path, &bytes).unwrap();
        let e = Snapshot::read(&dir.epoch(2)).err().unwrap().to_string();
        assert!(
            e.contains("tensors.safetensors") && e.contains("checksum"),
            "{e}"
        );
        let (epoch, snap) = load_latest(&dir).unwrap();
        assert_eq!(epoch, 1);
        assert_eq!(snap.tensor("w").unwrap().to_vec1::<f32>().unwrap()[0], 1.0);

        // NaN saved whole (checksums agree): refused by name all the same.
        saved(&dir, 3, f32::NAN);
        let e = Snapshot::read(&dir.epoch(3)).err().unwrap();
        assert!(
            matches!(e, SnapshotError::NonFinite { ref name, .. } if name == "w"),
            "{e}"
        );
        assert_eq!(load_latest(&dir).unwrap().0, 1);

        // `latest` deleted: the newest directory that reads back.
        saved(&dir, 4, 4.0);
        std::fs::remove_file(dir.latest_file()).unwrap();
        assert_eq!(load_latest(&dir).unwrap().0, 4);
    }
}
