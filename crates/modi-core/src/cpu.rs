//! The CPU backend: plain Rust, f32, threads over entities (rayon), every convolution as one GEMM per output entity
//! over the sparse neighbour structure (no dense masked weights).
//!
//! Internal activation layout is entity-major `[j][c][b·T + t]` so that each entity's channels form a
//! `(C, B·T)` matrix; inputs and outputs of the public API are `(B, C, J, T)`.

use std::cell::RefCell;

use rayon::prelude::*;

use crate::latent::{
    Backend, GenerateError, Latents, Request, Synthesis, compose_wplus, truncate_wplus, validate_request,
};
use crate::meta::{LayerKind, MOTION_CHANNELS};
use crate::model::{LayerWeights, Model};

const SQRT2: f32 = std::f32::consts::SQRT_2;
/// Largest batch processed at once; larger requests are split (bounds memory to a few hundred MiB).
pub const MAX_CHUNK: usize = 32;

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// `c = a · b` for row-major `a (m, k)`, `b (k, n)`, `c (m, n)`; `beta` 0 overwrites, 1 accumulates.
#[allow(clippy::too_many_arguments)]
pub fn gemm(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], b_row_stride: usize, c: &mut [f32], beta: f32) {
    debug_assert!(a.len() >= m * k && c.len() >= m * n);
    debug_assert!(k == 0 || b.len() >= (k - 1) * b_row_stride + n);
    // SAFETY: the slices cover the strided extents checked above; matrixmultiply reads a, b and writes c only there.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            b_row_stride as isize,
            1,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// `y (B, out) = lrelu(x (B, in) · wᵀ + bias) · √2` for `w (out, in)`; `activate` false skips the activation.
fn linear(x: &[f32], w: &[f32], bias: &[f32], batch: usize, inp: usize, out: usize, activate: bool) -> Vec<f32> {
    let mut y = vec![0.0f32; batch * out];
    // SAFETY: x is (batch, inp), w is (out, inp) read transposed, y is (batch, out).
    unsafe {
        matrixmultiply::sgemm(
            batch,
            inp,
            out,
            1.0,
            x.as_ptr(),
            inp as isize,
            1,
            w.as_ptr(),
            1,
            inp as isize,
            0.0,
            y.as_mut_ptr(),
            out as isize,
            1,
        );
    }
    for row in y.chunks_exact_mut(out) {
        for (v, &b) in row.iter_mut().zip(bias) {
            let t = *v + b;
            *v = if activate { if t < 0.0 { 0.2 * t * SQRT2 } else { t * SQRT2 } } else { t };
        }
    }
    y
}

/// A layer repacked for GEMMs.
struct PackedLayer {
    /// Per output entity: its input entities and the packed weight.
    /// Keep / to-motion: `(O, E_j·U·C)` with column `(e·U + u)·C + c`; up: `(U·O, E_f·C)` with row `u·O + o`.
    per_entity: Vec<(Vec<usize>, Vec<f32>)>,
}

fn pack(layer: &LayerWeights, entities: usize) -> PackedLayer {
    let s = &layer.spec;
    let (u_n, o_n, c_n) = (s.kernel, s.out_channels, s.in_channels);
    let block = u_n * o_n * c_n;
    let mut per_entity = Vec::with_capacity(entities);
    for j in 0..entities {
        let edge_ids: Vec<usize> = (0..layer.edges.len()).filter(|&e| layer.edges[e].0 == j).collect();
        let inputs: Vec<usize> = edge_ids.iter().map(|&e| layer.edges[e].1).collect();
        let k = edge_ids.len() * if s.kind == LayerKind::Up { 1 } else { u_n } * c_n;
        let rows = if s.kind == LayerKind::Up { u_n * o_n } else { o_n };
        let mut w = vec![0.0f32; rows * k];
        for (el, &e) in edge_ids.iter().enumerate() {
            for u in 0..u_n {
                for o in 0..o_n {
                    for c in 0..c_n {
                        let v = layer.weight[e * block + (u * o_n + o) * c_n + c];
                        match s.kind {
                            LayerKind::Up => w[(u * o_n + o) * k + el * c_n + c] = v,
                            _ => w[o * k + (el * u_n + u) * c_n + c] = v,
                        }
                    }
                }
            }
        }
        per_entity.push((inputs, w));
    }
    PackedLayer { per_entity }
}

/// The CPU generator for one model.
pub struct CpuGenerator {
    model: Model,
    packed: Vec<PackedLayer>,
}

/// Activations of one level in the internal layout `[j][c][b·T + t]`.
struct Act {
    data: Vec<f32>,
    channels: usize,
    entities: usize,
    frames: usize,
}

impl CpuGenerator {
    /// Repacks the model's weights for the CPU kernels.
    pub fn new(model: Model) -> Self {
        let packed = model
            .layers
            .iter()
            .map(|l| pack(l, model.meta.levels[l.spec.level].topology.entities))
            .collect();
        Self { model, packed }
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Mapping network on z `(B, d)` → w `(B, d)`: PixelNorm, then the EqualLinear layers.
    pub fn mapping(&self, z: &[f32], batch: usize) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let mut x: Vec<f32> = z.to_vec();
        for row in x.chunks_exact_mut(d) {
            let ms = row.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>() / d as f64;
            let inv = (1.0 / (ms + 1e-8).sqrt()) as f32;
            row.iter_mut().for_each(|v| *v *= inv);
        }
        for m in &self.model.mapping {
            x = linear(&x, &m.weight, &m.bias, batch, d, d, true);
        }
        x
    }

    /// Mean of `n` mapped latents drawn from the project RNG starting at `seed` (the official code uses n = 4096).
    pub fn mean_latent(&self, n: usize, seed: u64) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let z = crate::rng::z_for_seeds(seed, n, d);
        let w = self.mapping(&z, n);
        let mut mean = vec![0.0f64; d];
        for row in w.chunks_exact(d) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += v as f64;
            }
        }
        mean.into_iter().map(|m| (m / n as f64) as f32).collect()
    }

    /// Style of a layer: `s (B, C) = w_row (B, d) · modulationᵀ + bias`.
    fn style(&self, layer: &LayerWeights, wplus: &[f32], batch: usize) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let n_latent = self.model.meta.n_latent;
        let row = layer.spec.latent_row;
        let w: Vec<f32> = (0..batch).flat_map(|b| wplus[(b * n_latent + row) * d..(b * n_latent + row + 1) * d].iter().copied()).collect();
        linear(&w, &layer.modulation_weight, &layer.modulation_bias, batch, d, layer.spec.in_channels, false)
    }

    /// Synthesis network on W+ `(B, n_latent, d)`; returns per level the to-motion outputs `(B, 4, J_l, T_l)`.
    pub fn synthesize(&self, wplus: &[f32], batch: usize) -> Vec<Vec<f32>> {
        let meta = &self.model.meta;
        let mut levels_out: Vec<Vec<f32>> = Vec::new();
        let l0 = &meta.levels[0];
        let (c0, j0, t0) = (l0.channels, l0.topology.entities, l0.frames);
        // Constant, repeated over the batch, in the internal layout.
        let mut x = Act { data: vec![0.0; j0 * c0 * batch * t0], channels: c0, entities: j0, frames: t0 };
        for j in 0..j0 {
            for c in 0..c0 {
                for b in 0..batch {
                    let dst = ((j * c0 + c) * batch + b) * t0;
                    let src = (c * j0 + j) * t0;
                    x.data[dst..dst + t0].copy_from_slice(&self.model.constant[src..src + t0]);
                }
            }
        }
        let mut skip: Option<Act> = None;
        for (layer, packed) in self.model.layers.iter().zip(&self.packed) {
            let s = self.style(layer, wplus, batch);
            match layer.spec.kind {
                LayerKind::Keep => x = self.keep_conv(layer, packed, &x, &s, batch, true),
                LayerKind::Up => x = self.up_conv(layer, packed, &x, &s, batch, true),
                LayerKind::ToMotion => {
                    let out = self.to_motion(layer, packed, &x, &s, skip.as_ref(), batch);
                    levels_out.push(to_bcjt(&out, batch));
                    skip = Some(out);
                }
            }
        }
        levels_out
    }

    /// Scales the input channels by the style: `xs[j][c][b,t] = s[b,c] · x[j][c][b,t]`.
    fn modulate(x: &Act, s: &[f32], batch: usize) -> Vec<f32> {
        let (c_n, t) = (x.channels, x.frames);
        let mut xs = x.data.clone();
        xs.par_chunks_mut(batch * t).enumerate().for_each(|(jc, block)| {
            let c = jc % c_n;
            for b in 0..batch {
                let sv = s[b * c_n + c];
                block[b * t..(b + 1) * t].iter_mut().for_each(|v| *v *= sv);
            }
        });
        xs
    }

    /// Keep conv (U = 3, zero padding in time): pre-demod output, then demod + bias + lrelu when `finish`.
    /// The style scaling of the input channels is fused into the im2col copy.
    fn keep_conv(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32], batch: usize, finish: bool) -> Act {
        let spec = &layer.spec;
        let (c_n, o_n, u_n, t) = (spec.in_channels, spec.out_channels, spec.kernel, x.frames);
        let n = batch * t;
        let mut y = vec![0.0f32; x.entities * o_n * n];
        y.par_chunks_mut(o_n * n).enumerate().for_each(|(j, yj)| {
            let (inputs, w) = &packed.per_entity[j];
            let k = inputs.len() * u_n * c_n;
            SCRATCH.with(|cell| {
                let mut col = cell.borrow_mut();
                if col.len() < k * n {
                    col.resize(k * n, 0.0);
                }
                let half = (u_n / 2) as isize;
                for (el, &i) in inputs.iter().enumerate() {
                    for u in 0..u_n {
                        let shift = u as isize - half;
                        for c in 0..c_n {
                            let src = &x.data[(i * c_n + c) * n..(i * c_n + c + 1) * n];
                            let row = (el * u_n + u) * c_n + c;
                            shifted_scaled_copy(src, &mut col[row * n..(row + 1) * n], batch, t, shift, s, c, c_n);
                        }
                    }
                }
                gemm(o_n, k, n, w, &col[..k * n], n, yj, 0.0);
            });
        });
        let mut out = Act { data: y, channels: o_n, entities: x.entities, frames: t };
        if finish {
            demod_bias_lrelu(&mut out, &layer.bias, batch);
        }
        out
    }

    /// Up conv: transposed stride-2 conv (U = 3) into the finer level, [1,3,3,1]/4 blur, then demod + bias + lrelu.
    fn up_conv(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32], batch: usize, finish: bool) -> Act {
        let spec = &layer.spec;
        let fine = &self.model.meta.levels[spec.level];
        let (c_n, o_n, u_n, tc) = (spec.in_channels, spec.out_channels, spec.kernel, x.frames);
        let (jf, tf) = (fine.topology.entities, fine.frames);
        debug_assert_eq!(tf, 2 * tc);
        let nc = batch * tc;
        let xs = Self::modulate(x, s, batch);
        let mut y = vec![0.0f32; jf * o_n * batch * tf];
        y.par_chunks_mut(o_n * batch * tf).enumerate().for_each(|(f, yf)| {
            let (inputs, w) = &packed.per_entity[f];
            if inputs.is_empty() {
                return;
            }
            let k = inputs.len() * c_n;
            SCRATCH.with(|cell| {
                let mut buf = cell.borrow_mut();
                let p_len = u_n * o_n * nc;
                let col_len = if inputs.len() == 1 { 0 } else { k * nc };
                if buf.len() < p_len + col_len {
                    buf.resize(p_len + col_len, 0.0);
                }
                let (p, rest) = buf.split_at_mut(p_len);
                let col = &mut rest[..col_len];
                if inputs.len() == 1 {
                    let i = inputs[0];
                    gemm(u_n * o_n, k, nc, w, &xs[i * c_n * nc..(i + 1) * c_n * nc], nc, p, 0.0);
                } else {
                    for (el, &i) in inputs.iter().enumerate() {
                        col[el * c_n * nc..(el + 1) * c_n * nc].copy_from_slice(&xs[i * c_n * nc..(i + 1) * c_n * nc]);
                    }
                    gemm(u_n * o_n, k, nc, w, col, nc, p, 0.0);
                }
                // z[2t + u] += p[u][o][b, t] (length 2T + 1), then y[n] = Σ_k K[k] z[n + k − 1].
                let zlen = 2 * tc + 1;
                let mut z = vec![0.0f32; zlen];
                for o in 0..o_n {
                    for b in 0..batch {
                        z.iter_mut().for_each(|v| *v = 0.0);
                        for u in 0..u_n {
                            let row = &p[(u * o_n + o) * nc + b * tc..(u * o_n + o) * nc + (b + 1) * tc];
                            for (tt, &v) in row.iter().enumerate() {
                                z[2 * tt + u] += v;
                            }
                        }
                        let dst = &mut yf[(o * batch + b) * tf..(o * batch + b + 1) * tf];
                        for (nn, d) in dst.iter_mut().enumerate() {
                            let at = |i: isize| if i >= 0 && (i as usize) < zlen { z[i as usize] } else { 0.0 };
                            let i = nn as isize;
                            *d = 0.25 * at(i - 1) + 0.75 * at(i) + 0.75 * at(i + 1) + 0.25 * at(i + 2);
                        }
                    }
                }
            });
        });
        let mut out = Act { data: y, channels: o_n, entities: jf, frames: tf };
        if finish {
            demod_bias_lrelu(&mut out, &layer.bias, batch);
        }
        out
    }

    /// To-motion: U = 1 modulated conv to 4 channels + bias + unpool(upsample(skip)).
    fn to_motion(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32], skip: Option<&Act>, batch: usize) -> Act {
        let mut out = self.keep_conv(layer, packed, x, s, batch, false);
        let t = out.frames;
        let n = batch * t;
        for j in 0..out.entities {
            for k in 0..MOTION_CHANNELS {
                let b = layer.bias[k];
                out.data[(j * MOTION_CHANNELS + k) * n..(j * MOTION_CHANNELS + k + 1) * n].iter_mut().for_each(|v| *v += b);
            }
        }
        if let Some(skip) = skip {
            let up = upsample_time(skip, batch);
            for (f, c, wgt) in self.model.meta.unpool(layer.spec.level) {
                for k in 0..MOTION_CHANNELS {
                    let src = &up[(c * MOTION_CHANNELS + k) * n..(c * MOTION_CHANNELS + k + 1) * n];
                    let dst = &mut out.data[(f * MOTION_CHANNELS + k) * n..(f * MOTION_CHANNELS + k + 1) * n];
                    dst.iter_mut().zip(src).for_each(|(d, &v)| *d += wgt * v);
                }
            }
        }
        out
    }
}

/// Copies `src` (B blocks of T frames) into `dst`, shifted by `shift` frames within each block (zero outside) and
/// scaled per block by the style `s[b, c]` (`s` is `(B, C)`).
#[allow(clippy::too_many_arguments)]
fn shifted_scaled_copy(src: &[f32], dst: &mut [f32], batch: usize, t: usize, shift: isize, s: &[f32], c: usize, c_n: usize) {
    let sh = shift.unsigned_abs();
    for b in 0..batch {
        let sv = s[b * c_n + c];
        let src = &src[b * t..(b + 1) * t];
        let dst = &mut dst[b * t..(b + 1) * t];
        if sh >= t {
            dst.fill(0.0);
        } else if shift >= 0 {
            dst[..t - sh].iter_mut().zip(&src[sh..]).for_each(|(d, &v)| *d = v * sv);
            dst[t - sh..].fill(0.0);
        } else {
            dst[sh..].iter_mut().zip(&src[..t - sh]).for_each(|(d, &v)| *d = v * sv);
            dst[..sh].fill(0.0);
        }
    }
}

/// Temporal FIR ×2 upsampling of a skip: `u[2t] = .25 x[t−1] + .75 x[t]`, `u[2t+1] = .75 x[t] + .25 x[t+1]`.
fn upsample_time(x: &Act, batch: usize) -> Vec<f32> {
    let t = x.frames;
    let rows = x.entities * x.channels * batch;
    let mut out = vec![0.0f32; rows * 2 * t];
    for r in 0..rows {
        let s = &x.data[r * t..(r + 1) * t];
        let d = &mut out[r * 2 * t..(r + 1) * 2 * t];
        for i in 0..t {
            let prev = if i > 0 { s[i - 1] } else { 0.0 };
            let next = if i + 1 < t { s[i + 1] } else { 0.0 };
            d[2 * i] = 0.25 * prev + 0.75 * s[i];
            d[2 * i + 1] = 0.75 * s[i] + 0.25 * next;
        }
    }
    out
}

/// Data demodulation (divide each (b, o) map by its unbiased std over (J, T), no epsilon), then
/// `lrelu_0.2(y + bias) · √2`, in place.
fn demod_bias_lrelu(a: &mut Act, bias: &[f32], batch: usize) {
    let (o_n, j_n, t) = (a.channels, a.entities, a.frames);
    let count = (j_n * t) as f64;
    let mut inv_std = vec![0.0f32; o_n * batch];
    inv_std.par_iter_mut().enumerate().for_each(|(ob, inv)| {
        let (o, b) = (ob / batch, ob % batch);
        let row = |j: usize| &a.data[((j * o_n + o) * batch + b) * t..((j * o_n + o) * batch + b + 1) * t];
        let sum: f64 = (0..j_n).map(|j| row(j).iter().map(|&v| v as f64).sum::<f64>()).sum();
        let mean = sum / count;
        let ss: f64 = (0..j_n).map(|j| row(j).iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>()).sum();
        *inv = (1.0 / (ss / (count - 1.0)).sqrt()) as f32;
    });
    a.data.par_chunks_mut(batch * t).enumerate().for_each(|(jo, block)| {
        let o = jo % o_n;
        for b in 0..batch {
            let inv = inv_std[o * batch + b];
            for v in &mut block[b * t..(b + 1) * t] {
                let x = *v * inv + bias[o];
                *v = if x < 0.0 { 0.2 * SQRT2 * x } else { SQRT2 * x };
            }
        }
    });
}

/// Internal `[j][c][b·T + t]` → public `(B, C, J, T)`.
fn to_bcjt(a: &Act, batch: usize) -> Vec<f32> {
    let (c_n, j_n, t) = (a.channels, a.entities, a.frames);
    let mut out = vec![0.0f32; batch * c_n * j_n * t];
    for j in 0..j_n {
        for c in 0..c_n {
            for b in 0..batch {
                let src = ((j * c_n + c) * batch + b) * t;
                let dst = ((b * c_n + c) * j_n + j) * t;
                out[dst..dst + t].copy_from_slice(&a.data[src..src + t]);
            }
        }
    }
    out
}

/// Public `(B, C, J, T)` → internal layout.
fn from_bcjt(x: &[f32], batch: usize, c_n: usize, j_n: usize, t: usize) -> Act {
    let mut data = vec![0.0f32; x.len()];
    for b in 0..batch {
        for c in 0..c_n {
            for j in 0..j_n {
                let src = ((b * c_n + c) * j_n + j) * t;
                let dst = ((j * c_n + c) * batch + b) * t;
                data[dst..dst + t].copy_from_slice(&x[src..src + t]);
            }
        }
    }
    Act { data, channels: c_n, entities: j_n, frames: t }
}

/// Single-op entry points on public `(B, C, J, T)` tensors, for parity tests against goldens and the GPU backend.
pub mod ops {
    use super::*;

    /// The layer named `name` of the generator's model.
    fn layer<'a>(g: &'a CpuGenerator, name: &str) -> Option<(&'a LayerWeights, &'a PackedLayer)> {
        let i = g.model.layers.iter().position(|l| l.spec.name == name)?;
        Some((&g.model.layers[i], &g.packed[i]))
    }

    /// Style `(B, C)` of layer `name` for W+ `(B, n_latent, d)`.
    pub fn style(g: &CpuGenerator, name: &str, wplus: &[f32], batch: usize) -> Option<Vec<f32>> {
        let (l, _) = layer(g, name)?;
        Some(g.style(l, wplus, batch))
    }

    /// Keep or up conv `name` on input `(B, C, J_in, T_in)` with style `(B, C)`: returns (pre-demod, output),
    /// both `(B, O, J_out, T_out)`.
    pub fn conv(g: &CpuGenerator, name: &str, input: &[f32], style: &[f32], batch: usize) -> Option<(Vec<f32>, Vec<f32>)> {
        let (l, p) = layer(g, name)?;
        let meta = &g.model.meta;
        let in_level = if l.spec.kind == LayerKind::Up { l.spec.level - 1 } else { l.spec.level };
        let lv = &meta.levels[in_level];
        let x = from_bcjt(input, batch, l.spec.in_channels, lv.topology.entities, lv.frames);
        let run = |finish| match l.spec.kind {
            LayerKind::Up => g.up_conv(l, p, &x, style, batch, finish),
            _ => g.keep_conv(l, p, &x, style, batch, finish),
        };
        Some((to_bcjt(&run(false), batch), to_bcjt(&run(true), batch)))
    }

    /// To-motion `name` on input `(B, C, J, T)`, style `(B, C)` and the coarser skip `(B, 4, J_c, T/2)`.
    pub fn to_motion(g: &CpuGenerator, name: &str, input: &[f32], style: &[f32], skip: Option<&[f32]>, batch: usize) -> Option<Vec<f32>> {
        let (l, p) = layer(g, name)?;
        let meta = &g.model.meta;
        let lv = &meta.levels[l.spec.level];
        let x = from_bcjt(input, batch, l.spec.in_channels, lv.topology.entities, lv.frames);
        let skip = match (skip, l.spec.level) {
            (Some(s), lvl) if lvl > 0 => {
                let c = &meta.levels[lvl - 1];
                Some(from_bcjt(s, batch, MOTION_CHANNELS, c.topology.entities, c.frames))
            }
            _ => None,
        };
        Some(to_bcjt(&g.to_motion(l, p, &x, style, skip.as_ref(), batch), batch))
    }
}

impl Backend for CpuGenerator {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn map(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        crate::latent::check_input("z", z, batch * self.model.meta.latent_dim)?;
        Ok(self.mapping(z, batch))
    }

    fn generate(&mut self, req: &Request) -> Result<Synthesis, GenerateError> {
        let meta = &self.model.meta;
        let (d, n_latent) = (meta.latent_dim, meta.n_latent);
        validate_request(req, d, n_latent)?;
        let b = req.batch;
        let wplus = match &req.latents {
            Latents::WPlus(wp) => truncate_wplus(wp, req.truncation.as_ref(), d),
            Latents::Z { z, mix } => {
                let w = self.mapping(z, b);
                let w2 = mix.as_ref().map(|m| (self.mapping(&m.other, b), m.inject_index));
                compose_wplus(&w, w2.as_ref().map(|(o, i)| (o.as_slice(), *i)), req.truncation.as_ref(), b, n_latent, d)
            }
            Latents::W { w, mix } => compose_wplus(
                w,
                mix.as_ref().map(|m| (m.other.as_slice(), m.inject_index)),
                req.truncation.as_ref(),
                b,
                n_latent,
                d,
            ),
        };
        let n_levels = meta.levels.len();
        let mut levels: Vec<Vec<f32>> = vec![Vec::new(); n_levels];
        let row = n_latent * d;
        for start in (0..b).step_by(MAX_CHUNK) {
            let end = (start + MAX_CHUNK).min(b);
            let outs = self.synthesize(&wplus[start * row..end * row], end - start);
            for (acc, o) in levels.iter_mut().zip(outs) {
                acc.extend_from_slice(&o);
            }
        }
        let motion = levels.pop().expect("at least one level");
        if let Some(index) = motion.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite { what: "generated motion (a constant feature map makes the data demodulation divide by zero)".into(), index });
        }
        let sub_motions = if req.sub_motions {
            levels.push(motion.clone());
            levels
        } else {
            Vec::new()
        };
        Ok(Synthesis { motion, wplus, sub_motions })
    }
}
