//! Soft Actor-Critic on `[x, z]` inputs: twin critics with Polyak-averaged targets, a
//! tanh-Gaussian actor, and a scheduled or learned temperature. [`Sac::update`] is the
//! whole algorithm, top to bottom.

use crate::adam::Adam;
use crate::alpha::AlphaSchedule;
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError, restore_var};
use candle_core::{Device, Result, Tensor, Var};
use strata_core::Rng;
use strata_core::config::SacConfig;
use strata_core::run_dir::checkpoint_names;
use strata_nn::Policy;
use strata_nn::dense::{Gradients, Tape};
use strata_nn::threads;
use strata_nn::{Mlp, layer_sizes};

/// One minibatch, already relabelled with intrinsic rewards, as host rows (row-major).
pub struct SacBatch {
    pub rows: usize,
    /// The actor's input `[x, z]`, `(rows, obs_dim + skill_dim)`.
    pub input: Vec<f32>,
    /// The critics' input: `[x, z]`, or `[x, z, time left in the skill]`.
    pub critic_input: Vec<f32>,
    /// `(rows, action_dim)`.
    pub action: Vec<f32>,
    /// `(rows,)`.
    pub reward: Vec<f32>,
    /// `[x', z]` and the critics' `[x', z (, time left)]`.
    pub next_input: Vec<f32>,
    pub next_critic_input: Vec<f32>,
    /// `(rows,)`: 1 at the last step of a skill or episode.
    pub done: Vec<f32>,
    /// `eps ~ N(0, I)` for `a ~ pi(.|x)` and for `a' ~ pi(.|x')`, `(rows, action_dim)`.
    pub noise: Vec<f32>,
    pub next_noise: Vec<f32>,
}

#[derive(Clone, Copy, Debug, Default)]
pub struct SacMetrics {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha: f64,
    pub alpha_loss: f64,
    /// `-E[log pi(a|x)]` of the actor's own samples.
    pub entropy: f64,
    pub q: f64,
}

/// The TD target `y = r + gamma (1 - done) (min_j Q'_j(x', a') - alpha log pi(a'|x'))`.
/// With `done = 1` at skill ends the target never bootstraps into the next skill, whose
/// states are measured from a different `s0`.
pub fn td_target(
    reward: &[f32],
    done: &[f32],
    next_q_min: &[f32],
    next_log_prob: &[f32],
    gamma: f64,
    alpha: f64,
) -> Vec<f32> {
    let (gamma, alpha) = (gamma as f32, alpha as f32);
    reward
        .iter()
        .zip(done)
        .zip(next_q_min.iter().zip(next_log_prob))
        .map(|((r, d), (q, lp))| r + (1.0 - d) * (q - lp * alpha) * gamma)
        .collect()
}

/// Rows `[left, right]` from `rows` rows of each (`[input, action]` of the critics,
/// `[x, z]` of the actor).
pub(crate) fn concat_rows(left: &[f32], right: &[f32], rows: usize) -> Vec<f32> {
    let (l, r) = (left.len() / rows.max(1), right.len() / rows.max(1));
    left.chunks_exact(l.max(1))
        .zip(right.chunks_exact(r.max(1)))
        .flat_map(|(x, y)| x.iter().chain(y).copied())
        .collect()
}

fn mean(v: &[f32]) -> f64 {
    v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64
}

pub struct Sac {
    actor: Policy,
    q1: Mlp,
    q2: Mlp,
    q1_target: Mlp,
    q2_target: Mlp,
    log_alpha: Var,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    schedule: AlphaSchedule,
    gamma: f64,
    tau: f64,
    /// Gradient steps taken; the alpha schedule's clock.
    steps: u64,
    /// Where the action starts in the critics' input, and its width.
    critic_input_dim: usize,
    action_dim: usize,
    /// Gradient buffers, written afresh by every update.
    q1_grads: Gradients,
    q2_grads: Gradients,
    actor_grads: Gradients,
}

impl Sac {
    pub fn new(
        input_dim: usize,
        critic_input_dim: usize,
        action_dim: usize,
        config: &SacConfig,
        schedule: AlphaSchedule,
        rng: &mut Rng,
    ) -> Result<Self> {
        let actor = Policy::new(
            input_dim,
            action_dim,
            &config.hidden,
            config.log_std(),
            config.actor_init_scale,
            rng,
        )?;
        let sizes = layer_sizes(critic_input_dim + action_dim, &config.hidden, 1);
        let (q1, q2) = (Mlp::new("q1", &sizes, rng)?, Mlp::new("q2", &sizes, rng)?);
        let (q1_target, q2_target) = (
            Mlp::new("q1_target", &sizes, rng)?,
            Mlp::new("q2_target", &sizes, rng)?,
        );
        q1_target.copy_from(&q1)?;
        q2_target.copy_from(&q2)?;
        let initial_alpha = match schedule {
            AlphaSchedule::Learned { initial, .. } => initial,
            _ => 1.0,
        };
        let log_alpha =
            Var::from_tensor(&Tensor::new(&[initial_alpha.ln() as f32], &Device::Cpu)?)?;
        let actor_opt = Adam::new("actor", actor.named_vars(), config.lr)?;
        let critic_opt = Adam::new(
            "critic",
            q1.named_vars().into_iter().chain(q2.named_vars()).collect(),
            config.lr,
        )?;
        let alpha_opt = Adam::new(
            "alpha",
            vec![("log_alpha".into(), log_alpha.clone())],
            config.lr,
        )?;
        let (q1_grads, q2_grads, actor_grads) = (
            Gradients::zeros(&q1),
            Gradients::zeros(&q2),
            actor.gradients(),
        );
        Ok(Self {
            actor,
            q1,
            q2,
            q1_target,
            q2_target,
            log_alpha,
            actor_opt,
            critic_opt,
            alpha_opt,
            schedule,
            gamma: config.gamma,
            tau: config.tau,
            steps: 0,
            critic_input_dim,
            action_dim,
            q1_grads,
            q2_grads,
            actor_grads,
        })
    }

    pub fn actor(&self) -> &Policy {
        &self.actor
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The temperature used by the next update.
    pub fn alpha(&self) -> Result<f64> {
        match self.schedule.at(self.steps) {
            Some(a) => Ok(a),
            None => Ok(self.log_alpha.as_tensor().exp()?.to_vec1::<f32>()?[0] as f64),
        }
    }

    /// One SAC step. The losses are differentiated by hand (`strata_nn::dense`): each
    /// network passes back only the gradients an optimiser steps or the actor needs. Where
    /// two pieces do not depend on each other (the twin critics, the two actor samples) they
    /// run side by side inside the learner's `Threads::busy` (`strata_nn::threads`), with
    /// the result of one thread.
    pub fn update(&mut self, b: &SacBatch) -> Result<SacMetrics> {
        let alpha = self.alpha()?;
        let n = b.rows;
        let inv_n = 1.0 / n.max(1) as f32;

        // The actor's two samples, a' ~ pi(.|x') for the target and a ~ pi(.|x) for its own
        // loss, come from the same weights (the actor is stepped last).
        let (next, pi) = threads::join(
            || {
                self.actor
                    .sample_rows(&b.next_input, n, &b.next_noise, false)
            },
            || self.actor.sample_rows(&b.input, n, &b.noise, true),
        );
        let (next, pi) = (next?, pi?);

        // 1. TD target from the target critics and the fresh next action, no gradients.
        let next_sa = concat_rows(&b.next_critic_input, &next.action, n);
        let (q1_next, q2_next) = threads::join(
            || self.q1_target.forward_rows(&next_sa, n),
            || self.q2_target.forward_rows(&next_sa, n),
        );
        let next_q_min: Vec<f32> = q1_next?
            .iter()
            .zip(&q2_next?)
            .map(|(a, b)| a.min(*b))
            .collect();
        let y = td_target(
            &b.reward,
            &b.done,
            &next_q_min,
            &next.log_prob,
            self.gamma,
            alpha,
        );

        // 2. Critics regress on the target: L = mean (Q1 - y)^2 + mean (Q2 - y)^2.
        let sa = concat_rows(&b.critic_input, &b.action, n);
        let regress = |net: &Mlp, grads: &mut Gradients| -> Result<(Vec<f32>, f64)> {
            let tape = net.forward_tape(&sa, n)?;
            let error: Vec<f32> = tape.output.iter().zip(&y).map(|(q, y)| q - y).collect();
            let loss = error.iter().map(|&e| (e * e) as f64).sum::<f64>() * inv_n as f64;
            let d_q = error.iter().map(|e| 2.0 * e * inv_n).collect();
            net.backward(&tape, d_q, Some(grads), None)?;
            Ok((tape.output, loss))
        };
        let (r1, r2) = threads::join(
            || regress(&self.q1, &mut self.q1_grads),
            || regress(&self.q2, &mut self.q2_grads),
        );
        let ((q1, loss1), (_, loss2)) = (r1?, r2?);
        let critic_loss = loss1 + loss2;
        self.critic_opt
            .step(self.q1_grads.slices().chain(self.q2_grads.slices()))?;

        // 3. Actor maximises min_j Q_j(x, a) - alpha log pi(a|x), a ~ pi(.|x) reparameterised:
        //    L = mean(alpha log pi - min_j Q_j). The critics pass their gradient in `a` on to
        //    the actor; their own weights are not stepped, so theirs is not computed.
        let pi_sa = concat_rows(&b.critic_input, &pi.action, n);
        let (p1, p2) = threads::join(
            || self.q1.forward_tape(&pi_sa, n),
            || self.q2.forward_tape(&pi_sa, n),
        );
        let (p1, p2) = (p1?, p2?);
        // d L / d Q_j is -1/n for the smaller critic (halved on a tie, as candle's minimum).
        let (mut d1, mut d2) = (vec![0.0f32; n], vec![0.0f32; n]);
        let mut actor_loss = 0.0;
        for i in 0..n {
            let (a, b) = (p1.output[i], p2.output[i]);
            let share = if a == b { 0.5 } else { 1.0 };
            if a <= b {
                d1[i] = -inv_n * share;
            }
            if b <= a {
                d2[i] = -inv_n * share;
            }
            actor_loss += (pi.log_prob[i] * alpha as f32 - a.min(b)) as f64;
        }
        actor_loss /= n.max(1) as f64;
        let actions = self.critic_input_dim..self.critic_input_dim + self.action_dim;
        let action_gradient = |net: &Mlp, tape: &Tape, d_q| match net.backward(
            tape,
            d_q,
            None,
            Some(actions.clone()),
        )? {
            Some(d) => Ok(d),
            None => candle_core::bail!("critic: no gradient in the action"),
        };
        let (da1, da2) = threads::join(
            || action_gradient(&self.q1, &p1, d1),
            || action_gradient(&self.q2, &p2, d2),
        );
        let mut d_action = vec![0.0f32; n * self.action_dim];
        for d in [da1?, da2?] {
            d_action.iter_mut().zip(d).for_each(|(acc, g)| *acc += g);
        }
        let d_log_prob = vec![alpha as f32 * inv_n; n];
        self.actor
            .backward(&pi, &d_action, &d_log_prob, &mut self.actor_grads)?;
        self.actor_opt.step(self.actor_grads.slices())?;

        // 4. Temperature, when learned: minimise
        //    J(log alpha) = E[-log(alpha) (log pi(a|x) + target_entropy)]
        //    in log alpha (as SAC's authors' code does); its gradient moves alpha the same way
        //    as that of E[-alpha (...)] and keeps alpha positive.
        let mut alpha_loss = 0.0;
        if let AlphaSchedule::Learned { target_entropy, .. } = self.schedule {
            let gap = mean(&pi.log_prob) + target_entropy;
            let log_alpha = self.log_alpha.as_tensor().to_vec1::<f32>()?[0] as f64;
            alpha_loss = -log_alpha * gap;
            self.alpha_opt.step([[-gap as f32].as_slice()])?;
        }

        // 5. Targets track the critics.
        let (t1, t2) = threads::join(
            || self.q1_target.polyak_towards(&self.q1, self.tau),
            || self.q2_target.polyak_towards(&self.q2, self.tau),
        );
        t1?;
        t2?;
        self.steps += 1;

        Ok(SacMetrics {
            critic_loss,
            actor_loss,
            alpha,
            alpha_loss,
            entropy: -mean(&pi.log_prob),
            q: mean(&q1),
        })
    }

    fn networks(&self) -> [&Mlp; 4] {
        [&self.q1, &self.q2, &self.q1_target, &self.q2_target]
    }

    fn named_weights(&self) -> Vec<(String, Var)> {
        let mut all = self.actor.named_vars();
        for net in self.networks() {
            all.extend(net.named_vars());
        }
        all.push(("log_alpha".into(), self.log_alpha.clone()));
        all
    }
}

impl Checkpointable for Sac {
    fn save(&self, snap: &mut Snapshot) -> std::result::Result<(), SnapshotError> {
        for (name, var) in self.named_weights() {
            snap.put_tensor(
                format!("{}{name}", checkpoint_names::WEIGHTS),
                var.as_tensor(),
            )?;
        }
        for opt in [&self.actor_opt, &self.critic_opt, &self.alpha_opt] {
            opt.save(snap)?;
        }
        snap.put("sac/steps", &self.steps)
    }

    fn restore(&mut self, snap: &Snapshot) -> std::result::Result<(), SnapshotError> {
        for (name, var) in self.named_weights() {
            restore_var(snap, &format!("{}{name}", checkpoint_names::WEIGHTS), &var)?;
        }
        for opt in [
            &mut self.actor_opt,
            &mut self.critic_opt,
            &mut self.alpha_opt,
        ] {
            opt.restore(snap)?;
        }
        self.steps = snap.get("sac/steps")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::adam::var_values;
    use strata_nn::threads::Threads;

    #[test]
    fn td_target_stops_at_skill_ends() {
        // y = r + gamma (1 - done) (q' - alpha logp')
        let y = td_target(
            &[1.0, 1.0, -0.5],
            &[0.0, 1.0, 0.0],
            &[2.0, 2.0, 4.0],
            &[-1.0, -1.0, 0.5],
            0.9,
            0.2,
        );
        let expected = [1.0 + 0.9 * (2.0 + 0.2), 1.0, -0.5 + 0.9 * (4.0 - 0.1)];
        for (a, b) in y.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{y:?} vs {expected:?}");
        }
    }

    /// The update as composed candle ops and autograd: the oracle for the hand-written one.
    fn reference_update(s: &mut Sac, b: &SacBatch) {
        use candle_core::Module;
        use strata_nn::matrix;
        let n = b.rows;
        let m = |v: &[f32]| matrix(v.to_vec(), n, v.len() / n).unwrap();
        let grads_of = |store: &candle_core::backprop::GradStore, vars: Vec<Var>| {
            crate::adam::autograd_gradients(store, &vars)
        };
        let alpha = s.alpha().unwrap();
        let next = s
            .actor
            .sample(&m(&b.next_input), &m(&b.next_noise))
            .unwrap();
        let next_sa = Tensor::cat(&[&m(&b.next_critic_input), &next.action], 1).unwrap();
        let next_q_min = s
            .q1_target
            .forward(&next_sa)
            .unwrap()
            .minimum(&s.q2_target.forward(&next_sa).unwrap())
            .unwrap()
            .squeeze(1)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let y = td_target(
            &b.reward,
            &b.done,
            &next_q_min,
            &next.log_prob.to_vec1::<f32>().unwrap(),
            s.gamma,
            alpha,
        );
        let y = Tensor::new(y.as_slice(), &Device::Cpu).unwrap();

        let sa = Tensor::cat(&[&m(&b.critic_input), &m(&b.action)], 1).unwrap();
        let q1 = s.q1.forward(&sa).unwrap().squeeze(1).unwrap();
        let q2 = s.q2.forward(&sa).unwrap().squeeze(1).unwrap();
        let loss = ((&q1 - &y).unwrap().sqr().unwrap().mean_all().unwrap()
            + (&q2 - &y).unwrap().sqr().unwrap().mean_all().unwrap())
        .unwrap();
        let g = grads_of(
            &loss.backward().unwrap(),
            [s.q1.vars(), s.q2.vars()].concat(),
        );
        s.critic_opt.step(g.iter().map(|g| g.as_slice())).unwrap();

        let pi = s.actor.sample(&m(&b.input), &m(&b.noise)).unwrap();
        let pi_sa = Tensor::cat(&[&m(&b.critic_input), &pi.action], 1).unwrap();
        let q_pi =
            s.q1.forward(&pi_sa)
                .unwrap()
                .minimum(&s.q2.forward(&pi_sa).unwrap())
                .unwrap()
                .squeeze(1)
                .unwrap();
        let loss = ((&pi.log_prob * alpha).unwrap() - q_pi)
            .unwrap()
            .mean_all()
            .unwrap();
        let g = grads_of(&loss.backward().unwrap(), s.actor.vars());
        s.actor_opt.step(g.iter().map(|g| g.as_slice())).unwrap();

        if let AlphaSchedule::Learned { target_entropy, .. } = s.schedule {
            let gap = (pi.log_prob.detach() + target_entropy).unwrap();
            let loss = gap
                .broadcast_mul(s.log_alpha.as_tensor())
                .unwrap()
                .mean_all()
                .unwrap()
                .neg()
                .unwrap();
            let g = grads_of(&loss.backward().unwrap(), vec![s.log_alpha.clone()]);
            s.alpha_opt.step(g.iter().map(|g| g.as_slice())).unwrap();
        }
        s.q1_target.polyak_towards(&s.q1, s.tau).unwrap();
        s.q2_target.polyak_towards(&s.q2, s.tau).unwrap();
        s.steps += 1;
    }

    /// A batch for `Sac::new(3, 4, 2, ..)`: actor input 3, critic input 4, actions 2.
    fn random_batch(rng: &mut Rng, n: usize) -> SacBatch {
        SacBatch {
            rows: n,
            input: rng.normals(n * 3),
            critic_input: rng.normals(n * 4),
            action: (0..n * 2).map(|_| rng.uniform_in(-1.0, 1.0)).collect(),
            reward: rng.normals(n),
            next_input: rng.normals(n * 3),
            next_critic_input: rng.normals(n * 4),
            done: (0..n).map(|i| (i % 5 == 0) as u8 as f32).collect(),
            noise: rng.normals(n * 2),
            next_noise: rng.normals(n * 2),
        }
    }

    /// A SAC for [`random_batch`]'s sizes, its alpha learned.
    fn small_sac(hidden: Vec<usize>, seed: u64) -> Sac {
        let config = SacConfig {
            hidden,
            ..Default::default()
        };
        let schedule = AlphaSchedule::Learned {
            initial: 0.3,
            target_entropy: -2.0,
        };
        Sac::new(3, 4, 2, &config, schedule, &mut Rng::new(seed)).unwrap()
    }

    /// Each piece of an update runs whole on one thread, so any number of threads (the pieces
    /// shared differently among 2, 3 or 4) gives one's bits.
    #[test]
    fn an_update_gives_the_same_bits_on_any_number_of_threads() {
        let run = |threads: usize| {
            let mut sac = small_sac(vec![64, 48], 8);
            let threads = Threads::new(threads).unwrap();
            let mut rng = Rng::new(2);
            let losses: Vec<f64> = (0..4)
                .map(|_| {
                    let b = random_batch(&mut rng, 32);
                    threads.busy(|| sac.update(&b)).unwrap().critic_loss
                })
                .collect();
            let weights: Vec<Vec<u32>> = sac
                .named_weights()
                .iter()
                .map(|(_, v)| {
                    let t = v.as_tensor().flatten_all().unwrap();
                    t.to_vec1::<f32>()
                        .unwrap()
                        .iter()
                        .map(|x| x.to_bits())
                        .collect()
                })
                .collect();
            (losses, weights)
        };
        let one = run(1);
        for threads in [2, 3, 4] {
            assert!(run(threads) == one, "{threads} threads");
        }
    }

    /// The hand-written update moves every weight as candle autograd's does (the critics
    /// with a time feature, so the action sits past the actor's input; alpha learned).
    #[test]
    fn the_update_matches_candle_autograd() {
        let make = || small_sac(vec![24, 16], 21);
        let (mut mine, mut theirs) = (make(), make());
        let mut rng = Rng::new(4);
        let n = 16;
        for _ in 0..3 {
            let b = random_batch(&mut rng, n);
            mine.update(&b).unwrap();
            reference_update(&mut theirs, &b);
        }
        let (ours, reference) = (mine.named_weights(), theirs.named_weights());
        assert_eq!(ours.len(), reference.len(), "tensors");
        for ((name, a), (_, b)) in ours.iter().zip(reference) {
            let (a, b) = (var_values(a), var_values(&b));
            assert_eq!(a.len(), b.len(), "{name}: lengths");
            for (x, y) in a.iter().zip(&b) {
                assert!(
                    (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                    "{name}: {x} vs {y}"
                );
            }
        }
        assert_eq!(mine.steps(), 3);
    }

    /// Skills of 4 steps that never move (`x = 0` throughout), reward 1 per step, so the
    /// true `Q` is the number of steps left. A critic that sees only `[x, z]` cannot
    /// tell them apart; with the time feature it fits them.
    fn critic_loss_on_a_standing_skill(critic_time: bool) -> f64 {
        let mut rng = Rng::new(5);
        let config = SacConfig {
            hidden: vec![32, 32],
            lr: 3e-3,
            tau: 0.05,
            ..Default::default()
        };
        let critic_dim = 1 + usize::from(critic_time);
        let mut sac = Sac::new(
            1,
            critic_dim,
            1,
            &config,
            AlphaSchedule::Fixed(0.0),
            &mut rng,
        )
        .unwrap();
        let n = 64;
        let critic_input = |left: &[f32]| -> Vec<f32> {
            left.iter()
                .flat_map(|&l| {
                    if critic_time {
                        vec![0.0, l / 4.0]
                    } else {
                        vec![0.0]
                    }
                })
                .collect()
        };
        let mut loss = 0.0;
        for _ in 0..600 {
            let left: Vec<f32> = (0..n).map(|_| 1.0 + rng.below(4) as f32).collect();
            let next_left: Vec<f32> = left.iter().map(|l| l - 1.0).collect();
            let done: Vec<f32> = left
                .iter()
                .map(|&l| if l == 1.0 { 1.0 } else { 0.0 })
                .collect();
            let batch = SacBatch {
                rows: n,
                input: vec![0.0; n],
                critic_input: critic_input(&left),
                action: rng.normals(n),
                reward: vec![1.0; n],
                next_input: vec![0.0; n],
                next_critic_input: critic_input(&next_left),
                done,
                noise: rng.normals(n),
                next_noise: rng.normals(n),
            };
            loss = sac.update(&batch).unwrap().critic_loss;
        }
        loss
    }

    #[test]
    fn with_the_time_feature_the_critic_fits_the_reward_left_in_the_skill() {
        // The blind critic's fixed point is Q = 1 + 3/4 Q = 4, where its targets are 5 (3 of 4
        // transitions) and 1: squared error 3 per critic, 6 for the two.
        let blind = critic_loss_on_a_standing_skill(false);
        let timed = critic_loss_on_a_standing_skill(true);
        assert!(
            blind > 4.0,
            "a critic without time cannot fit: loss {blind}"
        );
        assert!(timed < 0.1, "with time it fits: loss {timed}");
    }

    /// A one-step bandit: reward = -|a - 0.5|^2 per coordinate. SAC must learn to act near 0.5,
    /// and the learned temperature must steer the policy's entropy toward its target: from
    /// the same start (alpha 0.1, where a fixed temperature settles near -1), a high target
    /// raises alpha and the entropy, a low one lowers both.
    #[test]
    fn sac_solves_a_one_step_bandit_and_learned_alpha_moves() {
        let bandit = |target_entropy: f64| {
            let mut rng = Rng::new(11);
            let config = SacConfig {
                hidden: vec![32, 32],
                lr: 3e-3,
                ..Default::default()
            };
            let schedule = AlphaSchedule::Learned {
                initial: 0.1,
                target_entropy,
            };
            let mut sac = Sac::new(1, 1, 1, &config, schedule, &mut rng).unwrap();
            let mut entropy = 0.0;
            for step in 0..600 {
                let n = 64;
                let actions: Vec<f32> = (0..n).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
                let reward: Vec<f32> = actions
                    .iter()
                    .map(|a| -(a - 0.5) * (a - 0.5) * 10.0)
                    .collect();
                let batch = SacBatch {
                    rows: n,
                    input: vec![0.0; n],
                    critic_input: vec![0.0; n],
                    action: actions,
                    reward,
                    next_input: vec![0.0; n],
                    next_critic_input: vec![0.0; n],
                    done: vec![1.0; n],
                    noise: rng.normals(n),
                    next_noise: rng.normals(n),
                };
                let m = sac.update(&batch).unwrap();
                if step >= 500 {
                    entropy += m.entropy / 100.0;
                }
            }
            assert_eq!(sac.steps(), 600);
            let mean = sac.actor().act(vec![0.0], 1, None).unwrap()[0];
            assert!((mean - 0.5).abs() < 0.1, "mean action {mean}");
            (sac.alpha().unwrap(), entropy)
        };
        let (high, low) = (bandit(-0.2), bandit(-2.5));
        eprintln!("target -0.2: {high:?}; target -2.5: {low:?}");
        assert!(high.0 > 0.12 && low.0 < 0.08, "alpha {high:?} {low:?}");
        assert!(high.1 > low.1 + 0.5, "entropy {high:?} {low:?}");
    }
}
