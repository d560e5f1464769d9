//! Forward and backward passes of an [`Mlp`] written out by hand, on host rows, for the
//! learner's updates. Per layer one gemm forward (`x W^T`, then bias and ReLU in one sweep
//! over the output), and backward only the products the update needs: the weight and bias
//! gradients of the nets an optimiser steps, the input gradient only where it flows on (the
//! critics' gradient in the action, for the actor), and of the input only the columns asked
//! for. The weights stay candle variables; the passes read their storage in place.
//!
//! Row-major throughout: `x` is `(batch, in)`, a layer's `W` is `(out, in)`, `b` is `(out,)`.

use crate::mlp::Mlp;
use crate::{threads, vectorised};
use candle_core::{Result, Storage, Tensor, bail};
use gemm::Parallelism;
use std::ops::Range;

/// The activations of one forward pass, kept for its backward pass.
pub struct Tape {
    batch: usize,
    /// The input and every hidden layer's output (after ReLU), in order.
    activations: Vec<Vec<f32>>,
    /// The last layer's output, `(batch, out)`.
    pub output: Vec<f32>,
}

/// Gradients of an [`Mlp`]'s weights and biases, layer by layer, in [`Mlp::vars`] order.
pub struct Gradients {
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl Gradients {
    /// Zero gradients shaped like `net`'s layers.
    pub fn zeros(net: &Mlp) -> Self {
        let sizes = net.sizes();
        Self {
            layers: sizes
                .windows(2)
                .map(|w| (vec![0.0; w[0] * w[1]], vec![0.0; w[1]]))
                .collect(),
        }
    }

    /// Each tensor's gradient, in [`Mlp::vars`] order (weight, bias, weight, ...).
    pub fn slices(&self) -> impl Iterator<Item = &[f32]> {
        self.layers
            .iter()
            .flat_map(|(w, b)| [w.as_slice(), b.as_slice()])
    }
}

/// Runs `f` on the values of a contiguous f32 CPU tensor, without copying them.
pub fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else {
        bail!("dense passes need tensors on the CPU")
    };
    Ok(f(crate::inplace::values("dense passes", cpu, layout)?))
}

/// A matrix operand: its values and its row and column strides.
#[derive(Clone, Copy)]
struct Operand<'a> {
    values: &'a [f32],
    row_stride: usize,
    col_stride: usize,
}

impl<'a> Operand<'a> {
    fn row_major(values: &'a [f32], cols: usize) -> Self {
        Self {
            values,
            row_stride: cols,
            col_stride: 1,
        }
    }

    fn transposed(values: &'a [f32], cols: usize) -> Self {
        Self {
            values,
            row_stride: 1,
            col_stride: cols,
        }
    }

    /// Whether a `rows x cols` matrix read this way stays inside `values`.
    fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0
            || cols == 0
            || (rows - 1) * self.row_stride + (cols - 1) * self.col_stride < self.values.len()
    }
}

/// `dst (m x n, row-major) = [dst +] lhs (m x k) . rhs (k x n)`.
fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    accumulate: bool,
    lhs: Operand,
    rhs: Operand,
) -> Result<()> {
    if dst.len() != m * n || !lhs.fits(m, k) || !rhs.fits(k, n) {
        bail!("dense matmul: operands do not fit ({m} x {k}) . ({k} x {n})");
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return Ok(());
    }
    // SAFETY: every index gemm reads or writes, `i * row_stride + j * col_stride` for i, j
    // within the shapes above, lies inside its slice (checked by `fits` and the length of
    // `dst`); `dst` is borrowed mutably, so it aliases neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.values.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.values.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            // One product per thread: `crate::threads` runs whole passes side by side.
            Parallelism::None,
        );
    }
    Ok(())
}

vectorised! {
    /// `row += b` for every row of `out`, then the ReLU where `relu`.
    fn add_bias(out: &mut [f32], b: &[f32], relu: bool) {
        if b.is_empty() {
            return;
        }
        for row in out.chunks_exact_mut(b.len()) {
            for (v, &b) in row.iter_mut().zip(b) {
                *v += b;
            }
            if relu {
                for v in row {
                    *v = v.max(0.0);
                }
            }
        }
    }
}

vectorised! {
    /// `sums += ` the column sums of `rows` (rows as wide as `sums`).
    fn add_column_sums(sums: &mut [f32], rows: &[f32]) {
        if sums.is_empty() {
            return;
        }
        for row in rows.chunks_exact(sums.len()) {
            for (s, &r) in sums.iter_mut().zip(row) {
                *s += r;
            }
        }
    }
}

vectorised! {
    /// A gradient through a ReLU: 0 where the ReLU's output `h` was 0.
    fn mask_by_relu(d: &mut [f32], h: &[f32]) {
        for (d, &h) in d.iter_mut().zip(h) {
            if h <= 0.0 {
                *d = 0.0;
            }
        }
    }
}

impl Mlp {
    /// `y = layer(x)`, `x` being `(batch, in)` rows; `keep` receives every hidden output.
    fn pass(
        &self,
        x: &[f32],
        batch: usize,
        mut keep: Option<&mut Vec<Vec<f32>>>,
    ) -> Result<Vec<f32>> {
        let sizes = self.sizes();
        if x.len() != batch * sizes[0] {
            bail!(
                "{}: {} inputs for {batch} rows of {}",
                self.prefix(),
                x.len(),
                sizes[0]
            );
        }
        let last = self.layers().len() - 1;
        let mut h = x.to_vec();
        for (i, layer) in self.layers().iter().enumerate() {
            let (inputs, outputs) = (sizes[i], sizes[i + 1]);
            let mut out = vec![0.0f32; batch * outputs];
            with_values(layer.weight.as_tensor(), |w| {
                matmul(
                    (batch, outputs, inputs),
                    &mut out,
                    false,
                    Operand::row_major(&h, inputs),
                    Operand::transposed(w, inputs),
                )
            })??;
            with_values(layer.bias.as_tensor(), |b| add_bias(&mut out, b, i < last))?;
            let input = std::mem::replace(&mut h, out);
            if let Some(keep) = keep.as_deref_mut() {
                keep.push(input);
            }
        }
        Ok(h)
    }

    /// The output for `batch` rows of input, nothing kept.
    pub fn forward_rows(&self, x: &[f32], batch: usize) -> Result<Vec<f32>> {
        self.pass(x, batch, None)
    }

    /// The output, with what [`Mlp::backward`] needs.
    pub fn forward_tape(&self, x: &[f32], batch: usize) -> Result<Tape> {
        let mut activations = Vec::with_capacity(self.layers().len());
        let output = self.pass(x, batch, Some(&mut activations))?;
        Ok(Tape {
            batch,
            activations,
            output,
        })
    }

    /// Backpropagate `d_output` (the loss's gradient in the output, `(batch, out)`) through
    /// the pass `tape` recorded. Writes the weight and bias gradients into `grads` when given
    /// (whatever it held before is overwritten, so its buffers can serve every update);
    /// returns the gradient in the input's `input_columns` (`(batch, columns)`) when given.
    /// A layer's weight gradient and the gradient it passes down are two independent
    /// products: side by side on the learner's threads.
    pub fn backward(
        &self,
        tape: &Tape,
        d_output: Vec<f32>,
        mut grads: Option<&mut Gradients>,
        input_columns: Option<Range<usize>>,
    ) -> Result<Option<Vec<f32>>> {
        let sizes = self.sizes();
        let batch = tape.batch;
        if d_output.len() != batch * sizes[sizes.len() - 1] {
            bail!("{}: output gradient of the wrong size", self.prefix());
        }
        if let Some(g) = &grads
            && g.layers.len() != self.layers().len()
        {
            bail!("{}: gradients of another network", self.prefix());
        }
        let mut delta = d_output;
        for i in (0..self.layers().len()).rev() {
            let (inputs, outputs) = (sizes[i], sizes[i + 1]);
            let layer = &self.layers()[i];
            let x = &tape.activations[i];
            let columns = match (i, &input_columns) {
                (0, None) => None,
                (0, Some(c)) => Some(c.clone()),
                _ => Some(0..inputs),
            };
            if let Some(c) = &columns
                && (c.end > inputs || c.start > c.end)
            {
                bail!("{}: input columns {c:?} of {inputs}", self.prefix());
            }
            let weight_gradient = |layer_grads: Option<&mut (Vec<f32>, Vec<f32>)>| -> Result<()> {
                let Some((dw, db)) = layer_grads else {
                    return Ok(());
                };
                // dW (out x in) = delta^T (out x batch) . x (batch x in)
                matmul(
                    (outputs, inputs, batch),
                    dw,
                    false,
                    Operand::transposed(&delta, outputs),
                    Operand::row_major(x, inputs),
                )?;
                db.fill(0.0);
                add_column_sums(db, &delta);
                Ok(())
            };
            let input_gradient = || -> Result<Option<Vec<f32>>> {
                let Some(columns) = columns else {
                    return Ok(None);
                };
                // dx (batch x columns) = delta (batch x out) . W[:, columns] (out x columns)
                let width = columns.len();
                let mut dx = vec![0.0f32; batch * width];
                with_values(layer.weight.as_tensor(), |w| {
                    matmul(
                        (batch, width, outputs),
                        &mut dx,
                        false,
                        Operand::row_major(&delta, outputs),
                        Operand::row_major(&w[columns.start.min(w.len())..], inputs),
                    )
                })??;
                Ok(Some(dx))
            };
            let (stepped, passed) = threads::join(
                || weight_gradient(grads.as_deref_mut().map(|g| &mut g.layers[i])),
                input_gradient,
            );
            stepped?;
            match passed? {
                None => return Ok(None),
                Some(dx) if i == 0 => return Ok(Some(dx)),
                Some(mut dx) => {
                    // Through the ReLU below: its gradient is 1 where it let the value through.
                    mask_by_relu(&mut dx, x);
                    delta = dx;
                }
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlp::matrix;
    use candle_core::{Module, Var};
    use strata_core::Rng;

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                "{what}[{i}]: {x} vs {y}"
            );
        }
    }

    /// The hand-written passes agree with candle's forward and autograd.
    #[test]
    fn forward_and_backward_match_candle_autograd() {
        let mut rng = Rng::new(9);
        let net = Mlp::new("t", &[5, 16, 12, 3], &mut rng).unwrap();
        let batch = 7;
        let x: Vec<f32> = rng.normals(batch * 5);
        let weights: Vec<f32> = rng.normals(batch * 3);

        let tape = net.forward_tape(&x, batch).unwrap();
        let mut grads = Gradients::zeros(&net);
        let dx = net
            .backward(&tape, weights.clone(), Some(&mut grads), Some(1..4))
            .unwrap()
            .unwrap();

        // loss = sum(weights * net(x)): its gradient in the output is `weights`.
        let xv = Var::from_tensor(&matrix(x.clone(), batch, 5).unwrap()).unwrap();
        let y = net.forward(xv.as_tensor()).unwrap();
        close(
            &tape.output,
            &y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            "output",
        );
        assert_eq!(net.forward_rows(&x, batch).unwrap(), tape.output);
        let loss = (y * matrix(weights, batch, 3).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let store = loss.backward().unwrap();
        for (i, (var, mine)) in net.vars().iter().zip(grads.slices()).enumerate() {
            let theirs = store.get(var.as_tensor()).unwrap();
            let theirs = theirs.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            close(mine, &theirs, &format!("gradient {i}"));
        }
        let dx_all = store.get(xv.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        let dx_cols: Vec<f32> = dx_all.iter().flat_map(|r| r[1..4].to_vec()).collect();
        close(&dx, &dx_cols, "input gradient");

        // Without gradients asked for, nothing is computed or returned.
        let none = net
            .backward(&tape, vec![0.0; batch * 3], None, None)
            .unwrap();
        assert!(none.is_none());
    }

    #[test]
    fn wrong_sizes_are_refused_not_read_out_of_bounds() {
        let mut rng = Rng::new(1);
        let net = Mlp::new("t", &[3, 4, 2], &mut rng).unwrap();
        assert!(net.forward_rows(&[0.0; 5], 2).is_err());
        let tape = net.forward_tape(&[0.0; 6], 2).unwrap();
        assert!(net.backward(&tape, vec![0.0; 3], None, None).is_err());
        assert!(net.backward(&tape, vec![0.0; 4], None, Some(2..5)).is_err());
    }
}
