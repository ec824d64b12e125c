//! CPU minibatch stddev (op `minibatch_stddev`; GPU twin `modi_gpu::ops::minibatch_stddev`,
//! `shaders/minibatch_stddev.wgsl`), the discriminator's batch feature (MODEL_FORMAT.md §7, official
//! `Discriminator.forward`): h `(B, C, J, T)` → `(B, C + 1, J, T)`, the extra channel holding, for sample b, the mean
//! over (c, j, t) of the biased standard deviation over its group's G samples (`sqrt(var + 1e-8)`), where the group
//! of b is member `b mod (B / G)`: samples `g · (B / G) + m`, g < G.

use rayon::prelude::*;

use crate::discriminator::STDDEV_EPS;

/// The per-member feature `s_m` (m < B / G) of `h (B, n)` with `n = C·J·T` per sample and group `g` (B a multiple
/// of g, checked by the caller). Accumulates in f64.
pub fn stddev_features(h: &[f32], batch: usize, n: usize, g: usize) -> Vec<f32> {
    let members = batch / g;
    (0..members)
        .into_par_iter()
        .map(|m| {
            let mut total = 0.0f64;
            for k in 0..n {
                let mut mean = 0.0f64;
                for gi in 0..g {
                    mean += h[(gi * members + m) * n + k] as f64;
                }
                mean /= g as f64;
                let mut var = 0.0f64;
                for gi in 0..g {
                    let d = h[(gi * members + m) * n + k] as f64 - mean;
                    var += d * d;
                }
                var /= g as f64;
                total += (var + STDDEV_EPS as f64).sqrt();
            }
            (total / n as f64) as f32
        })
        .collect()
}

/// `h (B, C, J, T)` → `(B, C + 1, J, T)` with the stddev channel appended (group `g`, B a multiple of g).
pub fn minibatch_stddev(h: &[f32], batch: usize, channels: usize, entities: usize, frames: usize, g: usize) -> Vec<f32> {
    let n = channels * entities * frames;
    let plane = entities * frames;
    let s = stddev_features(h, batch, n, g);
    let members = batch / g;
    let mut out = Vec::with_capacity(batch * (n + plane));
    for b in 0..batch {
        out.extend_from_slice(&h[b * n..(b + 1) * n]);
        out.extend(std::iter::repeat_n(s[b % members], plane));
    }
    out
}
