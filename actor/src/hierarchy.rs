//! Frozen lower layers (thesis Algorithm 2): layer `k` acts in layer `k-1`'s skill space.
//!
//! ```text
//! act(level j, z):                     // one decision of layer j+1, z in [-1, 1]^{d_j}
//!     if T_j steps have passed since s0_j: s0_j = s
//!     repeat K_{j+1} times:             // layer j+1's hold, T_j by default
//!         a = pi_j(. | x = s - s0_j, z) // batched over the environments
//!         if j == 1 { s = env.step(a) } else { act(level j-1, a) }
//! ```
//! So one decision of the layer above the stack costs `prod_j K_{j+1}` base steps
//! (`prod_j T_j` without holds). Every lower skill is measured from its own `s0`, kept for its
//! T_j steps ([`Origin`]); lower layers act stochastically, as they were trained, unless
//! `hierarchy.lower_actions = "mean"`.
//!
//! A frozen layer travels as one safetensors blob (the file format is
//! `strata_core::frozen`'s); [`FrozenLayer::from_blob`] refuses a blob whose checksum differs,
//! so corrupted weights are never executed.

use crate::env::Environment;
use crate::state_norm::normalise;
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use strata_core::config::LowerActions;
use strata_core::frozen::{FrozenDir, FrozenError, FrozenMeta, META_KEY};
use strata_core::{Rng, SkillPrior};
use strata_nn::{Policy, WeightsError};

#[derive(Debug, thiserror::Error)]
pub enum FrozenLayerError {
    #[error(transparent)]
    Format(#[from] FrozenError),
    #[error("frozen layer {layer}: {source}")]
    Weights { layer: usize, source: WeightsError },
    #[error("frozen layer {layer}: {source}")]
    Tensors {
        layer: usize,
        source: candle_core::Error,
    },
    #[error("frozen layer {layer}: writing the blob: {source}")]
    Serialise {
        layer: usize,
        source: safetensors::SafeTensorError,
    },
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
    pub fn new(meta: FrozenMeta, weights: &[(String, Tensor)]) -> Result<Self, FrozenLayerError> {
        let layer = meta.layer;
        let policy = Policy::new(
            meta.obs_dim + meta.skill_dim,
            meta.action_dim,
            &meta.hidden,
            meta.log_std,
            1.0,
            &mut Rng::new(0),
        )
        .map_err(|source| FrozenLayerError::Tensors { layer, source })?;
        policy
            .set_weights(weights)
            .map_err(|source| FrozenLayerError::Weights { layer, source })?;
        Ok(Self { meta, policy })
    }

    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// The blob's bytes: the policy tensors with the description as metadata.
    pub fn to_blob(&self) -> Result<Vec<u8>, FrozenLayerError> {
        let layer = self.meta.layer;
        let weights = self
            .policy
            .weights()
            .map_err(|source| FrozenLayerError::Tensors { layer, source })?;
        // A struct of numbers and a list: it always serialises.
        let meta = serde_json::to_string(&self.meta).unwrap_or_default();
        safetensors::serialize(
            weights.iter().map(|(n, t)| (n.as_str(), t)),
            Some(HashMap::from([(META_KEY.to_string(), meta)])),
        )
        .map_err(|source| FrozenLayerError::Serialise { layer, source })
    }

    /// Read a blob after checking it against the checksum it was registered with.
    pub fn from_blob(
        layer: usize,
        bytes: &[u8],
        expected_checksum: u64,
    ) -> Result<Self, FrozenLayerError> {
        let meta = FrozenMeta::read(layer, bytes, expected_checksum)?;
        let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)
            .map_err(|source| FrozenLayerError::Tensors { layer, source })?;
        Self::new(meta, &tensors.into_iter().collect::<Vec<_>>())
    }

    /// Write this layer's blob into a run's `frozen/` and list it there.
    pub fn freeze_into(
        &self,
        dir: &FrozenDir,
    ) -> Result<strata_core::frozen::FrozenEntry, FrozenLayerError> {
        Ok(dir.write(self.meta.layer, &self.to_blob()?, self.meta.policy_version)?)
    }
}

/// Load and check layers `1..=count` of a run's `frozen/`.
pub fn load_frozen(dir: &FrozenDir, count: usize) -> Result<Vec<FrozenLayer>, FrozenLayerError> {
    dir.blobs(count)?
        .iter()
        .enumerate()
        .map(|(i, (bytes, checksum))| FrozenLayer::from_blob(i + 1, bytes, *checksum))
        .collect()
}

/// Sees environment `i` and the base action it took after each of its base steps.
pub type OnBaseStep<'a> = dyn FnMut(usize, &[f32], &dyn Environment) + 'a;

/// What one decision of the layer above a stack acts on.
pub struct Stepping<'a> {
    /// The environments stepped together.
    pub envs: &'a mut [Box<dyn Environment>],
    /// Their current observations, updated in place.
    pub obs: &'a mut [Vec<f32>],
    /// The lower layers' action noise.
    pub rng: &'a mut Rng,
    /// Threads that step the base environments (the policy forwards stay on this one; the
    /// result does not depend on it).
    pub threads: usize,
    pub on_base_step: &'a mut OnBaseStep<'a>,
}

/// The frozen layers below the one being trained, bottom first (empty: a flat run).
#[derive(Debug, Default)]
pub struct FrozenStack {
    layers: Vec<FrozenLayer>,
    lower_actions: LowerActions,
    /// Steps of the top layer per decision of the layer above (`[[layers]] hold`, a task
    /// manager's K), where they are not the top layer's skill length.
    hold: Option<usize>,
}

/// Where each layer's current skills started, for decisions that hold a skill fewer steps
/// than its length (`[[layers]] hold`, [`FrozenStack::holding`]): a layer's state origin
/// `s0` is kept for its own skill length T, as it was trained (T steps from one origin),
/// rather than taken anew with every `z` (which shows a moving body as one at rest). METRA's
/// controller changes `z` the same way. Where every decision runs whole skills, each origin
/// is taken anew at every decision.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Origin {
    /// One per layer of the stack, bottom first. Absent in checkpoints written before holds
    /// below the top layer: the origins are taken anew at the first decision.
    #[serde(default)]
    levels: Vec<Kept>,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Kept {
    s0: Vec<Vec<f32>>,
    /// The layer's steps since each `s0`.
    age: Vec<usize>,
    /// The environments' features at each `s0` (what a discriminator measures from there).
    features: Vec<Vec<f32>>,
}

impl Origin {
    /// Forget every environment's origins (a new episode for all).
    pub fn clear(&mut self) {
        self.levels.clear();
    }

    /// Forget environment `i`'s origins (its new episode).
    pub fn forget(&mut self, i: usize) {
        for kept in &mut self.levels {
            if let Some(s0) = kept.s0.get_mut(i) {
                s0.clear();
            }
        }
    }
}

impl FrozenStack {
    /// Check that each layer acts in the skill space of the one below and sees the base
    /// observation.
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
            hold: None,
        })
    }

    /// The layer above holds each of its actions `steps` steps of the top layer (`None`: the
    /// top layer's skill length).
    pub fn holding(mut self, steps: Option<usize>) -> Self {
        self.hold = steps;
        self
    }

    /// Steps of stack layer `level` (1-based) per action given to it: the hold of the layer
    /// above it, or its own skill length.
    fn steps_of(&self, level: usize) -> usize {
        let hold = match self.layers.get(level) {
            Some(above) => above.meta.hold,
            None => self.hold,
        };
        hold.unwrap_or(self.layers[level - 1].meta.skill_length)
    }

    /// The action dimension of the layer above the stack.
    pub fn action_dim(&self, base_action_dim: usize) -> usize {
        self.layers
            .last()
            .map_or(base_action_dim, |l| l.meta.skill_dim)
    }

    /// Base environment steps one decision of the layer above costs.
    pub fn base_steps_per_decision(&self) -> usize {
        (1..=self.layers.len()).map(|l| self.steps_of(l)).product()
    }

    /// One decision of the layer above for the environments `at.envs[..at.obs.len()]`;
    /// `actions` holds one row per environment. Each layer's skills are measured from the
    /// origins in `origin`, kept across decisions for that layer's skill length.
    pub fn step(
        &self,
        at: &mut Stepping,
        actions: &[f32],
        origin: &mut Origin,
    ) -> candle_core::Result<()> {
        origin.levels.resize_with(self.layers.len(), Kept::default);
        self.act(self.layers.len(), at, actions, origin)
    }

    /// The features of environment `i` at the origin its next decision measures from, where
    /// that decision keeps the top layer's origin (`None`: it starts a new one where the
    /// body is).
    pub fn kept_origin<'a>(&self, origin: &'a Origin, i: usize) -> Option<&'a [f32]> {
        let t = self.layers.last()?.meta.skill_length;
        let kept = origin.levels.get(self.layers.len() - 1)?;
        let alive = !kept.s0.get(i)?.is_empty() && *kept.age.get(i)? < t;
        let features = kept.features.get(i).filter(|f| !f.is_empty());
        features.filter(|_| alive).map(Vec::as_slice)
    }

    /// `level` layers remain below the actions given.
    fn act(
        &self,
        level: usize,
        at: &mut Stepping,
        actions: &[f32],
        origin: &mut Origin,
    ) -> candle_core::Result<()> {
        let n = at.obs.len();
        if level == 0 {
            step_base(&mut at.envs[..n], at.obs, actions, at.threads);
            let m = actions.len() / n.max(1);
            for (i, env) in at.envs[..n].iter().enumerate() {
                (at.on_base_step)(i, &actions[i * m..(i + 1) * m], env.as_ref());
            }
            return Ok(());
        }
        let layer = &self.layers[level - 1];
        let d = layer.meta.skill_dim;
        let steps = self.steps_of(level);
        let kept = &mut origin.levels[level - 1];
        // Grown, never shortened: a decision of only the first environments keeps the
        // others' origins.
        if kept.s0.len() < n {
            kept.s0.resize(n, Vec::new());
            kept.age.resize(n, 0);
            kept.features.resize(n, Vec::new());
        }
        for (i, obs) in at.obs.iter().enumerate() {
            if kept.s0[i].is_empty() || kept.age[i] >= layer.meta.skill_length {
                (kept.s0[i], kept.age[i]) = (obs.clone(), 0);
                kept.features[i] = at.envs[i].features();
            }
            kept.age[i] += steps;
        }
        let s0 = kept.s0[..n].to_vec();
        let sample = matches!(self.lower_actions, LowerActions::Sample);
        // A unit-sphere layer follows the direction of the action it is given.
        let skills: Vec<f32> = if layer.meta.unit_skills {
            let sphere = SkillPrior::Sphere { dim: d };
            actions
                .chunks_exact(d)
                .flat_map(|a| sphere.skill_of_action(a))
                .collect()
        } else {
            actions.to_vec()
        };
        for _ in 0..steps {
            let inputs: Vec<f32> = at
                .obs
                .iter()
                .zip(&s0)
                .zip(skills.chunks_exact(d))
                .flat_map(|((o, s0), z)| {
                    normalise(o, s0, layer.meta.state_norm)
                        .into_iter()
                        .chain(z.iter().copied())
                })
                .collect();
            let lower = layer
                .policy
                .act(inputs, n, sample.then_some(&mut *at.rng))?;
            self.act(level - 1, at, &lower, origin)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvError, Nav};
    use std::sync::Arc;
    use strata_core::checksum::fnv1a;
    use strata_core::config::LogStd;
    use strata_core::env::{EnvConfig, NavConfig, Selector};
    use strata_core::run_dir::RunDir;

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
            hold: None,
            state_norm: true,
            unit_skills: false,
            hidden: vec![8],
            log_std: LogStd::default(),
            policy_version: 7,
        };
        let policy = Policy::new(
            2 + skill_dim,
            action_dim,
            &[8],
            LogStd::default(),
            1.0,
            &mut Rng::new(seed),
        )
        .unwrap();
        FrozenLayer::new(meta, &policy.weights().unwrap()).unwrap()
    }

    /// One 2dNav without walls.
    fn unbounded_nav() -> Vec<Box<dyn Environment>> {
        vec![Box::new(
            Nav::new(NavConfig {
                unbounded: true,
                ..Default::default()
            })
            .unwrap(),
        )]
    }

    /// The base positions `decide` walks one unbounded nav environment through from the
    /// origin, with `origin` as the stack's kept origins.
    fn walk(origin: &mut Origin, decide: impl FnOnce(&mut Stepping, &mut Origin)) -> Vec<Vec<f32>> {
        let mut envs = unbounded_nav();
        let mut obs = vec![vec![0.0, 0.0]];
        let mut path = Vec::new();
        let mut record = |_: usize, _: &[f32], e: &dyn Environment| path.push(e.features());
        let mut rng = Rng::new(1);
        let mut at = Stepping {
            envs: &mut envs,
            obs: &mut obs,
            rng: &mut rng,
            threads: 1,
            on_base_step: &mut record,
        };
        decide(&mut at, origin);
        path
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
        let mut count_steps = |i: usize, _: &[f32], _: &dyn Environment| seen[i] += 1;
        let mut at = Stepping {
            envs: &mut envs,
            obs: &mut obs,
            rng: &mut rng,
            threads: 1,
            on_base_step: &mut count_steps,
        };
        stack
            .step(
                &mut at,
                &[0.5, -0.5, 0.9, 0.1, -1.0, 0.0],
                &mut Origin::default(),
            )
            .unwrap();
        assert_eq!(count.load(std::sync::atomic::Ordering::SeqCst), 60);
        // Stepping a prefix leaves the other environments alone.
        let mut prefix = Stepping {
            envs: &mut envs[..1],
            obs: &mut obs[..1],
            rng: &mut rng,
            threads: 1,
            on_base_step: &mut count_steps,
        };
        stack
            .step(&mut prefix, &[0.5, -0.5], &mut Origin::default())
            .unwrap();
        assert_eq!(seen, vec![40, 20, 20]);
        assert_eq!(obs[0], envs[0].features());
    }

    /// A manager holding layer 1's 10-step skills 5 steps at a time: each decision costs 5
    /// base steps; with an origin kept across decisions, two decisions of one `z` walk the
    /// path of one 10-step skill exactly, and the origin is taken anew after the layer's 10
    /// steps; without it, the second decision's skill starts from where it is.
    #[test]
    fn a_held_skill_keeps_its_origin_for_the_layers_skill_length() {
        let stack = FrozenStack::new(vec![layer(1, 2, 2, 10, 1)], LowerActions::Mean, 2, 2)
            .unwrap()
            .holding(Some(5));
        assert_eq!(stack.base_steps_per_decision(), 5);
        let whole =
            FrozenStack::new(vec![layer(1, 2, 2, 10, 1)], LowerActions::Mean, 2, 2).unwrap();
        // The path of `decisions` decisions of `z`, keeping `origin` or a new one each time.
        let path = |stack: &FrozenStack, decisions: usize, origin: Option<&mut Origin>| {
            let z = [0.7, -0.3];
            let keep = origin.is_some();
            walk(origin.unwrap_or(&mut Origin::default()), |at, o| {
                for _ in 0..decisions {
                    let fresh = &mut Origin::default();
                    stack
                        .step(at, &z, if keep { &mut *o } else { fresh })
                        .unwrap();
                }
            })
        };
        let one_skill = path(&whole, 1, None);
        let mut origin = Origin::default();
        let held = path(&stack, 2, Some(&mut origin));
        assert_eq!(held.len(), 10);
        assert_eq!(held, one_skill, "two held decisions walk the 10-step skill");
        assert_eq!(origin.levels[0].age, [10]);
        assert_eq!(
            stack.kept_origin(&origin, 0),
            None,
            "the next decision starts anew"
        );
        let mut first = Origin::default();
        path(&stack, 1, Some(&mut first));
        let start = unbounded_nav()[0].features();
        assert_eq!(stack.kept_origin(&first, 0), Some(start.as_slice()));
        path(&stack, 1, Some(&mut origin));
        assert_eq!(
            origin.levels[0].age,
            [5],
            "a new origin after the layer's 10 steps"
        );
        let restarted = path(&stack, 2, None);
        assert_eq!(restarted[..5], one_skill[..5]);
        assert_ne!(
            restarted[5..],
            one_skill[5..],
            "a new origin at the second decision"
        );
    }

    /// Layer 2 (T = 2) trained holding layer 1's 10-step skills 5 steps (`hold = 5`), run
    /// inside a stack: a decision above it costs 2 x 5 base steps, and its two actions walk
    /// exactly what a manager holding layer 1 for 5 steps with those two `z` walks, layer 1's
    /// origin kept across them.
    #[test]
    fn a_lower_layer_trained_with_a_hold_runs_with_it() {
        let held_layer_2 = || {
            let mut l2 = layer(2, 2, 2, 2, 3);
            l2.meta.hold = Some(5);
            l2
        };
        let stack = FrozenStack::new(
            vec![layer(1, 2, 2, 10, 1), held_layer_2()],
            LowerActions::Mean,
            2,
            2,
        )
        .unwrap();
        assert_eq!(stack.base_steps_per_decision(), 10);
        let z2 = [0.4, 0.8];
        let mut origin = Origin::default();
        let stacked = walk(&mut origin, |at, o| stack.step(at, &z2, o).unwrap());
        assert_eq!(stacked.len(), 10);
        assert_eq!(
            (origin.levels[0].age.clone(), origin.levels[1].age.clone()),
            (vec![10], vec![2]),
            "one layer-1 origin for both of layer 2's actions"
        );
        // By hand: layer 2's mean action from its own origin, given to layer 1 held 5 steps.
        let manager = FrozenStack::new(vec![layer(1, 2, 2, 10, 1)], LowerActions::Mean, 2, 2)
            .unwrap()
            .holding(Some(5));
        let l2 = held_layer_2();
        let by_hand = walk(&mut Origin::default(), |at, o| {
            for _ in 0..2 {
                let x: Vec<f32> = at.obs[0].iter().chain(&z2).copied().collect();
                let z1 = l2.policy().act(x, 1, None).unwrap();
                manager.step(at, &z1, o).unwrap();
            }
        });
        assert_eq!(stacked, by_hand);
    }

    /// The collector of layer 2 with T_1 = 10: each transition it records costs exactly 10
    /// base steps, counted by the environments themselves.
    #[test]
    fn a_layer_two_transition_costs_exactly_t1_base_steps() {
        use crate::rollout::{Collector, RolloutConfig};
        use strata_core::SkillPrior;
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
        let disc = Selector::new(
            "discriminator.obs",
            &"obs".into(),
            &EnvConfig::Nav(NavConfig::default()),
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
        let policy = Policy::new(4, 2, &[8], LogStd::default(), 1.0, &mut Rng::new(6)).unwrap();
        assert_eq!(collector.action_dim(), 2);
        let batch = collector.collect(&policy, 36, 0).unwrap();
        assert_eq!(batch.len(), 36);
        assert_eq!(count.load(std::sync::atomic::Ordering::SeqCst), 360);
        // Two transitions from four environments: only the first two take their decision.
        collector.collect(&policy, 2, 0).unwrap();
        assert_eq!(count.load(std::sync::atomic::Ordering::SeqCst), 380);
    }

    /// A collector over layer 1 held 5 of its 10 steps resumes from its state with the
    /// origins it kept.
    #[test]
    fn a_held_layer_below_costs_its_hold_and_its_origins_are_checkpointed() {
        use crate::rollout::{Collector, RolloutConfig};
        use strata_core::SkillPrior;
        let make = || {
            let stack = FrozenStack::new(vec![layer(1, 2, 2, 10, 1)], LowerActions::Mean, 2, 2)
                .unwrap()
                .holding(Some(5));
            let env = EnvConfig::Nav(NavConfig::default());
            let rollout = RolloutConfig {
                skill_length: 3,
                episode_length: 8,
                state_norm: true,
                disc: Selector::new("discriminator.obs", &"obs".into(), &env).unwrap(),
                env_threads: 1,
            };
            let prior = SkillPrior::Continuous { dim: 2 };
            Collector::new(&env, 2, Arc::new(stack), prior, rollout, Rng::new(5)).unwrap()
        };
        let policy = Policy::new(4, 2, &[8], LogStd::default(), 1.0, &mut Rng::new(6)).unwrap();
        let mut collector = make();
        collector.collect(&policy, 6, 0).unwrap();
        let state = collector.state();
        let next = collector.collect(&policy, 10, 0).unwrap();
        let mut resumed = make();
        resumed.restore(state.clone()).unwrap();
        assert_eq!(resumed.collect(&policy, 10, 0).unwrap().obs, next.obs);
        // A state without them (as written before holds) restores, and takes new origins at
        // its next decision, where the kept ones were still in their 10 steps.
        let mut old = serde_json::to_value(&state).unwrap();
        old.as_object_mut().unwrap().remove("origin").unwrap();
        let mut forgetful = make();
        forgetful
            .restore(serde_json::from_value(old).unwrap())
            .unwrap();
        assert_ne!(forgetful.collect(&policy, 10, 0).unwrap().obs, next.obs);
    }

    #[test]
    fn lower_layers_sample_unless_told_to_take_their_mean_action() {
        let run = |lower: LowerActions, seed: u64| {
            let stack = FrozenStack::new(vec![layer(1, 2, 2, 5, 1)], lower, 2, 2).unwrap();
            let mut envs = unbounded_nav();
            let mut obs = vec![vec![0.0, 0.0]];
            let mut at = Stepping {
                envs: &mut envs,
                obs: &mut obs,
                rng: &mut Rng::new(seed),
                threads: 1,
                on_base_step: &mut |_, _, _| {},
            };
            stack
                .step(&mut at, &[0.3, -0.6], &mut Origin::default())
                .unwrap();
            obs[0].clone()
        };
        assert_eq!(run(LowerActions::Mean, 1), run(LowerActions::Mean, 2));
        assert_ne!(run(LowerActions::Sample, 1), run(LowerActions::Sample, 2));
        assert_eq!(run(LowerActions::Sample, 1), run(LowerActions::Sample, 1));
    }

    /// A unit-sphere (METRA) layer follows the direction of the action it is given: `a` and
    /// `2a` run the same skill; a box layer tells them apart.
    #[test]
    fn a_unit_sphere_layer_follows_the_direction_of_its_action() {
        let run = |unit_skills: bool, action: [f32; 2]| {
            let mut lower = layer(1, 2, 2, 5, 1);
            lower.meta.unit_skills = unit_skills;
            let stack = FrozenStack::new(vec![lower], LowerActions::Mean, 2, 2).unwrap();
            let mut envs: Vec<Box<dyn Environment>> =
                vec![Box::new(Nav::new(NavConfig::default()).unwrap())];
            let mut obs = vec![vec![0.0, 0.0]];
            let mut at = Stepping {
                envs: &mut envs,
                obs: &mut obs,
                rng: &mut Rng::new(1),
                threads: 1,
                on_base_step: &mut |_, _, _| {},
            };
            stack
                .step(&mut at, &action, &mut Origin::default())
                .unwrap();
            obs[0].clone()
        };
        assert_eq!(run(true, [0.3, -0.4]), run(true, [0.6, -0.8]));
        assert_ne!(run(false, [0.3, -0.4]), run(false, [0.6, -0.8]));
        assert_eq!(run(true, [0.6, -0.8]), run(false, [0.6, -0.8]));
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
            Err(FrozenLayerError::Format(FrozenError::Checksum {
                layer: 1,
                ..
            }))
        ));
    }

    #[test]
    fn frozen_layers_load_back_from_a_run_directory_and_a_corrupt_blob_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let frozen = RunDir::new(dir.path()).frozen();
        layer(1, 3, 2, 5, 1).freeze_into(&frozen).unwrap();
        layer(2, 2, 3, 4, 2).freeze_into(&frozen).unwrap();
        let loaded = load_frozen(&frozen, 2).unwrap();
        assert_eq!(
            loaded.iter().map(|l| l.meta.layer).collect::<Vec<_>>(),
            vec![1, 2]
        );
        let entries = frozen.entries().unwrap();
        std::fs::write(frozen.path(&entries[1]), b"garbage").unwrap();
        assert!(matches!(
            load_frozen(&frozen, 2),
            Err(FrozenLayerError::Format(FrozenError::Checksum {
                layer: 2,
                ..
            }))
        ));
    }
}
