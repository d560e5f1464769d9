//! The intrinsic reward, recomputed with the current discriminator every time a batch is
//! sampled.
//!
//! Thesis (eq. 5.3 as coded, DADS form), `z_i ~ p(z)`, `i = 1..L`:
//! `r = log q(z|x') - log((q(z|x') + sum_i q(z_i|x')) / (L+1))`
//!   `= log(L+1) - log(1 + sum_i exp(clip(log q(z_i|x') - log q(z|x'), -50, 50)))`.
//! Exact: the denominator estimates `E_p[q(z_i|x')] = 2^-d` (q is a density on the
//! prior's box), so `r = log q(z|x') + d log 2`.
//! Discrete DIAYN: `r = log softmax(logits(x'))[z] - log(1/K)`.

use crate::discriminator::{log_sum_exp, squash_terms, tanh_gaussian_log_density};
use strata_core::{Rng, SkillPrior};
use strata_nn::{threads, vectorised};

/// `L` prior samples, kept as `atanh(z_i)` and `sum log(1 - z_i^2)`: all a ratio of
/// densities needs (the Gaussian's normalising constant cancels).
pub struct PriorSamples {
    dim: usize,
    /// `atanh(z_i)` coordinate by coordinate, `u[j * L + i]`: the reward's inner loop runs
    /// over the samples, which the compiler then vectorises.
    u: Vec<f32>,
    log_jac: Vec<f32>,
}

impl PriorSamples {
    pub fn draw(count: usize, dim: usize, rng: &mut Rng) -> Self {
        let zs: Vec<Vec<f32>> = (0..count)
            .map(|_| (0..dim).map(|_| rng.uniform_in(-1.0, 1.0)).collect())
            .collect();
        Self::from_skills(&zs)
    }

    pub fn from_skills(zs: &[Vec<f32>]) -> Self {
        let dim = zs.first().map_or(0, |z| z.len());
        let (mut u, mut log_jac) = (vec![0.0; dim * zs.len()], Vec::with_capacity(zs.len()));
        for (i, z) in zs.iter().enumerate() {
            let (uz, j) = squash_terms(z);
            for (k, v) in uz.into_iter().enumerate() {
                u[k * zs.len() + i] = v;
            }
            log_jac.push(j);
        }
        Self { dim, u, log_jac }
    }

    fn len(&self) -> usize {
        self.log_jac.len()
    }
}

/// `log q(z|x)` up to the Gaussian constant: `-|atanh z - mu|^2 / (2 sigma^2) - sum log(1 - z^2)`.
fn unnormalised_log_q(u: &[f32], log_jac: f32, mu: &[f32], inv_two_var: f32) -> f32 {
    let quad: f32 = u.iter().zip(mu).map(|(a, b)| (a - b) * (a - b)).sum();
    -quad * inv_two_var - log_jac
}

/// `e^x` for `x` in `[-50, 50]` (the reward's clipped range), within 2 ulp of `f32::exp`,
/// without a call, so that a loop of them vectorises: `x = n ln 2 + r`, `|r| <= ln 2 / 2`,
/// `e^r` by Cephes' `expf` polynomial (degree 7), `2^n` by its exponent bits.
#[inline(always)]
fn exp_in_clip_range(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let y = x * std::f32::consts::LOG2_E + ROUND;
    let n = y - ROUND;
    // ln 2 in two parts, so that r keeps its precision.
    let r = (x - n * 0.693_359_4) + n * 2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e_r = (p * r) * r + r + 1.0;
    // n sits in y's low mantissa bits: 2^n without a float-to-int conversion.
    let n_bits = y.to_bits().wrapping_sub(ROUND.to_bits());
    e_r * f32::from_bits(n_bits.wrapping_add(127) << 23)
}

/// The sum with eight running totals, so that its additions do not wait on one another.
#[inline(always)]
fn sum_of(values: &[f32]) -> f32 {
    let mut totals = [0.0f32; 8];
    let chunks = values.chunks_exact(8);
    let rest: f32 = chunks.remainder().iter().sum();
    for chunk in chunks {
        for (t, &v) in totals.iter_mut().zip(chunk) {
            *t += v;
        }
    }
    totals.iter().sum::<f32>() + rest
}

vectorised! {
    /// `log(1 + sum_i exp(clip(log q(z_i|x') - log q(z|x'))))` for one row, `own` being
    /// `log q(z|x')` and `mu` the row's discriminator output.
    fn log_one_plus_ratios(samples: &PriorSamples, mu: &[f32], own: f32, inv_two_var: f32) -> f32 {
        let l = samples.len();
        // log q(z_i|x') - log q(z|x'), sample by sample, one coordinate at a time.
        let mut other: Vec<f32> = samples.log_jac.iter().map(|j| -j - own).collect();
        for (j, &mj) in mu.iter().enumerate() {
            let uj = &samples.u[j * l..(j + 1) * l];
            for (o, &u) in other.iter_mut().zip(uj) {
                *o -= (u - mj) * (u - mj) * inv_two_var;
            }
        }
        for o in other.iter_mut() {
            *o = exp_in_clip_range(o.clamp(-50.0, 50.0));
        }
        (1.0 + sum_of(&other)).ln()
    }
}

/// Thesis reward for each row; `mu` and `z` are `(rows, d)` row-major. The same `L`
/// samples serve every row of a batch (each row's estimate is still unbiased). Rows are
/// independent: they are shared out over the learner's threads.
pub fn thesis_reward(mu: &[f32], z: &[f32], sigma: f64, samples: &PriorSamples) -> Vec<f32> {
    let (d, l) = (samples.dim.max(1), samples.len());
    let inv_two_var = (0.5 / (sigma * sigma)) as f32;
    let log_l1 = ((l + 1) as f32).ln();
    let rows: Vec<(&[f32], &[f32])> = mu.chunks(d).zip(z.chunks(d)).collect();
    threads::map(rows, |(m, zr)| {
        let (uz, jz) = squash_terms(zr);
        let own = unnormalised_log_q(&uz, jz, m, inv_two_var);
        log_l1 - log_one_plus_ratios(samples, m, own, inv_two_var)
    })
}

/// Exact-denominator reward: `log q(z|x') - log p(z)`, `p(z) = 2^-d`.
pub fn exact_reward(mu: &[f32], z: &[f32], d: usize, sigma: f64) -> Vec<f32> {
    let log_prior = -(d as f64) * std::f64::consts::LN_2;
    mu.chunks(d)
        .zip(z.chunks(d))
        .map(|(m, zr)| (tanh_gaussian_log_density(zr, m, sigma) - log_prior) as f32)
        .collect()
}

/// The thesis reward with its L-sample sum replaced by the expectation `L p(z)`, `p(z) = 2^-d`.
pub fn expected_reward(
    mu: &[f32],
    z: &[f32],
    d: usize,
    sigma: f64,
    prior_samples: usize,
) -> Vec<f32> {
    let log_prior = -(d as f64) * std::f64::consts::LN_2;
    let l = prior_samples as f64;
    mu.chunks(d)
        .zip(z.chunks(d))
        .map(|(m, zr)| {
            let ratio = (log_prior - tanh_gaussian_log_density(zr, m, sigma))
                .clamp(-50.0, 50.0)
                .exp();
            ((l + 1.0).ln() - (1.0 + l * ratio).ln()) as f32
        })
        .collect()
}

/// DIAYN reward: `log softmax(logits)[z] + log K`, `z` one-hot.
pub fn discrete_reward(logits: &[f32], z: &[f32], k: usize) -> Vec<f32> {
    logits
        .chunks(k)
        .zip(z.chunks(k))
        .map(|(l, zr)| l[SkillPrior::index_of(zr)] - log_sum_exp(l) + (k as f32).ln())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_polynomial_exp_is_within_two_ulp_over_the_clip_range() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -50.0 + 100.0 * i as f32 / 200_000.0;
            let (mine, libm) = (exp_in_clip_range(x), x.exp());
            let ulp = (libm.to_bits() as i64 - mine.to_bits() as i64).abs();
            assert!(ulp <= 2, "e^{x}: {mine} vs {libm}");
            worst = worst.max((mine as f64 / x.exp() as f64 - 1.0).abs());
        }
        assert!(worst < 3e-7, "{worst}");
    }

    #[test]
    fn thesis_reward_matches_a_hand_computed_value() {
        // d = 1, sigma = 0.1, mu = 0, z = 0, one prior sample z_1 = 0.5:
        // log q(z_1) - log q(z) = -0.5 (atanh(0.5) / 0.1)^2 - log(1 - 0.25) = -14.79916...
        // r = log 2 - log(1 + exp(-14.79894)) = 0.6931468...
        let samples = PriorSamples::from_skills(&[vec![0.5]]);
        let r = thesis_reward(&[0.0], &[0.0], 0.1, &samples)[0];
        let diff = -0.5 * (0.5f64.atanh() / 0.1).powi(2) - (0.75f64).ln();
        assert!((diff + 14.79916).abs() < 1e-4, "{diff}");
        let expected = 2f64.ln() - (1.0 + diff.exp()).ln();
        assert!((r as f64 - expected).abs() < 1e-6, "{r} vs {expected}");
        // When the prior sample equals z the ratio is 1 and r = log 2 - log 2 = 0.
        let same = PriorSamples::from_skills(&[vec![0.3]]);
        assert!(thesis_reward(&[0.1], &[0.3], 0.1, &same)[0].abs() < 1e-6);
    }

    #[test]
    fn thesis_reward_is_bounded_by_log_l_plus_one_and_clipped() {
        let mut rng = Rng::new(1);
        let samples = PriorSamples::draw(400, 2, &mut rng);
        // A perfectly predicted skill: q(z|x) = N(0; 0, 0.1^2 I) / prod(1 - z^2) = 25.7, and the
        // L-sample sum estimates L E[q(z_i|x)] / q = 400 * 0.25 / 25.7, so
        // r ~ log(401) - log(1 + 3.89) = 4.41, below the ceiling log(401) = 5.99.
        let r = thesis_reward(
            &[0.5, -0.5],
            &[0.5f32.tanh(), (-0.5f32).tanh()],
            0.1,
            &samples,
        )[0];
        let q = 1.0 / (std::f64::consts::TAU * 0.01) / (1.0 - 0.5f64.tanh().powi(2)).powi(2);
        let expected = (401.0 * q / (q + 100.0)).ln();
        assert!(
            r <= 401f32.ln() && (r as f64 - expected).abs() < 0.3,
            "{r} vs {expected}"
        );
        // A hopeless one is floored by the clip at -50 per term: r >= log 401 - log(1 + 400 e^50).
        let r = thesis_reward(&[3.0, 3.0], &[-0.99, -0.99], 0.1, &samples)[0];
        assert!(
            r >= 401f32.ln() - (1.0 + 400.0 * 50f32.exp()).ln() - 1e-3,
            "{r}"
        );
    }

    #[test]
    fn exact_reward_is_the_average_of_the_thesis_estimate_in_expectation() {
        // E[exp(r_thesis)] is not exp(r_exact), but with many samples the thesis denominator
        // converges to 2^-d, so r_thesis -> log((L+1) q / (q + L 2^-d)) ~ r_exact when q << L 2^-d.
        let mut rng = Rng::new(5);
        let samples = PriorSamples::draw(200_000, 2, &mut rng);
        let (mu, z) = ([0.2f32, -0.1], [0.1f32, 0.3]);
        let thesis = thesis_reward(&mu, &z, 0.1, &samples)[0] as f64;
        let exact = exact_reward(&mu, &z, 2, 0.1)[0] as f64;
        let q = (exact - 2.0 * std::f64::consts::LN_2).exp(); // q(z|x)
        let l = 200_000f64;
        let expected = ((l + 1.0) * q / (q + l * 0.25)).ln();
        assert!(
            (thesis - expected).abs() < 0.05,
            "thesis {thesis} vs {expected} (exact {exact})"
        );
    }

    #[test]
    fn expected_reward_is_the_noise_free_thesis_reward() {
        // Many prior samples make the thesis estimate converge to the expected form.
        let mut rng = Rng::new(8);
        let samples = PriorSamples::draw(200_000, 2, &mut rng);
        let (mu, z) = ([0.3f32, 0.1], [0.25f32, 0.15]);
        let noisy = thesis_reward(&mu, &z, 0.1, &samples)[0];
        let clean = expected_reward(&mu, &z, 2, 0.1, 200_000)[0];
        assert!((noisy - clean).abs() < 0.05, "{noisy} vs {clean}");
        // By hand, d = 1, z = mu = 0, sigma = 0.1, L = 400: log q = -ln(0.1) - ln(2 pi) / 2 =
        // 1.383647, p(z) / q = exp(-ln 2 - 1.383647) = 0.125331, and the reward is
        // ln(401) - ln(1 + 400 * 0.125331) = 2.059540.
        let by_hand = expected_reward(&[0.0], &[0.0], 1, 0.1, 400)[0];
        assert!((by_hand - 2.059_54).abs() < 1e-5, "{by_hand}");
    }

    #[test]
    fn discrete_reward_is_log_k_for_a_certain_discriminator() {
        let r = discrete_reward(&[100.0, 0.0, 0.0, 0.0], &[1.0, 0.0, 0.0, 0.0], 4)[0];
        assert!((r - 4f32.ln()).abs() < 1e-4);
        let r = discrete_reward(&[0.0; 4], &[0.0, 1.0, 0.0, 0.0], 4)[0];
        assert!(r.abs() < 1e-6);
    }
}
