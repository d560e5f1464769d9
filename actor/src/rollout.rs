//! Rollout logic: draw `z` every `T` steps, reset every `H` steps, and show the policy
//! and discriminator `x = s - s0` (state normalisation, thesis section 5.2.4) where
//! `s0` is the state the current skill started in.

use crate::env::{self, EnvError, Environment, select};
use crate::hierarchy::{FrozenStack, Origin, Stepping};
use crate::state_norm::normalise;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};
use strata_core::config::{Config, ConfigError};
use strata_core::env::{EnvConfig, Selector};
use strata_core::{Rng, SkillPrior};
use strata_nn::Policy;
use strata_transport::TransitionBatch;

#[derive(Clone, Debug, PartialEq)]
pub struct RolloutConfig {
    /// Skill length T: a new `z` every T steps.
    pub skill_length: usize,
    /// Episode length H: the environment resets every H steps.
    pub episode_length: usize,
    /// Show `s - s0` instead of `s`.
    pub state_norm: bool,
    /// What of each state the discriminator sees (`discriminator.obs`).
    pub disc: Selector,
    /// Threads stepping the environments (`collect.env_threads`).
    pub env_threads: usize,
}

impl RolloutConfig {
    /// The rollout settings of a (one-layer) config.
    pub fn new(config: &Config) -> Result<Self, ConfigError> {
        Ok(Self {
            skill_length: config.skills.length,
            episode_length: config.skills.episode_length,
            state_norm: config.skills.state_norm,
            disc: config.disc_selector()?,
            env_threads: config.collect.env_threads,
        })
    }
}

/// A NaN or infinity that reaches the replay buffer poisons every later update.
fn finite(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite())
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Slot {
    obs: Vec<f32>,
    s0: Vec<f32>,
    /// What the discriminator sees of `s0` and of `obs`.
    s0_disc: Vec<f32>,
    disc: Vec<f32>,
    z: Vec<f32>,
    t_skill: usize,
    t_episode: usize,
}

/// Everything a [`Collector`] needs to continue exactly where it stopped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CollectorState {
    rng: Rng,
    slots: Vec<Slot>,
    env_states: Vec<Vec<f64>>,
    diverged: u64,
    /// Absent in checkpoints written before holds (`[[layers]] hold`): the lower layers'
    /// origins are taken anew at the next decision.
    #[serde(default)]
    origin: Origin,
}

/// Steps several environments with one batched policy forward per step (per level, when
/// frozen lower layers execute each action).
pub struct Collector {
    envs: Vec<Box<dyn Environment>>,
    stack: Arc<FrozenStack>,
    prior: SkillPrior,
    config: RolloutConfig,
    slots: Vec<Slot>,
    rng: Rng,
    /// Episodes cut short because their physics diverged.
    diverged: u64,
    /// Where the frozen layers' current skills started.
    origin: Origin,
}

impl Collector {
    /// `stack`: the frozen layers the collected layer acts through (empty for layer 1).
    pub fn new(
        env: &EnvConfig,
        num_envs: usize,
        stack: Arc<FrozenStack>,
        prior: SkillPrior,
        config: RolloutConfig,
        rng: Rng,
    ) -> Result<Self, EnvError> {
        let envs = (0..num_envs)
            .map(|_| env::build(env))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self::from_envs(envs, stack, prior, config, rng))
    }

    pub fn from_envs(
        mut envs: Vec<Box<dyn Environment>>,
        stack: Arc<FrozenStack>,
        prior: SkillPrior,
        config: RolloutConfig,
        mut rng: Rng,
    ) -> Self {
        let slots = envs
            .iter_mut()
            .map(|e| {
                let obs = e.reset(&mut rng);
                Slot {
                    s0: obs.clone(),
                    s0_disc: select(&config.disc, e.as_ref()),
                    disc: select(&config.disc, e.as_ref()),
                    obs,
                    z: prior.sample(&mut rng),
                    t_skill: 0,
                    t_episode: 0,
                }
            })
            .collect();
        Self {
            envs,
            stack,
            prior,
            config,
            slots,
            rng,
            diverged: 0,
            origin: Origin::default(),
        }
    }

    #[cfg(test)]
    pub(crate) fn env_mut(&mut self, i: usize) -> &mut dyn Environment {
        self.envs[i].as_mut()
    }

    /// Episodes ended early because their physics diverged (their last transition was dropped).
    pub fn diverged_episodes(&self) -> u64 {
        self.diverged
    }

    pub fn obs_dim(&self) -> usize {
        self.envs[0].obs_dim()
    }

    /// The collected layer's action dimension: the base environment's, or the skill dimension
    /// of the frozen layer below.
    pub fn action_dim(&self) -> usize {
        self.stack.action_dim(self.envs[0].action_dim())
    }

    /// Collect exactly `steps` transitions of the collected layer (each one decision, which
    /// costs `stack.base_steps_per_decision()` base steps). A transition whose physics diverged
    /// ([`Environment::diverged`], or anything not finite) is dropped and ends its episode
    /// (counted in [`Collector::diverged_episodes`]).
    pub fn collect(
        &mut self,
        policy: &Policy,
        steps: usize,
        policy_version: u64,
    ) -> candle_core::Result<TransitionBatch> {
        let n = self.envs.len();
        let m = self.action_dim();
        let mut batch = TransitionBatch::new(
            self.obs_dim(),
            self.prior.input_dim(),
            m,
            self.config.disc.dim(),
        );
        batch.policy_version = policy_version;
        let RolloutConfig {
            skill_length,
            episode_length,
            state_norm,
            ..
        } = self.config;
        while batch.len() < steps {
            let k = n.min(steps - batch.len());
            let xs: Vec<Vec<f32>> = self.slots[..k]
                .iter()
                .map(|s| normalise(&s.obs, &s.s0, state_norm))
                .collect();
            let inputs: Vec<f32> = xs
                .iter()
                .zip(&self.slots)
                .flat_map(|(x, s)| x.iter().chain(&s.z).copied())
                .collect();
            let actions = policy.act(inputs, k, Some(&mut self.rng))?;
            let mut next: Vec<Vec<f32>> = self.slots[..k].iter().map(|s| s.obs.clone()).collect();
            let mut at = Stepping {
                envs: &mut self.envs[..k],
                obs: &mut next,
                rng: &mut self.rng,
                threads: self.config.env_threads,
                on_base_step: &mut |_, _, _| {},
            };
            self.stack.step(&mut at, &actions, &mut self.origin)?;
            for (i, (next, slot)) in next.into_iter().zip(self.slots.iter_mut()).enumerate() {
                let env = &mut self.envs[i];
                // What the discriminator sees, from the observation in hand plus the named parts.
                let disc = self.config.disc.apply(&next, &env.features());
                let diverged = env.diverged() || !finite(&next) || !finite(&disc);
                let steps_left = (skill_length - slot.t_skill).min(episode_length - slot.t_episode);
                slot.t_skill += 1;
                slot.t_episode += 1;
                let episode_end = slot.t_episode >= episode_length || diverged;
                let skill_end = slot.t_skill >= skill_length;
                if diverged {
                    self.diverged += 1;
                    // Counted, and told at 1, 2, 4, 8, ...: an environment that diverges every
                    // episode costs a few log lines, not one per episode.
                    if self.diverged.is_power_of_two() {
                        tracing::warn!(
                            diverged_episodes = self.diverged,
                            "the physics diverged; the episode ends and its last transition is \
                             dropped (told again when the count doubles)"
                        );
                    }
                } else {
                    batch.push(
                        &xs[i],
                        &slot.z,
                        &actions[i * m..(i + 1) * m],
                        &normalise(&next, &slot.s0, state_norm),
                        [
                            &normalise(&slot.disc, &slot.s0_disc, state_norm),
                            &normalise(&disc, &slot.s0_disc, state_norm),
                        ],
                        steps_left,
                    );
                }
                if episode_end {
                    self.origin.forget(i);
                    slot.obs = env.reset(&mut self.rng);
                    slot.disc = select(&self.config.disc, env.as_ref());
                    slot.t_episode = 0;
                } else {
                    (slot.obs, slot.disc) = (next, disc);
                }
                if skill_end || episode_end {
                    slot.z = self.prior.sample(&mut self.rng);
                    slot.s0_disc = slot.disc.clone();
                    slot.s0 = slot.obs.clone();
                    slot.t_skill = 0;
                }
            }
        }
        Ok(batch)
    }

    pub fn state(&self) -> CollectorState {
        CollectorState {
            rng: self.rng.clone(),
            slots: self.slots.clone(),
            env_states: self.envs.iter().map(|e| e.state()).collect(),
            diverged: self.diverged,
            origin: self.origin.clone(),
        }
    }

    pub fn restore(&mut self, state: CollectorState) -> Result<(), EnvError> {
        if state.slots.len() != self.envs.len() || state.env_states.len() != self.envs.len() {
            return Err(EnvError::State {
                got: state.slots.len(),
                expected: self.envs.len(),
            });
        }
        let dim = self.config.disc.dim();
        if let Some(got) = state
            .slots
            .iter()
            .flat_map(|s| [s.s0_disc.len(), s.disc.len()])
            .find(|&len| len != dim)
        {
            return Err(EnvError::State { got, expected: dim });
        }
        for (env, s) in self.envs.iter_mut().zip(&state.env_states) {
            env.set_state(s)?;
        }
        self.slots = state.slots;
        self.rng = state.rng;
        self.diverged = state.diverged;
        self.origin = state.origin;
        Ok(())
    }
}

/// A policy of the shape `config`'s layer trains, for an actor to act with. Its weights are
/// the learner's to give (the actor waits for them, or the in-process learner publishes them
/// before the first collect), so it starts with arbitrary ones.
pub fn acting_policy(
    config: &Config,
    obs_dim: usize,
    action_dim: usize,
) -> candle_core::Result<Policy> {
    let sac = &config.sac;
    Policy::new(
        obs_dim + config.skills.prior().input_dim(),
        action_dim,
        &sac.hidden,
        sac.log_std(),
        1.0,
        &mut Rng::new(0),
    )
}

#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Policy(#[from] candle_core::Error),
}

/// Where evaluation rollouts start.
pub enum Starts<'a> {
    /// Reset each environment, drawing its start from this stream.
    Reset(&'a mut Rng),
    /// Put rollout `i` in state `states[i]`.
    States(&'a [Vec<f64>]),
}

/// Every rollout's skill, named from its environment.
pub type Aim<'a> = dyn FnMut(&[Box<dyn Environment>]) -> candle_core::Result<Vec<Vec<f32>>> + 'a;

/// Names every rollout's skill anew from its environment every `every` decisions.
pub struct Reaim<'a> {
    pub every: usize,
    pub aim: &'a mut Aim<'a>,
}

/// Rollouts of one layer's skills through the frozen layers below it.
pub struct SkillRollouts<'a> {
    pub env: &'a EnvConfig,
    pub stack: &'a FrozenStack,
    pub policy: &'a Policy,
    /// Decisions of the layer per rollout (its skill length T).
    pub decisions: usize,
    pub state_norm: bool,
    /// What a path records of each base state (the coverage part).
    pub part: &'a Selector,
    /// Environments to reuse, reset for every rollout, instead of building each rollout's
    /// afresh (a MuJoCo model compiles from its XML in every build).
    pub pool: Option<&'a Mutex<Vec<Box<dyn Environment>>>>,
    /// Threads that step the environments (`collect.env_threads`; results do not depend on it).
    pub threads: usize,
}

impl<'a> SkillRollouts<'a> {
    /// One rollout per skill of `layer` (a layer's own config, [`Config::layer`]): its skill
    /// length and state normalisation, fresh environments, one thread.
    pub fn of_layer(
        layer: &'a Config,
        stack: &'a FrozenStack,
        policy: &'a Policy,
        part: &'a Selector,
    ) -> Self {
        Self {
            env: &layer.env,
            stack,
            policy,
            decisions: layer.skills.length,
            state_norm: layer.skills.state_norm,
            part,
            pool: None,
            threads: 1,
        }
    }
}

impl SkillRollouts<'_> {
    /// The coverage part of every base state of one rollout per skill, start included: each
    /// rollout holds its `z` for `decisions` decisions with state normalisation from its start,
    /// and acts with the mean action unless `action_rng` is given; frozen lower layers draw
    /// from `lower_rng`.
    pub fn paths(
        &self,
        skills: &[Vec<f32>],
        starts: Starts,
        action_rng: Option<&mut Rng>,
        lower_rng: &mut Rng,
    ) -> Result<Vec<Vec<Vec<f32>>>, RolloutError> {
        let mut paths = vec![Vec::new(); skills.len()];
        self.visit(skills, starts, action_rng, lower_rng, &mut |i, env| {
            paths[i].push(select(self.part, env))
        })?;
        Ok(paths)
    }

    /// The rollouts [`SkillRollouts::paths`] makes, showing `visit` rollout `i`'s environment
    /// at its start and after every base step.
    pub fn visit(
        &self,
        skills: &[Vec<f32>],
        starts: Starts,
        action_rng: Option<&mut Rng>,
        lower_rng: &mut Rng,
        visit: &mut dyn FnMut(usize, &dyn Environment),
    ) -> Result<(), RolloutError> {
        self.visit_aimed(skills, starts, action_rng, lower_rng, None, visit)
    }

    /// [`SkillRollouts::visit`], the skills named anew by `reaim` every so many decisions;
    /// each rollout keeps its start as its state origin `s0` throughout (the skills change,
    /// the frame they were trained in does not).
    pub fn visit_aimed(
        &self,
        skills: &[Vec<f32>],
        starts: Starts,
        mut action_rng: Option<&mut Rng>,
        lower_rng: &mut Rng,
        mut reaim: Option<Reaim>,
        visit: &mut dyn FnMut(usize, &dyn Environment),
    ) -> Result<(), RolloutError> {
        let mut pooled = self
            .pool
            .map(|p| p.lock().unwrap_or_else(|e| e.into_inner()));
        let mut envs = pooled
            .as_deref_mut()
            .map(std::mem::take)
            .unwrap_or_default();
        envs.truncate(skills.len());
        while envs.len() < skills.len() {
            envs.push(env::build(self.env)?);
        }
        let mut obs: Vec<Vec<f32>> = match starts {
            Starts::Reset(rng) => envs.iter_mut().map(|e| e.reset(rng)).collect(),
            Starts::States(states) => envs
                .iter_mut()
                .zip(states)
                .map(|(e, s)| {
                    // A fresh episode, then the given state (an environment may keep more than
                    // its state vector).
                    e.reset(&mut Rng::new(0));
                    e.set_state(s).map(|_| e.observe())
                })
                .collect::<Result<_, _>>()?,
        };
        let s0 = obs.clone();
        for (i, e) in envs.iter().enumerate() {
            visit(i, e.as_ref());
        }
        let mut skills = skills.to_vec();
        let mut origin = Origin::default();
        for decision in 0..self.decisions {
            if let Some(r) = reaim.as_mut()
                && decision > 0
                && decision.is_multiple_of(r.every)
            {
                skills = (r.aim)(&envs)?;
            }
            let inputs: Vec<f32> = obs
                .iter()
                .zip(&s0)
                .zip(&skills)
                .flat_map(|((o, s0), z)| {
                    normalise(o, s0, self.state_norm)
                        .into_iter()
                        .chain(z.iter().copied())
                })
                .collect();
            let actions = self
                .policy
                .act(inputs, skills.len(), action_rng.as_deref_mut())?;
            let mut at = Stepping {
                envs: &mut envs,
                obs: &mut obs,
                rng: lower_rng,
                threads: self.threads,
                on_base_step: &mut |i, _, env| visit(i, env),
            };
            self.stack.step(&mut at, &actions, &mut origin)?;
        }
        if let Some(pool) = pooled.as_deref_mut() {
            *pool = envs;
        }
        Ok(())
    }
}

/// The coverage part of every state of `count` rollouts of uniformly random base actions,
/// start included.
pub fn random_trajectories(
    env: &EnvConfig,
    part: &Selector,
    count: usize,
    steps: usize,
    rng: &mut Rng,
) -> Result<Vec<Vec<Vec<f32>>>, EnvError> {
    let mut paths = Vec::with_capacity(count);
    for _ in 0..count {
        let mut e = env::build(env)?;
        e.reset(rng);
        let mut path = vec![select(part, e.as_ref())];
        for _ in 0..steps {
            let a: Vec<f32> = (0..e.action_dim())
                .map(|_| rng.uniform_in(-1.0, 1.0))
                .collect();
            e.step(&a);
            path.push(select(part, e.as_ref()));
        }
        paths.push(path);
    }
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;
    use strata_core::config::LogStd;
    use strata_core::env::NavConfig;

    fn collector(state_norm: bool, t: usize, h: usize, n: usize) -> (Collector, Policy) {
        let mut rng = Rng::new(9);
        let policy = Policy::new(4, 2, &[16], LogStd::default(), 1.0, &mut rng).unwrap();
        let env = EnvConfig::Nav(NavConfig::default());
        let cfg = RolloutConfig {
            skill_length: t,
            episode_length: h,
            state_norm,
            disc: Selector::new("discriminator.obs", &"obs".into(), &env).unwrap(),
            env_threads: 1,
        };
        let c = Collector::new(
            &env,
            n,
            Arc::default(),
            SkillPrior::Continuous { dim: 2 },
            cfg,
            rng,
        )
        .unwrap();
        (c, policy)
    }

    #[test]
    fn state_normalisation_starts_every_skill_at_zero_and_done_marks_skill_ends() {
        let (mut c, policy) = collector(true, 5, 12, 1);
        let b = c.collect(&policy, 24, 3).unwrap();
        assert_eq!(b.len(), 24);
        assert_eq!(b.policy_version, 3);
        let done: Vec<usize> = (0..24).filter(|&i| b.done[i] == 1.0).collect();
        // Skills end every 5 steps and are cut short by the episode end at 12.
        assert_eq!(done, vec![4, 9, 11, 16, 21, 23]);
        let left: Vec<f32> = b.steps_left[..13].to_vec();
        assert_eq!(
            left,
            vec![
                5.0, 4.0, 3.0, 2.0, 1.0, 5.0, 4.0, 3.0, 2.0, 1.0, 2.0, 1.0, 5.0
            ]
        );
        for i in [0, 5, 10, 12, 17, 22] {
            assert_eq!(
                &b.obs[2 * i..2 * i + 2],
                &[0.0, 0.0],
                "transition {i} starts a skill"
            );
        }
        // Within a skill z is constant and x' of one step is x of the next; so is what the
        // discriminator sees (here the whole observation).
        for i in 0..23 {
            if b.done[i] == 0.0 {
                assert_eq!(&b.skill[2 * i..2 * i + 2], &b.skill[2 * i + 2..2 * i + 4]);
                assert_eq!(&b.next_obs[2 * i..2 * i + 2], &b.obs[2 * i + 2..2 * i + 4]);
                assert_eq!(
                    &b.disc_next[2 * i..2 * i + 2],
                    &b.disc_obs[2 * i + 2..2 * i + 4]
                );
            }
        }
        assert_eq!(b.disc_obs, b.obs);
        assert_eq!(b.disc_next, b.next_obs);
    }

    #[test]
    fn without_normalisation_observations_are_raw_positions() {
        let (mut c, policy) = collector(false, 5, 100, 1);
        let b = c.collect(&policy, 10, 0).unwrap();
        // The skill that starts at step 5 starts where the last one ended, not at 0.
        assert_eq!(&b.obs[10..12], &b.next_obs[8..10]);
        assert_ne!(&b.obs[10..12], &[0.0, 0.0]);
    }

    #[test]
    fn restored_state_continues_identically() {
        let (mut a, policy) = collector(true, 7, 20, 4);
        a.collect(&policy, 40, 0).unwrap();
        let saved = a.state();
        let first = a.collect(&policy, 40, 0).unwrap();
        let (mut b, _) = collector(true, 7, 20, 4);
        b.restore(saved).unwrap();
        assert_eq!(b.collect(&policy, 40, 0).unwrap(), first);
    }
}
