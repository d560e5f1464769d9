//! Element-wise updates that write into a tensor's own storage: Adam's moments and step and
//! Polyak averaging, one pass each instead of a dozen allocating tensor ops.
//!
//! Each loop does exactly the f32 operations, in the same order, that the composed candle
//! ops did (`t * c` is candle's `affine(c, 0)`, i.e. `t * c + 0`; `t / c` multiplies by
//! `1 / c` rounded to f32), so results are bit for bit what they were.

use crate::vectorised;
use candle_core::{CpuStorage, InplaceOp1, InplaceOp2, Layout, Result, Tensor, bail};
use std::cell::RefCell;

/// The values of a contiguous f32 operand, or an error naming `name`'s need.
pub(crate) fn values<'a>(name: &str, s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = s else {
        bail!("{name}: f32 tensors only")
    };
    match l.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{name}: operands must be contiguous"),
    }
}

fn values_mut<'a>(name: &str, s: &'a mut CpuStorage, l: &Layout) -> Result<&'a mut [f32]> {
    let CpuStorage::F32(data) = s else {
        bail!("{name}: f32 tensors only")
    };
    match l.contiguous_offsets() {
        Some((start, end)) => Ok(&mut data[start..end]),
        None => bail!("{name}: the updated tensor must be contiguous"),
    }
}

fn same_len(name: &str, a: usize, b: usize) -> Result<()> {
    if a != b {
        bail!("{name}: {a} elements against {b}");
    }
    Ok(())
}

/// Adam's coefficients for one step (`c1 = 1 - beta1^t`, `c2 = 1 - beta2^t`).
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    pub beta1: f64,
    pub beta2: f64,
    pub c1: f64,
    pub c2: f64,
    pub eps: f64,
    pub lr: f64,
}

/// [`AdamStep`] as the f32 factors the sweep multiplies by.
#[derive(Clone, Copy)]
struct AdamFactors {
    b1: f32,
    b1c: f32,
    b2: f32,
    b2c: f32,
    inv_c1: f32,
    inv_c2: f32,
    eps: f32,
    lr: f32,
}

impl AdamFactors {
    fn of(s: AdamStep) -> Self {
        Self {
            b1: s.beta1 as f32,
            b1c: (1.0 - s.beta1) as f32,
            b2: s.beta2 as f32,
            b2c: (1.0 - s.beta2) as f32,
            inv_c1: (1.0 / s.c1) as f32,
            inv_c2: (1.0 / s.c2) as f32,
            eps: s.eps as f32,
            lr: s.lr as f32,
        }
    }
}

vectorised! {
    fn adam_sweep(w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], f: AdamFactors) {
        for (((w, m), v), &g) in w.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
            *m = (*m * f.b1 + 0.0) + (g * f.b1c + 0.0);
            *v = (*v * f.b2 + 0.0) + (g * g * f.b2c + 0.0);
            let denominator = (*v * f.inv_c2 + 0.0).sqrt() * 1.0 + f.eps;
            let update = (*m * f.inv_c1 + 0.0) / denominator;
            *w -= update * f.lr + 0.0;
        }
    }
}

vectorised! {
    fn polyak_sweep(dst: &mut [f32], src: &[f32], keep: f32, take: f32) {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = (*d * keep + 0.0) + (s * take + 0.0);
        }
    }
}

/// `m <- beta1 m + (1 - beta1) g`, `v <- beta2 v + (1 - beta2) g^2`, then
/// `w <- w - lr (m / c1) / (sqrt(v / c2) + eps)`, in one sweep.
struct Adam<'a> {
    g: &'a [f32],
    moments: RefCell<(&'a mut [f32], &'a mut [f32])>,
    step: AdamStep,
}

impl InplaceOp1 for Adam<'_> {
    fn name(&self) -> &'static str {
        "adam"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> Result<()> {
        let w = values_mut(self.name(), storage, layout)?;
        let (m, v) = &mut *self.moments.borrow_mut();
        same_len(self.name(), w.len(), self.g.len())?;
        same_len(self.name(), w.len(), m.len())?;
        same_len(self.name(), w.len(), v.len())?;
        adam_sweep(w, m, v, self.g, AdamFactors::of(self.step));
        Ok(())
    }
}

/// One Adam update of `w` from its gradient `g`, with `m` and `v` its moments, in place.
pub fn adam_step(
    w: &Tensor,
    m: &mut [f32],
    v: &mut [f32],
    g: &[f32],
    step: AdamStep,
) -> Result<()> {
    w.inplace_op1(&Adam {
        g,
        moments: RefCell::new((m, v)),
        step,
    })
}

/// `dst <- (1 - tau) dst + tau src`.
struct Polyak {
    keep: f32,
    take: f32,
}

impl InplaceOp2 for Polyak {
    fn name(&self) -> &'static str {
        "polyak"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let src = values(self.name(), s2, l2)?;
        let dst = values_mut(self.name(), s1, l1)?;
        same_len(self.name(), dst.len(), src.len())?;
        polyak_sweep(dst, src, self.keep, self.take);
        Ok(())
    }
}

/// Polyak averaging in place: `dst <- (1 - tau) dst + tau src`.
pub fn polyak(dst: &Tensor, src: &Tensor, tau: f64) -> Result<()> {
    dst.inplace_op2(
        &src.contiguous()?,
        &Polyak {
            keep: (1.0 - tau) as f32,
            take: tau as f32,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn t(v: &[f32]) -> Tensor {
        Tensor::new(v, &Device::Cpu).unwrap()
    }

    fn bits(t: &Tensor) -> Vec<u32> {
        t.to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect()
    }

    /// The in-place step gives the very bits the composed candle ops gave.
    #[test]
    fn adam_step_matches_the_composed_ops_bit_for_bit() {
        let (w0, m0, v0) = (
            [0.3f32, -1.25, 2.0e-3, 0.0],
            [0.01f32, -0.2, 0.0, 1e-4],
            [1e-4f32, 0.04, 0.0, 3e-7],
        );
        let g = [0.5f32, -0.031, 7.0, -1e-5];
        let s = AdamStep {
            beta1: 0.9,
            beta2: 0.999,
            c1: 1.0 - 0.9f64.powi(3),
            c2: 1.0 - 0.999f64.powi(3),
            eps: 1e-8,
            lr: 3e-4,
        };
        let w = t(&w0);
        let (mut m, mut v) = (m0, v0);
        adam_step(&w, &mut m, &mut v, &g, s).unwrap();

        let (wc, mc, vc, g) = (t(&w0), t(&m0), t(&v0), t(&g));
        let m2 = ((&mc * s.beta1).unwrap() + (&g * (1.0 - s.beta1)).unwrap()).unwrap();
        let v2 =
            ((&vc * s.beta2).unwrap() + (g.sqr().unwrap() * (1.0 - s.beta2)).unwrap()).unwrap();
        let denominator = ((&v2 / s.c2).unwrap().sqrt().unwrap() + s.eps).unwrap();
        let update = ((&m2 / s.c1).unwrap() / denominator).unwrap();
        let w2 = (&wc - (update * s.lr).unwrap()).unwrap();
        assert_eq!(bits(&t(&m)), bits(&m2));
        assert_eq!(bits(&t(&v)), bits(&v2));
        assert_eq!(bits(&w), bits(&w2));
    }

    #[test]
    fn polyak_matches_the_composed_ops_and_reads_a_transposed_source() {
        let dst0 = [1.0f32, -2.0, 0.5, 3.0e-3, 7.0, -0.25];
        let src = Tensor::from_vec(vec![0.1f32, 0.2, 0.3, 0.4, 0.5, 0.6], (2, 3), &Device::Cpu)
            .unwrap()
            .t()
            .unwrap();
        let dst = Tensor::from_vec(dst0.to_vec(), (3, 2), &Device::Cpu).unwrap();
        polyak(&dst, &src, 0.005).unwrap();
        let before = Tensor::from_vec(dst0.to_vec(), (3, 2), &Device::Cpu).unwrap();
        let expected = ((before * 0.995).unwrap() + (&src * 0.005).unwrap()).unwrap();
        assert_eq!(
            bits(&dst.flatten_all().unwrap()),
            bits(&expected.flatten_all().unwrap())
        );
    }
}
