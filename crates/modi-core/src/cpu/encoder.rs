//! CPU encoder: the plain skeletal convolutions of MoDi's encoder (op `skel_conv`: from-motion U = 1, keep U = 3,
//! blur + stride-2 down conv, 1×1 down skip, fused bias + leaky ReLU, residual `(main + skip)/√2`), the flatten and
//! the EqualLinear predictor (op `linear`), docs/MODEL_FORMAT.md §6.
//!
//! Activations are entity-major `[j][c][b][t]`, so every entity is a `(C, B·T)` matrix and a conv is, per output
//! entity, one GEMM `(O, E_j·U·C) × im2col (E_j·U·C, B·T_out)` over its edges; entities run in parallel (rayon).
//! The blur of a down conv / skip is applied once per input entity before the stride-2 gather.

use rayon::prelude::*;

use super::{Isa, MAX_CHUNK, SQRT2, gemm, linear};
use crate::encoder::{Encoder, FrameMask, SkelConvKind, SkelConvSpec, SkelConvWeights, flat_size};
use crate::meta::{MOTION_CHANNELS, ModelMeta};

/// An activation `[j][c][b][t]` (entities, channels, batch, frames), f32.
#[derive(Clone, Debug)]
pub struct EncAct {
    pub entities: usize,
    pub channels: usize,
    pub batch: usize,
    pub frames: usize,
    pub data: Vec<f32>,
}

impl EncAct {
    /// From the public layout `(B, C, J, T)`.
    pub fn from_bcjt(x: &[f32], batch: usize, channels: usize, entities: usize, frames: usize) -> Self {
        let mut data = vec![0.0f32; x.len()];
        for b in 0..batch {
            for c in 0..channels {
                for j in 0..entities {
                    let src = ((b * channels + c) * entities + j) * frames;
                    let dst = ((j * channels + c) * batch + b) * frames;
                    data[dst..dst + frames].copy_from_slice(&x[src..src + frames]);
                }
            }
        }
        Self { entities, channels, batch, frames, data }
    }

    /// To the public layout `(B, C, J, T)` (for a (B, C, J, T) row-major flatten too).
    pub fn to_bcjt(&self) -> Vec<f32> {
        let (jn, cn, bn, t) = (self.entities, self.channels, self.batch, self.frames);
        let mut out = vec![0.0f32; self.data.len()];
        for j in 0..jn {
            for c in 0..cn {
                for b in 0..bn {
                    let src = ((j * cn + c) * bn + b) * t;
                    let dst = ((b * cn + c) * jn + j) * t;
                    out[dst..dst + t].copy_from_slice(&self.data[src..src + t]);
                }
            }
        }
        out
    }
}

/// Named intermediates of one encode, each in `(B, C, J, T)` layout (or `(B, n)` for flat vectors).
pub type Trace = Vec<(String, Vec<f32>)>;

/// Appends `v` to the trace entry `name` (chunks of one call concatenate along B).
pub(crate) fn record_into(trace: &mut Option<&mut Trace>, name: &str, v: Vec<f32>) {
    if let Some(tr) = trace.as_deref_mut() {
        match tr.iter_mut().find(|(n, _)| n == name) {
            Some((_, acc)) => acc.extend(v),
            None => tr.push((name.to_string(), v)),
        }
    }
}

/// One conv repacked: per output entity, its input entities and the `(O, E_j·U·C)` weight (column `(e·U + u)·C + c`).
#[derive(Clone, Debug)]
pub struct PackedSkelConv {
    spec: SkelConvSpec,
    per_entity: Vec<(Vec<usize>, Vec<f32>)>,
    bias: Vec<f32>,
}

/// Repacks one conv's `(E, U, O, C)` weight for the per-entity GEMMs.
pub fn pack_skel_conv(w: &SkelConvWeights) -> PackedSkelConv {
    let s = &w.spec;
    let (u_n, o_n, c_n) = (s.kernel, s.out_channels, s.in_channels);
    let per_entity = (0..s.out_entities)
        .map(|j| {
            let edges: Vec<(usize, usize)> = w.edges.iter().enumerate().filter(|(_, (o, _))| *o == j).map(|(e, &(_, i))| (e, i)).collect();
            let k = edges.len() * u_n * c_n;
            let mut packed = vec![0.0f32; o_n * k];
            for (el, &(e, _)) in edges.iter().enumerate() {
                for u in 0..u_n {
                    for o in 0..o_n {
                        let src = ((e * u_n + u) * o_n + o) * c_n;
                        let dst = o * k + (el * u_n + u) * c_n;
                        packed[dst..dst + c_n].copy_from_slice(&w.weight[src..src + c_n]);
                    }
                }
            }
            (edges.iter().map(|&(_, i)| i).collect(), packed)
        })
        .collect();
    PackedSkelConv { spec: s.clone(), per_entity, bias: w.bias.clone() }
}

/// The blur of a down conv (`pad` 2, length T + 1) or skip (`pad` 1, length T − 1) along the frames of every row
/// of `x` (rows of `t` frames): `b[n] = Σ_k K[k] z[n + k − pad]`, K = [1, 3, 3, 1] / 8, z = 0 outside.
fn blur_rows(x: &[f32], t: usize, pad: usize) -> (Vec<f32>, usize) {
    const K: [f32; 4] = [0.125, 0.375, 0.375, 0.125];
    let len = t + 2 * pad - 3;
    let rows = x.len() / t;
    let mut out = vec![0.0f32; rows * len];
    for (src, dst) in x.chunks_exact(t).zip(out.chunks_exact_mut(len)) {
        for (n, v) in dst.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for (k, &kk) in K.iter().enumerate() {
                let i = n + k;
                if i >= pad && i - pad < t {
                    acc += kk * src[i - pad];
                }
            }
            *v = acc;
        }
    }
    (out, len)
}

/// One skeletal conv of the encoder: `x` at the spec's input level → its output (bias + leaky ReLU · √2 unless
/// `Skip`). `residual` (the block's skip, output-shaped) turns a `Down` output into `(y + residual) / √2`.
pub fn skel_conv(p: &PackedSkelConv, x: &EncAct, residual: Option<&EncAct>) -> EncAct {
    let s = &p.spec;
    let (c_n, o_n, u_n, bn) = (s.in_channels, s.out_channels, s.kernel, x.batch);
    let t_out = s.out_frames();
    // Source rows (per input entity, channel, sample) the taps read, and their length and tap function.
    let (src, src_len, stride, offset): (std::borrow::Cow<'_, [f32]>, usize, usize, isize) = match s.kind {
        SkelConvKind::FromMotion | SkelConvKind::Keep => (x.data.as_slice().into(), x.frames, 1, -((u_n / 2) as isize)),
        SkelConvKind::Down => {
            let (b, len) = blur_rows(&x.data, x.frames, 2);
            (b.into(), len, 2, 0)
        }
        SkelConvKind::Skip => {
            let (b, len) = blur_rows(&x.data, x.frames, 1);
            (b.into(), len, 2, 0)
        }
    };
    let per_in = c_n * bn * src_len;
    let n_cols = bn * t_out;
    let mut out = EncAct { entities: s.out_entities, channels: o_n, batch: bn, frames: t_out, data: vec![0.0; s.out_entities * o_n * n_cols] };
    out.data.par_chunks_mut(o_n * n_cols).enumerate().for_each(|(j, y)| {
        let (inputs, w) = &p.per_entity[j];
        if inputs.is_empty() {
            return;
        }
        let k = inputs.len() * u_n * c_n;
        let mut col = vec![0.0f32; k * n_cols];
        for (el, &i) in inputs.iter().enumerate() {
            let xi = &src[i * per_in..(i + 1) * per_in];
            for u in 0..u_n {
                for c in 0..c_n {
                    let row = &mut col[((el * u_n + u) * c_n + c) * n_cols..][..n_cols];
                    for b in 0..bn {
                        let xr = &xi[(c * bn + b) * src_len..][..src_len];
                        for t in 0..t_out {
                            let at = (t * stride + u) as isize + offset;
                            row[b * t_out + t] = if at >= 0 && (at as usize) < src_len { xr[at as usize] } else { 0.0 };
                        }
                    }
                }
            }
        }
        gemm(o_n, k, n_cols, w, &col, n_cols, y, 0.0);
    });
    if s.has_bias() {
        let res = residual.map(|r| r.data.as_slice());
        out.data.par_chunks_mut(n_cols).enumerate().for_each(|(row, y)| {
            let b = p.bias[row % o_n];
            for (n, v) in y.iter_mut().enumerate() {
                let t = *v + b;
                let a = if t < 0.0 { 0.2 * t * SQRT2 } else { t * SQRT2 };
                *v = match res {
                    Some(r) => (a + r[row * n_cols + n]) / SQRT2,
                    None => a,
                };
            }
        });
    }
    out
}

/// Runs a trunk of plain skeletal convs (the encoder's, or the discriminator's without its final conv) on `h`, in
/// the order of [`crate::encoder::trunk_specs`]: each skip is held until its block's down conv adds it. With
/// `trace`, records every output under its tensor name less `prefix` (`from_motion.output`,
/// `down.{l}.keep.{k}.output`, `down.{l}.skip.output`, `down.{l}.conv.output`, `down.{l}.output`).
pub(crate) fn run_trunk(convs: &[PackedSkelConv], mut h: EncAct, prefix: &str, trace: &mut Option<&mut Trace>) -> EncAct {
    let tracing = trace.is_some();
    let mut record = |name: &str, a: &EncAct| record_into(trace, name, a.to_bcjt());
    let mut skip: Option<EncAct> = None;
    for p in convs {
        let short = p.spec.name.trim_start_matches(prefix);
        match p.spec.kind {
            SkelConvKind::FromMotion | SkelConvKind::Keep => {
                h = skel_conv(p, &h, None);
                record(&format!("{short}.output"), &h);
            }
            SkelConvKind::Skip => {
                let s = skel_conv(p, &h, None);
                record(&format!("{short}.output"), &s);
                skip = Some(s);
            }
            SkelConvKind::Down => {
                let s = skip.take().expect("skip precedes its down conv");
                if tracing {
                    record(&format!("{short}.output"), &skel_conv(p, &h, None));
                }
                h = skel_conv(p, &h, Some(&s));
                record(&format!("{}.output", short.trim_end_matches(".conv")), &h);
            }
        }
    }
    h
}

/// The encoder repacked for the CPU.
#[derive(Clone, Debug)]
pub struct CpuEncoder {
    convs: Vec<PackedSkelConv>,
    predictor: [crate::model::LinearWeights; 2],
    flat: usize,
    hidden: usize,
    out: usize,
    motion_shape: [usize; 3],
    /// Kernels of the predictor's matrix-vector products.
    isa: Isa,
}

impl CpuEncoder {
    /// With the best kernels this CPU has ([`Isa::detect`]).
    pub fn new(meta: &ModelMeta, enc: &Encoder) -> Self {
        Self::with_isa(meta, enc, Isa::detect())
    }

    /// With the kernels of `isa` (which the CPU must support, as `CpuGenerator::with_isa` checks).
    pub fn with_isa(meta: &ModelMeta, enc: &Encoder, isa: Isa) -> Self {
        Self {
            isa,
            convs: enc.convs.iter().map(pack_skel_conv).collect(),
            predictor: enc.predictor.clone(),
            flat: flat_size(meta, &enc.meta),
            hidden: enc.meta.hidden,
            out: enc.meta.n_latent * meta.latent_dim,
            motion_shape: meta.motion_shape(),
        }
    }

    /// W+ `(B, n_latent·latent_dim)` of a normalised motion `(B, 4, J, T)` (shapes checked by the caller), in chunks
    /// of at most `MAX_CHUNK` motions. With `trace`, every intermediate is recorded in `(B, C, J, T)` layout under the
    /// golden files' names (`from_motion.output`, `down.{l}.keep.{k}.output`, `down.{l}.skip.output`,
    /// `down.{l}.conv.output`, `down.{l}.output`, `flat`, `predictor.0.output`).
    pub fn encode(&self, motion: &[f32], batch: usize, mask: FrameMask, mut trace: Option<&mut Trace>) -> Vec<f32> {
        let [c, j, t] = self.motion_shape;
        let per = c * j * t;
        let mut wplus = Vec::with_capacity(batch * self.out);
        for start in (0..batch).step_by(MAX_CHUNK) {
            let end = (start + MAX_CHUNK).min(batch);
            let mut x = motion[start * per..end * per].to_vec();
            mask.apply(&mut x, t);
            let tr = trace.as_deref_mut();
            wplus.extend(self.encode_chunk(&x, end - start, tr));
        }
        wplus
    }

    fn encode_chunk(&self, x: &[f32], batch: usize, mut trace: Option<&mut Trace>) -> Vec<f32> {
        let [_, j, t] = self.motion_shape;
        let tracing = trace.is_some();
        let h = run_trunk(&self.convs, EncAct::from_bcjt(x, batch, MOTION_CHANNELS, j, t), "encoder.", &mut trace);
        let flat = h.to_bcjt();
        debug_assert_eq!(flat.len(), batch * self.flat);
        if tracing {
            record_into(&mut trace, "flat", flat.clone());
        }
        let [p0, p1] = &self.predictor;
        let hid = linear(&flat, &p0.weight, &p0.bias, batch, self.flat, self.hidden, true, self.isa);
        if tracing {
            record_into(&mut trace, "predictor.0.output", hid.clone());
        }
        linear(&hid, &p1.weight, &p1.bias, batch, self.hidden, self.out, false, self.isa)
    }
}
