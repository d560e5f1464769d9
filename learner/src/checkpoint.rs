//! Checkpoint directories: `checkpoints/epoch-NNNNNN/` written to a temporary name and
//! renamed into place, then `checkpoints/latest` is replaced the same way. A crash at
//! any point leaves the previous checkpoint intact and `latest` pointing at a whole one.

use crate::snapshot::{Snapshot, SnapshotError};
use std::path::{Path, PathBuf};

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

fn name(epoch: usize) -> String {
    format!("epoch-{epoch:06}")
}

pub fn save(
    dir: &Path,
    epoch: usize,
    snap: &Snapshot,
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let tmp = dir.join(format!(".tmp-{}", name(epoch)));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir(&tmp).map_err(io(&tmp))?;
    snap.write(&tmp)?;
    let final_dir = dir.join(name(epoch));
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).map_err(io(&final_dir))?;
    }
    std::fs::rename(&tmp, &final_dir).map_err(io(&final_dir))?;
    let latest_tmp = dir.join(".latest.tmp");
    std::fs::write(&latest_tmp, name(epoch)).map_err(io(&latest_tmp))?;
    std::fs::rename(&latest_tmp, dir.join("latest")).map_err(io(dir))?;
    prune(dir, keep)?;
    Ok(final_dir)
}

fn epochs(dir: &Path) -> Result<Vec<usize>, CheckpointError> {
    let mut found: Vec<usize> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_prefix("epoch-"))
                .and_then(|n| n.parse().ok())
        })
        .collect();
    found.sort_unstable();
    Ok(found)
}

/// Drop old checkpoints, and half-written ones a killed process left behind.
fn prune(dir: &Path, keep: usize) -> Result<(), CheckpointError> {
    for entry in std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
    {
        if entry
            .file_name()
            .to_str()
            .is_some_and(|n| n.starts_with(".tmp-"))
        {
            let p = entry.path();
            std::fs::remove_dir_all(&p).map_err(io(&p))?;
        }
    }
    let all = epochs(dir)?;
    for &e in all.iter().take(all.len().saturating_sub(keep)) {
        let p = dir.join(name(e));
        std::fs::remove_dir_all(&p).map_err(io(&p))?;
    }
    Ok(())
}

/// The checkpoint `latest` names, with its epoch.
pub fn load_latest(dir: &Path) -> Result<(usize, Snapshot), CheckpointError> {
    let latest = dir.join("latest");
    if !latest.exists() {
        return Err(CheckpointError::None(dir.to_path_buf()));
    }
    let text = std::fs::read_to_string(&latest).map_err(io(&latest))?;
    let epoch: usize = text
        .trim()
        .strip_prefix("epoch-")
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| CheckpointError::BadLatest(dir.to_path_buf()))?;
    let snap = Snapshot::read(&dir.join(name(epoch)))?;
    Ok((epoch, snap))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    #[test]
    fn keeps_the_newest_and_rejects_corruption_by_name() {
        let dir = tempfile::tempdir().unwrap();
        for epoch in [10, 20, 30, 40] {
            let mut snap = Snapshot::default();
            snap.put_tensor("w", &Tensor::new(&[epoch as f32], &Device::Cpu).unwrap())
                .unwrap();
            snap.put("epoch", &epoch).unwrap();
            save(dir.path(), epoch, &snap, 2).unwrap();
        }
        assert_eq!(epochs(dir.path()).unwrap(), vec![30, 40]);
        std::fs::create_dir(dir.path().join(".tmp-epoch-000050")).unwrap();
        save(dir.path(), 45, &Snapshot::default(), 2).unwrap();
        assert!(
            !dir.path().join(".tmp-epoch-000050").exists(),
            "half-written checkpoints are removed"
        );
        assert_eq!(epochs(dir.path()).unwrap(), vec![40, 45]);
        std::fs::remove_dir_all(dir.path().join("epoch-000045")).unwrap();
        std::fs::write(dir.path().join("latest"), "epoch-000040").unwrap();
        let (epoch, snap) = load_latest(dir.path()).unwrap();
        assert_eq!(epoch, 40);
        assert_eq!(
            snap.tensor("w").unwrap().to_vec1::<f32>().unwrap(),
            vec![40.0]
        );
        std::fs::write(
            dir.path().join("epoch-000040/tensors.safetensors"),
            b"garbage",
        )
        .unwrap();
        let e = load_latest(dir.path()).err().unwrap().to_string();
        assert!(
            e.contains("epoch-000040") && e.contains("tensors.safetensors"),
            "{e}"
        );
        let empty = tempfile::tempdir().unwrap();
        assert!(matches!(
            load_latest(empty.path()),
            Err(CheckpointError::None(_))
        ));
    }
}
