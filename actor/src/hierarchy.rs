//! Frozen lower layers (thesis Algorithm 2): layer `k` acts in layer `k-1`'s skill space.
//!
//! ```text
//! act(level j, z):                     // one decision of layer j+1, z in [-1, 1]^{d_j}
//!     s0 = s
//!     repeat T_j times:
//!         a = pi_j(. | x = s - s0, z)   // batched over the environments
//!         if j == 1 { s = env.step(a) } else { act(level j-1, a) }
//! ```
//! So one decision of the layer above the stack costs `prod_j T_j` base steps. Every lower
//! skill starts with its own `s0` (re-read at each lower skill start); lower layers act
//! stochastically, as they were trained, unless `hierarchy.lower_actions = "mean"`.
//!
//! A frozen layer travels as one safetensors blob (its policy's tensors plus a JSON
//! description under the metadata key [`META_KEY`]) and an FNV-1a checksum of the blob's
//! bytes; [`FrozenLayer::from_blob`] refuses a blob whose checksum differs, so corrupted
//! weights are never executed.

use crate::env::Environment;
use crate::policy::Policy;
use crate::rng::Rng;
use crate::rollout::normalise;
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use strata_proto::wire::fnv1a;

pub const META_KEY: &str = "strata.frozen";

#[derive(Debug, thiserror::Error)]
pub enum FrozenError {
    #[error(
        "frozen layer {layer}: checksum {found:016x} differs from the registered {expected:016x}; the blob is refused"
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
    pub state_norm: bool,
    pub hidden: Vec<usize>,
    pub log_std_min: f64,
    pub log_std_max: f64,
    /// The policy version the layer was frozen at.
    pub policy_version: u64,
}

impl FrozenMeta {
    /// Whether this frozen layer is the one `config` describes at its position: the same skill
    /// dimension, skill length and state normalisation.
    pub fn check_against(&self, config: &crate::Config) -> Result<(), FrozenError> {
        let c = config.layer(self.layer);
        let wanted = (
            c.skills.prior().input_dim(),
            c.skills.length,
            c.skills.state_norm,
        );
        if (self.skill_dim, self.skill_length, self.state_norm) != wanted {
            return Err(FrozenError::Stack(format!(
                "frozen layer {} has skill_dim {}, skill_length {}, state_norm {}; the config's layer {} has {}, {}, {}",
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
        Ok(())
    }
}

/// One frozen layer's policy and how to run it.
pub struct FrozenLayer {
    pub meta: FrozenMeta,
    policy: Policy,
}

impl std::fmt::Debug for FrozenLayer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrozenLayer")
            .field("meta", &self.meta)
            .finish_non_exhaustive()
    }
}

impl FrozenLayer {
    /// Freeze a trained policy.
    pub fn new(meta: FrozenMeta, weights: &[(String, Tensor)]) -> Result<Self, FrozenError> {
        let invalid = |e: candle_core::Error| FrozenError::Invalid {
            layer: meta.layer,
            message: e.to_string(),
        };
        let policy = Policy::new(
            meta.obs_dim + meta.skill_dim,
            meta.action_dim,
            &meta.hidden,
            (meta.log_std_min, meta.log_std_max),
            1.0,
            &mut Rng::new(0),
        )
        .map_err(invalid)?;
        policy.set_weights(weights).map_err(invalid)?;
        Ok(Self { meta, policy })
    }

    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// The blob's bytes: the policy tensors with the description as metadata.
    pub fn to_blob(&self) -> Result<Vec<u8>, FrozenError> {
        let invalid = |message: String| FrozenError::Invalid {
            layer: self.meta.layer,
            message,
        };
        let weights = self.policy.weights().map_err(|e| invalid(e.to_string()))?;
        let meta = serde_json::to_string(&self.meta).map_err(|e| invalid(e.to_string()))?;
        safetensors::serialize(
            weights.iter().map(|(n, t)| (n.as_str(), t)),
            Some(HashMap::from([(META_KEY.to_string(), meta)])),
        )
        .map_err(|e| invalid(e.to_string()))
    }

    /// Read a blob after checking it against the checksum it was registered with.
    pub fn from_blob(
        layer: usize,
        bytes: &[u8],
        expected_checksum: u64,
    ) -> Result<Self, FrozenError> {
        let found = fnv1a(bytes);
        if found != expected_checksum {
            return Err(FrozenError::Checksum {
                layer,
                expected: expected_checksum,
                found,
            });
        }
        let invalid = |message: String| FrozenError::Invalid { layer, message };
        let (_, header) =
            safetensors::SafeTensors::read_metadata(bytes).map_err(|e| invalid(e.to_string()))?;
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
        let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)
            .map_err(|e| invalid(e.to_string()))?;
        Self::new(meta, &tensors.into_iter().collect::<Vec<_>>())
    }
}

/// How lower layers choose their actions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LowerActions {
    /// Sampled from the policy, as during training (the thesis).
    #[default]
    Sample,
    /// The policy's mean action.
    Mean,
}

/// The frozen layers below the one being trained, bottom first (empty: a flat run).
#[derive(Debug, Default)]
pub struct FrozenStack {
    layers: Vec<FrozenLayer>,
    lower_actions: LowerActions,
}

impl FrozenStack {
    /// Check that each layer acts in the skill space of the one below and sees the base observation.
    pub fn new(
        layers: Vec<FrozenLayer>,
        lower_actions: LowerActions,
        obs_dim: usize,
        base_action_dim: usize,
    ) -> Result<Self, FrozenError> {
        let mut action_dim = base_action_dim;
        for (i, l) in layers.iter().enumerate() {
            let m = &l.meta;
            if m.layer != i + 1 {
                return Err(FrozenError::Stack(format!(
                    "entry {} is layer {}",
                    i + 1,
                    m.layer
                )));
            }
            if m.action_dim != action_dim {
                let below = if i == 0 {
                    "the environment's action dimension".to_string()
                } else {
                    format!("layer {}'s skill_dim", i)
                };
                return Err(FrozenError::Stack(format!(
                    "layer {} has action dim {}, but {below} is {action_dim}",
                    m.layer, m.action_dim
                )));
            }
            if m.obs_dim != obs_dim {
                return Err(FrozenError::Stack(format!(
                    "layer {} was trained on {}-dim observations; the environment has {obs_dim}",
                    m.layer, m.obs_dim
                )));
            }
            action_dim = m.skill_dim;
        }
        Ok(Self {
            layers,
            lower_actions,
        })
    }

    /// The action dimension of the layer above the stack.
    pub fn action_dim(&self, base_action_dim: usize) -> usize {
        self.layers
            .last()
            .map_or(base_action_dim, |l| l.meta.skill_dim)
    }

    /// Base environment steps one decision of the layer above costs.
    pub fn base_steps_per_decision(&self) -> usize {
        self.layers.iter().map(|l| l.meta.skill_length).product()
    }

    /// One decision of the layer above for the environments `envs[..obs.len()]`, whose current
    /// observations are `obs` (updated in place); `actions` holds one row per environment.
    /// `threads` threads step the base environments (the policy forwards stay on this one;
    /// the result does not depend on it). `on_base_step(i, env)` sees environment `i` after
    /// each of its base steps.
    pub fn step(
        &self,
        envs: &mut [Box<dyn Environment>],
        obs: &mut [Vec<f32>],
        actions: &[f32],
        rng: &mut Rng,
        threads: usize,
        on_base_step: &mut dyn FnMut(usize, &dyn Environment),
    ) -> candle_core::Result<()> {
        self.act(
            self.layers.len(),
            envs,
            obs,
            actions,
            rng,
            threads,
            on_base_step,
        )
    }

    /// `level` layers remain below the actions given.
    #[allow(clippy::too_many_arguments)]
    fn act(
        &self,
        level: usize,
        envs: &mut [Box<dyn Environment>],
        obs: &mut [Vec<f32>],
        actions: &[f32],
        rng: &mut Rng,
        threads: usize,
        on_base_step: &mut dyn FnMut(usize, &dyn Environment),
    ) -> candle_core::Result<()> {
        let n = obs.len();
        if level == 0 {
            step_base(&mut envs[..n], obs, actions, threads);
            for (i, env) in envs[..n].iter().enumerate() {
                on_base_step(i, env.as_ref());
            }
            return Ok(());
        }
        let layer = &self.layers[level - 1];
        let z = actions;
        let d = layer.meta.skill_dim;
        let s0 = obs.to_vec();
        let sample = matches!(self.lower_actions, LowerActions::Sample);
        for _ in 0..layer.meta.skill_length {
            let inputs: Vec<f32> = (0..n)
                .flat_map(|i| {
                    normalise(&obs[i], &s0[i], layer.meta.state_norm)
                        .into_iter()
                        .chain(z[i * d..(i + 1) * d].iter().copied())
                })
                .collect();
            let lower = layer.policy.act(inputs, n, sample.then_some(&mut *rng))?;
            self.act(level - 1, envs, obs, &lower, rng, threads, on_base_step)?;
        }
        Ok(())
    }
}

/// One base step of every environment; with `threads > 1` contiguous chunks of them step on
/// scoped threads (worth it where a step costs far more than a thread start: MuJoCo bodies).
fn step_base(
    envs: &mut [Box<dyn Environment>],
    obs: &mut [Vec<f32>],
    actions: &[f32],
    threads: usize,
) {
    let n = obs.len();
    let m = actions.len() / n.max(1);
    let step = |envs: &mut [Box<dyn Environment>], obs: &mut [Vec<f32>], actions: &[f32]| {
        for (i, (env, o)) in envs.iter_mut().zip(obs.iter_mut()).enumerate() {
            *o = env.step(&actions[i * m..(i + 1) * m]);
        }
    };
    if threads <= 1 || n < 2 {
        return step(envs, obs, actions);
    }
    let chunk = n.div_ceil(threads.min(n));
    std::thread::scope(|scope| {
        let mut parts = envs
            .chunks_mut(chunk)
            .zip(obs.chunks_mut(chunk))
            .zip(actions.chunks(chunk * m));
        let first = parts.next();
        for ((e, o), a) in parts {
            scope.spawn(move || step(e, o, a));
        }
        if let Some(((e, o), a)) = first {
            step(e, o, a);
        }
    });
}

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

/// The `frozen/` directory of a run: one blob per frozen layer and a manifest written last,
/// so a layer counts as frozen only once its blob is complete.
pub struct FrozenDir {
    dir: PathBuf,
}

impl FrozenDir {
    pub fn new(run_dir: &Path) -> Self {
        Self {
            dir: run_dir.join("frozen"),
        }
    }

    fn manifest_path(&self) -> PathBuf {
        self.dir.join("manifest.json")
    }

    pub fn entries(&self) -> Result<Vec<FrozenEntry>, FrozenError> {
        let path = self.manifest_path();
        match std::fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text).map_err(|e| FrozenError::Manifest {
                path,
                message: e.to_string(),
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
            Err(source) => Err(FrozenError::Io { path, source }),
        }
    }

    /// Write layer `layer`'s blob and list it (replacing an earlier freeze of the same layer).
    pub fn freeze(&self, layer: &FrozenLayer) -> Result<FrozenEntry, FrozenError> {
        self.write(
            layer.meta.layer,
            &layer.to_blob()?,
            layer.meta.policy_version,
        )
    }

    /// List a blob frozen elsewhere (another run's layer), byte for byte, after checking it
    /// against `checksum`.
    pub fn add(
        &self,
        layer: usize,
        bytes: &[u8],
        checksum: u64,
    ) -> Result<FrozenEntry, FrozenError> {
        let meta = FrozenLayer::from_blob(layer, bytes, checksum)?.meta;
        self.write(layer, bytes, meta.policy_version)
    }

    fn write(&self, layer: usize, blob: &[u8], version: u64) -> Result<FrozenEntry, FrozenError> {
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        let file = format!("layer-{layer}.safetensors");
        let entry = FrozenEntry {
            layer,
            file: file.clone(),
            checksum: fnv1a(blob),
            bytes: blob.len() as u64,
            version,
        };
        write_atomically(&self.dir.join(&file), blob).map_err(io(&self.dir.join(&file)))?;
        let mut entries: Vec<FrozenEntry> = self
            .entries()?
            .into_iter()
            .filter(|e| e.layer != entry.layer)
            .collect();
        entries.push(entry.clone());
        entries.sort_by_key(|e| e.layer);
        let text = serde_json::to_string_pretty(&entries).map_err(|e| FrozenError::Manifest {
            path: self.manifest_path(),
            message: e.to_string(),
        })?;
        write_atomically(&self.manifest_path(), text.as_bytes())
            .map_err(io(&self.manifest_path()))?;
        Ok(entry)
    }

    /// Layer `k`'s entry among `entries` (this directory's manifest).
    fn entry<'a>(
        &self,
        entries: &'a [FrozenEntry],
        k: usize,
    ) -> Result<&'a FrozenEntry, FrozenError> {
        entries.iter().find(|e| e.layer == k).ok_or_else(|| {
            FrozenError::Stack(format!("{} lists no frozen layer {k}", self.dir.display()))
        })
    }

    /// The bytes of a listed layer's blob (unchecked: [`FrozenLayer::from_blob`] checks them).
    pub fn blob(&self, entry: &FrozenEntry) -> Result<Vec<u8>, FrozenError> {
        let path = self.dir.join(&entry.file);
        std::fs::read(&path).map_err(|source| FrozenError::Io { path, source })
    }

    /// Load and check layers `1..=count`.
    pub fn load(&self, count: usize) -> Result<Vec<FrozenLayer>, FrozenError> {
        let entries = self.entries()?;
        (1..=count)
            .map(|k| {
                let entry = self.entry(&entries, k)?;
                FrozenLayer::from_blob(k, &self.blob(entry)?, entry.checksum)
            })
            .collect()
    }
}

/// The directory of layer `k`'s metrics, checkpoints, figures and summary: the run directory
/// itself for a one-layer run, `layer-K/` inside it otherwise.
pub fn layer_dir(run_dir: &Path, k: usize, layers: usize) -> PathBuf {
    if layers == 1 {
        run_dir.to_path_buf()
    } else {
        run_dir.join(format!("layer-{k}"))
    }
}

/// Start the run in `target` (`target_layers` layers) from the first `checksums.len()` frozen
/// layers of the run in `source` (`source_layers` layers): each blob is checked against its
/// checksum and listed in `target`'s `frozen/`, and each layer's summary, metrics and figures
/// are copied into its layer directory, so the new run's summary lists them too.
pub fn copy_frozen(
    source: &Path,
    source_layers: usize,
    target: &Path,
    target_layers: usize,
    checksums: &[u64],
) -> Result<Vec<FrozenEntry>, FrozenError> {
    let from = FrozenDir::new(source);
    let entries = from.entries()?;
    let to = FrozenDir::new(target);
    let mut copied = Vec::new();
    for (i, &checksum) in checksums.iter().enumerate() {
        let k = i + 1;
        let added = to.add(k, &from.blob(from.entry(&entries, k)?)?, checksum)?;
        let (from_dir, to_dir) = (
            layer_dir(source, k, source_layers),
            layer_dir(target, k, target_layers),
        );
        for file in [
            "summary.json",
            "metrics.csv",
            "config.toml",
            "figures/skills.png",
            "figures/discriminator.png",
            "figures/coverage.png",
            "figures/curves.png",
        ] {
            let (from_file, to_file) = (from_dir.join(file), to_dir.join(file));
            // A one-layer source keeps its layer in the run directory, whose config is the run's.
            if !from_file.exists() || (file == "config.toml" && source_layers == 1) {
                continue;
            }
            if let Some(parent) = to_file.parent() {
                std::fs::create_dir_all(parent).map_err(io(parent))?;
            }
            std::fs::copy(&from_file, &to_file).map_err(io(&from_file))?;
        }
        if !to_dir.join("summary.json").exists() {
            return Err(FrozenError::Stack(format!(
                "{} has no summary.json for layer {k}",
                from_dir.display()
            )));
        }
        copied.push(added);
    }
    Ok(copied)
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> FrozenError + '_ {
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
    use crate::env::{EnvError, Nav, NavConfig};
    use std::sync::Arc;

    fn layer(
        k: usize,
        skill_dim: usize,
        action_dim: usize,
        skill_length: usize,
        seed: u64,
    ) -> FrozenLayer {
        let meta = FrozenMeta {
            layer: k,
            obs_dim: 2,
            skill_dim,
            action_dim,
            skill_length,
            state_norm: true,
            hidden: vec![8],
            log_std_min: -5.0,
            log_std_max: 2.0,
            policy_version: 7,
        };
        let policy = Policy::new(
            2 + skill_dim,
            action_dim,
            &[8],
            (-5.0, 2.0),
            1.0,
            &mut Rng::new(seed),
        )
        .unwrap();
        FrozenLayer::new(meta, &policy.weights().unwrap()).unwrap()
    }

    /// Counts the base steps it is asked for.
    struct Counting(Nav, std::sync::Arc<std::sync::atomic::AtomicUsize>);
    impl Environment for Counting {
        fn obs_dim(&self) -> usize {
            self.0.obs_dim()
        }
        fn action_dim(&self) -> usize {
            self.0.action_dim()
        }
        fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
            self.0.reset(rng)
        }
        fn step(&mut self, a: &[f32]) -> Vec<f32> {
            self.1.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            self.0.step(a)
        }
        fn features(&self) -> Vec<f32> {
            self.0.features()
        }
        fn observe(&self) -> Vec<f32> {
            self.0.observe()
        }
        fn state(&self) -> Vec<f64> {
            self.0.state()
        }
        fn set_state(&mut self, s: &[f64]) -> Result<(), EnvError> {
            self.0.set_state(s)
        }
        fn bounds(&self) -> Option<Vec<(f32, f32)>> {
            self.0.bounds()
        }
    }

    #[test]
    fn one_decision_costs_the_product_of_the_lower_skill_lengths() {
        let stack = FrozenStack::new(
            vec![layer(1, 3, 2, 5, 1), layer(2, 2, 3, 4, 2)],
            LowerActions::Sample,
            2,
            2,
        )
        .unwrap();
        assert_eq!(stack.base_steps_per_decision(), 20);
        assert_eq!(stack.action_dim(2), 2);
        let count = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let mut envs: Vec<Box<dyn Environment>> = (0..3)
            .map(|_| {
                Box::new(Counting(
                    Nav::new(NavConfig {
                        unbounded: true,
                        ..Default::default()
                    })
                    .unwrap(),
                    count.clone(),
                )) as Box<dyn Environment>
            })
            .collect();
        let mut obs = vec![vec![0.0, 0.0]; 3];
        let mut seen = vec![0usize; 3];
        let mut rng = Rng::new(3);
        stack
            .step(
                &mut envs,
                &mut obs,
                &[0.5, -0.5, 0.9, 0.1, -1.0, 0.0],
                &mut rng,
                1,
                &mut |i, _| seen[i] += 1,
            )
            .unwrap();
        assert_eq!(count.load(std::sync::atomic::Ordering::SeqCst), 60);
        assert_eq!(seen, vec![20, 20, 20]);
        // Stepping a prefix leaves the other environments alone.
        stack
            .step(
                &mut envs[..1],
                &mut obs[..1],
                &[0.5, -0.5],
                &mut rng,
                1,
                &mut |i, _| seen[i] += 1,
            )
            .unwrap();
        assert_eq!(seen, vec![40, 20, 20]);
        assert_eq!(obs[0], envs[0].features());
    }

    /// The collector of layer 2 with T_1 = 10: each transition it records costs exactly 10
    /// base steps, counted by the environments themselves.
    #[test]
    fn a_layer_two_transition_costs_exactly_t1_base_steps() {
        use crate::rollout::{Collector, RolloutConfig};
        use crate::skill::SkillPrior;
        let stack = Arc::new(
            FrozenStack::new(vec![layer(1, 2, 2, 10, 1)], LowerActions::Sample, 2, 2).unwrap(),
        );
        let count = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let envs: Vec<Box<dyn Environment>> = (0..4)
            .map(|_| {
                Box::new(Counting(
                    Nav::new(NavConfig::default()).unwrap(),
                    count.clone(),
                )) as Box<dyn Environment>
            })
            .collect();
        let disc = crate::env::Selector::new(
            "discriminator.obs",
            &"obs".into(),
            &crate::EnvConfig::Nav(NavConfig::default()),
        )
        .unwrap();
        let rollout = RolloutConfig {
            skill_length: 5,
            episode_length: 10,
            state_norm: true,
            disc,
            env_threads: 1,
        };
        let mut collector = Collector::from_envs(
            envs,
            stack,
            SkillPrior::Continuous { dim: 2 },
            rollout,
            Rng::new(5),
        );
        let policy = Policy::new(4, 2, &[8], (-5.0, 2.0), 1.0, &mut Rng::new(6)).unwrap();
        assert_eq!(collector.action_dim(), 2);
        let batch = collector.collect(&policy, 36, 0).unwrap();
        assert_eq!(batch.len(), 36);
        assert_eq!(count.load(std::sync::atomic::Ordering::SeqCst), 360);
        // Two transitions from four environments: only the first two take their decision.
        collector.collect(&policy, 2, 0).unwrap();
        assert_eq!(count.load(std::sync::atomic::Ordering::SeqCst), 380);
    }

    #[test]
    fn lower_layers_sample_unless_told_to_take_their_mean_action() {
        let run = |lower: LowerActions, seed: u64| {
            let stack = FrozenStack::new(vec![layer(1, 2, 2, 5, 1)], lower, 2, 2).unwrap();
            let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(
                Nav::new(NavConfig {
                    unbounded: true,
                    ..Default::default()
                })
                .unwrap(),
            )];
            let mut obs = vec![vec![0.0, 0.0]];
            stack
                .step(
                    &mut envs,
                    &mut obs,
                    &[0.3, -0.6],
                    &mut Rng::new(seed),
                    1,
                    &mut |_, _| {},
                )
                .unwrap();
            obs[0].clone()
        };
        assert_eq!(run(LowerActions::Mean, 1), run(LowerActions::Mean, 2));
        assert_ne!(run(LowerActions::Sample, 1), run(LowerActions::Sample, 2));
        assert_eq!(run(LowerActions::Sample, 1), run(LowerActions::Sample, 1));
    }

    #[test]
    fn mismatched_dimensions_are_refused() {
        let e = FrozenStack::new(
            vec![layer(1, 3, 2, 5, 1), layer(2, 2, 4, 4, 2)],
            LowerActions::Sample,
            2,
            2,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("layer 2 has action dim 4, but layer 1's skill_dim is 3"),
            "{e}"
        );
        let e = FrozenStack::new(vec![layer(1, 3, 1, 5, 1)], LowerActions::Sample, 2, 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("environment's action dimension is 2"), "{e}");
    }

    #[test]
    fn a_blob_round_trips_and_a_wrong_checksum_is_refused() {
        let l = layer(1, 3, 2, 5, 1);
        let blob = l.to_blob().unwrap();
        let back = FrozenLayer::from_blob(1, &blob, fnv1a(&blob)).unwrap();
        assert_eq!(back.meta, l.meta);
        let input = vec![0.1, 0.2, 0.3, -0.3, 0.9];
        assert_eq!(
            back.policy.act(input.clone(), 1, None).unwrap(),
            l.policy.act(input, 1, None).unwrap()
        );
        let mut bad = blob.clone();
        let last = bad.len() - 1;
        bad[last] ^= 1;
        assert!(matches!(
            FrozenLayer::from_blob(1, &bad, fnv1a(&blob)),
            Err(FrozenError::Checksum { layer: 1, .. })
        ));
    }

    #[test]
    fn the_manifest_lists_what_was_frozen() {
        let dir = std::env::temp_dir().join(format!("strata-frozen-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let frozen = FrozenDir::new(&dir);
        assert!(frozen.entries().unwrap().is_empty());
        frozen.freeze(&layer(1, 3, 2, 5, 1)).unwrap();
        frozen.freeze(&layer(2, 2, 3, 4, 2)).unwrap();
        assert_eq!(
            frozen
                .entries()
                .unwrap()
                .iter()
                .map(|e| e.layer)
                .collect::<Vec<_>>(),
            vec![1, 2]
        );
        assert_eq!(frozen.load(2).unwrap().len(), 2);
        assert!(
            frozen
                .load(3)
                .unwrap_err()
                .to_string()
                .contains("no frozen layer 3")
        );
        std::fs::write(dir.join("frozen/layer-2.safetensors"), b"garbage").unwrap();
        assert!(matches!(
            frozen.load(2),
            Err(FrozenError::Checksum { layer: 2, .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
