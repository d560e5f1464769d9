//! The skill-conditioned tanh-Gaussian policy `pi(a | x, z)`.
//!
//! Input `[x, z]` of shape `(batch, obs_dim + skill_dim)`; the MLP outputs a mean `m`
//! and a raw log-std, squashed smoothly into `[log_std_min, log_std_max]` as in CleanRL.
//! A sample is `a = tanh(m + exp(log_std) * eps)`, `eps ~ N(0, I)`, and
//! `log pi(a) = sum_j [ log N(eps_j) - log_std_j - log(1 - a_j^2) ]`, where the tanh
//! correction uses the stable `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`.
//! Actions live in `[-1, 1]`; environments scale them.

use crate::mlp::{Mlp, matrix};
use candle_core::{D, Module, Result, Tensor, Var};
use strata_core::Rng;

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
    log_std_min: f64,
    log_std_max: f64,
}

/// A reparameterised sample: gradients reach the policy through both fields.
pub struct PolicySample {
    /// `(batch, action_dim)`, in `(-1, 1)`.
    pub action: Tensor,
    /// `(batch,)`.
    pub log_prob: Tensor,
}

fn softplus(x: &Tensor) -> Result<Tensor> {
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
        log_std_range: (f64, f64),
        output_init_scale: f64,
        rng: &mut Rng,
    ) -> Result<Self> {
        let sizes: Vec<usize> = std::iter::once(input_dim)
            .chain(hidden.iter().copied())
            .chain([2 * action_dim])
            .collect();
        let net = Mlp::new("actor", &sizes, rng)?;
        net.scale_output_layer(output_init_scale)?;
        Ok(Self {
            net,
            action_dim,
            log_std_min: log_std_range.0,
            log_std_max: log_std_range.1,
        })
    }

    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    fn mean_and_log_std(&self, input: &Tensor) -> Result<(Tensor, Tensor)> {
        let out = self.net.forward(input)?;
        let mean = out.narrow(1, 0, self.action_dim)?;
        let raw = out.narrow(1, self.action_dim, self.action_dim)?;
        let half_range = 0.5 * (self.log_std_max - self.log_std_min);
        let log_std = ((raw.tanh()? + 1.0)? * half_range)? + self.log_std_min;
        Ok((mean, log_std?))
    }

    /// `noise` is `eps ~ N(0, I)` of shape `(batch, action_dim)`, drawn by the caller's Rng.
    pub fn sample(&self, input: &Tensor, noise: &Tensor) -> Result<PolicySample> {
        let (mean, log_std) = self.mean_and_log_std(input)?;
        let u = (mean + (log_std.exp()? * noise)?)?;
        let action = u.tanh()?;
        let gauss = ((noise.sqr()? * -0.5)? - &log_std)? - 0.5 * (2.0 * std::f64::consts::PI).ln();
        let log_one_minus_a2 =
            ((softplus(&(&u * -2.0)?)? + &u)?.neg()? + std::f64::consts::LN_2)? * 2.0;
        let log_prob = (gauss? - log_one_minus_a2?)?.sum(D::Minus1)?;
        Ok(PolicySample { action, log_prob })
    }

    /// The deterministic action `tanh(mean)`.
    pub fn mean_action(&self, input: &Tensor) -> Result<Tensor> {
        self.mean_and_log_std(input)?.0.tanh()
    }

    /// Host-side batched inference for actors: `inputs` is `batch` rows of `[x, z]`.
    /// Stochastic when an Rng is given, the mean action otherwise.
    pub fn act(&self, inputs: Vec<f32>, batch: usize, rng: Option<&mut Rng>) -> Result<Vec<f32>> {
        let cols = inputs.len() / batch.max(1);
        let input = matrix(inputs, batch, cols)?;
        let action = match rng {
            Some(rng) => {
                self.sample(
                    &input,
                    &matrix(rng.normals(batch * self.action_dim), batch, self.action_dim)?,
                )?
                .action
            }
            None => self.mean_action(&input)?,
        };
        action.flatten_all()?.to_vec1()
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

    /// The log-density matches a direct computation of the change of variables.
    #[test]
    fn log_prob_matches_the_change_of_variables() {
        let mut rng = Rng::new(4);
        let policy = Policy::new(3, 2, &[8], (-5.0, 2.0), 1.0, &mut rng).unwrap();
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

    #[test]
    fn actions_are_squashed_and_deterministic_without_rng() {
        let mut rng = Rng::new(4);
        let policy = Policy::new(4, 2, &[16, 16], (-5.0, 2.0), 1.0, &mut rng).unwrap();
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
