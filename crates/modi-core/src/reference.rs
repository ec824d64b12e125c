//! A plain, obviously-correct reference of the generator, for tests only (feature `reference`): nested loops over
//! the formulas of docs/spec.md §3 on public `(B, C, J, T)` tensors, f64 throughout, no packing, no tiling, no
//! threads, no fusion. Both production backends (every CPU [`crate::cpu::Isa`] and the GPU) are checked against it,
//! and it is checked against the PyTorch goldens, so an error shared by the two backends' optimisations cannot hide.
//!
//! Shapes: z / w `(B, d)`, W+ `(B, n_latent, d)`, styles `(B, C)`, activations `(B, C, J, T)`, up taps
//! `(B, U, O, J_fine, T_coarse)`; all row-major. Inputs and outputs are f32 (the model's precision), the arithmetic is
//! f64.

use crate::meta::{LayerKind, MOTION_CHANNELS, TimePadding};
use crate::model::{LayerWeights, Model};

const SQRT2: f64 = std::f64::consts::SQRT_2;

fn lrelu_gain(v: f64) -> f64 {
    if v < 0.0 { 0.2 * v * SQRT2 } else { v * SQRT2 }
}

/// `y (B, out) = x (B, in) · wᵀ + bias`, then `lrelu_0.2 · √2` when `activate`.
pub fn linear(x: &[f32], w: &[f32], bias: &[f32], batch: usize, inp: usize, out: usize, activate: bool) -> Vec<f32> {
    let mut y = vec![0.0f32; batch * out];
    for b in 0..batch {
        for o in 0..out {
            let mut acc = bias[o] as f64;
            for i in 0..inp {
                acc += x[b * inp + i] as f64 * w[o * inp + i] as f64;
            }
            y[b * out + o] = (if activate { lrelu_gain(acc) } else { acc }) as f32;
        }
    }
    y
}

/// Mapping network: PixelNorm (`x / √(mean x² + 1e-8)`), then the EqualLinear layers with leaky ReLU; z → w `(B, d)`.
pub fn mapping(model: &Model, z: &[f32], batch: usize) -> Vec<f32> {
    let d = model.meta.latent_dim;
    let mut x = vec![0.0f32; batch * d];
    for b in 0..batch {
        let row = &z[b * d..(b + 1) * d];
        let ms = row.iter().map(|&v| v as f64 * v as f64).sum::<f64>() / d as f64;
        for i in 0..d {
            x[b * d + i] = (row[i] as f64 / (ms + 1e-8).sqrt()) as f32;
        }
    }
    for m in &model.mapping {
        x = linear(&x, &m.weight, &m.bias, batch, d, d, true);
    }
    x
}

/// Style of `layer`: `s (B, C) = W+[:, row] · modulationᵀ + bias`.
pub fn style(model: &Model, layer: &LayerWeights, wplus: &[f32], batch: usize) -> Vec<f32> {
    let (d, n) = (model.meta.latent_dim, model.meta.n_latent);
    let row = layer.spec.latent_row;
    let w: Vec<f32> = (0..batch).flat_map(|b| wplus[(b * n + row) * d..(b * n + row + 1) * d].iter().copied()).collect();
    linear(&w, &layer.modulation_weight, &layer.modulation_bias, batch, d, layer.spec.in_channels, false)
}

/// Entities and frames of `layer`'s input and output levels.
fn shapes(model: &Model, layer: &LayerWeights) -> ((usize, usize), (usize, usize)) {
    let lv = |l: usize| (model.meta.levels[l].topology.entities, model.meta.levels[l].frames);
    match layer.spec.kind {
        LayerKind::Up => (lv(layer.spec.level - 1), lv(layer.spec.level)),
        _ => (lv(layer.spec.level), lv(layer.spec.level)),
    }
}

/// The weight `W[e, u, o, c]` of the file layout `(E, U, O, C)`.
fn weight(layer: &LayerWeights, e: usize, u: usize, o: usize, c: usize) -> f64 {
    let s = &layer.spec;
    layer.weight[((e * s.kernel + u) * s.out_channels + o) * s.in_channels + c] as f64
}

/// The frame a conv reads at time `t` of a clip of `t_n` frames: itself inside, outside `None` for zero padding
/// or the nearest edge frame for replicate padding.
fn padded_frame(t: isize, t_n: usize, padding: TimePadding) -> Option<usize> {
    match padding {
        _ if t >= 0 && (t as usize) < t_n => Some(t as usize),
        TimePadding::Zeros => None,
        TimePadding::Replicate => Some(t.clamp(0, t_n as isize - 1) as usize),
    }
}

/// Modulated keep conv (U taps, the model's time padding), pre-demod: `y[b,o,j,t] = Σ_{e=(j,i)} Σ_u Σ_c
/// W[e,u,o,c] · s[b,c] · x[b,c,i,t+u−U/2]` (x outside the clip: 0, or the edge frame for replicate);
/// `x` `(B, C, J, T)` → `(B, O, J, T)`. `x_shared` reads one input for every motion (conv1 on the constant).
pub fn keep_conv_pre(model: &Model, layer: &LayerWeights, x: &[f32], x_shared: bool, s: &[f32], batch: usize) -> Vec<f32> {
    let ((j_n, t_n), _) = shapes(model, layer);
    let sp = &layer.spec;
    let (c_n, o_n, u_n) = (sp.in_channels, sp.out_channels, sp.kernel);
    let half = (u_n / 2) as isize;
    let mut y = vec![0.0f32; batch * o_n * j_n * t_n];
    for b in 0..batch {
        let xb = if x_shared { 0 } else { b * c_n * j_n * t_n };
        for o in 0..o_n {
            for j in 0..j_n {
                for t in 0..t_n {
                    let mut acc = 0.0f64;
                    for (e, &(out, i)) in layer.edges.iter().enumerate() {
                        if out != j {
                            continue;
                        }
                        for u in 0..u_n {
                            let Some(src) = padded_frame(t as isize + u as isize - half, t_n, model.meta.time_padding()) else {
                                continue;
                            };
                            for c in 0..c_n {
                                let xv = x[xb + (c * j_n + i) * t_n + src] as f64;
                                acc += weight(layer, e, u, o, c) * s[b * c_n + c] as f64 * xv;
                            }
                        }
                    }
                    y[((b * o_n + o) * j_n + j) * t_n + t] = acc as f32;
                }
            }
        }
    }
    y
}

/// The tap products of an up layer: `P[b,u,o,f,t] = Σ_{e=(f,c)} Σ_c' W[e,u,o,c'] · s[b,c'] · x[b,c',c,t]`;
/// `x` `(B, C, J_coarse, T)` → `(B, U, O, J_fine, T)`.
pub fn up_taps(model: &Model, layer: &LayerWeights, x: &[f32], s: &[f32], batch: usize) -> Vec<f32> {
    let ((jc, tc), (jf, _)) = shapes(model, layer);
    let sp = &layer.spec;
    let (c_n, o_n, u_n) = (sp.in_channels, sp.out_channels, sp.kernel);
    let mut p = vec![0.0f32; batch * u_n * o_n * jf * tc];
    for b in 0..batch {
        for u in 0..u_n {
            for o in 0..o_n {
                for f in 0..jf {
                    for t in 0..tc {
                        let mut acc = 0.0f64;
                        for (e, &(out, i)) in layer.edges.iter().enumerate() {
                            if out != f {
                                continue;
                            }
                            for c in 0..c_n {
                                acc += weight(layer, e, u, o, c) * s[b * c_n + c] as f64 * x[((b * c_n + c) * jc + i) * tc + t] as f64;
                            }
                        }
                        p[(((b * u_n + u) * o_n + o) * jf + f) * tc + t] = acc as f32;
                    }
                }
            }
        }
    }
    p
}

/// The transposed stride-2 conv completed and blurred: `z[k] = Σ_{2t+u=k} P[u][t]`, then
/// `y[n] = ¼ z[n−1] + ¾ z[n] + ¾ z[n+1] + ¼ z[n+2]` for n < 2T; taps `(B, U, O, J, T)` → `(B, O, J, 2T)`. With zero
/// padding t runs over the clip (z has 2T + 1 values, 0 outside); with replicate padding over −1 ..= T with the
/// edge frames' taps (the taps are pointwise in time, so `P[−1] = P[0]`, `P[T] = P[T−1]`), which fills
/// z[−1] ..= z[2T + 1].
pub fn overlap_add_blur(taps: &[f32], padding: TimePadding, batch: usize, u_n: usize, o_n: usize, j_n: usize, tc: usize) -> Vec<f32> {
    let tf = 2 * tc;
    let mut y = vec![0.0f32; batch * o_n * j_n * tf];
    let frames = match padding {
        TimePadding::Zeros => 0..tc as isize,
        TimePadding::Replicate => -1..tc as isize + 1,
    };
    for b in 0..batch {
        for o in 0..o_n {
            for j in 0..j_n {
                // z[k] at index k + 1, k = −1 ..= 2T + 1.
                let mut z = vec![0.0f64; 2 * tc + 3];
                for u in 0..u_n {
                    for t in frames.clone() {
                        let k = 2 * t + u as isize;
                        let src = t.clamp(0, tc as isize - 1) as usize;
                        if (-1..=2 * tc as isize + 1).contains(&k) {
                            z[(k + 1) as usize] += taps[(((b * u_n + u) * o_n + o) * j_n + j) * tc + src] as f64;
                        }
                    }
                }
                let zv = |k: isize| z[(k + 1) as usize];
                for n in 0..tf {
                    let n = n as isize;
                    let v = 0.25 * zv(n - 1) + 0.75 * zv(n) + 0.75 * zv(n + 1) + 0.25 * zv(n + 2);
                    y[((b * o_n + o) * j_n + j) * tf + n as usize] = v as f32;
                }
            }
        }
    }
    y
}

/// Data demodulation, bias and activation: each (b, o) map divided by its unbiased standard deviation over (J, T)
/// (no epsilon), plus `bias[o]`, then `lrelu_0.2 · √2`; `(B, O, J, T)` in and out.
pub fn demod_bias_lrelu(pre: &[f32], bias: &[f32], batch: usize, o_n: usize, j_n: usize, t_n: usize) -> Vec<f32> {
    let m = j_n * t_n;
    let mut y = vec![0.0f32; pre.len()];
    for b in 0..batch {
        for o in 0..o_n {
            let map = &pre[(b * o_n + o) * m..(b * o_n + o + 1) * m];
            let mean = map.iter().map(|&v| v as f64).sum::<f64>() / m as f64;
            let var = map.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (m as f64 - 1.0);
            for (k, &v) in map.iter().enumerate() {
                y[(b * o_n + o) * m + k] = lrelu_gain(v as f64 / var.sqrt() + bias[o] as f64) as f32;
            }
        }
    }
    y
}

/// A keep or up layer on `x` with style `s`: (pre-demod, output), both `(B, O, J_out, T_out)`; for up layers
/// pre-demod is after the overlap-add and blur.
pub fn conv(model: &Model, layer: &LayerWeights, x: &[f32], x_shared: bool, s: &[f32], batch: usize) -> (Vec<f32>, Vec<f32>) {
    let (_, (j_n, t_n)) = shapes(model, layer);
    let sp = &layer.spec;
    let pre = match sp.kind {
        LayerKind::Up => {
            let taps = up_taps(model, layer, x, s, batch);
            overlap_add_blur(&taps, model.meta.time_padding(), batch, sp.kernel, sp.out_channels, j_n, t_n / 2)
        }
        _ => keep_conv_pre(model, layer, x, x_shared, s, batch),
    };
    let out = demod_bias_lrelu(&pre, &layer.bias, batch, sp.out_channels, j_n, t_n);
    (pre, out)
}

/// ×2 temporal upsampling of a skip: `u[2t] = ¼ x[t−1] + ¾ x[t]`, `u[2t+1] = ¾ x[t] + ¼ x[t+1]` (x outside the
/// clip: 0, or the edge frame for replicate); `(B, C, J, T)` → `(B, C, J, 2T)`.
pub fn upsample_time(x: &[f32], padding: TimePadding, rows: usize, t_n: usize) -> Vec<f32> {
    let mut u = vec![0.0f32; rows * 2 * t_n];
    for r in 0..rows {
        let xv = |t: isize| padded_frame(t, t_n, padding).map_or(0.0, |t| x[r * t_n + t] as f64);
        for t in 0..t_n {
            let ti = t as isize;
            u[r * 2 * t_n + 2 * t] = (0.25 * xv(ti - 1) + 0.75 * xv(ti)) as f32;
            u[r * 2 * t_n + 2 * t + 1] = (0.75 * xv(ti) + 0.25 * xv(ti + 1)) as f32;
        }
    }
    u
}

/// To-motion: U = 1 modulated conv to 4 channels + bias, plus (levels > 0) the coarser output `skip`
/// `(B, 4, J_c, T/2)` upsampled in time and unpooled (each fine entity averages its coarse parents); → `(B, 4, J, T)`.
pub fn to_motion(model: &Model, layer: &LayerWeights, x: &[f32], s: &[f32], skip: Option<&[f32]>, batch: usize) -> Vec<f32> {
    let ((j_n, t_n), _) = shapes(model, layer);
    let mut y = keep_conv_pre(model, layer, x, false, s, batch);
    for b in 0..batch {
        for k in 0..MOTION_CHANNELS {
            for v in &mut y[(b * MOTION_CHANNELS + k) * j_n * t_n..(b * MOTION_CHANNELS + k + 1) * j_n * t_n] {
                *v = (*v as f64 + layer.bias[k] as f64) as f32;
            }
        }
    }
    if let (Some(skip), true) = (skip, layer.spec.level > 0) {
        let jc = model.meta.levels[layer.spec.level - 1].topology.entities;
        let up = upsample_time(skip, model.meta.time_padding(), batch * MOTION_CHANNELS * jc, t_n / 2);
        for (f, c, wgt) in model.meta.unpool(layer.spec.level) {
            for b in 0..batch {
                for k in 0..MOTION_CHANNELS {
                    for t in 0..t_n {
                        let at = ((b * MOTION_CHANNELS + k) * j_n + f) * t_n + t;
                        let add = wgt as f64 * up[((b * MOTION_CHANNELS + k) * jc + c) * t_n + t] as f64;
                        y[at] = (y[at] as f64 + add) as f32;
                    }
                }
            }
        }
    }
    y
}

/// The synthesis network on W+ `(B, n_latent, d)`: per level the to-motion output `(B, 4, J_l, T_l)`, coarsest
/// first (the last is the motion).
pub fn synthesize(model: &Model, wplus: &[f32], batch: usize) -> Vec<Vec<f32>> {
    let mut x: Vec<f32> = model.constant.clone();
    let mut shared = true;
    let mut outputs: Vec<Vec<f32>> = Vec::new();
    for layer in &model.layers {
        let s = style(model, layer, wplus, batch);
        match layer.spec.kind {
            LayerKind::Keep | LayerKind::Up => {
                x = conv(model, layer, &x, shared, &s, batch).1;
                shared = false;
            }
            LayerKind::ToMotion => {
                let out = to_motion(model, layer, &x, &s, outputs.last().map(Vec::as_slice), batch);
                outputs.push(out);
            }
        }
    }
    outputs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_of_one_tap_is_the_hand_computed_kernel() {
        // One tap value 1 at u = 1, t = 1 (z[3] = 1, length 2·3 + 1 = 7): y[n] = ¼ z[n−1] + ¾ z[n] + ¾ z[n+1] + ¼ z[n+2].
        let mut taps = vec![0.0f32; 3 * 3];
        taps[3 + 1] = 1.0;
        let y = overlap_add_blur(&taps, TimePadding::Zeros, 1, 3, 1, 1, 3);
        assert_eq!(y, vec![0.0, 0.25, 0.75, 0.75, 0.25, 0.0]);
    }

    #[test]
    fn replicate_blur_of_an_edge_tap_adds_the_hand_computed_outside_outputs() {
        // Tap u = 1 of value 1 at t = 0 only (T = 3): z[1] = 1 inside; replicate also puts P[1][−1] = 1 at z[−1].
        // y[0] = ¼ z[−1] + ¾ z[0] + ¾ z[1] + ¼ z[2] = ¼ + ¾, y[1] = ¾ z[1] = ¾, y[2] = ¼ z[1] = ¼.
        let mut taps = vec![0.0f32; 3 * 3];
        taps[3] = 1.0;
        let y = overlap_add_blur(&taps, TimePadding::Replicate, 1, 3, 1, 1, 3);
        assert_eq!(y, vec![1.0, 0.75, 0.25, 0.0, 0.0, 0.0]);
        let y = overlap_add_blur(&taps, TimePadding::Zeros, 1, 3, 1, 1, 3);
        assert_eq!(y, vec![0.75, 0.75, 0.25, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn replicate_blur_of_constant_taps_is_constant() {
        // Every tap 1: with replicate z[k] is 2 at every even k (u = 0 and 2 overlap) and 1 at every odd k, the ends
        // included, so y[n] = ¼·1 + ¾·2 + ¾·1 + ¼·2 = 3 for every n; zero padding fades at both ends.
        let taps = vec![1.0f32; 3 * 4];
        let y = overlap_add_blur(&taps, TimePadding::Replicate, 1, 3, 1, 1, 4);
        assert_eq!(y, vec![3.0; 8]);
        let y = overlap_add_blur(&taps, TimePadding::Zeros, 1, 3, 1, 1, 4);
        assert_eq!(y, vec![2.0, 2.75, 3.0, 3.0, 3.0, 3.0, 2.75, 2.0]);
    }

    #[test]
    fn upsampling_a_constant_keeps_it_inside_and_fades_at_the_ends() {
        let u = upsample_time(&[2.0, 2.0, 2.0], TimePadding::Zeros, 1, 3);
        assert_eq!(u, vec![1.5, 2.0, 2.0, 2.0, 2.0, 1.5]);
        let u = upsample_time(&[2.0, 2.0, 2.0], TimePadding::Replicate, 1, 3);
        assert_eq!(u, vec![2.0; 6]);
    }

    #[test]
    fn demod_of_a_two_value_map_is_plus_minus_one_over_root_two_times_gain() {
        // Values ±1: unbiased std of [1, -1] is √2, so the normalised map is ±1/√2, then lrelu · √2 → 1, -0.2.
        let y = demod_bias_lrelu(&[1.0, -1.0], &[0.0], 1, 1, 1, 2);
        assert!((y[0] - 1.0).abs() < 1e-6 && (y[1] + 0.2).abs() < 1e-6, "{y:?}");
    }
}
