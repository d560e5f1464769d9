//! Adam (Kingma & Ba) without weight decay, with its moments in the open so they can be
//! checkpointed: candle-nn's `AdamW` keeps its moments private, so a resumed run could not
//! continue it exactly.
//!
//! `m <- b1 m + (1-b1) g`, `v <- b2 v + (1-b2) g^2`,
//! `w <- w - lr (m / (1-b1^t)) / (sqrt(v / (1-b2^t)) + eps)`.

use crate::snapshot::{Checkpointable, Snapshot, SnapshotError, restore_var};
use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

pub struct Adam {
    name: String,
    vars: Vec<(String, Var)>,
    m: Vec<Var>,
    v: Vec<Var>,
    step: u64,
    lr: f64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

impl Adam {
    pub fn new(name: &str, vars: Vec<(String, Var)>, lr: f64) -> Result<Self> {
        let zeros = |v: &Var| Var::from_tensor(&v.as_tensor().zeros_like()?);
        let m = vars.iter().map(|(_, v)| zeros(v)).collect::<Result<_>>()?;
        let v = vars.iter().map(|(_, v)| zeros(v)).collect::<Result<_>>()?;
        Ok(Self {
            name: name.into(),
            vars,
            m,
            v,
            step: 0,
            lr,
        })
    }

    /// One update from the gradients of a loss; vars the loss does not reach are left alone.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let m = ((self.m[i].as_tensor() * BETA1)? + (g * (1.0 - BETA1))?)?;
            let v = ((self.v[i].as_tensor() * BETA2)? + (g.sqr()? * (1.0 - BETA2))?)?;
            let update = ((&m / c1)? / ((&v / c2)?.sqrt()? + EPS)?)?;
            var.set(&(var.as_tensor() - (update * self.lr)?)?)?;
            self.m[i].set(&m)?;
            self.v[i].set(&v)?;
        }
        Ok(())
    }

    pub fn steps(&self) -> u64 {
        self.step
    }
}

impl Checkpointable for Adam {
    fn save(&self, snap: &mut Snapshot) -> std::result::Result<(), SnapshotError> {
        for (i, (name, _)) in self.vars.iter().enumerate() {
            snap.put_tensor(
                format!("optim/{}/{name}/m", self.name),
                self.m[i].as_tensor(),
            )?;
            snap.put_tensor(
                format!("optim/{}/{name}/v", self.name),
                self.v[i].as_tensor(),
            )?;
        }
        snap.put(&format!("optim/{}/step", self.name), &self.step)
    }

    fn restore(&mut self, snap: &Snapshot) -> std::result::Result<(), SnapshotError> {
        for (i, (name, _)) in self.vars.iter().enumerate() {
            restore_var(snap, &format!("optim/{}/{name}/m", self.name), &self.m[i])?;
            restore_var(snap, &format!("optim/{}/{name}/v", self.name), &self.v[i])?;
        }
        self.step = snap.get(&format!("optim/{}/step", self.name))?;
        Ok(())
    }
}

/// Mean of a 1-d or scalar tensor as f64 (for metrics).
pub fn scalar(t: &Tensor) -> Result<f64> {
    Ok(t.mean_all()?.to_scalar::<f32>()? as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Minimising (w - 3)^2 converges, and the first step has Adam's known size `lr`.
    #[test]
    fn adam_first_step_is_lr_and_it_converges() {
        let w = Var::from_tensor(&Tensor::new(&[0.0f32], &Device::Cpu).unwrap()).unwrap();
        let mut opt = Adam::new("t", vec![("w".into(), w.clone())], 0.1).unwrap();
        let loss = (w.as_tensor() - 3.0)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        let after = w.as_tensor().to_vec1::<f32>().unwrap()[0];
        assert!((after - 0.1).abs() < 1e-5, "{after}");
        for _ in 0..500 {
            let loss = (w.as_tensor() - 3.0)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
        }
        assert!((w.as_tensor().to_vec1::<f32>().unwrap()[0] - 3.0).abs() < 0.05);
    }
}
