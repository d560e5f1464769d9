//! Soft Actor-Critic on `[x, z]` inputs: twin critics with Polyak-averaged targets, a
//! tanh-Gaussian actor, and a scheduled or learned temperature. [`Sac::update`] is the
//! whole algorithm, top to bottom.

use crate::adam::{Adam, scalar};
use crate::alpha::AlphaSchedule;
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError, restore_var};
use candle_core::{Device, Module, Result, Tensor, Var};
use strata_core::Rng;
use strata_core::config::SacConfig;
use strata_core::run_dir::checkpoint_names;
use strata_nn::Mlp;
use strata_nn::Policy;

/// One minibatch, already relabelled with intrinsic rewards.
pub struct SacBatch {
    /// The actor's input `[x, z]`, `(batch, obs_dim + skill_dim)`.
    pub input: Tensor,
    /// The critics' input: `[x, z]`, or `[x, z, time left in the skill]`.
    pub critic_input: Tensor,
    /// `(batch, action_dim)`.
    pub action: Tensor,
    /// `(batch,)`.
    pub reward: Tensor,
    /// `[x', z]` and the critics' `[x', z (, time left)]`.
    pub next_input: Tensor,
    pub next_critic_input: Tensor,
    /// `(batch,)`: 1 at the last step of a skill or episode.
    pub done: Tensor,
    /// `eps ~ N(0, I)` for `a ~ pi(.|x)` and for `a' ~ pi(.|x')`, `(batch, action_dim)`.
    pub noise: Tensor,
    pub next_noise: Tensor,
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
    reward: &Tensor,
    done: &Tensor,
    next_q_min: &Tensor,
    next_log_prob: &Tensor,
    gamma: f64,
    alpha: f64,
) -> Result<Tensor> {
    let soft_value = (next_q_min - (next_log_prob * alpha)?)?;
    let not_done = done.affine(-1.0, 1.0)?;
    reward + ((not_done * soft_value)? * gamma)?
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
            (config.log_std_min, config.log_std_max),
            config.actor_init_scale,
            rng,
        )?;
        let sizes: Vec<usize> = std::iter::once(critic_input_dim + action_dim)
            .chain(config.hidden.iter().copied())
            .chain([1])
            .collect();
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

    pub fn update(&mut self, b: &SacBatch) -> Result<SacMetrics> {
        let alpha = self.alpha()?;

        // 1. TD target from the target critics and a fresh next action, no gradients.
        let next = self.actor.sample(&b.next_input, &b.next_noise)?;
        let next_sa = Tensor::cat(&[&b.next_critic_input, &next.action], 1)?;
        let next_q_min = self
            .q1_target
            .forward(&next_sa)?
            .minimum(&self.q2_target.forward(&next_sa)?)?
            .squeeze(1)?;
        let y = td_target(
            &b.reward,
            &b.done,
            &next_q_min,
            &next.log_prob,
            self.gamma,
            alpha,
        )?
        .detach();

        // 2. Critics regress on the target.
        let sa = Tensor::cat(&[&b.critic_input, &b.action], 1)?;
        let q1 = self.q1.forward(&sa)?.squeeze(1)?;
        let q2 = self.q2.forward(&sa)?.squeeze(1)?;
        let critic_loss = ((&q1 - &y)?.sqr()?.mean_all()? + (&q2 - &y)?.sqr()?.mean_all()?)?;
        self.critic_opt.step(&critic_loss.backward()?)?;

        // 3. Actor maximises min_j Q_j(x, a) - alpha log pi(a|x), a ~ pi(.|x) reparameterised.
        let pi = self.actor.sample(&b.input, &b.noise)?;
        let pi_sa = Tensor::cat(&[&b.critic_input, &pi.action], 1)?;
        let q_pi = self
            .q1
            .forward(&pi_sa)?
            .minimum(&self.q2.forward(&pi_sa)?)?
            .squeeze(1)?;
        let actor_loss = ((&pi.log_prob * alpha)? - &q_pi)?.mean_all()?;
        self.actor_opt.step(&actor_loss.backward()?)?;

        // 4. Temperature, when learned: minimise
        //    J(log alpha) = E[-log(alpha) (log pi(a|x) + target_entropy)]
        //    in log alpha (as SAC's authors' code does); its gradient moves alpha the same way
        //    as that of E[-alpha (...)] and keeps alpha positive.
        let mut alpha_loss = 0.0;
        if let AlphaSchedule::Learned { target_entropy, .. } = self.schedule {
            let gap = (pi.log_prob.detach() + target_entropy)?;
            let loss = gap
                .broadcast_mul(self.log_alpha.as_tensor())?
                .mean_all()?
                .neg()?;
            self.alpha_opt.step(&loss.backward()?)?;
            alpha_loss = scalar(&loss)?;
        }

        // 5. Targets track the critics.
        self.q1_target.polyak_towards(&self.q1, self.tau)?;
        self.q2_target.polyak_towards(&self.q2, self.tau)?;
        self.steps += 1;

        Ok(SacMetrics {
            critic_loss: scalar(&critic_loss)?,
            actor_loss: scalar(&actor_loss)?,
            alpha,
            alpha_loss,
            entropy: -scalar(&pi.log_prob)?,
            q: scalar(&q1)?,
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
    use strata_nn::matrix;

    fn t(v: &[f32]) -> Tensor {
        Tensor::new(v, &Device::Cpu).unwrap()
    }

    #[test]
    fn td_target_stops_at_skill_ends() {
        // y = r + gamma (1 - done) (q' - alpha logp')
        let y = td_target(
            &t(&[1.0, 1.0, -0.5]),
            &t(&[0.0, 1.0, 0.0]),
            &t(&[2.0, 2.0, 4.0]),
            &t(&[-1.0, -1.0, 0.5]),
            0.9,
            0.2,
        )
        .unwrap();
        let y = y.to_vec1::<f32>().unwrap();
        let expected = [1.0 + 0.9 * (2.0 + 0.2), 1.0, -0.5 + 0.9 * (4.0 - 0.1)];
        for (a, b) in y.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{y:?} vs {expected:?}");
        }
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
        let critic_input = |left: &[f32]| -> Tensor {
            let rows: Vec<f32> = left
                .iter()
                .flat_map(|&l| {
                    if critic_time {
                        vec![0.0, l / 4.0]
                    } else {
                        vec![0.0]
                    }
                })
                .collect();
            matrix(rows, n, critic_dim).unwrap()
        };
        let mut loss = 0.0;
        for _ in 0..600 {
            let left: Vec<f32> = (0..n).map(|_| 1.0 + rng.below(4) as f32).collect();
            let next_left: Vec<f32> = left.iter().map(|l| l - 1.0).collect();
            let done: Vec<f32> = left
                .iter()
                .map(|&l| if l == 1.0 { 1.0 } else { 0.0 })
                .collect();
            let input = matrix(vec![0.0; n], n, 1).unwrap();
            let batch = SacBatch {
                input: input.clone(),
                critic_input: critic_input(&left),
                action: matrix(rng.normals(n), n, 1).unwrap(),
                reward: Tensor::ones(n, candle_core::DType::F32, &Device::Cpu).unwrap(),
                next_input: input,
                next_critic_input: critic_input(&next_left),
                done: Tensor::new(done.as_slice(), &Device::Cpu).unwrap(),
                noise: matrix(rng.normals(n), n, 1).unwrap(),
                next_noise: matrix(rng.normals(n), n, 1).unwrap(),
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

    /// A one-step bandit: reward = -|a - 0.5|^2 per coordinate. SAC must learn to act near 0.5.
    #[test]
    fn sac_solves_a_one_step_bandit_and_learned_alpha_moves() {
        let mut rng = Rng::new(11);
        let config = SacConfig {
            hidden: vec![32, 32],
            lr: 3e-3,
            ..Default::default()
        };
        let mut sac = Sac::new(
            1,
            1,
            1,
            &config,
            AlphaSchedule::Learned {
                initial: 0.1,
                target_entropy: -1.0,
            },
            &mut rng,
        )
        .unwrap();
        let alpha0 = sac.alpha().unwrap();
        for _ in 0..600 {
            let n = 64;
            let input = matrix(vec![0.0; n], n, 1).unwrap();
            let actions: Vec<f32> = (0..n).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
            let reward: Vec<f32> = actions
                .iter()
                .map(|a| -(a - 0.5) * (a - 0.5) * 10.0)
                .collect();
            let batch = SacBatch {
                input: input.clone(),
                critic_input: input.clone(),
                action: matrix(actions, n, 1).unwrap(),
                reward: Tensor::new(reward.as_slice(), &Device::Cpu).unwrap(),
                next_input: input.clone(),
                next_critic_input: input,
                done: Tensor::ones(n, candle_core::DType::F32, &Device::Cpu).unwrap(),
                noise: matrix(rng.normals(n), n, 1).unwrap(),
                next_noise: matrix(rng.normals(n), n, 1).unwrap(),
            };
            sac.update(&batch).unwrap();
        }
        let mean = sac.actor().act(vec![0.0], 1, None).unwrap()[0];
        assert!((mean - 0.5).abs() < 0.1, "mean action {mean}");
        assert!(sac.alpha().unwrap() != alpha0);
        assert_eq!(sac.steps(), 600);
    }
}
