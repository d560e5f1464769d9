//! The skill discriminator `q(z | x)`.
//!
//! Continuous (cDIAYN): an MLP gives `mu(x) in R^d`; `q` is a Gaussian of fixed std
//! `sigma` around `mu` pushed through `tanh`, so its support is `(-1, 1)^d`:
//! `log q(z|x) = log N(atanh(z); mu(x), sigma^2 I) - sum_j log(1 - z_j^2)`, with `z`
//! clipped to `+-(1 - 1e-6)` before `atanh`.
//! Discrete (DIAYN): the MLP gives `K` logits and `log q(z|x) = log_softmax(logits)[z]`.
//! Both train by maximising `log q(z|x')` on the most recent transitions.
//! METRA (`objective = "metra"`): the same network is the representation `phi(x)`, trained
//! by [`crate::metra`]'s dual objective.

use crate::adam::Adam;
use crate::density::Density;
use crate::metra::{self, Dual};
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError, restore_var};
use candle_core::{Module, Result, Tensor};
use strata_core::config::{Config, MetraDistance, Objective};
use strata_core::run_dir::checkpoint_names;
use strata_core::{Rng, SkillPrior};
use strata_nn::dense::Gradients;
use strata_nn::{Mlp, layer_sizes};
use strata_transport::TransitionBatch;

pub const Z_CLIP: f32 = 1.0 - 1e-6;
pub(crate) const HALF_LN_TAU: f64 = 0.918_938_533_204_672_8; // 0.5 ln(2 pi)

/// `atanh(clip(z))` and `sum_j log(1 - clip(z_j)^2)` of one skill vector.
pub fn squash_terms(z: &[f32]) -> (Vec<f32>, f32) {
    let clipped: Vec<f32> = z.iter().map(|v| v.clamp(-Z_CLIP, Z_CLIP)).collect();
    let u = clipped.iter().map(|v| v.atanh()).collect();
    let log_jac = clipped.iter().map(|v| (1.0 - v * v).ln()).sum();
    (u, log_jac)
}

/// Host-side `log q(z|x)` of the tanh-squashed Gaussian with mean `mu`.
pub fn tanh_gaussian_log_density(z: &[f32], mu: &[f32], sigma: f64) -> f64 {
    let (u, log_jac) = squash_terms(z);
    log_density_of_terms(&u, log_jac, mu, sigma)
}

/// The same density from `z`'s [`squash_terms`].
fn log_density_of_terms(u: &[f32], log_jac: f32, mu: &[f32], sigma: f64) -> f64 {
    let quad: f64 = u
        .iter()
        .zip(mu)
        .map(|(&u, &m)| ((u - m) as f64 / sigma).powi(2))
        .sum();
    -0.5 * quad - u.len() as f64 * (sigma.ln() + HALF_LN_TAU) - log_jac as f64
}

/// `E[tanh(u)]`, `u ~ N(mu, sigma^2)`, by 5-point Gauss-Hermite quadrature.
pub fn tanh_gaussian_mean(mu: f64, sigma: f64) -> f64 {
    const NODES: [(f64, f64); 5] = [
        (0.0, 0.945_308_720_482_942),
        (0.958_572_464_613_819, 0.393_619_323_152_241),
        (-0.958_572_464_613_819, 0.393_619_323_152_241),
        (2.020_182_870_456_086, 0.019_953_242_059_046),
        (-2.020_182_870_456_086, 0.019_953_242_059_046),
    ];
    NODES
        .iter()
        .map(|(x, w)| w * (mu + std::f64::consts::SQRT_2 * sigma * x).tanh())
        .sum::<f64>()
        / std::f64::consts::PI.sqrt()
}

/// `log sum_k exp(l_k)` of a row of logits, without overflow.
pub fn log_sum_exp(logits: &[f32]) -> f32 {
    let max = logits.iter().copied().fold(f32::MIN, f32::max);
    max + logits.iter().map(|v| (v - max).exp()).sum::<f32>().ln()
}

pub struct Discriminator {
    prior: SkillPrior,
    net: Mlp,
    sigma: f64,
    opt: Adam,
    /// METRA's dual variable; `None` for cDIAYN.
    metra: Option<Dual>,
    /// METRA with `metra.distance = "controllability"`: the model behind the distance.
    density: Option<Density>,
}

/// What one round of discriminator training did.
#[derive(Clone, Copy, Debug, Default)]
pub struct DiscriminatorMetrics {
    pub loss: f64,
    /// METRA: the mean `(phi(s') - phi(s))^T z`.
    pub log_q: f64,
    /// METRA only: lambda after the step and the mean `|phi(s') - phi(s)|`.
    pub dual_lambda: Option<f64>,
    pub phi_distance: Option<f64>,
    /// The controllability distance's model: its mean negative log-likelihood.
    pub density_nll: Option<f64>,
}

impl Discriminator {
    pub fn new(
        prior: SkillPrior,
        obs_dim: usize,
        hidden: &[usize],
        sigma: f64,
        lr: f64,
        rng: &mut Rng,
    ) -> Result<Self> {
        let net = Mlp::new(
            "disc",
            &layer_sizes(obs_dim, hidden, prior.input_dim()),
            rng,
        )?;
        let opt = Adam::new("disc", net.named_vars(), lr)?;
        Ok(Self {
            prior,
            net,
            sigma,
            opt,
            metra: None,
            density: None,
        })
    }

    /// The network of `config`'s objective (its layer's `[discriminator]`, and for METRA its
    /// dual variable), seeing `obs_dim` numbers.
    pub fn of_config(config: &Config, obs_dim: usize, rng: &mut Rng) -> Result<Self> {
        let d = &config.discriminator;
        let prior = config.skills.prior();
        let mut disc = Self::new(prior, obs_dim, &d.hidden, d.sigma, d.lr, rng)?;
        if config.objective == Objective::Metra {
            disc.metra = Some(Dual::new(&config.metra)?);
            if config.metra.distance == MetraDistance::Controllability {
                let min_std = config.metra.density_min_std;
                disc.density = Some(Density::new(obs_dim, &d.hidden, d.lr, min_std, rng)?);
            }
        }
        Ok(disc)
    }

    pub fn objective(&self) -> Objective {
        if self.metra.is_some() {
            Objective::Metra
        } else {
            Objective::Cdiayn
        }
    }

    pub fn prior(&self) -> SkillPrior {
        self.prior
    }

    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// `mu(x)` (continuous) or the logits (discrete), `(batch, skill_dim)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.net.forward(x)
    }

    /// One Adam step maximising `log q(z|x')` on a minibatch (`x'` = what the discriminator
    /// sees of the next state); returns (loss, mean log q). The loss `-mean log q` is
    /// backpropagated by hand: its gradient in the network's output is, per row,
    /// `-(atanh z - mu) / (sigma^2 n)` (continuous) or `(softmax - z) / n` (discrete).
    pub fn train_step(&mut self, batch: &TransitionBatch) -> Result<DiscriminatorMetrics> {
        if let Some(dual) = &mut self.metra {
            let density = match &mut self.density {
                Some(model) => Some(model.distances_then_step(batch)?),
                None => None,
            };
            let bounds = density.as_ref().map(|s| s.distances.as_slice());
            let m = metra::train_step(&self.net, &mut self.opt, dual, batch, bounds)?;
            return Ok(DiscriminatorMetrics {
                loss: m.loss,
                log_q: m.reward,
                dual_lambda: Some(m.lambda),
                phi_distance: Some(m.distance),
                density_nll: density.map(|s| s.nll),
            });
        }
        let n = batch.len();
        let tape = self.net.forward_tape(&batch.disc_next, n)?;
        let d = self.prior.input_dim();
        let mut d_out = vec![0.0f32; n * d];
        let mut log_q_sum = 0.0f64;
        let rows = tape
            .output
            .chunks_exact(d)
            .zip(batch.skill.chunks_exact(d))
            .zip(d_out.chunks_exact_mut(d));
        match self.prior {
            SkillPrior::Continuous { .. } | SkillPrior::Sphere { .. } => {
                let inv_var = (1.0 / (self.sigma * self.sigma)) as f32;
                for ((mu, z), grad) in rows {
                    let (u, log_jac) = squash_terms(z);
                    log_q_sum += log_density_of_terms(&u, log_jac, mu, self.sigma);
                    for ((g, &u), &m) in grad.iter_mut().zip(&u).zip(mu) {
                        *g = -(u - m) * inv_var / n as f32;
                    }
                }
            }
            SkillPrior::Discrete { .. } => {
                for ((logits, z), grad) in rows {
                    let log_sum = log_sum_exp(logits);
                    let weight: f32 = z.iter().sum();
                    for ((g, &l), &zk) in grad.iter_mut().zip(logits).zip(z) {
                        log_q_sum += (zk * (l - log_sum)) as f64;
                        *g = ((l - log_sum).exp() * weight - zk) / n as f32;
                    }
                }
            }
        }
        let mut grads = Gradients::zeros(&self.net);
        self.net.backward(&tape, d_out, Some(&mut grads), None)?;
        self.opt.step(grads.slices())?;
        let log_q = log_q_sum / n.max(1) as f64;
        Ok(DiscriminatorMetrics {
            loss: -log_q,
            log_q,
            ..Default::default()
        })
    }

    /// The network output for `rows` rows of observations (`cols` wide), on the host.
    pub fn output_rows(&self, x: &[f32], rows: usize, cols: usize) -> Result<Vec<f32>> {
        if x.len() != rows * cols {
            candle_core::bail!(
                "discriminator: {} values for {rows} rows of {cols}",
                x.len()
            );
        }
        self.net.forward_rows(x, rows)
    }
}

impl Checkpointable for Discriminator {
    fn save(&self, snap: &mut Snapshot) -> std::result::Result<(), SnapshotError> {
        for (name, var) in self.net.named_vars() {
            snap.put_tensor(
                format!("{}{name}", checkpoint_names::WEIGHTS),
                var.as_tensor(),
            )?;
        }
        if let Some(dual) = &self.metra {
            dual.save(snap)?;
        }
        if let Some(density) = &self.density {
            density.save(snap)?;
        }
        self.opt.save(snap)
    }

    fn restore(&mut self, snap: &Snapshot) -> std::result::Result<(), SnapshotError> {
        for (name, var) in self.net.named_vars() {
            restore_var(snap, &format!("{}{name}", checkpoint_names::WEIGHTS), &var)?;
        }
        if let Some(dual) = &mut self.metra {
            dual.restore(snap)?;
        }
        if let Some(density) = &mut self.density {
            density.restore(snap)?;
        }
        self.opt.restore(snap)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_hermite_mean_of_tanh() {
        assert!(tanh_gaussian_mean(0.0, 0.1).abs() < 1e-12);
        // Small sigma: close to tanh(mu); large mu: close to 1.
        assert!((tanh_gaussian_mean(0.5, 0.01) - 0.5f64.tanh()).abs() < 1e-4);
        assert!(tanh_gaussian_mean(5.0, 0.1) > 0.999);
    }

    use crate::adam::var_values;
    use candle_core::D;
    use strata_nn::matrix;

    /// The density integrates to one over (-1, 1) and its CDF matches the Gaussian's
    /// through atanh, also for a mean far past the box edge.
    #[test]
    fn tanh_gaussian_density_integrates_to_one() {
        for (mu, sigma) in [(0.0f32, 0.1), (0.7, 0.1), (1.5, 0.1), (-0.3, 0.5)] {
            // Integrate in u = atanh(z) space is circular; integrate in z directly with a fine midpoint rule.
            let n = 2_000_000;
            let h = 2.0 / n as f64;
            let (mut total, mut below_half) = (0.0, 0.0);
            for i in 0..n {
                let z = -1.0 + (i as f64 + 0.5) * h;
                let p = tanh_gaussian_log_density(&[z as f32], &[mu], sigma).exp() * h;
                total += p;
                if z < 0.5 {
                    below_half += p;
                }
            }
            assert!((total - 1.0).abs() < 2e-3, "mu {mu}: integral {total}");
            // P(z < 0.5) = Phi((atanh 0.5 - mu) / sigma).
            let t = ((0.5f64).atanh() - mu as f64) / sigma;
            let phi = 0.5 * (1.0 + erf(t / std::f64::consts::SQRT_2));
            assert!(
                (below_half - phi).abs() < 2e-3,
                "mu {mu}: cdf {below_half} vs {phi}"
            );
        }
    }

    fn erf(x: f64) -> f64 {
        // Abramowitz-Stegun 7.1.26, |error| < 1.5e-7.
        let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
        let y = 1.0
            - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736)
                * t
                + 0.254_829_592)
                * t
                * (-x * x).exp();
        if x >= 0.0 { y } else { -y }
    }

    /// `log q(z|x)` per row through candle's tensor ops, differentiable in the weights: the
    /// oracle for the hand-written pass.
    fn tensor_log_q(disc: &Discriminator, x: &Tensor, z: &[f32]) -> Tensor {
        let out = disc.forward(x).unwrap();
        let (batch, d) = out.dims2().unwrap();
        match disc.prior {
            SkillPrior::Continuous { .. } | SkillPrior::Sphere { .. } => {
                let mut u = Vec::with_capacity(batch * d);
                let mut log_jac = Vec::with_capacity(batch);
                for row in z.chunks(d) {
                    let (ur, j) = squash_terms(row);
                    u.extend(ur);
                    log_jac.push(j);
                }
                let quad = ((matrix(u, batch, d).unwrap() - &out).unwrap() / disc.sigma)
                    .unwrap()
                    .sqr()
                    .unwrap()
                    .sum(D::Minus1)
                    .unwrap();
                let constant = d as f64 * (disc.sigma.ln() + HALF_LN_TAU);
                let log_n = ((quad * -0.5).unwrap() - constant).unwrap();
                (log_n - Tensor::from_vec(log_jac, batch, out.device()).unwrap()).unwrap()
            }
            SkillPrior::Discrete { .. } => {
                let log_p = candle_nn::ops::log_softmax(&out, D::Minus1).unwrap();
                (log_p * matrix(z.to_vec(), batch, d).unwrap())
                    .unwrap()
                    .sum(D::Minus1)
                    .unwrap()
            }
        }
    }

    /// One hand-written training step moves the weights exactly as Adam on candle
    /// autograd's gradient of `-mean log q` does, for both priors.
    #[test]
    fn a_training_step_follows_the_autograd_gradient() {
        for prior in [
            SkillPrior::Continuous { dim: 2 },
            SkillPrior::Discrete { count: 3 },
        ] {
            let k = prior.input_dim();
            let make =
                || Discriminator::new(prior, 2, &[16, 16], 0.1, 1e-3, &mut Rng::new(6)).unwrap();
            let (mut mine, mut theirs) = (make(), make());
            let mut rng = Rng::new(2);
            let mut batch = TransitionBatch::new(2, k, 2, 2);
            for _ in 0..32 {
                let z = prior.sample(&mut rng);
                let x = [rng.normal(), rng.normal()];
                batch.push(
                    &[0.0, 0.0],
                    &z,
                    &[0.0, 0.0],
                    &[0.0, 0.0],
                    [&[0.0, 0.0], &x],
                    2,
                );
            }
            let m = mine.train_step(&batch).unwrap();

            let x = matrix(batch.disc_next.clone(), 32, 2).unwrap();
            let lq = tensor_log_q(&theirs, &x, &batch.skill);
            let loss = lq.mean_all().unwrap().neg().unwrap();
            assert!(
                (m.loss - loss.to_scalar::<f32>().unwrap() as f64).abs()
                    < 1e-3 * m.loss.abs().max(1.0)
            );
            let store = loss.backward().unwrap();
            let grads = crate::adam::autograd_gradients(&store, &theirs.net.vars());
            theirs.opt.step(grads.iter().map(|g| g.as_slice())).unwrap();
            assert_eq!(mine.net.vars().len(), theirs.net.vars().len(), "tensors");
            for (a, b) in mine.net.vars().iter().zip(theirs.net.vars()) {
                let (a, b) = (var_values(a), var_values(&b));
                assert_eq!(a.len(), b.len(), "{prior:?}: lengths");
                for (x, y) in a.iter().zip(&b) {
                    assert!((x - y).abs() < 1e-6, "{prior:?}: {x} vs {y}");
                }
            }
        }
    }

    #[test]
    fn tensor_log_q_matches_the_host_formula_and_training_raises_it() {
        let mut rng = Rng::new(3);
        let mut d = Discriminator::new(
            SkillPrior::Continuous { dim: 2 },
            2,
            &[32, 32],
            0.1,
            1e-3,
            &mut rng,
        )
        .unwrap();
        // The discriminator sees x' only through disc_next: next_obs is left at zero.
        let mut batch = TransitionBatch::new(2, 2, 2, 2);
        for _ in 0..128 {
            let z = SkillPrior::Continuous { dim: 2 }.sample(&mut rng);
            // States that encode the skill: x' = 0.5 z plus a little noise.
            let x: Vec<f32> = z.iter().map(|v| 0.5 * v + 0.01 * rng.normal()).collect();
            batch.push(
                &[0.0, 0.0],
                &z,
                &[0.0, 0.0],
                &[0.0, 0.0],
                [&[0.0, 0.0], &x],
                2,
            );
        }
        let x = matrix(batch.disc_next.clone(), 128, 2).unwrap();
        let lq = tensor_log_q(&d, &x, &batch.skill).to_vec1::<f32>().unwrap();
        let mu = d.output_rows(&batch.disc_next, 128, 2).unwrap();
        for i in 0..4 {
            let host = tanh_gaussian_log_density(
                &batch.skill[2 * i..2 * i + 2],
                &mu[2 * i..2 * i + 2],
                0.1,
            );
            assert!(
                (lq[i] as f64 - host).abs() < 1e-3 * host.abs().max(1.0),
                "{} vs {host}",
                lq[i]
            );
        }
        let first = d.train_step(&batch).unwrap().log_q;
        let mut last = first;
        for _ in 0..300 {
            last = d.train_step(&batch).unwrap().log_q;
        }
        assert!(last > first + 10.0, "log q {first} -> {last}");
    }
}
