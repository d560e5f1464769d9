//! METRA (Park, Rybkin and Levine, ICLR 2024), the second skill objective: a representation
//! `phi(s) in R^d` (the discriminator's network, through its observation filter) and unit
//! skills `z`. The policy's reward is `r = (phi(s') - phi(s))^T z` (eq. 12); `phi` maximises
//! the same term under the temporal-distance constraint `|phi(s) - phi(s')| <= 1` for every
//! observed transition, through the dual objective (eq. 11 with the paper's slack):
//!
//! `phi:    max E[(phi(s') - phi(s))^T z + lambda min(eps, 1 - |phi(s) - phi(s')|^2)]`
//! `lambda: min E[log lambda * min(eps, 1 - |phi(s) - phi(s')|^2)]`
//!
//! so `lambda` grows while the constraint is broken and shrinks while it holds with room.
//! With `metra.distance = "controllability"` the 1 is each transition's CSD distance
//! ([`crate::density`]).
//! (The paper's code averages the squared distance over the `d` coordinates; this follows
//! the paper's text, the Euclidean norm.)

use crate::adam::Adam;
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError, restore_var};
use candle_core::{Device, Result, Tensor, Var};
use strata_core::config::MetraConfig;
use strata_nn::Mlp;
use strata_nn::dense::Gradients;
use strata_transport::TransitionBatch;

/// `(phi(s') - phi(s))^T z` per row; `phi` and `phi_next` are `(rows, d)` row-major.
pub fn reward(phi: &[f32], phi_next: &[f32], z: &[f32], d: usize) -> Vec<f32> {
    phi.chunks_exact(d)
        .zip(phi_next.chunks_exact(d))
        .zip(z.chunks_exact(d))
        .map(|((p, q), z)| p.iter().zip(q).zip(z).map(|((p, q), z)| (q - p) * z).sum())
        .collect()
}

/// What phi sees of `x` for every row, then of `x'`: both go through the network as one
/// pass of `2n` rows.
pub fn stacked_states(batch: &TransitionBatch) -> Vec<f32> {
    batch
        .disc_obs
        .iter()
        .chain(&batch.disc_next)
        .copied()
        .collect()
}

/// The dual variable `lambda = exp(log lambda)`, with its own Adam.
pub struct Dual {
    log_lambda: Var,
    opt: Adam,
    slack: f64,
}

/// What one update of `phi` and `lambda` did.
#[derive(Clone, Copy, Debug, Default)]
pub struct MetraMetrics {
    /// `-(mean reward + lambda * mean penalty)`.
    pub loss: f64,
    /// Mean `(phi(s') - phi(s))^T z`.
    pub reward: f64,
    /// Mean `|phi(s') - phi(s)|`.
    pub distance: f64,
    /// `lambda` after the update.
    pub lambda: f64,
}

impl Dual {
    pub fn new(config: &MetraConfig) -> Result<Self> {
        let init = Tensor::new(&[config.dual_init.ln() as f32], &Device::Cpu)?;
        let log_lambda = Var::from_tensor(&init)?;
        let opt = Adam::new(
            "metra_dual",
            vec![("log_lambda".into(), log_lambda.clone())],
            config.dual_lr,
        )?;
        Ok(Self {
            log_lambda,
            opt,
            slack: config.slack,
        })
    }

    pub fn lambda(&self) -> Result<f64> {
        Ok((self.log_lambda.as_tensor().to_vec1::<f32>()?[0] as f64).exp())
    }
}

/// One Adam step of `phi` (`net`, `opt`) on a minibatch, then one of `log lambda` with the
/// penalty `phi` had before its step. `bounds`: each row's distance `d(s, s')` that
/// `|phi(s') - phi(s)|^2` must stay within ([`crate::density`]'s); `None`: 1 for every row,
/// METRA's temporal distance. `phi(s)` and `phi(s')` go through the network as one pass of
/// `2n` rows; the loss's gradient in its output, per row (`delta = phi(s') - phi(s)`, the
/// penalty's gradient only where `d - |delta|^2 < eps`):
/// `dL/dphi(s') = -(z - 2 lambda delta [d - |delta|^2 < eps]) / n = -dL/dphi(s)`.
pub fn train_step(
    net: &Mlp,
    opt: &mut Adam,
    dual: &mut Dual,
    batch: &TransitionBatch,
    bounds: Option<&[f32]>,
) -> Result<MetraMetrics> {
    let (n, d) = (batch.len(), batch.skill_dim);
    if let Some(b) = bounds
        && b.len() != n
    {
        candle_core::bail!("metra: {} distances for {n} transitions", b.len());
    }
    let tape = net.forward_tape(&stacked_states(batch), 2 * n)?;
    let (phi, phi_next) = tape.output.split_at(n * d);
    let lambda = dual.lambda()?;
    let slack = dual.slack;
    let mut d_out = vec![0.0f32; 2 * n * d];
    let (d_phi, d_next) = d_out.split_at_mut(n * d);
    let (mut reward_sum, mut penalty_sum, mut distance_sum) = (0.0f64, 0.0f64, 0.0f64);
    let rows = phi
        .chunks_exact(d)
        .zip(phi_next.chunks_exact(d))
        .zip(batch.skill.chunks_exact(d))
        .zip(d_phi.chunks_exact_mut(d).zip(d_next.chunks_exact_mut(d)));
    for (row, (((p, q), z), (gp, gq))) in rows.enumerate() {
        let delta: Vec<f32> = q.iter().zip(p).map(|(q, p)| q - p).collect();
        let squared: f64 = delta.iter().map(|&v| (v as f64).powi(2)).sum();
        reward_sum += delta
            .iter()
            .zip(z)
            .map(|(a, b)| (a * b) as f64)
            .sum::<f64>();
        distance_sum += squared.sqrt();
        let bound = bounds.map_or(1.0, |b| b[row] as f64);
        let room = bound - squared;
        let active = room < slack;
        penalty_sum += room.min(slack);
        for (((gp, gq), &z), &delta) in gp.iter_mut().zip(gq.iter_mut()).zip(z).zip(&delta) {
            let penalty_grad = if active {
                2.0 * lambda as f32 * delta
            } else {
                0.0
            };
            *gq = -(z - penalty_grad) / n as f32;
            *gp = -*gq;
        }
    }
    let mut grads = Gradients::zeros(net);
    net.backward(&tape, d_out, Some(&mut grads), None)?;
    opt.step(grads.slices())?;
    let (reward, penalty) = (reward_sum / n as f64, penalty_sum / n as f64);
    // d/d(log lambda) of log lambda * E[penalty].
    dual.opt.step([[penalty as f32].as_slice()])?;
    Ok(MetraMetrics {
        loss: -(reward + lambda * penalty),
        reward,
        distance: distance_sum / n as f64,
        lambda: dual.lambda()?,
    })
}

impl Checkpointable for Dual {
    fn save(&self, snap: &mut Snapshot) -> std::result::Result<(), SnapshotError> {
        snap.put_tensor("metra/log_lambda", self.log_lambda.as_tensor())?;
        self.opt.save(snap)
    }

    fn restore(&mut self, snap: &Snapshot) -> std::result::Result<(), SnapshotError> {
        restore_var(snap, "metra/log_lambda", &self.log_lambda)?;
        self.opt.restore(snap)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use strata_core::{Rng, SkillPrior};
    use strata_nn::matrix;

    #[test]
    fn the_reward_is_the_skill_times_the_change_of_phi() {
        // Row 1: delta = (0.5, -1.0), z = (0.6, 0.8): 0.3 - 0.8 = -0.5. Row 2: delta = (2, 0).
        let r = reward(
            &[1.0, 2.0, 0.0, 0.0],
            &[1.5, 1.0, 2.0, 0.0],
            &[0.6, 0.8, 1.0, 0.0],
            2,
        );
        assert_eq!(r, vec![0.6 * 0.5 - 0.8 * 1.0, 2.0]);
    }

    /// Transitions of a point that moves `step` along its unit skill from a random start.
    fn toy_batch(n: usize, step: f32, rng: &mut Rng) -> TransitionBatch {
        let sphere = SkillPrior::Sphere { dim: 2 };
        let mut batch = TransitionBatch::new(1, 2, 1, 2);
        for _ in 0..n {
            let z = sphere.sample(rng);
            let s = [rng.uniform_in(-1.0, 1.0), rng.uniform_in(-1.0, 1.0)];
            let next = [s[0] + step * z[0], s[1] + step * z[1]];
            batch.push(&[0.0], &z, &[0.0], &[0.0], [&s, &next], 2);
        }
        batch
    }

    fn phi_net(seed: u64) -> (Mlp, Adam) {
        let net = Mlp::new("disc", &[2, 32, 32, 2], &mut Rng::new(seed)).unwrap();
        let opt = Adam::new("disc", net.named_vars(), 1e-3).unwrap();
        (net, opt)
    }

    /// The hand-written gradient is autograd's of `-mean[(phi(s') - phi(s))^T z + lambda
    /// min(eps, 1 - |phi(s') - phi(s)|^2)]`, with the constraint active on some rows.
    #[test]
    fn a_step_follows_the_autograd_gradient_of_the_dual_objective() {
        let batch = toy_batch(64, 0.3, &mut Rng::new(3));
        let config = MetraConfig::default();
        let (mine, mut mine_opt) = phi_net(5);
        let (theirs, mut theirs_opt) = phi_net(5);
        // Stretch phi so that the constraint binds on part of the batch.
        mine.scale_output_layer(50.0).unwrap();
        theirs.scale_output_layer(50.0).unwrap();
        let mut dual = Dual::new(&config).unwrap();
        let m = train_step(&mine, &mut mine_opt, &mut dual, &batch, None).unwrap();
        assert!(m.distance > 0.5 && m.distance < 2.0, "{}", m.distance);

        let x = matrix(batch.disc_obs.clone(), 64, 2).unwrap();
        let y = matrix(batch.disc_next.clone(), 64, 2).unwrap();
        let z = matrix(batch.skill.clone(), 64, 2).unwrap();
        let delta = (candle_core::Module::forward(&theirs, &y).unwrap()
            - candle_core::Module::forward(&theirs, &x).unwrap())
        .unwrap();
        let inner = (&delta * &z).unwrap().sum(1).unwrap();
        let room = (delta.sqr().unwrap().sum(1).unwrap().neg().unwrap() + 1.0).unwrap();
        let penalty = room.clamp(f32::MIN, config.slack as f32).unwrap();
        let objective = (inner + (penalty.clone() * config.dual_init).unwrap()).unwrap();
        let loss = objective.mean_all().unwrap().neg().unwrap();
        let loss_value = loss.to_scalar::<f32>().unwrap() as f64;
        assert!((m.loss - loss_value).abs() < 1e-4 * loss_value.abs().max(1.0));
        let store = loss.backward().unwrap();
        let grads = crate::adam::autograd_gradients(&store, &theirs.vars());
        theirs_opt.step(grads.iter().map(|g| g.as_slice())).unwrap();
        // All of phi's output bias cancels in phi(s') - phi(s): its gradient is zero.
        crate::adam::assert_same_first_step(&mine.vars(), &theirs.vars(), &grads);
        // Some rows break the constraint: the mean penalty is negative and lambda grows.
        let mean_penalty = penalty.mean_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(mean_penalty < 0.0, "{mean_penalty}");
        assert!(m.lambda > config.dual_init, "{}", m.lambda);
    }

    /// Left alone, phi would stretch without bound (the reward grows with it); the dual keeps
    /// the mean step within the bound (1 for METRA, or a per-transition distance) while phi
    /// uses the room it has.
    #[test]
    fn the_constraint_holds_on_a_toy_environment() {
        for bound in [None, Some(4.0f32)] {
            let mut rng = Rng::new(7);
            let (net, mut opt) = phi_net(1);
            let config = MetraConfig {
                dual_lr: 1e-2,
                ..Default::default()
            };
            let mut dual = Dual::new(&config).unwrap();
            let mut last = MetraMetrics::default();
            let mut distances = Vec::new();
            let bounds = bound.map(|b| vec![b; 128]);
            for _ in 0..3000 {
                let batch = toy_batch(128, 0.1, &mut rng);
                last = train_step(&net, &mut opt, &mut dual, &batch, bounds.as_deref()).unwrap();
                distances.push(last.distance);
            }
            // The largest step allowed: the square root of the bound.
            let allowed = bound.map_or(1.0, |b| b.sqrt() as f64);
            let tail = distances[2500..].iter().sum::<f64>() / 500.0;
            assert!(
                tail <= 1.02 * allowed,
                "mean |phi(s') - phi(s)| {tail} of {allowed}"
            );
            // The skills' steps are what the constraint allows: phi scales them to about it.
            assert!(
                last.reward > 0.8 * allowed && tail > 0.9 * allowed,
                "reward {} distance {tail} of {allowed}",
                last.reward
            );
        }
    }
}
