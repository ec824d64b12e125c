//! EqualLinear (`style.N`, the encoder's `latent_predictor.linear{1,2}`; GPU twin `shaders/linear.wgsl`):
//! `y (B, out) = lrelu(x (B, in) · wᵀ + bias) · √2`, a matrix-vector product split over threads for B ≤ 4.

use rayon::prelude::*;

use super::f16_weights::dot_f16;
use super::gemm::dot_f32;
use super::{Isa, SQRT2};

/// `y (B, out) = lrelu(x (B, in) · wᵀ + bias) · √2` for `w (out, in)`; `activate` false skips the activation. Small
/// batches run matrix-vector products on `isa`'s dot kernel.
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear(x: &[f32], w: &[f32], bias: &[f32], batch: usize, inp: usize, out: usize, activate: bool, isa: Isa) -> Vec<f32> {
    if batch <= super::F16_MAX_BATCH {
        // Matrix-vector: GEMM packing of the whole weight would cost more than the product.
        return matvec(x, bias, batch, inp, out, activate, |xb, o| dot_f32(isa, xb, &w[o * inp..(o + 1) * inp]));
    }
    let mut y = vec![0.0f32; batch * out];
    // SAFETY: x is (batch, inp), w is (out, inp) read transposed, y is (batch, out).
    unsafe {
        matrixmultiply::sgemm(batch, inp, out, 1.0, x.as_ptr(), inp as isize, 1, w.as_ptr(), 1, inp as isize, 0.0, y.as_mut_ptr(), out as isize, 1);
    }
    for row in y.chunks_exact_mut(out) {
        for (v, &b) in row.iter_mut().zip(bias) {
            *v = finish(*v + b, activate);
        }
    }
    y
}

/// [`linear`] for B ≤ 4 with the weight stored as f16 bits (`WeightPrecision::F16`), f32 accumulation.
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_f16(x: &[f32], w: &[u16], bias: &[f32], batch: usize, inp: usize, out: usize, activate: bool, isa: Isa) -> Vec<f32> {
    debug_assert!(batch <= super::F16_MAX_BATCH, "the f16 weights serve the matrix-vector path only");
    matvec(x, bias, batch, inp, out, activate, |xb, o| dot_f16(isa, xb, &w[o * inp..(o + 1) * inp]))
}

fn finish(t: f32, activate: bool) -> f32 {
    if activate { if t < 0.0 { 0.2 * t * SQRT2 } else { t * SQRT2 } } else { t }
}

/// `y[b][o] = finish(row_dot(x[b], o) + bias[o])`. Each weight row is used for every sample while it is in cache
/// (the weights are read once per call, not once per sample), and the output rows are split over the threads when
/// the weight is large (a 512 x 512 mapping layer is 1 MiB: memory-bound on one core).
fn matvec(x: &[f32], bias: &[f32], batch: usize, inp: usize, out: usize, activate: bool, row_dot: impl Fn(&[f32], usize) -> f32 + Sync) -> Vec<f32> {
    const ROWS_PER_TASK: usize = 64;
    let row = |o: usize, yo: &mut [f32]| {
        for (b, v) in yo.iter_mut().enumerate() {
            *v = finish(row_dot(&x[b * inp..(b + 1) * inp], o) + bias[o], activate);
        }
    };
    // yt[o][b], then transposed to y[b][o] (one copy of B·out floats).
    let mut yt = vec![0.0f32; out * batch];
    if out * inp >= 1 << 16 {
        yt.par_chunks_mut(ROWS_PER_TASK * batch).enumerate().for_each(|(c, ys)| {
            for (i, yo) in ys.chunks_exact_mut(batch).enumerate() {
                row(c * ROWS_PER_TASK + i, yo);
            }
        });
    } else {
        for (o, yo) in yt.chunks_exact_mut(batch).enumerate() {
            row(o, yo);
        }
    }
    by_sample(yt, batch)
}

/// `yt (out, B)` → `(B, out)`.
pub(crate) fn by_sample(yt: Vec<f32>, batch: usize) -> Vec<f32> {
    if batch == 1 {
        return yt;
    }
    let out = yt.len() / batch;
    let mut y = vec![0.0f32; batch * out];
    for (o, yo) in yt.chunks_exact(batch).enumerate() {
        for (b, &v) in yo.iter().enumerate() {
            y[b * out + o] = v;
        }
    }
    y
}
