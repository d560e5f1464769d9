//! Adam (Kingma & Ba) without weight decay, with its moments in the open so they can be
//! checkpointed: candle-nn's `AdamW` keeps its moments private, so a resumed run could not
//! continue it exactly.
//!
//! `m <- b1 m + (1-b1) g`, `v <- b2 v + (1-b2) g^2`,
//! `w <- w - lr (m / (1-b1^t)) / (sqrt(v / (1-b2^t)) + eps)`, each tensor updated in place
//! (`strata_nn::inplace`).

use crate::snapshot::{Checkpointable, Snapshot, SnapshotError, shaped_tensor};
use candle_core::{Device, Result, Tensor, Var, bail};
use strata_nn::inplace::{AdamStep, adam_step};
use strata_nn::threads;

pub struct Adam {
    name: String,
    vars: Vec<(String, Var)>,
    /// The moments of each var, row-major like it.
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    step: u64,
    lr: f64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

impl Adam {
    pub fn new(name: &str, vars: Vec<(String, Var)>, lr: f64) -> Result<Self> {
        let zeros = || {
            vars.iter()
                .map(|(_, v)| vec![0.0; v.elem_count()])
                .collect()
        };
        Ok(Self {
            name: name.into(),
            m: zeros(),
            v: zeros(),
            vars,
            step: 0,
            lr,
        })
    }

    /// One update from the gradient of each var, in the order the vars were given.
    pub fn step<'a>(&mut self, grads: impl IntoIterator<Item = &'a [f32]>) -> Result<()> {
        let grads: Vec<&[f32]> = grads.into_iter().collect();
        if grads.len() != self.vars.len() {
            bail!(
                "optimiser {}: {} gradients for {} vars",
                self.name,
                grads.len(),
                self.vars.len()
            );
        }
        self.step += 1;
        let t = self.step as i32;
        let coefficients = AdamStep {
            beta1: BETA1,
            beta2: BETA2,
            c1: 1.0 - BETA1.powi(t),
            c2: 1.0 - BETA2.powi(t),
            eps: EPS,
            lr: self.lr,
        };
        // Each tensor's sweep is independent of the others': side by side on the learner's
        // threads, with the same result.
        let work: Vec<_> = self
            .vars
            .iter()
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
            .zip(grads)
            .collect();
        threads::map(work, |(((_, var), (m, v)), g)| {
            adam_step(var.as_tensor(), m, v, g, coefficients)
        })
        .into_iter()
        .collect()
    }

    pub fn steps(&self) -> u64 {
        self.step
    }
}

impl Checkpointable for Adam {
    fn save(&self, snap: &mut Snapshot) -> std::result::Result<(), SnapshotError> {
        for (i, (name, var)) in self.vars.iter().enumerate() {
            for (which, values) in [("m", &self.m[i]), ("v", &self.v[i])] {
                let t = Tensor::from_slice(values, var.shape(), &Device::Cpu)?;
                snap.put_tensor(format!("optim/{}/{name}/{which}", self.name), &t)?;
            }
        }
        snap.put(&format!("optim/{}/step", self.name), &self.step)
    }

    fn restore(&mut self, snap: &Snapshot) -> std::result::Result<(), SnapshotError> {
        for (i, (name, var)) in self.vars.iter().enumerate() {
            for (which, values) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let key = format!("optim/{}/{name}/{which}", self.name);
                let t = shaped_tensor(snap, &key, var.as_tensor().dims())?;
                *values = t.flatten_all()?.to_vec1()?;
            }
        }
        self.step = snap.get(&format!("optim/{}/step", self.name))?;
        Ok(())
    }
}

/// The gradient of each var in candle autograd's `store`, flattened, in order: for tests
/// that hold the hand-written gradients to autograd's.
#[cfg(test)]
pub(crate) fn autograd_gradients(
    store: &candle_core::backprop::GradStore,
    vars: &[Var],
) -> Vec<Vec<f32>> {
    vars.iter()
        .map(|v| {
            let g = store.get(v.as_tensor()).expect("autograd reached the var");
            g.flatten_all()
                .and_then(|g| g.to_vec1())
                .expect("an f32 gradient")
        })
        .collect()
}

/// A var's values, flattened: for tests that compare weights after updates.
#[cfg(test)]
pub(crate) fn var_values(v: &Var) -> Vec<f32> {
    v.as_tensor()
        .flatten_all()
        .and_then(|t| t.to_vec1())
        .expect("an f32 var")
}

/// Asserts that `mine` took the Adam step `theirs` took from `gradients` (one per var, in
/// order). Adam's first step is +-lr whatever the gradient's size, so a component whose
/// gradient is zero up to rounding may step either way; every other one must agree.
#[cfg(test)]
pub(crate) fn assert_same_first_step(mine: &[Var], theirs: &[Var], gradients: &[Vec<f32>]) {
    assert_eq!(
        (mine.len(), gradients.len()),
        (theirs.len(), theirs.len()),
        "tensors"
    );
    for ((a, b), g) in mine.iter().zip(theirs).zip(gradients) {
        let largest = g.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let (a, b) = (var_values(a), var_values(b));
        assert_eq!((a.len(), g.len()), (b.len(), b.len()), "lengths");
        for ((x, y), g) in a.iter().zip(&b).zip(g) {
            assert!(
                (x - y).abs() < 1e-6 || g.abs() <= 1e-4 * largest,
                "{x} vs {y} (gradient {g} of at most {largest})"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Minimising (w - 3)^2 converges, and the first step has Adam's known size `lr`.
    #[test]
    fn adam_first_step_is_lr_and_it_converges() {
        let w = Var::from_tensor(&Tensor::new(&[0.0f32], &Device::Cpu).unwrap()).unwrap();
        let mut opt = Adam::new("t", vec![("w".into(), w.clone())], 0.1).unwrap();
        let grad = |w: &Var| vec![2.0 * (w.as_tensor().to_vec1::<f32>().unwrap()[0] - 3.0)];
        opt.step([grad(&w).as_slice()]).unwrap();
        let after = w.as_tensor().to_vec1::<f32>().unwrap()[0];
        assert!((after - 0.1).abs() < 1e-5, "{after}");
        for _ in 0..500 {
            opt.step([grad(&w).as_slice()]).unwrap();
        }
        assert!((w.as_tensor().to_vec1::<f32>().unwrap()[0] - 3.0).abs() < 0.05);
        assert!(opt.step([]).is_err(), "a gradient missing is refused");
    }
}
