//! CSD's controllability-aware distance (Park, Lee, Lee and Abbeel, ICML 2023) for METRA's
//! constraint (`metra.distance = "controllability"`): a diagonal Gaussian model of how what
//! `phi` sees changes in one step, `x' - x ~ N(mu(x), diag sigma(x)^2)`, fitted by maximum
//! likelihood to the replay, and
//!
//! `d(x, x') = (1/k) sum_i ((x'_i - x_i - mu_i(x)) / sigma_i(x))^2`
//!
//! over the `k` numbers `phi` sees. A change the skills make all the time (the gripper moving)
//! is predicted and near; one they seldom make (the block moving) is far, so `phi` may
//! stretch over it and the reward for making it is large. Once the skills make it often the
//! model predicts it and its reward shrinks: the skills keep seeking what they cannot yet do
//! reliably. CSD's distance has mean `k` under the model; dividing by `k` gives mean 1, the
//! temporal distance's, so METRA's dual settings carry over.

use crate::adam::Adam;
use crate::discriminator::HALF_LN_TAU;
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError, restore_var};
use candle_core::Result;
use strata_core::Rng;
use strata_nn::dense::Gradients;
use strata_nn::{Mlp, layer_sizes};
use strata_transport::TransitionBatch;

pub struct Density {
    /// `x -> (mu(x), log sigma(x))`, `2k` outputs.
    net: Mlp,
    opt: Adam,
    min_log_std: f32,
    dim: usize,
}

/// What one step of the model did.
#[derive(Clone, Debug)]
pub struct DensityStep {
    /// `d(x, x')` of each row under the model as it was before the step.
    pub distances: Vec<f32>,
    /// The mean negative log-likelihood of the rows' changes, per row, before the step.
    pub nll: f64,
}

impl Density {
    /// A model of the change of `dim` numbers, `hidden` wide, whose standard deviations stay
    /// at `min_std` or above.
    pub fn new(dim: usize, hidden: &[usize], lr: f64, min_std: f64, rng: &mut Rng) -> Result<Self> {
        let net = Mlp::new("density", &layer_sizes(dim, hidden, 2 * dim), rng)?;
        let opt = Adam::new("metra_density", net.named_vars(), lr)?;
        Ok(Self {
            net,
            opt,
            min_log_std: min_std.ln() as f32,
            dim,
        })
    }

    /// The distances of `batch`'s transitions (`disc_obs` to `disc_next`), then one Adam step
    /// on the mean negative log-likelihood. The first step starts the model at the Gaussian
    /// of the batch's own changes (output weights near zero, biases its mean and log std), as
    /// a unit Gaussian would be orders of magnitude off for changes of a few millimetres.
    /// The loss's gradient in the outputs, per row and coordinate (`e = x' - x - mu`):
    /// `dL/dmu = -e / (sigma^2 n)`, `dL/dlog sigma = (1 - e^2 / sigma^2) / n` (0 where the
    /// floor holds `log sigma`).
    pub fn distances_then_step(&mut self, batch: &TransitionBatch) -> Result<DensityStep> {
        let (n, k) = (batch.len(), self.dim);
        let change: Vec<f32> = batch
            .disc_next
            .iter()
            .zip(&batch.disc_obs)
            .map(|(b, a)| b - a)
            .collect();
        if self.opt.steps() == 0 {
            self.start_at(&change, n)?;
        }
        let tape = self.net.forward_tape(&batch.disc_obs, n)?;
        let mut d_out = vec![0.0f32; n * 2 * k];
        let mut distances = Vec::with_capacity(n);
        let mut nll = 0.0f64;
        let rows = tape
            .output
            .chunks_exact(2 * k)
            .zip(change.chunks_exact(k))
            .zip(d_out.chunks_exact_mut(2 * k));
        for ((out, change), grad) in rows {
            let (mu, log_std) = out.split_at(k);
            let (g_mu, g_log_std) = grad.split_at_mut(k);
            let mut squared = 0.0f64;
            for i in 0..k {
                let floored = log_std[i] < self.min_log_std;
                let log_std = log_std[i].max(self.min_log_std);
                let inv_var = (-2.0 * log_std).exp();
                let e = change[i] - mu[i];
                let u2 = e * e * inv_var;
                squared += u2 as f64;
                nll += 0.5 * u2 as f64 + log_std as f64 + HALF_LN_TAU;
                g_mu[i] = -e * inv_var / n as f32;
                g_log_std[i] = if floored { 0.0 } else { (1.0 - u2) / n as f32 };
            }
            distances.push((squared / k as f64) as f32);
        }
        let mut grads = Gradients::zeros(&self.net);
        self.net.backward(&tape, d_out, Some(&mut grads), None)?;
        self.opt.step(grads.slices())?;
        Ok(DensityStep {
            distances,
            nll: nll / n.max(1) as f64,
        })
    }

    /// The constant Gaussian of `change` (`n` rows): what the model first predicts.
    fn start_at(&self, change: &[f32], n: usize) -> Result<()> {
        let k = self.dim;
        let mut bias = vec![0.0f32; 2 * k];
        for i in 0..k {
            let column = || change.iter().skip(i).step_by(k).map(|&v| v as f64);
            let mean = column().sum::<f64>() / n.max(1) as f64;
            let var = column().map(|v| (v - mean).powi(2)).sum::<f64>() / n.max(1) as f64;
            bias[i] = mean as f32;
            bias[k + i] = (0.5 * var.ln()).max(self.min_log_std as f64) as f32;
        }
        self.net.scale_output_layer(1e-3)?;
        self.net.set_output_bias(&bias)
    }
}

impl Checkpointable for Density {
    fn save(&self, snap: &mut Snapshot) -> std::result::Result<(), SnapshotError> {
        for (name, var) in self.net.named_vars() {
            snap.put_tensor(format!("metra/{name}"), var.as_tensor())?;
        }
        self.opt.save(snap)
    }

    fn restore(&mut self, snap: &Snapshot) -> std::result::Result<(), SnapshotError> {
        for (name, var) in self.net.named_vars() {
            restore_var(snap, &format!("metra/{name}"), &var)?;
        }
        self.opt.restore(snap)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point whose first coordinate moves by `N(0.05, 0.02^2)` every step and whose second
    /// never moves, except in `rare` of the rows, by 0.05.
    fn batch(n: usize, rare: usize, rng: &mut Rng) -> TransitionBatch {
        let mut batch = TransitionBatch::new(1, 2, 1, 2);
        for row in 0..n {
            let s = [rng.uniform_in(-1.0, 1.0), rng.uniform_in(-1.0, 1.0)];
            let pushed = if row < rare { 0.05 } else { 0.0 };
            let next = [s[0] + 0.05 + 0.02 * rng.normal(), s[1] + pushed];
            batch.push(&[0.0], &[1.0, 0.0], &[0.0], &[0.0], [&s, &next], 2);
        }
        batch
    }

    /// The model learns both coordinates' changes: the common move is about one standard
    /// deviation away in its coordinate (distance near 1/2 over two), and a move of the same
    /// size in the coordinate that seldom moves is far: the fitted std there, which the rare
    /// moves themselves set (2 rows of 0.05 in 128: about 6 mm), puts it 8 std out, d near 32.
    #[test]
    fn a_rare_change_is_far_and_a_common_one_near() {
        let mut rng = Rng::new(11);
        let mut density = Density::new(2, &[32, 32], 1e-3, 1e-3, &mut rng).unwrap();
        let mut first = None;
        let mut last = None;
        for _ in 0..1500 {
            let step = density
                .distances_then_step(&batch(128, 2, &mut rng))
                .unwrap();
            first.get_or_insert(step.nll);
            last = Some(step);
        }
        let last = last.unwrap();
        assert!(
            last.nll < first.unwrap(),
            "{} then {}",
            first.unwrap(),
            last.nll
        );
        let common: f32 = last.distances[2..].iter().sum::<f32>() / 126.0;
        assert!((0.25..0.75).contains(&common), "common {common}");
        let rare = last.distances[0].min(last.distances[1]);
        assert!(
            rare > 25.0 && rare > 40.0 * common,
            "rare {rare}, common {common}"
        );
    }

    /// The hand-written gradient is autograd's of the mean negative log-likelihood.
    #[test]
    fn a_step_follows_the_autograd_gradient_of_the_likelihood() {
        use crate::adam::autograd_gradients;
        use candle_core::{D, Module};
        use strata_nn::matrix;
        let mut rng = Rng::new(4);
        let b = batch(64, 8, &mut rng);
        let mut mine = Density::new(2, &[16], 1e-3, 1e-3, &mut Rng::new(9)).unwrap();
        let theirs = Density::new(2, &[16], 1e-3, 1e-3, &mut Rng::new(9)).unwrap();
        let x = matrix(b.disc_obs.clone(), 64, 2).unwrap();
        let change = (matrix(b.disc_next.clone(), 64, 2).unwrap() - &x).unwrap();
        // The start `mine` makes at its first step, made by hand for autograd's copy.
        let rows: Vec<f32> = change.flatten_all().unwrap().to_vec1().unwrap();
        theirs.start_at(&rows, 64).unwrap();
        let mut theirs_opt = Adam::new("t", theirs.net.named_vars(), 1e-3).unwrap();
        let step = mine.distances_then_step(&b).unwrap();

        let out = theirs.net.forward(&x).unwrap();
        let mu = out.narrow(D::Minus1, 0, 2).unwrap();
        let log_std = out
            .narrow(D::Minus1, 2, 2)
            .unwrap()
            .clamp(-6.9077554f32, f32::MAX)
            .unwrap();
        let u2 = ((change - mu).unwrap().sqr().unwrap()
            * (log_std.clone() * -2.0).unwrap().exp().unwrap())
        .unwrap();
        let nll = ((u2.clone() * 0.5).unwrap() + log_std)
            .unwrap()
            .sum(1)
            .unwrap();
        let loss = (nll.mean_all().unwrap() + 2.0 * HALF_LN_TAU).unwrap();
        let value = loss.to_scalar::<f32>().unwrap() as f64;
        assert!(
            (step.nll - value).abs() < 1e-4 * value.abs().max(1.0),
            "{} vs {value}",
            step.nll
        );
        let d: Vec<f32> = (u2.sum(1).unwrap() / 2.0).unwrap().to_vec1().unwrap();
        assert_eq!(step.distances.len(), d.len(), "distances");
        for (a, b) in step.distances.iter().zip(&d) {
            assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "{a} vs {b}");
        }
        let store = loss.backward().unwrap();
        let grads = autograd_gradients(&store, &theirs.net.vars());
        theirs_opt.step(grads.iter().map(|g| g.as_slice())).unwrap();
        crate::adam::assert_same_first_step(&mine.net.vars(), &theirs.net.vars(), &grads);
    }
}
