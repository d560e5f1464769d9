//! The frozen-layer file format.
//!
//! A finished layer travels as one safetensors blob (its policy's tensors plus a JSON
//! [`FrozenMeta`] under the metadata key [`META_KEY`]) and the FNV-1a checksum of the blob's
//! bytes. A run directory's `frozen/` holds one blob per layer and a manifest written last,
//! so a layer counts as frozen only once its blob is complete. [`FrozenMeta::read`] refuses a
//! blob whose checksum differs, so corrupted weights are never executed. Turning a blob into
//! a policy that acts is `strata-actor`'s (`FrozenLayer`).

use crate::checksum::fnv1a;
use crate::config::{Config, LogStd};
use crate::skill::SkillPrior;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const META_KEY: &str = "strata.frozen";

#[derive(Debug, thiserror::Error)]
pub enum FrozenError {
    #[error(
        "frozen layer {layer}: checksum {found:016x} differs from the registered \
         {expected:016x}; the blob is refused"
    )]
    Checksum {
        layer: usize,
        expected: u64,
        found: u64,
    },
    #[error("frozen layer {layer}: {message}")]
    Invalid { layer: usize, message: String },
    #[error("frozen layers: {0}")]
    Stack(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Manifest { path: PathBuf, message: String },
}

/// What the layers above need to know to execute a frozen layer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrozenMeta {
    /// 1-based position in the hierarchy.
    pub layer: usize,
    pub obs_dim: usize,
    /// Its skill dimension: the action dimension of the layer above.
    pub skill_dim: usize,
    /// Its action dimension: the base environment's, or the skill dimension of the layer below.
    pub action_dim: usize,
    pub skill_length: usize,
    /// Steps of the layer below per decision of this layer, where not that layer's skill
    /// length (`[[layers]] hold`). Absent (layers frozen before it existed): none.
    #[serde(default)]
    pub hold: Option<usize>,
    pub state_norm: bool,
    /// Its skills lie on the unit sphere (METRA): it follows the direction of the action the
    /// layer above gives it. Absent (layers frozen before it existed): false.
    #[serde(default)]
    pub unit_skills: bool,
    pub hidden: Vec<usize>,
    /// Its policy's log-std range and bound (keys `log_std_min`, `log_std_max`,
    /// `log_std_bound`).
    #[serde(flatten)]
    pub log_std: LogStd,
    /// The policy version the layer was frozen at.
    pub policy_version: u64,
}

impl FrozenMeta {
    /// Whether this frozen layer is the one `config` describes at its position: the same skill
    /// dimension, skill length and state normalisation.
    pub fn check_against(&self, config: &Config) -> Result<(), FrozenError> {
        let c = config.layer(self.layer);
        let wanted = (
            c.skills.prior().input_dim(),
            c.skills.length,
            c.skills.state_norm,
        );
        if (self.skill_dim, self.skill_length, self.state_norm) != wanted {
            return Err(FrozenError::Stack(format!(
                "frozen layer {} has skill_dim {}, skill_length {}, state_norm {}; the config's \
                 layer {} has {}, {}, {}",
                self.layer,
                self.skill_dim,
                self.skill_length,
                self.state_norm,
                self.layer,
                wanted.0,
                wanted.1,
                wanted.2
            )));
        }
        if self.hold != config.hold(self.layer) {
            let show = |h: Option<usize>| h.map_or("unset".to_string(), |h| h.to_string());
            return Err(FrozenError::Stack(format!(
                "frozen layer {} was trained with hold {}; the config's layer {} has hold {}",
                self.layer,
                show(self.hold),
                self.layer,
                show(config.hold(self.layer))
            )));
        }
        let unit = matches!(c.skills.prior(), SkillPrior::Sphere { .. });
        if self.unit_skills != unit {
            return Err(FrozenError::Stack(format!(
                "frozen layer {} has {} skills; the config's layer {} has skills.kind = {:?}",
                self.layer,
                if self.unit_skills {
                    "unit-sphere"
                } else {
                    "box"
                },
                self.layer,
                c.skills.kind
            )));
        }
        Ok(())
    }

    /// The numbers the policy holds: an MLP `[obs + skill, hidden.., 2 action]` (mean and
    /// log-std), weights and biases.
    pub fn parameter_count(&self) -> usize {
        let sizes: Vec<usize> = std::iter::once(self.obs_dim + self.skill_dim)
            .chain(self.hidden.iter().copied())
            .chain([2 * self.action_dim])
            .collect();
        sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// The description of layer `layer` in `bytes`, after checking the bytes against the
    /// checksum they were registered with and the tensors against the description.
    pub fn read(layer: usize, bytes: &[u8], expected_checksum: u64) -> Result<Self, FrozenError> {
        check_checksum(layer, bytes, expected_checksum)?;
        let invalid = |message: String| FrozenError::Invalid { layer, message };
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| invalid(format!("not safetensors: {e}")))?;
        let meta_json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(META_KEY))
            .ok_or_else(|| invalid(format!("the blob has no `{META_KEY}` metadata")))?;
        let meta: FrozenMeta =
            serde_json::from_str(meta_json).map_err(|e| invalid(format!("metadata: {e}")))?;
        if meta.layer != layer {
            return Err(invalid(format!("the blob describes layer {}", meta.layer)));
        }
        let tensors = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| invalid(format!("not safetensors: {e}")))?;
        let held: usize = tensors
            .tensors()
            .iter()
            .map(|(_, t)| t.shape().iter().product::<usize>())
            .sum();
        if held != meta.parameter_count() {
            return Err(invalid(format!(
                "the tensors hold {held} numbers; the policy it describes has {}",
                meta.parameter_count()
            )));
        }
        Ok(meta)
    }
}

/// Refuses layer `layer`'s blob unless its bytes carry the checksum it was registered with.
pub fn check_checksum(layer: usize, bytes: &[u8], expected: u64) -> Result<(), FrozenError> {
    let found = fnv1a(bytes);
    if found == expected {
        Ok(())
    } else {
        Err(FrozenError::Checksum {
            layer,
            expected,
            found,
        })
    }
}

/// The largest weights file (a frozen blob, a checkpoint's tensors) strata reads.
pub const MAX_BLOB_BYTES: u64 = 1 << 30;
const MAX_MANIFEST_BYTES: u64 = 1 << 20;

/// One frozen layer as a run directory lists it in `frozen/manifest.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrozenEntry {
    pub layer: usize,
    /// The blob's file name inside `frozen/`.
    pub file: String,
    /// FNV-1a of the blob's bytes.
    pub checksum: u64,
    pub bytes: u64,
    /// The policy version the layer was frozen at.
    pub version: u64,
}

/// The `frozen/` directory of a run (see `RunDir::frozen`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrozenDir {
    dir: PathBuf,
}

impl FrozenDir {
    pub fn new(dir: PathBuf) -> Self {
        Self { dir }
    }

    fn manifest_path(&self) -> PathBuf {
        self.dir.join("manifest.json")
    }

    /// Where a listed layer's blob is.
    pub fn path(&self, entry: &FrozenEntry) -> PathBuf {
        self.dir.join(&entry.file)
    }

    /// The blob file name of layer `layer`: the only one a manifest may list for it, so a
    /// manifest cannot point a reader outside `frozen/`.
    fn file_name(layer: usize) -> String {
        format!("layer-{layer}.safetensors")
    }

    pub fn entries(&self) -> Result<Vec<FrozenEntry>, FrozenError> {
        let path = self.manifest_path();
        let manifest = |message: String| FrozenError::Manifest {
            path: path.clone(),
            message,
        };
        let text = match crate::fs::read_regular_text(&path, MAX_MANIFEST_BYTES) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(source) => return Err(FrozenError::Io { path, source }),
        };
        let entries: Vec<FrozenEntry> =
            serde_json::from_str(&text).map_err(|e| manifest(e.to_string()))?;
        if let Some(e) = entries.iter().find(|e| e.file != Self::file_name(e.layer)) {
            return Err(manifest(format!(
                "layer {} is listed as `{}`, not `{}`",
                e.layer,
                e.file,
                Self::file_name(e.layer)
            )));
        }
        Ok(entries)
    }

    /// Write layer `layer`'s blob and list it (replacing an earlier freeze of the same layer).
    pub fn write(
        &self,
        layer: usize,
        blob: &[u8],
        version: u64,
    ) -> Result<FrozenEntry, FrozenError> {
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        let file = Self::file_name(layer);
        let entry = FrozenEntry {
            layer,
            file: file.clone(),
            checksum: fnv1a(blob),
            bytes: blob.len() as u64,
            version,
        };
        let path = self.path(&entry);
        write_atomically(&path, blob).map_err(io(&path))?;
        let mut entries: Vec<FrozenEntry> = self
            .entries()?
            .into_iter()
            .filter(|e| e.layer != entry.layer)
            .collect();
        entries.push(entry.clone());
        entries.sort_by_key(|e| e.layer);
        let manifest = self.manifest_path();
        let text = serde_json::to_string_pretty(&entries).map_err(|e| FrozenError::Manifest {
            path: manifest.clone(),
            message: e.to_string(),
        })?;
        write_atomically(&manifest, text.as_bytes()).map_err(io(&manifest))?;
        Ok(entry)
    }

    /// List a blob frozen elsewhere (another run's layer), byte for byte, after checking it
    /// against `checksum`.
    pub fn add(
        &self,
        layer: usize,
        bytes: &[u8],
        checksum: u64,
    ) -> Result<FrozenEntry, FrozenError> {
        let meta = FrozenMeta::read(layer, bytes, checksum)?;
        self.write(layer, bytes, meta.policy_version)
    }

    /// Layer `k`'s entry among `entries` (this directory's manifest).
    pub fn entry<'a>(
        &self,
        entries: &'a [FrozenEntry],
        k: usize,
    ) -> Result<&'a FrozenEntry, FrozenError> {
        entries.iter().find(|e| e.layer == k).ok_or_else(|| {
            FrozenError::Stack(format!("{} lists no frozen layer {k}", self.dir.display()))
        })
    }

    /// The bytes of a listed layer's blob (unchecked: [`FrozenMeta::read`] checks them).
    pub fn blob(&self, entry: &FrozenEntry) -> Result<Vec<u8>, FrozenError> {
        let path = self.path(entry);
        crate::fs::read_regular(&path, MAX_BLOB_BYTES)
            .map_err(|source| FrozenError::Io { path, source })
    }

    /// The bytes of layers `1..=count`, each with the checksum its manifest lists.
    pub fn blobs(&self, count: usize) -> Result<Vec<(Vec<u8>, u64)>, FrozenError> {
        let entries = self.entries()?;
        (1..=count)
            .map(|k| {
                let entry = self.entry(&entries, k)?;
                Ok((self.blob(entry)?, entry.checksum))
            })
            .collect()
    }
}

pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> FrozenError + '_ {
    move |source| FrozenError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_dir::RunDir;

    fn meta(layer: usize) -> FrozenMeta {
        FrozenMeta {
            unit_skills: false,
            layer,
            obs_dim: 2,
            skill_dim: 1,
            action_dim: 1,
            skill_length: 5,
            hold: None,
            state_norm: true,
            hidden: vec![2],
            log_std: LogStd::default(),
            policy_version: 7,
        }
    }

    /// The metadata keeps its flat keys, and a layer frozen before `log_std_bound` existed
    /// reads as tanh-squashed.
    #[test]
    fn log_std_metadata_keys_are_flat_and_the_bound_defaults_to_tanh() {
        let json = serde_json::to_value(meta(1)).unwrap();
        assert_eq!(
            (
                &json["log_std_min"],
                &json["log_std_max"],
                &json["log_std_bound"]
            ),
            (&(-5.0).into(), &2.0.into(), &"tanh".into())
        );
        let mut old = json.clone();
        old.as_object_mut().unwrap().remove("log_std_bound");
        old["log_std_min"] = (-20.0).into();
        let back: FrozenMeta = serde_json::from_value(old).unwrap();
        assert_eq!(
            back.log_std,
            LogStd {
                min: -20.0,
                max: 2.0,
                bound: crate::config::LogStdBound::Tanh
            }
        );
    }

    /// A blob as the actor crate writes it, from plain f32 tensors.
    fn blob(meta: &FrozenMeta, extra: usize) -> Vec<u8> {
        let zeros = |n: usize| vec![0u8; 4 * n];
        let (w1, b1, w2, b2) = (zeros(6), zeros(2), zeros(4 + extra), zeros(2));
        let view = |data: &'static [u8], shape: Vec<usize>| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape, data).unwrap()
        };
        let leak = |v: Vec<u8>| -> &'static [u8] { Box::leak(v.into_boxed_slice()) };
        let tensors = vec![
            ("actor.fc1.weight", view(leak(w1), vec![2, 3])),
            ("actor.fc1.bias", view(leak(b1), vec![2])),
            ("actor.fc2.weight", view(leak(w2), vec![2, 2 + extra / 2])),
            ("actor.fc2.bias", view(leak(b2), vec![2])),
        ];
        let metadata = std::collections::HashMap::from([(
            META_KEY.to_string(),
            serde_json::to_string(meta).unwrap(),
        )]);
        safetensors::serialize(tensors, Some(metadata)).unwrap()
    }

    #[test]
    fn a_blob_is_read_only_with_its_checksum_and_matching_tensors() {
        let m = meta(1);
        assert_eq!(m.parameter_count(), 3 * 2 + 2 + 2 * 2 + 2);
        let good = blob(&m, 0);
        assert_eq!(FrozenMeta::read(1, &good, fnv1a(&good)).unwrap(), m);
        let mut bad = good.clone();
        let last = bad.len() - 1;
        bad[last] ^= 1;
        assert!(matches!(
            FrozenMeta::read(1, &bad, fnv1a(&good)),
            Err(FrozenError::Checksum { layer: 1, .. })
        ));
        let e = FrozenMeta::read(2, &good, fnv1a(&good)).unwrap_err();
        assert!(e.to_string().contains("describes layer 1"), "{e}");
        let bigger = blob(&m, 2);
        let e = FrozenMeta::read(1, &bigger, fnv1a(&bigger)).unwrap_err();
        assert!(e.to_string().contains("hold 16 numbers"), "{e}");
    }

    #[test]
    fn the_manifest_lists_what_was_frozen() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        let frozen = run.frozen();
        assert!(frozen.entries().unwrap().is_empty());
        for k in [1, 2] {
            let b = blob(&meta(k), 0);
            frozen.add(k, &b, fnv1a(&b)).unwrap();
        }
        let layers: Vec<usize> = frozen.entries().unwrap().iter().map(|e| e.layer).collect();
        assert_eq!(layers, vec![1, 2]);
        assert_eq!(frozen.blobs(2).unwrap().len(), 2);
        let e = frozen.blobs(3).unwrap_err().to_string();
        assert!(e.contains("no frozen layer 3"), "{e}");
    }
}
