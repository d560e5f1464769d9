//! The skill-conditioned tanh-Gaussian policy `pi(a | x, z)`.
//!
//! Input `[x, z]` of shape `(batch, obs_dim + skill_dim)`; the MLP outputs a mean `m`
//! and a raw log-std, kept in `[log_std_min, log_std_max]` by a tanh (CleanRL) or a clip
//! (Stable-Baselines3).
//! A sample is `a = tanh(m + exp(log_std) * eps)`, `eps ~ N(0, I)`, and
//! `log pi(a) = sum_j [ log N(eps_j) - log_std_j - log(1 - a_j^2) ]`, where the tanh
//! correction uses the stable `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`.
//! Actions live in `[-1, 1]`; environments scale them.

use crate::dense::{Gradients, Tape};
use crate::mlp::{Mlp, layer_sizes};
use candle_core::{D, Module, Result, Tensor, Var};
use strata_core::Rng;
use strata_core::config::{LogStd, LogStdBound};

/// Weights that do not fit a policy.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("policy weights lack `{0}`")]
    Missing(String),
    #[error("policy weight `{name}` has shape {found:?}, expected {expected:?}")]
    Shape {
        name: String,
        found: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

pub struct Policy {
    net: Mlp,
    action_dim: usize,
    log_std: LogStd,
}

/// A reparameterised sample on host rows, with what its backward pass needs.
pub struct RowSample {
    /// `(batch, action_dim)`, in `(-1, 1)`.
    pub action: Vec<f32>,
    /// `(batch,)`.
    pub log_prob: Vec<f32>,
    tape: Option<Tape>,
    /// `d log_std / d raw` of each action entry, over [`Policy::log_std_scale`].
    log_std_slope: Vec<f32>,
    std: Vec<f32>,
    noise: Vec<f32>,
}

fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// A reparameterised sample: gradients reach the policy through both fields.
pub struct PolicySample {
    /// `(batch, action_dim)`, in `(-1, 1)`.
    pub action: Tensor,
    /// `(batch,)`.
    pub log_prob: Tensor,
}

fn softplus_t(x: &Tensor) -> Result<Tensor> {
    // max(x, 0) + log(1 + exp(-|x|)) never overflows.
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

impl Policy {
    /// `output_init_scale` multiplies the last layer's initial weights: small values make
    /// every skill start as an unbiased random walk instead of sharing one drift.
    pub fn new(
        input_dim: usize,
        action_dim: usize,
        hidden: &[usize],
        log_std: LogStd,
        output_init_scale: f64,
        rng: &mut Rng,
    ) -> Result<Self> {
        let net = Mlp::new(
            "actor",
            &layer_sizes(input_dim, hidden, 2 * action_dim),
            rng,
        )?;
        net.scale_output_layer(output_init_scale)?;
        Ok(Self {
            net,
            action_dim,
            log_std,
        })
    }

    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// `d log_std / d raw` is this scale times the slope [`Policy::log_std_of`] gives.
    fn log_std_scale(&self) -> f32 {
        match self.log_std.bound {
            LogStdBound::Tanh => (0.5 * (self.log_std.max - self.log_std.min)) as f32,
            LogStdBound::Clip => 1.0,
        }
    }

    /// The log-std of a raw output, and its slope (see [`Policy::log_std_scale`]).
    fn log_std_of(&self, raw: f32) -> (f32, f32) {
        let lo = self.log_std.min as f32;
        match self.log_std.bound {
            LogStdBound::Tanh => {
                let t = raw.tanh();
                ((t + 1.0) * self.log_std_scale() + lo, 1.0 - t * t)
            }
            // As torch's clamp: the gradient passes where the bounds are not exceeded.
            LogStdBound::Clip => {
                let hi = self.log_std.max as f32;
                // max/min, not clamp: a frozen layer's bounds are not trusted to be ordered.
                (raw.max(lo).min(hi), f32::from(lo <= raw && raw <= hi))
            }
        }
    }

    fn mean_and_log_std(&self, input: &Tensor) -> Result<(Tensor, Tensor)> {
        let out = self.net.forward(input)?;
        let mean = out.narrow(1, 0, self.action_dim)?;
        let raw = out.narrow(1, self.action_dim, self.action_dim)?;
        let LogStd { min, max, bound } = self.log_std;
        let log_std = match bound {
            LogStdBound::Tanh => ((raw.tanh()? + 1.0)? * (0.5 * (max - min)))? + min,
            LogStdBound::Clip => raw.clamp(min, max),
        };
        Ok((mean, log_std?))
    }

    /// The differentiable tensor form of [`Policy::sample_rows`] (what the hand-written
    /// passes are checked against): `noise` is `eps ~ N(0, I)`, `(batch, action_dim)`.
    pub fn sample(&self, input: &Tensor, noise: &Tensor) -> Result<PolicySample> {
        let (mean, log_std) = self.mean_and_log_std(input)?;
        let u = (mean + (log_std.exp()? * noise)?)?;
        let action = u.tanh()?;
        let gauss = ((noise.sqr()? * -0.5)? - &log_std)? - 0.5 * (2.0 * std::f64::consts::PI).ln();
        let log_one_minus_a2 =
            ((softplus_t(&(&u * -2.0)?)? + &u)?.neg()? + std::f64::consts::LN_2)? * 2.0;
        let log_prob = (gauss? - log_one_minus_a2?)?.sum(D::Minus1)?;
        Ok(PolicySample { action, log_prob })
    }

    /// Batched inference for actors, on the host: `inputs` is `batch` rows of `[x, z]`.
    /// Stochastic when an Rng is given, the mean action `tanh(mean)` otherwise.
    pub fn act(&self, inputs: Vec<f32>, batch: usize, rng: Option<&mut Rng>) -> Result<Vec<f32>> {
        let a = self.action_dim;
        match rng {
            Some(rng) => Ok(self
                .sample_rows(&inputs, batch, &rng.normals(batch * a), false)?
                .action),
            None => Ok(self
                .net
                .forward_rows(&inputs, batch)?
                .chunks_exact(2 * a)
                .flat_map(|row| row[..a].iter().map(|m| m.tanh()))
                .collect()),
        }
    }

    /// A copy with weights of its own: updates to this policy leave it as it is.
    pub fn detached(&self) -> Result<Self> {
        Ok(Self {
            net: self.net.detached()?,
            ..*self
        })
    }

    pub fn vars(&self) -> Vec<Var> {
        self.net.vars()
    }

    pub fn named_vars(&self) -> Vec<(String, Var)> {
        self.net.named_vars()
    }

    /// Load published weights by name; every tensor of this policy must be present with its
    /// shape.
    pub fn set_weights(
        &self,
        weights: &[(String, Tensor)],
    ) -> std::result::Result<(), WeightsError> {
        for (name, var) in self.named_vars() {
            let t = weights
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, t)| t)
                .ok_or_else(|| WeightsError::Missing(name.clone()))?;
            if t.dims() != var.as_tensor().dims() {
                return Err(WeightsError::Shape {
                    name,
                    found: t.dims().to_vec(),
                    expected: var.as_tensor().dims().to_vec(),
                });
            }
            var.set(t)?;
        }
        Ok(())
    }

    /// A reparameterised sample on host rows (`input` is `batch` rows of `[x, z]`, `noise`
    /// `batch` rows of `eps`), computed as [`Policy::sample`] computes it, with what
    /// [`Policy::backward`] needs when `tape` is asked for.
    pub fn sample_rows(
        &self,
        input: &[f32],
        batch: usize,
        noise: &[f32],
        tape: bool,
    ) -> Result<RowSample> {
        let a = self.action_dim;
        if noise.len() != batch * a {
            candle_core::bail!(
                "policy: {} noise values for {batch} rows of {a}",
                noise.len()
            );
        }
        let (tape, rows) = if tape {
            (Some(self.net.forward_tape(input, batch)?), Vec::new())
        } else {
            (None, self.net.forward_rows(input, batch)?)
        };
        let out = tape
            .as_ref()
            .map_or(rows.as_slice(), |t| t.output.as_slice());
        let half_ln_tau = (0.5 * (2.0 * std::f64::consts::PI).ln()) as f32;
        let ln2 = std::f32::consts::LN_2;
        let n = batch * a;
        let mut s = RowSample {
            action: Vec::with_capacity(n),
            log_prob: Vec::with_capacity(batch),
            tape: None,
            log_std_slope: Vec::with_capacity(n),
            std: Vec::with_capacity(n),
            noise: noise.to_vec(),
        };
        for (row, eps) in out.chunks_exact(2 * a).zip(noise.chunks_exact(a)) {
            let (mean, raw) = row.split_at(a);
            let mut log_prob = 0.0f32;
            for j in 0..a {
                let (log_std, slope) = self.log_std_of(raw[j]);
                let std = log_std.exp();
                let u = mean[j] + std * eps[j];
                let gauss = (eps[j] * eps[j] * -0.5 - log_std) - half_ln_tau;
                // log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for any u.
                let log_one_minus_a2 = (-(softplus(-2.0 * u) + u) + ln2) * 2.0;
                log_prob += gauss - log_one_minus_a2;
                s.action.push(u.tanh());
                s.log_std_slope.push(slope);
                s.std.push(std);
            }
            s.log_prob.push(log_prob);
        }
        s.tape = tape;
        Ok(s)
    }

    /// Backpropagate a loss's gradients in a sample's actions (`batch` rows) and log
    /// probabilities (`batch` values) into `grads` (of this policy's network; overwritten).
    pub fn backward(
        &self,
        sample: &RowSample,
        d_action: &[f32],
        d_log_prob: &[f32],
        grads: &mut Gradients,
    ) -> Result<()> {
        let Some(tape) = &sample.tape else {
            candle_core::bail!("policy: the sample was drawn without a tape")
        };
        let a = self.action_dim;
        if d_action.len() != sample.action.len() || d_log_prob.len() != sample.log_prob.len() {
            candle_core::bail!("policy: gradients do not match the sample");
        }
        let scale = self.log_std_scale();
        let mut d_out = vec![0.0f32; d_log_prob.len() * 2 * a];
        for (r, row) in d_out.chunks_exact_mut(2 * a).enumerate() {
            for j in 0..a {
                let i = r * a + j;
                let action = sample.action[i];
                // d log pi / du = 2 tanh(u) (from -log(1 - a^2)); d a / du = 1 - a^2.
                let du = d_action[i] * (1.0 - action * action) + d_log_prob[r] * 2.0 * action;
                // u = mean + std eps; d log pi / d log_std = -1.
                let d_log_std = du * sample.std[i] * sample.noise[i] - d_log_prob[r];
                row[j] = du;
                row[a + j] = d_log_std * scale * sample.log_std_slope[i];
            }
        }
        self.net.backward(tape, d_out, Some(grads), None)?;
        Ok(())
    }

    /// Gradient buffers for this policy's network.
    pub fn gradients(&self) -> Gradients {
        Gradients::zeros(&self.net)
    }

    /// The current weights, named, for publishing to actors.
    pub fn weights(&self) -> Result<Vec<(String, Tensor)>> {
        self.named_vars()
            .into_iter()
            .map(|(n, v)| Ok((n, v.as_tensor().copy()?)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlp::matrix;

    /// The log-density matches a direct computation of the change of variables.
    #[test]
    fn log_prob_matches_the_change_of_variables() {
        let mut rng = Rng::new(4);
        let policy = Policy::new(3, 2, &[8], LogStd::default(), 1.0, &mut rng).unwrap();
        let input = matrix(vec![0.1, -0.2, 0.3, 0.5, 0.5, -0.9], 2, 3).unwrap();
        let noise = matrix(vec![0.3, -1.2, 2.0, 0.1], 2, 2).unwrap();
        let s = policy.sample(&input, &noise).unwrap();
        let (mean, log_std) = policy.mean_and_log_std(&input).unwrap();
        let (m, ls, e) = (
            mean.to_vec2::<f32>().unwrap(),
            log_std.to_vec2::<f32>().unwrap(),
            noise.to_vec2::<f32>().unwrap(),
        );
        let lp = s.log_prob.to_vec1::<f32>().unwrap();
        for b in 0..2 {
            let mut expected = 0.0f64;
            for j in 0..2 {
                let (m, ls, e) = (m[b][j] as f64, ls[b][j] as f64, e[b][j] as f64);
                let u = m + ls.exp() * e;
                let normal = -0.5 * ((u - m) / ls.exp()).powi(2)
                    - ls
                    - 0.5 * (2.0 * std::f64::consts::PI).ln();
                expected += normal - (1.0 - u.tanh().powi(2)).ln();
                assert!((-5.0..=2.0).contains(&ls));
            }
            assert!(
                (lp[b] as f64 - expected).abs() < 1e-4,
                "{} vs {expected}",
                lp[b]
            );
        }
    }

    /// The host sample is the tensor sample, and its backward pass is candle autograd's,
    /// for both bounds (the clip's range is narrow enough that some raw outputs leave it).
    #[test]
    fn row_samples_match_the_tensor_path_and_its_gradients() {
        let clip = LogStd {
            min: -0.2,
            max: 0.2,
            bound: LogStdBound::Clip,
        };
        for log_std in [LogStd::default(), clip] {
            check_row_sample(log_std);
        }
    }

    fn check_row_sample(log_std: LogStd) {
        let mut rng = Rng::new(8);
        let policy = Policy::new(3, 2, &[16, 8], log_std, 1.0, &mut rng).unwrap();
        let batch = 6;
        let (x, eps) = (rng.normals(batch * 3), rng.normals(batch * 2));
        let (wa, wl) = (rng.normals(batch * 2), rng.normals(batch));
        let s = policy.sample_rows(&x, batch, &eps, true).unwrap();
        if log_std.bound == LogStdBound::Clip {
            let slopes = &s.log_std_slope;
            assert!(slopes.contains(&0.0) && slopes.contains(&1.0), "{slopes:?}");
        }
        let mut grads = policy.gradients();
        policy.backward(&s, &wa, &wl, &mut grads).unwrap();

        let t = policy
            .sample(
                &matrix(x.clone(), batch, 3).unwrap(),
                &matrix(eps.clone(), batch, 2).unwrap(),
            )
            .unwrap();
        let close = |a: &[f32], b: &[f32], what: &str| {
            assert_eq!(a.len(), b.len(), "{what}: lengths");
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                    "{what}[{i}]: {x} vs {y}"
                );
            }
        };
        let action = t.action.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        close(&s.action, &action, "action");
        close(
            &s.log_prob,
            &t.log_prob.to_vec1::<f32>().unwrap(),
            "log_prob",
        );
        // loss = sum(wa * a) + sum(wl * log pi)
        let loss = ((t.action * matrix(wa, batch, 2).unwrap())
            .unwrap()
            .sum_all()
            .unwrap()
            + (t.log_prob * Tensor::new(wl.as_slice(), &candle_core::Device::Cpu).unwrap())
                .unwrap()
                .sum_all()
                .unwrap())
        .unwrap();
        let store = loss.backward().unwrap();
        assert_eq!(policy.vars().len(), grads.slices().count(), "gradients");
        for (i, (var, mine)) in policy.vars().iter().zip(grads.slices()).enumerate() {
            let theirs = store.get(var.as_tensor()).unwrap();
            close(
                mine,
                &theirs.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                &format!("gradient {i}"),
            );
        }
    }

    #[test]
    fn actions_are_squashed_and_deterministic_without_rng() {
        let mut rng = Rng::new(4);
        let policy = Policy::new(4, 2, &[16, 16], LogStd::default(), 1.0, &mut rng).unwrap();
        let inputs: Vec<f32> = (0..12).map(|i| i as f32 * 0.7 - 3.0).collect();
        let a = policy.act(inputs.clone(), 3, Some(&mut rng)).unwrap();
        assert_eq!(a.len(), 6);
        assert!(a.iter().all(|x| x.abs() <= 1.0));
        assert_eq!(
            policy.act(inputs.clone(), 3, None).unwrap(),
            policy.act(inputs, 3, None).unwrap()
        );
    }
}
