//! The run configuration: one TOML file, every key documented here, unknown keys refused.
//! Every process of a run reads the same file (the learner all of it, actors their part).
//!
//! `--set a.b=value` overrides are applied to the TOML tree before it is read, so they
//! are checked exactly like the file. [`Config::validate`] rejects impossible values
//! before any work starts; its errors name the key.

use crate::env::{EnvConfig, EnvConfigError, PartSpec, Selector};
use crate::skill::SkillPrior;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("reading config {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("config: {}", excerpt(&.0.to_string(), 1000))]
    Parse(#[from] toml::de::Error),
    #[error("config: cannot be written as TOML: {0}")]
    Serialise(#[from] toml::ser::Error),
    #[error("config key `{key}`: {message}")]
    Invalid { key: String, message: String },
    #[error("--set {0}: expected key=value")]
    Override(String),
    /// Input past one of [`limits`]: refused before it is parsed further.
    #[error("config: {0}")]
    TooLarge(String),
    #[error("config: layer {layer} (entry {layer} of [[layers]]), `{key}`: {message}")]
    Layer {
        layer: usize,
        key: String,
        message: String,
    },
}

pub(crate) fn invalid(key: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        message: message.into(),
    }
}

/// Upper bounds of a config's counts and of the input that states it, checked before
/// anything is parsed deeply or allocated: beyond them a run cannot fit a host or end in
/// reasonable time. Each is far above what the shipped configs use.
pub mod limits {
    /// Bytes of config text.
    pub const CONFIG_BYTES: usize = 1 << 20;
    /// `--set` overrides, and the bytes of each.
    pub const OVERRIDES: usize = 256;
    pub const OVERRIDE_BYTES: usize = 4096;
    /// Dotted parts of an override's key (`env.start` has 2).
    pub const KEY_DEPTH: usize = 8;
    /// `train.epochs`, `train.patience`, `eval.every`, `checkpoint.every` (per layer).
    pub const EPOCHS: usize = 100_000;
    /// `collect.steps_per_epoch` (and a layer's `env_steps_per_epoch`), `collect.actor_batch`.
    pub const STEPS_PER_EPOCH: usize = 10_000_000;
    pub const NUM_ENVS: usize = 4096;
    pub const ENV_THREADS: usize = 256;
    /// `collect.lockstep_actors`.
    pub const ACTORS: usize = 1024;
    /// Gradient steps per epoch (`sac.steps`, `discriminator.steps`).
    pub const GRADIENT_STEPS: usize = 1_000_000;
    /// `sac.batch_size`, `discriminator.batch_size`.
    pub const BATCH_SIZE: usize = 1 << 20;
    /// Hidden layers of a network, and the width of each.
    pub const HIDDEN_LAYERS: usize = 16;
    pub const HIDDEN_WIDTH: usize = 16_384;
    pub const PRIOR_SAMPLES: usize = 100_000;
    /// `skills.dim` (and a layer's `skill_dim`), `skills.count`.
    pub const SKILL_DIM: usize = 256;
    pub const SKILL_COUNT: usize = 4096;
    /// `skills.length`, `skills.episode_length` (in a layer's decisions).
    pub const SKILL_LENGTH: usize = 1_000_000;
    pub const EVAL_ROLLOUTS: usize = 100_000;
    /// A task learner's `train.steps`, in base-environment steps.
    pub const TASK_STEPS: u64 = 100_000_000;
    pub const CHECKPOINTS_KEPT: usize = 1000;
    /// Layers of a hierarchy.
    pub const LAYERS: usize = 16;
    /// What the learner of one layer may need (replay buffers, networks with their Adam
    /// state, prior samples, environments), by [`super::Config::memory_estimate`].
    pub const MEMORY_BYTES: u64 = 16 << 30;
}

/// At most `limit` characters of `text`, for an error message that must not echo a large
/// input back.
pub(crate) fn excerpt(text: &str, limit: usize) -> String {
    match text.char_indices().nth(limit) {
        Some((end, _)) => format!("{}... ({} bytes)", &text[..end], text.len()),
        None => text.to_string(),
    }
}

/// What the learner of one layer would allocate, by part (bytes).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// The SAC replay buffer and the discriminator's buffer, full.
    pub buffers: u64,
    /// Parameters of the actor, the critics and their targets and the discriminator, with
    /// Adam's two moments, and one minibatch's activations.
    pub networks: u64,
    /// The thesis reward's prior samples.
    pub prior: u64,
    /// The environments an actor steps.
    pub environments: u64,
}

impl MemoryEstimate {
    pub fn total(&self) -> u64 {
        self.buffers
            .saturating_add(self.networks)
            .saturating_add(self.prior)
            .saturating_add(self.environments)
    }
}

impl std::fmt::Display for MemoryEstimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
        write!(
            f,
            "about {:.1} GiB (buffers {:.1}, networks {:.1}, prior samples {:.1}, environments {:.1})",
            gib(self.total()),
            gib(self.buffers),
            gib(self.networks),
            gib(self.prior),
            gib(self.environments)
        )
    }
}

/// Parameters of an MLP `input -> hidden... -> output` (weights and biases).
fn mlp_parameters(input: usize, hidden: &[usize], output: usize) -> u64 {
    let mut sizes = vec![input as u64];
    sizes.extend(hidden.iter().map(|&h| h as u64));
    sizes.push(output as u64);
    sizes
        .windows(2)
        .map(|w| w[0].saturating_mul(w[1]).saturating_add(w[1]))
        .fold(0u64, u64::saturating_add)
}

impl From<EnvConfigError> for ConfigError {
    fn from(e: EnvConfigError) -> Self {
        match e {
            EnvConfigError::Invalid { key, message } => ConfigError::Invalid { key, message },
            layout @ (EnvConfigError::Layout { .. } | EnvConfigError::LayoutIo { .. }) => {
                invalid("env.layout", layout.to_string())
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Seed of every random stream in the run.
    pub seed: u64,
    /// Threads of the learner: its updates run independent pieces (the twin critics, the two
    /// target critics, the optimisers' tensors) side by side on this many threads. 1 (the
    /// default) keeps it to one core; 2 pays where the learner has a second core (between
    /// collections in `strata train`, or with actors in other processes). Results do not
    /// depend on it.
    pub learner_threads: usize,
    /// What the skills maximise, in every layer: `"cdiayn"` (the thesis: a discriminator
    /// `q(z|x)` and the DADS-form reward) or `"metra"` (Park et al. 2024: a representation
    /// `phi` and the reward `(phi(s') - phi(s))^T z` under `|phi(s) - phi(s')| <= 1`; needs
    /// `skills.kind = "sphere"`; settings in `[metra]`).
    pub objective: Objective,
    /// The environment: `kind =` one of `EnvKind`'s names (`nav`, `maze`, `fetch_push`, ...)
    /// and its settings.
    pub env: EnvConfig,
    pub skills: SkillsConfig,
    pub collect: CollectConfig,
    pub train: TrainConfig,
    pub discriminator: DiscriminatorConfig,
    pub reward: RewardConfig,
    pub metra: MetraConfig,
    pub sac: SacConfig,
    pub alpha: AlphaConfig,
    pub eval: EvalConfig,
    pub checkpoint: CheckpointConfig,
    pub hierarchy: HierarchyConfig,
    /// The hierarchy, bottom layer first (`[[layers]]`, thesis Algorithm 2): layer k+1 acts in
    /// layer k's skill space. Absent: one layer made of the keys above. A key a layer leaves
    /// out takes the top-level value (`skill_dim` = `skills.dim`, ...).
    pub layers: Option<Vec<LayerConfig>>,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            seed: 1,
            learner_threads: 1,
            objective: Objective::Cdiayn,
            env: EnvConfig::default(),
            skills: SkillsConfig::default(),
            collect: CollectConfig::default(),
            train: TrainConfig::default(),
            discriminator: DiscriminatorConfig::default(),
            reward: RewardConfig::default(),
            metra: MetraConfig::default(),
            sac: SacConfig::default(),
            alpha: AlphaConfig::default(),
            eval: EvalConfig::default(),
            checkpoint: CheckpointConfig::default(),
            hierarchy: HierarchyConfig::default(),
            layers: None,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    Cdiayn,
    Metra,
}

/// METRA's representation objective (Park et al. 2024, eq. 11 with its dual): `phi` (the
/// `[discriminator]` network, its lr, steps, batch and buffer) maximises
/// `E[(phi(s') - phi(s))^T z + lambda min(slack, 1 - |phi(s) - phi(s')|^2)]` and
/// `log lambda` descends `log lambda * E[min(slack, 1 - |phi(s) - phi(s')|^2)]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetraConfig {
    /// The dual variable lambda's starting value (the paper: 30).
    pub dual_init: f64,
    /// Adam learning rate of `log lambda` (the paper: 1e-4, as its networks').
    pub dual_lr: f64,
    /// The constraint's slack epsilon (the paper: 1e-3).
    pub slack: f64,
    /// The distance `phi`'s steps are held to: `temporal` (METRA: 1 for every transition)
    /// or `controllability` (CSD, Park et al. 2023: a learned density's Mahalanobis distance,
    /// so rarely seen changes, such as a pushed block, may move `phi` further).
    pub distance: MetraDistance,
    /// `controllability` only: the density's smallest standard deviation per coordinate of
    /// what `phi` sees, so that a coordinate that almost never moves gives a large but finite
    /// distance.
    pub density_min_std: f64,
}

/// What bounds `|phi(s') - phi(s)|^2` for a transition.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MetraDistance {
    /// 1: one step of the environment is one unit (METRA).
    #[default]
    Temporal,
    /// `(1/k) sum_i ((x'_i - x_i - mu_i(x)) / sigma_i(x))^2` under a diagonal Gaussian model of
    /// the change of the `k` numbers `phi` sees, fitted to the replay (CSD's distance, scaled
    /// so that its mean under the model is 1).
    Controllability,
}

impl Default for MetraConfig {
    fn default() -> Self {
        Self {
            dual_init: 30.0,
            dual_lr: 1e-4,
            slack: 1e-3,
            distance: MetraDistance::Temporal,
            density_min_std: 1e-3,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkillKind {
    /// cDIAYN: `z ~ U([-1, 1]^dim)`.
    Continuous,
    /// METRA: `z` uniform on the unit sphere of `R^dim`.
    Sphere,
    /// DIAYN: one of `count` skills, one-hot.
    Discrete,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SkillsConfig {
    /// The skill prior p(z): `"continuous"` (cDIAYN), `"sphere"` (METRA, CSD) or
    /// `"discrete"` (DIAYN).
    pub kind: SkillKind,
    /// Latent dimension d (continuous).
    pub dim: usize,
    /// Number of skills K (discrete).
    pub count: usize,
    /// Skill length T: steps a skill is held before a new one is drawn.
    pub length: usize,
    /// Episode length H: the environment resets every H steps.
    pub episode_length: usize,
    /// Policy and discriminator see `s - s0` (s0: state at the skill's start) instead of `s`.
    pub state_norm: bool,
}

impl Default for SkillsConfig {
    fn default() -> Self {
        Self {
            kind: SkillKind::Continuous,
            dim: 2,
            count: 8,
            length: 20,
            episode_length: 20,
            state_norm: true,
        }
    }
}

impl SkillsConfig {
    pub fn prior(&self) -> SkillPrior {
        match self.kind {
            SkillKind::Continuous => SkillPrior::Continuous { dim: self.dim },
            SkillKind::Sphere => SkillPrior::Sphere { dim: self.dim },
            SkillKind::Discrete => SkillPrior::Discrete { count: self.count },
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollectConfig {
    /// Transitions collected per epoch (M).
    pub steps_per_epoch: usize,
    /// Environments stepped together with one batched policy forward.
    pub num_envs: usize,
    /// Transitions per batch an actor process sends to the learner (distributed runs).
    pub actor_batch: usize,
    /// Threads that step an actor's environments (its policy forwards stay on one). Pays
    /// where a step is expensive (MuJoCo) and cores are free; results do not depend on it.
    pub env_threads: usize,
    /// Distributed runs, 0 (default): actors collect without pause and the learner takes
    /// the newest batches, whatever their mix. N > 0: actors 0..N each collect exactly their
    /// share of every epoch (steps_per_epoch / N) with that epoch's policy, then wait for
    /// the next, and the learner takes the shares in actor order. A seed then fixes the run
    /// whatever the timing, at the price of actors idle while the learner trains.
    pub lockstep_actors: usize,
}

impl CollectConfig {
    /// In lockstep, the transitions actor `actor` collects per epoch (the first
    /// `steps_per_epoch % N` actors one more); None when not in lockstep or for an actor
    /// beyond the N.
    pub fn lockstep_share(&self, actor: usize) -> Option<usize> {
        let n = self.lockstep_actors;
        (actor < n).then(|| lockstep_share(self.steps_per_epoch, n, actor))
    }
}

/// The part of `total` transitions that actor `actor` of `actors` (> 0) collects in lockstep.
pub fn lockstep_share(total: usize, actors: usize, actor: usize) -> usize {
    total / actors + usize::from(actor < total % actors)
}

impl Default for CollectConfig {
    fn default() -> Self {
        Self {
            steps_per_epoch: 1000,
            num_envs: 1,
            actor_batch: 200,
            env_threads: 1,
            lockstep_actors: 0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Number of epochs (collect, discriminator, SAC); with `stop = "patience"` the most.
    pub epochs: usize,
    /// When a layer stops: after `epochs` (`"fixed"`), or once the discriminator's mean
    /// `log q` has not improved by more than `min_delta` for `patience` epochs (`"patience"`).
    pub stop: StopRule,
    /// Epochs without an improvement of `log q` after which `"patience"` stops the layer.
    pub patience: usize,
    /// The least rise of the mean `log q` that counts as an improvement.
    pub min_delta: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 50,
            stop: StopRule::Fixed,
            patience: 10,
            min_delta: 0.0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    Fixed,
    Patience,
}

/// How frozen lower layers choose their actions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LowerActions {
    /// Sampled from the policy, as during training (the thesis).
    #[default]
    Sample,
    /// The policy's mean action.
    Mean,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HierarchyConfig {
    /// How frozen lower layers act: `"sample"` from their policy, as trained (the thesis), or its `"mean"`.
    pub lower_actions: LowerActions,
}

/// One layer of the hierarchy. Every key is optional and defaults to the top-level value
/// named beside it; a layer's `alpha` table replaces the top-level one whole.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LayerConfig {
    /// Skill dimension d_k (`skills.dim`); the layer above acts in `[-1, 1]^d_k`.
    pub skill_dim: Option<usize>,
    /// Declared action dimension, checked when given: the skill_dim of the layer below
    /// (for layer 1, the environment's action dimension).
    pub action_dim: Option<usize>,
    /// Skill length T_k in this layer's decisions (`skills.length`).
    pub skill_length: Option<usize>,
    /// Steps of the layer below that one decision of this layer holds its skill (the options
    /// papers' K; default that layer's skill length T_{k-1}, at most it). The lower skill's
    /// origin `s0` is kept for its T_{k-1} steps across decisions, as it was trained, while
    /// only its `z` changes.
    pub hold: Option<usize>,
    /// Episode length in this layer's decisions (`skills.episode_length`).
    pub episode_length: Option<usize>,
    /// `skills.state_norm`.
    pub state_norm: Option<bool>,
    /// Base-environment steps per epoch (`collect.steps_per_epoch`); the layer collects this
    /// divided by `prod_{j<k} T_j` transitions, so every layer sees the same environment
    /// steps per epoch, as in the thesis.
    pub env_steps_per_epoch: Option<usize>,
    /// `train.epochs`, `train.stop`, `train.patience`, `train.min_delta`.
    pub epochs: Option<usize>,
    pub stop: Option<StopRule>,
    pub patience: Option<usize>,
    pub min_delta: Option<f64>,
    /// `[alpha]`.
    pub alpha: Option<AlphaConfig>,
    /// `sac.hidden` and `discriminator.hidden`.
    pub sac_hidden: Option<Vec<usize>>,
    pub discriminator_hidden: Option<Vec<usize>>,
    /// `discriminator.obs`: what this layer's discriminator (METRA's phi) sees, e.g. the
    /// block for a layer above gripper skills.
    pub discriminator_obs: Option<PartSpec>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiscriminatorConfig {
    /// Hidden layer widths of q(z|x).
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Minibatch steps per epoch.
    pub steps: usize,
    /// Transitions per minibatch.
    pub batch_size: usize,
    /// FIFO of the most recent transitions the discriminator trains on.
    pub buffer_size: usize,
    /// Fixed standard deviation of the (pre-tanh) Gaussian q(z|x).
    pub sigma: f64,
    /// What of the state the discriminator sees (the policy always sees the whole
    /// observation): `"obs"`, `"obs[a:b]"`, a part of the environment (`"gripper_pos"`,
    /// `"xy"`, ...) or a list of these.
    pub obs: PartSpec,
}

impl Default for DiscriminatorConfig {
    fn default() -> Self {
        // 128 x 256 rather than the thesis's 32 x 128: see README, Stability.
        Self {
            hidden: vec![128, 128],
            lr: 1e-3,
            steps: 128,
            batch_size: 256,
            buffer_size: 1000,
            sigma: 0.1,
            obs: "obs".into(),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// Thesis eq. 5.3: `log q(z|x') - log((q(z|x') + sum_i q(z_i|x')) / (L+1))`, `z_i ~ p(z)`.
    Thesis,
    /// The same ratio with its denominator's exact value: `E_p[q(z_i|x')] = p(z) = 2^-d`,
    /// so `r = log q(z|x') - log p(z)`. No sampling noise and no `log(L+1)` ceiling.
    Exact,
    /// The thesis form with the L-sample sum replaced by its expectation `L p(z)`:
    /// `r = log(L+1) - log(1 + L exp(clip(log p(z) - log q(z|x'), -50, 50)))`.
    /// Same ceiling and floor as the thesis reward, without its sampling noise.
    Expected,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// The intrinsic reward's form: `"thesis"`, `"exact"` or `"expected"` (see [`RewardKind`]).
    pub kind: RewardKind,
    /// Prior samples L of the thesis reward.
    pub prior_samples: usize,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            kind: RewardKind::Thesis,
            prior_samples: 400,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden widths of the actor and of each critic.
    pub hidden: Vec<usize>,
    /// Adam learning rate of actor, critics and temperature.
    pub lr: f64,
    /// Discount. 1.0 as in the thesis: skills are short and the target stops at skill ends.
    pub gamma: f64,
    /// Polyak rate of the target critics, applied every step.
    pub tau: f64,
    /// Gradient steps per epoch.
    pub steps: usize,
    /// Transitions per minibatch.
    pub batch_size: usize,
    /// Replay buffer (FIFO) capacity.
    pub buffer_size: usize,
    /// Range of the actor's log-std, and how its raw output is kept in it.
    pub log_std_min: f64,
    pub log_std_max: f64,
    pub log_std_bound: LogStdBound,
    /// Factor on the actor's initial last-layer weights (1: PyTorch's default init).
    pub actor_init_scale: f64,
    /// The critics also see the fraction of the skill left. With `gamma = 1` the target is
    /// the reward left in the skill, which `[x, z]` alone cannot tell (the thesis: false).
    pub critic_time: bool,
    /// Also publish the policy to the actors after every this many SAC updates, not only at
    /// the end of each epoch (0: only there). Actor processes then act with fresher weights
    /// (the policy version counts publications); `strata train` collects between epochs, so
    /// its results do not change.
    pub publish_every: usize,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![128, 128],
            lr: 3e-4,
            gamma: 1.0,
            tau: 0.005,
            steps: 128,
            batch_size: 128,
            buffer_size: 1000,
            log_std_min: -5.0,
            log_std_max: 2.0,
            log_std_bound: LogStdBound::Tanh,
            actor_init_scale: 1.0,
            critic_time: true,
            publish_every: 0,
        }
    }
}

/// How the actor keeps its raw log-std output inside `[log_std_min, log_std_max]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogStdBound {
    /// `min + (max - min) (tanh(raw) + 1) / 2`, smooth (CleanRL); a zero output is the
    /// middle of the range.
    #[default]
    Tanh,
    /// `clamp(raw, min, max)` (Stable-Baselines3, with `[-20, 2]`); a zero output is std 1.
    Clip,
}

/// The actor's log-std range and bound, as the policy needs them. Serialised (in a frozen
/// layer's metadata) under `SacConfig`'s key names.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogStd {
    #[serde(rename = "log_std_min")]
    pub min: f64,
    #[serde(rename = "log_std_max")]
    pub max: f64,
    /// Absent in layers frozen before the bound could be chosen: those squashed with tanh.
    #[serde(rename = "log_std_bound", default)]
    pub bound: LogStdBound,
}

impl Default for LogStd {
    /// CleanRL's: `[-5, 2]` through a tanh.
    fn default() -> Self {
        Self {
            min: -5.0,
            max: 2.0,
            bound: LogStdBound::Tanh,
        }
    }
}

impl SacConfig {
    pub fn log_std(&self) -> LogStd {
        LogStd {
            min: self.log_std_min,
            max: self.log_std_max,
            bound: self.log_std_bound,
        }
    }

    /// Impossible values, named by key (`sac.*`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        hidden("sac.hidden", &self.hidden)?;
        rate("sac.lr", self.lr)?;
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(invalid(
                "sac.gamma",
                format!("must be in [0, 1], got {}", self.gamma),
            ));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return Err(invalid(
                "sac.tau",
                format!("must be in (0, 1], got {}", self.tau),
            ));
        }
        positive("sac.batch_size", self.batch_size)?;
        positive("sac.buffer_size", self.buffer_size)?;
        if self.batch_size > self.buffer_size {
            return Err(invalid(
                "sac.batch_size",
                format!(
                    "{} is larger than sac.buffer_size ({})",
                    self.batch_size, self.buffer_size
                ),
            ));
        }
        if !(self.actor_init_scale >= 0.0 && self.actor_init_scale.is_finite()) {
            return Err(invalid(
                "sac.actor_init_scale",
                format!("must be >= 0 and finite, got {}", self.actor_init_scale),
            ));
        }
        if self.log_std_min.partial_cmp(&self.log_std_max) != Some(std::cmp::Ordering::Less) {
            return Err(invalid("sac.log_std_min", "must be below sac.log_std_max"));
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlphaScheduleKind {
    /// `initial` throughout.
    Fixed,
    /// From `initial` to `final_value` over `anneal_steps` SAC steps, then held.
    Linear,
    /// The linear anneal, restarted every `period` SAC steps.
    Cyclical,
    /// SAC's automatic temperature, from `initial` toward `target_entropy`.
    Learned,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlphaConfig {
    /// How SAC's temperature moves: `"fixed"`, `"linear"`, `"cyclical"` or `"learned"`.
    pub schedule: AlphaScheduleKind,
    /// `a0`: the fixed value, the start of an anneal, or the learned alpha's initial value.
    pub initial: f64,
    /// `a_T`: the end of an anneal.
    pub final_value: f64,
    /// SAC gradient steps over which alpha goes from `initial` to `final_value`.
    pub anneal_steps: u64,
    /// Cyclical schedule: the anneal restarts every `period` SAC steps.
    pub period: u64,
    /// Learned schedule: target entropy; `-action_dim` when absent.
    pub target_entropy: Option<f64>,
}

impl Default for AlphaConfig {
    fn default() -> Self {
        Self {
            schedule: AlphaScheduleKind::Linear,
            initial: 3.0,
            final_value: 0.1,
            anneal_steps: 4000,
            period: 4000,
            target_entropy: None,
        }
    }
}

impl AlphaConfig {
    /// Impossible values, named by key (`alpha.*`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.initial > 0.0 && self.initial.is_finite()) {
            return Err(invalid(
                "alpha.initial",
                format!("must be positive, got {}", self.initial),
            ));
        }
        if matches!(
            self.schedule,
            AlphaScheduleKind::Linear | AlphaScheduleKind::Cyclical
        ) {
            if !(self.final_value >= 0.0 && self.final_value.is_finite()) {
                return Err(invalid(
                    "alpha.final_value",
                    format!("must be >= 0, got {}", self.final_value),
                ));
            }
            if self.anneal_steps == 0 {
                return Err(invalid("alpha.anneal_steps", "must be at least 1"));
            }
        }
        if self.schedule == AlphaScheduleKind::Cyclical && self.period == 0 {
            return Err(invalid("alpha.period", "must be at least 1"));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Evaluation rollouts (skills) for the coverage metric; the same number of random-action rollouts.
    pub rollouts: usize,
    /// Width of the coverage grid's cells.
    pub cell: f64,
    /// Evaluate coverage every this many epochs (and always at the last).
    pub every: usize,
    /// What coverage counts cells of (written like `discriminator.obs`); absent: the
    /// environment's first part (a nav or maze position, Fetch's achieved goal, Ant's x-y).
    pub part: Option<PartSpec>,
    /// More parts whose coverage (cells of `cell`) and final distance from the start
    /// `summary.json` reports beside `part`'s, from the same final rollouts (Fetch:
    /// `["object_pos"]`, whether the skills move the block).
    pub also: Vec<PartSpec>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            rollouts: 64,
            cell: 0.1,
            every: 1,
            part: None,
            also: Vec::new(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointConfig {
    /// Checkpoint every this many epochs (and always at the end or when stopped).
    pub every: usize,
    /// How many checkpoints to keep.
    pub keep: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self { every: 10, keep: 3 }
    }
}

/// Read a value written after `=` in `--set key=value`: a TOML value, or a bare string.
fn parse_value(text: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_string()))
}

/// Apply `key.path=value` overrides to a TOML tree.
pub fn apply_overrides(table: &mut toml::Table, overrides: &[String]) -> Result<(), ConfigError> {
    if overrides.len() > limits::OVERRIDES {
        return Err(ConfigError::TooLarge(format!(
            "{} overrides, more than {}",
            overrides.len(),
            limits::OVERRIDES
        )));
    }
    for o in overrides {
        if o.len() > limits::OVERRIDE_BYTES {
            return Err(ConfigError::TooLarge(format!(
                "--set {}: longer than {} bytes",
                excerpt(o, 40),
                limits::OVERRIDE_BYTES
            )));
        }
        let (key, value) = o
            .split_once('=')
            .ok_or_else(|| ConfigError::Override(excerpt(o, 80)))?;
        let parts: Vec<&str> = key.trim().split('.').collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(ConfigError::Override(excerpt(o, 80)));
        }
        if parts.len() > limits::KEY_DEPTH {
            return Err(ConfigError::TooLarge(format!(
                "--set {}: the key has {} dotted parts; no config key has more than {}",
                excerpt(key, 40),
                parts.len(),
                limits::KEY_DEPTH
            )));
        }
        let mut node = &mut *table;
        for part in &parts[..parts.len() - 1] {
            let entry = node
                .entry(part.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            node = entry
                .as_table_mut()
                .ok_or_else(|| invalid(key, format!("`{part}` is not a table")))?;
        }
        node.insert(
            parts[parts.len() - 1].to_string(),
            parse_value(value.trim()),
        );
    }
    Ok(())
}

/// TOML text with `--set` overrides applied, checked for non-finite numbers and read into
/// `T` (a skill or a task config; unknown keys are `T`'s to refuse).
pub(crate) fn parse_with_overrides<T: serde::de::DeserializeOwned>(
    text: &str,
    overrides: &[String],
) -> Result<T, ConfigError> {
    toml::Value::Table(table_with_overrides(text, overrides)?)
        .try_into()
        .map_err(ConfigError::Parse)
}

/// The TOML tree of `text` with `--set` overrides applied, every number finite.
pub(crate) fn table_with_overrides(
    text: &str,
    overrides: &[String],
) -> Result<toml::Table, ConfigError> {
    if text.len() > limits::CONFIG_BYTES {
        return Err(ConfigError::TooLarge(format!(
            "{} bytes of config, more than {}",
            text.len(),
            limits::CONFIG_BYTES
        )));
    }
    let mut table: toml::Table = toml::from_str(text)?;
    apply_overrides(&mut table, overrides)?;
    check_finite("", &toml::Value::Table(table.clone()))?;
    // `env.kind` defaults to nav, like every other key defaults (serde cannot default a tag).
    if let Some(env) = table.get_mut("env").and_then(|e| e.as_table_mut()) {
        env.entry("kind")
            .or_insert_with(|| toml::Value::String("nav".into()));
    }
    Ok(table)
}

/// A config file's text (a regular file, at most [`limits::CONFIG_BYTES`]).
pub(crate) fn read_config_file(path: &std::path::Path) -> Result<String, ConfigError> {
    crate::fs::read_regular_text(path, limits::CONFIG_BYTES as u64).map_err(|source| {
        ConfigError::Io {
            path: path.display().to_string(),
            source,
        }
    })
}

impl Config {
    /// Parse TOML text with overrides, then validate. Reads no file: a maze layout must be
    /// built in or inline (see [`Self::load`]).
    pub fn from_toml(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let config = parse_with_overrides::<Self>(text, overrides)?;
        config.validate()?;
        Ok(config)
    }

    /// A config file with overrides: the files it names (a maze layout) are read into it,
    /// then it is validated.
    pub fn load(path: &std::path::Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = read_config_file(path)?;
        let mut config = parse_with_overrides::<Self>(&text, overrides)?;
        config.env.inline_files()?;
        config.validate()?;
        Ok(config)
    }

    pub fn to_toml(&self) -> Result<String, ConfigError> {
        Ok(toml::to_string(self)?)
    }

    /// Number of layers K (1 without `[[layers]]`).
    pub fn num_layers(&self) -> usize {
        self.layers.as_ref().map_or(1, |l| l.len().max(1))
    }

    fn layer_entry(&self, k: usize) -> Option<&LayerConfig> {
        self.layers.as_ref().and_then(|l| l.get(k.wrapping_sub(1)))
    }

    /// Base-environment steps one decision of layer `k` (1-based) costs: the product, over
    /// the layers below, of the steps of layer `j` a decision of layer `j + 1` holds
    /// (`prod_{j<k} T_j` where no layer sets `hold`).
    pub fn base_steps_per_decision(&self, k: usize) -> usize {
        (1..k)
            .map(|j| {
                self.hold(j + 1).unwrap_or_else(|| {
                    self.layer_entry(j)
                        .and_then(|l| l.skill_length)
                        .unwrap_or(self.skills.length)
                })
            })
            .product()
    }

    /// Layer `k`'s `hold`: steps of layer `k - 1` per decision of layer `k`, where set.
    pub fn hold(&self, k: usize) -> Option<usize> {
        self.layer_entry(k).and_then(|l| l.hold)
    }

    /// Layer `k` (1-based) as a one-layer config: what its learner and actors run. Without
    /// `[[layers]]`, layer 1 is this config itself.
    pub fn layer(&self, k: usize) -> Config {
        let mut c = self.clone();
        c.layers = None;
        let Some(l) = self.layer_entry(k) else {
            return c;
        };
        let below = self.base_steps_per_decision(k);
        let t = &self.train;
        c.skills.dim = l.skill_dim.unwrap_or(self.skills.dim);
        c.skills.length = l.skill_length.unwrap_or(self.skills.length);
        c.skills.episode_length = l.episode_length.unwrap_or(self.skills.episode_length);
        c.skills.state_norm = l.state_norm.unwrap_or(self.skills.state_norm);
        c.collect.steps_per_epoch = l
            .env_steps_per_epoch
            .unwrap_or(self.collect.steps_per_epoch)
            / below;
        // Actor batches stay about as long in environment steps as layer 1's.
        c.collect.actor_batch = (self.collect.actor_batch / below).max(1);
        c.train = TrainConfig {
            epochs: l.epochs.unwrap_or(t.epochs),
            stop: l.stop.unwrap_or(t.stop),
            patience: l.patience.unwrap_or(t.patience),
            min_delta: l.min_delta.unwrap_or(t.min_delta),
        };
        if let Some(a) = &l.alpha {
            c.alpha = a.clone();
        }
        if let Some(h) = &l.sac_hidden {
            c.sac.hidden = h.clone();
        }
        if let Some(h) = &l.discriminator_hidden {
            c.discriminator.hidden = h.clone();
        }
        if let Some(obs) = &l.discriminator_obs {
            c.discriminator.obs = obs.clone();
        }
        c
    }

    fn validate_layers(&self) -> Result<(), ConfigError> {
        let Some(layers) = &self.layers else {
            return Ok(());
        };
        if layers.is_empty() {
            return Err(invalid(
                "layers",
                "the list is empty; leave `layers` out to train one layer",
            ));
        }
        let mut below_dim = self.env.action_dim();
        for (i, l) in layers.iter().enumerate() {
            let k = i + 1;
            let err = |key: &str, message: String| ConfigError::Layer {
                layer: k,
                key: key.into(),
                message,
            };
            for (key, v) in [
                ("skill_dim", l.skill_dim),
                ("skill_length", l.skill_length),
                ("hold", l.hold),
                ("episode_length", l.episode_length),
                ("env_steps_per_epoch", l.env_steps_per_epoch),
                ("epochs", l.epochs),
            ] {
                if v == Some(0) {
                    return Err(err(key, "must be at least 1, got 0".into()));
                }
            }
            if let Some(steps) = l
                .env_steps_per_epoch
                .filter(|&v| v > limits::STEPS_PER_EPOCH)
            {
                return Err(err(
                    "env_steps_per_epoch",
                    format!(
                        "{steps} is more than the limit, {}",
                        limits::STEPS_PER_EPOCH
                    ),
                ));
            }
            if let Some(h) = l.hold {
                if k == 1 {
                    return Err(err(
                        "hold",
                        "layer 1 acts on the environment; hold is for a layer above another".into(),
                    ));
                }
                let below = self.layer(k - 1).skills.length;
                if h > below {
                    return Err(err(
                        "hold",
                        format!(
                            "{h} is longer than layer {}'s skills ({below} steps, skill_length)",
                            k - 1
                        ),
                    ));
                }
            }
            if let Some(a) = l.action_dim
                && a != below_dim
            {
                let what = if k == 1 {
                    "the environment's action dimension".to_string()
                } else {
                    format!("layer {}'s skill_dim", k - 1)
                };
                return Err(err(
                    "action_dim",
                    format!("{a} does not match {what}, {below_dim}"),
                ));
            }
            let flat = self.layer(k);
            if k < layers.len() && !flat.skills.prior().is_continuous() {
                return Err(err(
                    "skills.kind",
                    format!(
                        "layer {} acts in this layer's skill space, which must be continuous",
                        k + 1
                    ),
                ));
            }
            let env_steps = l
                .env_steps_per_epoch
                .unwrap_or(self.collect.steps_per_epoch);
            let unit = self.base_steps_per_decision(k) * self.collect.num_envs;
            if !env_steps.is_multiple_of(unit) {
                return Err(err(
                    "env_steps_per_epoch",
                    format!(
                        "{env_steps} is not a multiple of {unit} (base steps per decision {} x collect.num_envs {})",
                        self.base_steps_per_decision(k),
                        self.collect.num_envs
                    ),
                ));
            }
            flat.validate().map_err(|e| match e {
                ConfigError::Invalid { key, message } => err(&key, message),
                other => other,
            })?;
            below_dim = flat.skills.prior().input_dim();
        }
        Ok(())
    }

    /// What the discriminator sees (`discriminator.obs` resolved against the environment).
    pub fn disc_selector(&self) -> Result<Selector, ConfigError> {
        Ok(Selector::new(
            "discriminator.obs",
            &self.discriminator.obs,
            &self.env,
        )?)
    }

    /// What coverage counts cells of (`eval.part`).
    pub fn coverage_selector(&self) -> Result<Selector, ConfigError> {
        match &self.eval.part {
            Some(spec) => Ok(Selector::new("eval.part", spec, &self.env)?),
            None => Ok(Selector::first_part(&self.env)),
        }
    }

    /// The further parts `summary.json` reports (`eval.also`), each with its name.
    pub fn also_selectors(&self) -> Result<Vec<(String, Selector)>, ConfigError> {
        self.eval
            .also
            .iter()
            .map(|spec| {
                Ok((
                    spec.names().join("+"),
                    Selector::new("eval.also", spec, &self.env)?,
                ))
            })
            .collect()
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.env.validate()?;
        self.disc_selector()?;
        self.coverage_selector()?;
        self.also_selectors()?;
        let s = &self.skills;
        match s.kind {
            SkillKind::Continuous | SkillKind::Sphere if s.dim == 0 => {
                return Err(invalid("skills.dim", "must be at least 1"));
            }
            SkillKind::Discrete if s.count < 2 => {
                return Err(invalid(
                    "skills.count",
                    "a discrete prior needs at least 2 skills",
                ));
            }
            _ => {}
        }
        positive("skills.length", s.length)?;
        positive("skills.episode_length", s.episode_length)?;
        use limits as l;
        let c = &self.collect;
        for (key, v, max) in [
            ("skills.dim", s.dim, l::SKILL_DIM),
            ("skills.count", s.count, l::SKILL_COUNT),
            ("skills.length", s.length, l::SKILL_LENGTH),
            ("skills.episode_length", s.episode_length, l::SKILL_LENGTH),
            (
                "collect.steps_per_epoch",
                c.steps_per_epoch,
                l::STEPS_PER_EPOCH,
            ),
            ("collect.num_envs", c.num_envs, l::NUM_ENVS),
            ("collect.actor_batch", c.actor_batch, l::STEPS_PER_EPOCH),
            ("collect.env_threads", c.env_threads, l::ENV_THREADS),
            ("collect.lockstep_actors", c.lockstep_actors, l::ACTORS),
            ("learner_threads", self.learner_threads, l::ENV_THREADS),
            ("train.epochs", self.train.epochs, l::EPOCHS),
            ("train.patience", self.train.patience, l::EPOCHS),
            (
                "discriminator.steps",
                self.discriminator.steps,
                l::GRADIENT_STEPS,
            ),
            (
                "discriminator.batch_size",
                self.discriminator.batch_size,
                l::BATCH_SIZE,
            ),
            ("sac.steps", self.sac.steps, l::GRADIENT_STEPS),
            ("sac.batch_size", self.sac.batch_size, l::BATCH_SIZE),
            (
                "reward.prior_samples",
                self.reward.prior_samples,
                l::PRIOR_SAMPLES,
            ),
            ("eval.rollouts", self.eval.rollouts, l::EVAL_ROLLOUTS),
            ("eval.every", self.eval.every, l::EPOCHS),
            ("checkpoint.every", self.checkpoint.every, l::EPOCHS),
            ("checkpoint.keep", self.checkpoint.keep, l::CHECKPOINTS_KEPT),
            (
                "layers",
                self.layers.as_ref().map_or(0, Vec::len),
                l::LAYERS,
            ),
        ] {
            at_most(key, v, max)?;
        }
        positive("collect.steps_per_epoch", self.collect.steps_per_epoch)?;
        positive("collect.num_envs", self.collect.num_envs)?;
        positive("collect.actor_batch", self.collect.actor_batch)?;
        positive("collect.env_threads", self.collect.env_threads)?;
        positive("learner_threads", self.learner_threads)?;
        if !self
            .collect
            .steps_per_epoch
            .is_multiple_of(self.collect.num_envs)
        {
            return Err(invalid(
                "collect.steps_per_epoch",
                format!(
                    "must be a multiple of collect.num_envs ({})",
                    self.collect.num_envs
                ),
            ));
        }
        let lockstep = self.collect.lockstep_actors;
        if lockstep > self.collect.steps_per_epoch {
            return Err(invalid(
                "collect.lockstep_actors",
                format!(
                    "{lockstep} actors cannot each collect a share of collect.steps_per_epoch \
                     ({})",
                    self.collect.steps_per_epoch
                ),
            ));
        }
        if lockstep > 0 && self.sac.publish_every != 0 {
            return Err(invalid(
                "collect.lockstep_actors",
                "needs sac.publish_every = 0: in lockstep the policy goes out once per epoch",
            ));
        }
        positive("train.epochs", self.train.epochs)?;
        if self.train.stop == StopRule::Patience {
            positive("train.patience", self.train.patience)?;
        }
        if !(self.train.min_delta >= 0.0 && self.train.min_delta.is_finite()) {
            return Err(invalid(
                "train.min_delta",
                format!("must be >= 0, got {}", self.train.min_delta),
            ));
        }
        let d = &self.discriminator;
        hidden("discriminator.hidden", &d.hidden)?;
        rate("discriminator.lr", d.lr)?;
        positive("discriminator.batch_size", d.batch_size)?;
        positive("discriminator.buffer_size", d.buffer_size)?;
        if d.batch_size > d.buffer_size {
            return Err(invalid(
                "discriminator.batch_size",
                format!(
                    "{} is larger than discriminator.buffer_size ({})",
                    d.batch_size, d.buffer_size
                ),
            ));
        }
        if !(d.sigma > 0.0 && d.sigma.is_finite()) {
            return Err(invalid(
                "discriminator.sigma",
                format!("must be positive, got {}", d.sigma),
            ));
        }
        match (self.objective, s.kind) {
            (Objective::Metra, SkillKind::Sphere) => {
                let m = &self.metra;
                if !(m.dual_init > 0.0 && m.dual_init.is_finite()) {
                    return Err(invalid(
                        "metra.dual_init",
                        format!("must be positive, got {}", m.dual_init),
                    ));
                }
                rate("metra.dual_lr", m.dual_lr)?;
                if !(m.slack >= 0.0 && m.slack < 1.0) {
                    return Err(invalid(
                        "metra.slack",
                        format!("must be in [0, 1), got {}", m.slack),
                    ));
                }
                if !(m.density_min_std > 0.0 && m.density_min_std.is_finite()) {
                    return Err(invalid(
                        "metra.density_min_std",
                        format!("must be positive, got {}", m.density_min_std),
                    ));
                }
            }
            (Objective::Metra, kind) => {
                return Err(invalid(
                    "skills.kind",
                    format!(
                        "objective = \"metra\" needs \"sphere\" (unit-length z, as its reward \
                         (phi(s') - phi(s))^T z assumes), got {kind:?}"
                    ),
                ));
            }
            (Objective::Cdiayn, SkillKind::Sphere) => {
                return Err(invalid(
                    "skills.kind",
                    "\"sphere\" is METRA's prior (objective = \"metra\"); cDIAYN's \
                     discriminator is a density on [-1, 1]^d: use \"continuous\"",
                ));
            }
            (Objective::Cdiayn, _) => {
                if matches!(self.reward.kind, RewardKind::Thesis | RewardKind::Expected) {
                    positive("reward.prior_samples", self.reward.prior_samples)?;
                }
                if self.metra.distance == MetraDistance::Controllability {
                    return Err(invalid(
                        "metra.distance",
                        "\"controllability\" bounds METRA's phi (objective = \"metra\"); \
                         cDIAYN has no distance to bound",
                    ));
                }
            }
        }
        self.sac.validate()?;
        self.alpha.validate()?;
        positive("eval.rollouts", self.eval.rollouts)?;
        if !(self.eval.cell > 0.0 && self.eval.cell.is_finite()) {
            return Err(invalid(
                "eval.cell",
                format!("must be positive, got {}", self.eval.cell),
            ));
        }
        positive("eval.every", self.eval.every)?;
        positive("checkpoint.every", self.checkpoint.every)?;
        positive("checkpoint.keep", self.checkpoint.keep)?;
        let memory = self.memory_estimate();
        if memory.total() > limits::MEMORY_BYTES {
            let key = [
                (memory.buffers, "sac.buffer_size"),
                (memory.networks, "sac.hidden"),
                (memory.prior, "reward.prior_samples"),
                (memory.environments, "collect.num_envs"),
            ]
            .into_iter()
            .max_by_key(|(bytes, _)| *bytes)
            .map_or("sac.buffer_size", |(_, key)| key);
            return Err(invalid(
                key,
                format!(
                    "the learner would need {memory}, more than the {} GiB limit",
                    limits::MEMORY_BYTES >> 30
                ),
            ));
        }
        self.validate_layers()
    }

    /// What the learner of this (one-layer) config allocates, roughly from above: buffers
    /// full, networks with Adam's moments and a minibatch's activations.
    pub fn memory_estimate(&self) -> MemoryEstimate {
        const F32: u64 = 4;
        let obs = self.env.obs_dim() as u64;
        let act = self.env.action_dim().max(self.skills.dim) as u64;
        let z = self.skills.prior().input_dim() as u64;
        let (q, d) = (&self.sac, &self.discriminator);
        // A transition: observation, next observation, skill, action, reward, done, s0.
        let row = (3 * obs + z + act + 2) * F32;
        let buffers = (q.buffer_size as u64)
            .saturating_mul(row)
            .saturating_add((d.buffer_size as u64).saturating_mul((obs + z) * F32));
        let policy_in = (obs + z) as usize;
        let params = mlp_parameters(policy_in, &q.hidden, 2 * act as usize)
            .saturating_add(
                mlp_parameters(policy_in + act as usize, &q.hidden, 1).saturating_mul(4),
            )
            .saturating_add(mlp_parameters(obs as usize, &d.hidden, 2 * z as usize));
        let widest = q.hidden.iter().chain(&d.hidden).copied().max().unwrap_or(1) as u64;
        let layers = (q.hidden.len() + d.hidden.len()) as u64 + 2;
        let batch = q.batch_size.max(d.batch_size) as u64;
        // Forward and backward of the five networks keep a few copies of each layer.
        let activations = batch
            .saturating_mul(widest)
            .saturating_mul(layers)
            .saturating_mul(5 * 4 * F32);
        let networks = params.saturating_mul(3 * F32).saturating_add(activations);
        let prior = (self.reward.prior_samples as u64).saturating_mul(z * F32);
        let per_env: u64 = if self.env.kind().is_mujoco() {
            8 << 20
        } else {
            4 << 10
        };
        let environments = (self.collect.num_envs as u64).saturating_mul(per_env);
        MemoryEstimate {
            buffers,
            networks,
            prior,
            environments,
        }
    }
}

/// Every float in the tree is finite: TOML can spell `inf` and `nan`, and no key means them.
fn check_finite(key: &str, value: &toml::Value) -> Result<(), ConfigError> {
    let join = |part: &str| match key {
        "" => part.to_string(),
        _ => format!("{key}.{part}"),
    };
    match value {
        toml::Value::Float(v) if !v.is_finite() => {
            Err(invalid(key, format!("must be finite, got {v}")))
        }
        toml::Value::Table(t) => t.iter().try_for_each(|(k, v)| check_finite(&join(k), v)),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .try_for_each(|(i, v)| check_finite(&format!("{key}[{i}]"), v)),
        _ => Ok(()),
    }
}

fn at_most(key: &str, v: usize, max: usize) -> Result<(), ConfigError> {
    if v > max {
        Err(invalid(key, format!("{v} is more than the limit, {max}")))
    } else {
        Ok(())
    }
}

pub(crate) fn positive(key: &str, v: usize) -> Result<(), ConfigError> {
    if v == 0 {
        Err(invalid(key, "must be at least 1, got 0"))
    } else {
        Ok(())
    }
}

fn rate(key: &str, v: f64) -> Result<(), ConfigError> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("must be positive and finite, got {v}"),
        ))
    }
}

fn hidden(key: &str, sizes: &[usize]) -> Result<(), ConfigError> {
    if sizes.contains(&0) {
        return Err(invalid(key, "hidden widths must be at least 1"));
    }
    at_most(key, sizes.len(), limits::HIDDEN_LAYERS)?;
    match sizes.iter().find(|&&w| w > limits::HIDDEN_WIDTH) {
        Some(w) => Err(invalid(
            key,
            format!("width {w} is more than the limit, {}", limits::HIDDEN_WIDTH),
        )),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str, sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_toml(text, &sets).unwrap_err().to_string()
    }

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let c = Config::from_toml("", &[]).unwrap();
        assert_eq!(c, Config::default());
        assert_eq!(Config::from_toml(&c.to_toml().unwrap(), &[]).unwrap(), c);
    }

    #[test]
    fn the_shipped_default_config_is_the_built_in_default() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/nav2d.toml");
        assert_eq!(Config::load(&path, &[]).unwrap(), Config::default());
    }

    #[test]
    fn unknown_keys_are_named() {
        assert!(err("[sac]\nlearning_rate = 1.0\n", &[]).contains("learning_rate"));
        assert!(err("bogus = 1\n", &[]).contains("bogus"));
        assert!(err("[env]\nkind = \"nav\"\nspeed = 2\n", &[]).contains("speed"));
        assert!(err("", &["sac.nope=3"]).contains("nope"));
        let e = err("", &["sac.log_std_bound=\"squash\""]);
        assert!(
            e.contains("squash") && e.contains("tanh") && e.contains("clip"),
            "{e}"
        );
    }

    #[test]
    fn overrides_are_bounded_before_they_are_applied() {
        // 20,000 dotted parts once overflowed the stack of whoever parsed them.
        let deep = format!("{}=1", vec!["a"; 20_000].join("."));
        let e = Config::from_toml("", &[deep]).unwrap_err();
        assert!(matches!(e, ConfigError::TooLarge(_)), "{e}");
        assert!(e.to_string().len() < 300, "{e}");
        let deep = format!("{}=1", vec!["a"; 2000].join("."));
        let e = Config::from_toml("", &[deep]).unwrap_err().to_string();
        assert!(e.contains("2000 dotted parts") && e.len() < 300, "{e}");
        let many = vec!["seed=2".to_string(); limits::OVERRIDES + 1];
        assert!(matches!(
            Config::from_toml("", &many),
            Err(ConfigError::TooLarge(_))
        ));
        let long = format!("seed={}", "9".repeat(limits::OVERRIDE_BYTES));
        let e = Config::from_toml("", &[long]).unwrap_err().to_string();
        assert!(e.len() < 300, "{e}");
        let no_equals = "x".repeat(3000);
        let e = Config::from_toml("", &[no_equals]).unwrap_err().to_string();
        assert!(e.len() < 300, "the input is not echoed whole: {e}");
        let text = "#".repeat(limits::CONFIG_BYTES + 1);
        assert!(matches!(
            Config::from_toml(&text, &[]),
            Err(ConfigError::TooLarge(_))
        ));
        // A malformed 3 MB line would come back in the parser's message.
        let line = format!("seed = {}", "x".repeat(500_000));
        let e = Config::from_toml(&line, &[]).unwrap_err().to_string();
        assert!(e.len() < 1200, "{} bytes", e.len());
    }

    #[test]
    fn non_finite_floats_and_counts_past_their_limits_are_refused_by_key() {
        for (set, key) in [
            ("sac.log_std_min=-inf", "sac.log_std_min"),
            ("env.start=[nan, nan]", "env.start[0]"),
            ("sac.lr=inf", "sac.lr"),
            ("train.epochs=1000000000", "train.epochs"),
            ("collect.num_envs=100000", "collect.num_envs"),
            (
                "collect.steps_per_epoch=1000000000000",
                "collect.steps_per_epoch",
            ),
            ("reward.prior_samples=1000000000000", "reward.prior_samples"),
            ("sac.hidden=[100000, 100000]", "sac.hidden"),
        ] {
            let e = err("", &[set]);
            assert!(e.contains(&format!("`{key}`")), "{set}: {e}");
        }
    }

    #[test]
    fn a_run_that_would_not_fit_in_memory_is_refused_with_the_estimate() {
        let c = Config::default();
        let m = c.memory_estimate();
        assert!(m.total() < 64 << 20, "the default is small: {m}");
        // Each width is within its limit; together the five networks need about 47 GiB of
        // parameters and Adam state.
        let e = err("", &["sac.hidden=[16384, 16384, 16384, 16384]"]);
        assert!(
            e.contains("`sac.hidden`") && e.contains("GiB limit") && e.contains("networks"),
            "{e}"
        );
        let e = err(
            "",
            &[
                "sac.buffer_size=2000000000",
                "discriminator.buffer_size=1000",
            ],
        );
        assert!(
            e.contains("`sac.buffer_size`") && e.contains("buffers"),
            "{e}"
        );
    }

    #[test]
    fn metra_needs_unit_skills_and_cdiayn_refuses_them() {
        let e = err("objective = \"metra\"", &[]);
        assert!(e.contains("skills.kind") && e.contains("sphere"), "{e}");
        let e = err("", &["skills.kind=sphere"]);
        assert!(e.contains("skills.kind") && e.contains("metra"), "{e}");
        let e = err("", &["metra.distance=controllability"]);
        assert!(
            e.contains("metra.distance") && e.contains("objective"),
            "{e}"
        );
        let metra = ["objective=metra", "skills.kind=sphere"];
        let c = Config::from_toml("", &metra.map(String::from)).unwrap();
        assert_eq!(c.objective, Objective::Metra);
        assert_eq!(c.skills.prior(), SkillPrior::Sphere { dim: 2 });
        for (set, key) in [
            ("metra.dual_init=0", "metra.dual_init"),
            ("metra.dual_lr=-1", "metra.dual_lr"),
            ("metra.slack=1.5", "metra.slack"),
            ("metra.density_min_std=0", "metra.density_min_std"),
            ("metra.distance=euclid", "metra.distance"),
        ] {
            let e = err("", &[metra[0], metra[1], set]);
            assert!(e.contains(key), "{set}: {e}");
        }
        assert!(err("", &["eval.also=nowhere"]).contains("eval.also"));
    }

    #[test]
    fn lockstep_shares_cover_the_epoch_and_impossible_lockstep_is_refused() {
        let sets = ["collect.steps_per_epoch=1001", "collect.lockstep_actors=3"].map(String::from);
        let c = Config::from_toml("", &sets).unwrap().collect;
        let shares: Vec<_> = (0..4).map(|a| c.lockstep_share(a)).collect();
        assert_eq!(shares, [Some(334), Some(334), Some(333), None]);
        assert_eq!(CollectConfig::default().lockstep_share(0), None);
        let e = err(
            "",
            &["collect.steps_per_epoch=4", "collect.lockstep_actors=5"],
        );
        assert!(
            e.contains("collect.lockstep_actors") && e.contains("(4)"),
            "{e}"
        );
        let e = err("", &["collect.lockstep_actors=2", "sac.publish_every=16"]);
        assert!(e.contains("sac.publish_every = 0"), "{e}");
    }

    #[test]
    fn impossible_values_are_rejected_with_their_key() {
        let e = err("", &["env.delta=0"]);
        assert!(e.contains("env.delta"), "{e}");
        assert!(err("", &["env.delta=-0.5"]).contains("env.delta"));
        assert!(err("", &["skills.length=0"]).contains("skills.length"));
        assert!(err("", &["reward.prior_samples=0"]).contains("reward.prior_samples"));
        assert!(err("", &["sac.batch_size=2000"]).contains("sac.batch_size"));
        assert!(err("", &["discriminator.batch_size=5000"]).contains("discriminator.batch_size"));
        assert!(err("", &["skills.dim=0"]).contains("skills.dim"));
        assert!(err("", &["sac.gamma=1.5"]).contains("sac.gamma"));
        assert!(
            err("", &["collect.steps_per_epoch=1001", "collect.num_envs=4"])
                .contains("collect.steps_per_epoch")
        );
    }

    const TWO_LAYERS: &str = "[[layers]]\nskill_dim = 2\nskill_length = 10\nepisode_length = 10\n\n[[layers]]\nskill_dim = 3\nskill_length = 10\nepisode_length = 10\nepochs = 7\nsac_hidden = [32]\n";

    #[test]
    fn one_layer_is_the_config_itself_and_layers_flatten_with_top_level_defaults() {
        let c = Config::default();
        assert_eq!(c.num_layers(), 1);
        assert_eq!(c.layer(1), c);
        let c = Config::from_toml(TWO_LAYERS, &[]).unwrap();
        assert_eq!(c.num_layers(), 2);
        assert_eq!(Config::from_toml(&c.to_toml().unwrap(), &[]).unwrap(), c);
        let (l1, l2) = (c.layer(1), c.layer(2));
        assert_eq!(
            (
                l1.skills.length,
                l1.collect.steps_per_epoch,
                l1.train.epochs,
                l1.layers.clone()
            ),
            (10, 1000, 50, None)
        );
        assert_eq!(
            (
                l2.skills.dim,
                l2.collect.steps_per_epoch,
                l2.collect.actor_batch,
                l2.train.epochs,
                l2.sac.hidden.clone()
            ),
            (3, 100, 20, 7, vec![32])
        );
        assert_eq!(l2.discriminator.hidden, c.discriminator.hidden);
        assert_eq!(c.base_steps_per_decision(2), 10);
        let c = Config::from_toml(
            &format!("{TWO_LAYERS}discriminator_obs = \"obs[1:2]\"\n"),
            &[],
        )
        .unwrap();
        assert_eq!(c.layer(1).discriminator.obs, c.discriminator.obs);
        assert_eq!(c.layer(2).discriminator.obs, PartSpec::from("obs[1:2]"));
        let held = Config::from_toml(&format!("{TWO_LAYERS}hold = 5\n"), &[]).unwrap();
        assert_eq!(
            (held.hold(2), held.base_steps_per_decision(2)),
            (Some(5), 5)
        );
        assert_eq!(
            (held.hold(1), held.layer(2).collect.steps_per_epoch),
            (None, 200)
        );
    }

    #[test]
    fn impossible_layers_are_named() {
        let e = err("layers = []\n", &[]);
        assert!(e.contains("`layers`") && e.contains("empty"), "{e}");
        let e = err(&format!("{TWO_LAYERS}action_dim = 4\n"), &[]);
        assert!(
            e.contains("layer 2")
                && e.contains("action_dim")
                && e.contains("layer 1's skill_dim, 2"),
            "{e}"
        );
        let e = err("[[layers]]\naction_dim = 3\n", &[]);
        assert!(e.contains("environment's action dimension, 2"), "{e}");
        let e = err("[[layers]]\nskill_length = 7\n[[layers]]\n", &[]);
        assert!(
            e.contains("layer 2")
                && e.contains("env_steps_per_epoch")
                && e.contains("multiple of 7"),
            "{e}"
        );
        let e = err("[[layers]]\nhold = 5\n[[layers]]\n", &[]);
        assert!(e.contains("layer 1") && e.contains("hold"), "{e}");
        for (hold, says) in [(11, "longer than layer 1's skills (10"), (0, "at least 1")] {
            let e = err(&format!("{TWO_LAYERS}hold = {hold}\n"), &[]);
            assert!(
                e.contains("layer 2") && e.contains("hold") && e.contains(says),
                "{e}"
            );
        }
        let e = err("[[layers]]\nskill_length = 0\n", &[]);
        assert!(e.contains("layer 1") && e.contains("skill_length"), "{e}");
        let e = err(
            "[skills]\nkind = \"discrete\"\n[[layers]]\n[[layers]]\n",
            &[],
        );
        assert!(e.contains("layer 1") && e.contains("continuous"), "{e}");
        let e = err("[[layers]]\nsac_hidden = [0]\n", &[]);
        assert!(e.contains("layer 1") && e.contains("sac.hidden"), "{e}");
        let e = err(&format!("{TWO_LAYERS}discriminator_obs = \"hand\"\n"), &[]);
        assert!(
            e.contains("layer 2") && e.contains("discriminator.obs") && e.contains("hand"),
            "{e}"
        );
        assert!(err("[[layers]]\nbogus = 1\n", &[]).contains("bogus"));
        assert!(err("", &["train.stop=patience", "train.patience=0"]).contains("train.patience"));
    }

    #[test]
    fn overrides_take_toml_values_and_bare_strings() {
        let c = Config::from_toml(
            "",
            &[
                "sac.lr=1e-3".into(),
                "skills.kind=discrete".into(),
                "discriminator.hidden=[64, 64]".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.sac.lr, 1e-3);
        assert_eq!(c.skills.kind, SkillKind::Discrete);
        assert_eq!(c.discriminator.hidden, vec![64, 64]);
        assert!(matches!(
            Config::from_toml("", &["sac.lr".into()]),
            Err(ConfigError::Override(_))
        ));
    }
}
