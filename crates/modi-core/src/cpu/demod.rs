//! The conv epilogue (GPU twin `shaders/demod.wgsl`): for up layers the overlap-add of the tap products and the
//! [1,3,3,1]/4 blur ([`overlap_add_blur`]), then data demodulation + bias + leaky ReLU ([`demod_bias_lrelu`]).

use rayon::prelude::*;

use super::SQRT2;
use super::act::Act;
use crate::meta::TimePadding;

/// Data demodulation (divide each (b, o) map by its unbiased std over (J, T), no epsilon), then
/// `lrelu_0.2(y + bias) · √2`, in place on the sample frames (pads stay zero).
pub(crate) fn demod_bias_lrelu(a: &mut Act, bias: &[f32]) {
    let (o_n, j_n, t, batch, r) = (a.channels, a.entities, a.frames, a.batch, a.row());
    let count = (j_n * t) as f64;
    let mut inv_std = vec![0.0f32; o_n * batch];
    {
        let data = &a.data;
        inv_std.par_iter_mut().enumerate().for_each(|(ob, inv)| {
            let (o, b) = (ob / batch, ob % batch);
            let seg = |j: usize| {
                let at = (j * o_n + o) * r + 2 + b * (t + 2);
                &data[at..at + t]
            };
            let sum: f64 = (0..j_n).map(|j| lane_sum(seg(j), |v| v)).sum();
            let mean = sum / count;
            let ss: f64 = (0..j_n).map(|j| lane_sum(seg(j), |v| (v - mean) * (v - mean))).sum();
            *inv = (1.0 / (ss / (count - 1.0)).sqrt()) as f32;
        });
    }
    a.data.par_chunks_mut(r).enumerate().for_each(|(jo, row)| {
        let o = jo % o_n;
        for b in 0..batch {
            let inv = inv_std[o * batch + b];
            let at = 2 + b * (t + 2);
            for v in &mut row[at..at + t] {
                let x = *v * inv + bias[o];
                *v = if x < 0.0 { 0.2 * SQRT2 * x } else { SQRT2 * x };
            }
        }
    });
}

/// `Σ f(x[i])` in f64 over 8 independent lanes (vectorises; one running sum is latency-bound at a quarter element
/// per cycle, which made the statistics cost as much as a keep conv's kernel at B = 16).
fn lane_sum(x: &[f32], f: impl Fn(f64) -> f64) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let tail: f64 = chunks.remainder().iter().map(|&v| f(v as f64)).sum();
    for c in chunks {
        for l in 0..8 {
            acc[l] += f(c[l] as f64);
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// The epilogue's first half for one fine entity of an up layer: from the tap products `p` (`U·O` coarse padded
/// rows, row `u·O + o`) forms `z[2t + u] += p[u][o][b, t]` (length 2T + 1; with [`TimePadding::Replicate`] also
/// t = −1 and T with the edge frames' taps, which fills z[−1] and z[2T + 1]) and writes the blur
/// `y[n] = Σ_k K[k] z[n + k − 1]`, K = [1,3,3,1]/4, into the entity's fine rows `yf` (`O` rows).
pub(crate) fn overlap_add_blur(p: &[f32], (o_n, u_n): (usize, usize), padding: TimePadding, batch: usize, tc: usize, yf: &mut [f32]) {
    let (rc, tf) = (Act::row_len(batch, tc), 2 * tc);
    let rf = Act::row_len(batch, tf);
    let zlen = 2 * tc + 1;
    let mut z = vec![0.0f32; zlen + 3];
    for o in 0..o_n {
        for b in 0..batch {
            z.fill(0.0);
            for u in 0..u_n {
                let at = (u * o_n + o) * rc + 2 + b * (tc + 2);
                for (tt, &v) in p[at..at + tc].iter().enumerate() {
                    z[1 + 2 * tt + u] += v;
                }
                if padding == TimePadding::Replicate {
                    // t = −1 lands on z[u − 2] (only u ≥ 1 is read), t = T on z[2T + u].
                    if u >= 1 {
                        z[u - 1] += p[at];
                    }
                    z[1 + 2 * tc + u] += p[at + tc - 1];
                }
            }
            let at = o * rf + 2 + b * (tf + 2);
            // z is shifted by one (z[0] is the zero before the sequence).
            for (nn, d) in yf[at..at + tf].iter_mut().enumerate() {
                *d = 0.25 * z[nn] + 0.75 * z[nn + 1] + 0.75 * z[nn + 2] + 0.25 * z[nn + 3];
            }
        }
    }
}
