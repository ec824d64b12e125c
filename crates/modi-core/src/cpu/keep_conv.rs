//! Modulated skeletal keep conv (`conv1`, `convs.N`, U = 3; GPU twin `shaders/generated/keep_conv_t*_o*.wgsl`),
//! pre-demodulation: `y[b,o,j,t] = Σ_{e=(j,i)} Σ_u Σ_c W[e,c,u,o] · s[b,c] · x[b,c,i,t+u−1]`, and conv1 on the learned
//! constant as `s · K`. [`super::demod`] finishes both.

use rayon::prelude::*;

use super::act::{Act, Finish, Pending, SERIAL_FLOATS, for_each_chunk, zero_row_pads};
use super::demod::{EntityStats, bias_lrelu, demod_bias_lrelu, demod_bias_lrelu_with, inverse_std};
use super::f16_weights::axpy_f16;
use super::f16_weights::to_f16;
use super::gemm::{axpy_f32, gemm};
use super::kernels::{NB, PackedEntity, PackedLayer, direct_conv, frame_indices, small_conv, small_tiles, use_direct};
use super::{CpuGenerator, F16_MAX_BATCH, Isa, SCRATCH, WeightPrecision};
use crate::meta::{LayerKind, TimePadding};
use crate::model::{LayerWeights, Model};

/// Largest batch whose first layer runs on the small-batch kernel ([`CpuGenerator::first_layer`]). Against the
/// previous paths (rows of K streamed once per sample up to B = 4, GEMM above), conv1's profiled time: B = 4
/// 0.56–0.68 → 0.28–0.29 ms, B = 16 1.38–1.46 → 0.77–0.96 ms, B = 32 2.06–2.32 → 1.37–1.94 ms (AMD EPYC Zen 3,
/// interleaved runs); larger batches keep the GEMM (not measured against it).
const CONV1_SMALL_MAX_BATCH: usize = 32;

impl CpuGenerator {
    /// [`Model::constant_response`] rearranged to `K[c][(j, o, t)]` (f32), the layout of [`Self::first_layer`].
    pub(crate) fn constant_response(model: &Model) -> Vec<f32> {
        let spec = &model.layers[0].spec;
        let l0 = &model.meta.levels[0];
        let (c_n, o_n, j_n, t_n) = (spec.in_channels, spec.out_channels, l0.topology.entities, l0.frames);
        debug_assert_eq!(spec.kind, LayerKind::Keep);
        let k = model.constant_response();
        let mut out = vec![0.0f32; k.len()];
        for c in 0..c_n {
            for o in 0..o_n {
                for j in 0..j_n {
                    let src = &k[((c * o_n + o) * j_n + j) * t_n..][..t_n];
                    let dst = &mut out[((c * j_n + j) * o_n + o) * t_n..][..t_n];
                    dst.iter_mut().zip(src).for_each(|(d, &v)| *d = v as f32);
                }
            }
        }
        out
    }

    /// [`Self::constant_response`] as small-batch tiles: the matrix `(J0·O0·T0) × C0` with `w[n][c] = K[c][n]`
    /// (`small_to` 0 when its rows do not tile).
    pub(crate) fn constant_tiles(model: &Model, const_response: &[f32], isa: Isa, precision: WeightPrecision) -> PackedEntity {
        let c_n = model.layers[0].spec.in_channels;
        let n = const_response.len() / c_n;
        let small_to = isa.small_tile(n);
        let (mut w_small, mut w_small_f16) = (Vec::new(), Vec::new());
        if small_to > 0 {
            let mut w = vec![0.0f32; n * c_n];
            for c in 0..c_n {
                for (nn, &v) in const_response[c * n..(c + 1) * n].iter().enumerate() {
                    w[nn * c_n + c] = v;
                }
            }
            let tiles = small_tiles(&w, n, c_n, small_to);
            match precision {
                WeightPrecision::F16 => w_small_f16 = to_f16(&tiles),
                WeightPrecision::F32 => w_small = tiles,
            }
        }
        PackedEntity { inputs: Vec::new(), w: Vec::new(), w_tiles: Vec::new(), tiling: None, w_small, w_small_f16, small_to }
    }

    /// `pre (B, n) = s (B, C0) · K` for B ≥ 2 on the small-batch kernel: K streamed once for the whole batch (the
    /// samples are the kernel's frames), in tasks of whole tiles of rows.
    fn first_layer_small(&self, s: &[f32], batch: usize, pre: &mut [f32]) {
        let tiles = &self.const_tiles;
        let (c_n, to) = (self.model.layers[0].spec.in_channels, tiles.small_to);
        let n = pre.len() / batch;
        // x[c·B + b] = s[b][c]: sample b is "frame" b + 1 of row c.
        let mut x = vec![0.0f32; c_n * batch];
        for b in 0..batch {
            for c in 0..c_n {
                x[c * batch + b] = s[b * c_n + c];
            }
        }
        let offs: Vec<usize> = (0..c_n).map(|c| c * batch).collect();
        let frames: Vec<usize> = (1..=batch).chain((batch % 2 == 1).then_some(batch)).collect();
        let r = batch + 2;
        let mut y = vec![0.0f32; n * r];
        let rows_per_task = (n / (4 * rayon::current_num_threads())).max(to) / to * to;
        y.par_chunks_mut(rows_per_task * r).enumerate().for_each(|(i, yc)| {
            let rows = yc.len() / r;
            let w = tiles.small_weights().rows(i * rows_per_task..i * rows_per_task + rows, c_n);
            small_conv(self.isa, to, w, &offs, &x, rows, yc, r, &frames);
        });
        for b in 0..batch {
            for (nn, p) in pre[b * n..(b + 1) * n].iter_mut().enumerate() {
                *p = y[nn * r + b + 1];
            }
        }
    }

    /// The first layer on the constant input: `s (B, C0) · K` (one sample: K's rows streamed with axpy; 2 to
    /// [`CONV1_SMALL_MAX_BATCH`]: the small-batch kernel; more: GEMM), then demod + bias + lrelu.
    pub(crate) fn first_layer(&self, s: &[f32], batch: usize) -> Act {
        let layer = &self.model.layers[0];
        let l0 = &self.model.meta.levels[0];
        let (c_n, o_n, j_n, t_n) = (layer.spec.in_channels, layer.spec.out_channels, l0.topology.entities, l0.frames);
        let n = j_n * o_n * t_n;
        let mut pre = vec![0.0f32; batch * n];
        // Batches of 2..=32: the small-batch kernel, K read once for all samples (with f16 weights only up to
        // F16_MAX_BATCH, where its tiles are f16); one sample: K streamed as rows; larger batches: GEMM.
        let small = (2..=CONV1_SMALL_MAX_BATCH).contains(&batch) && self.const_tiles.small_to > 0 && (batch <= F16_MAX_BATCH || self.half.is_none());
        if small {
            self.first_layer_small(s, batch, &mut pre);
        } else if batch <= F16_MAX_BATCH {
            // Vector-matrix: streaming K once per sample beats packing it for a GEMM.
            // Each thread streams its own column range of every row of K (one thread alone does not reach the
            // machine's read bandwidth).
            let part = n.div_ceil(rayon::current_num_threads()).next_multiple_of(64);
            for b in 0..batch {
                pre[b * n..(b + 1) * n].par_chunks_mut(part).enumerate().for_each(|(i, row)| {
                    let cols = i * part..i * part + row.len();
                    for c in 0..c_n {
                        let sv = s[b * c_n + c];
                        let k_row = c * n + cols.start..c * n + cols.end;
                        match &self.half {
                            Some(h) => axpy_f16(self.isa, row, sv, &h.const_response[k_row]),
                            None => axpy_f32(self.isa, row, sv, &self.const_response[k_row]),
                        }
                    }
                });
            }
        } else {
            gemm(batch, c_n, n, s, &self.const_response, n, &mut pre, 0.0);
        }
        let mut y = Act::zeros(o_n, j_n, t_n, batch);
        let r = y.row();
        for b in 0..batch {
            for jo in 0..j_n * o_n {
                let at = jo * r + y.at(b, 0);
                y.data[at..at + t_n].copy_from_slice(&pre[b * n + jo * t_n..b * n + (jo + 1) * t_n]);
            }
        }
        demod_bias_lrelu(&mut y, &layer.bias);
        y
    }

    /// Scales the input channels by the style in place: `x[j][c][b, ·] *= s[b, c]`; the pad before and after each
    /// motion stays zero, or holds a copy of the edge frame for [`TimePadding::Replicate`] (what a keep conv's outer
    /// taps then read). In place: the forward hands over activations it no longer needs (a copy of a B = 32 level-4
    /// activation, 6 MB of fresh pages, cost as much as its scaling).
    pub(crate) fn modulate(mut xs: Act, s: &[f32], padding: TimePadding) -> Act {
        let (c_n, t, batch, r) = (xs.channels, xs.frames, xs.batch, xs.row());
        let serial = xs.data.len() < SERIAL_FLOATS;
        // A deferred demodulation of the producing conv is applied in the same pass (the same operations in the
        // same order as the two passes).
        let pending = xs.pending.take();
        for_each_chunk(&mut xs.data, r, serial, |(jc, row)| {
            let c = jc % c_n;
            for b in 0..batch {
                let sv = s[b * c_n + c];
                let at = 2 + b * (t + 2);
                match &pending {
                    Some(p) => {
                        let (inv, bias) = (p.inv_std[c * batch + b], p.bias[c]);
                        row[at..at + t].iter_mut().for_each(|v| *v = bias_lrelu(*v * inv, bias) * sv);
                    }
                    None => row[at..at + t].iter_mut().for_each(|v| *v *= sv),
                }
                if padding == TimePadding::Replicate {
                    row[at - 1] = row[at];
                    row[at + t] = row[at + t - 1];
                }
            }
        });
        xs
    }

    /// Keep conv (U = 3, or U = 1 for to-motion), the model's time padding: pre-demod output, then demod + bias +
    /// lrelu as `finish` says (an input with a pending demodulation gets it in the modulation pass). Large column counts run the direct tiled kernel, small ones im2col + GEMM.
    pub(crate) fn keep_conv(&self, layer: &LayerWeights, packed: &PackedLayer, x: Act, s: &[f32], finish: Finish) -> Act {
        let spec = &layer.spec;
        let (c_n, o_n, u_n) = (spec.in_channels, spec.out_channels, spec.kernel);
        let xs = Self::modulate(x, s, self.model.meta.time_padding());
        let x = &xs; // shapes
        let r = x.row();
        let n_cols = Act::padded_columns(x.batch, x.frames);
        let half = u_n / 2;
        let mut y = Act::zeros(o_n, x.entities, x.frames, x.batch);
        let frames = frame_indices(x.batch, x.frames);
        let stats: Vec<EntityStats> = y
            .data
            .par_chunks_mut(o_n * r)
            .enumerate()
            .map(|(j, yj)| {
                let pe = &packed.per_entity[j];
                // Row offsets: input entity i, channel c, tap u reads padded position p + u − half at 1 + p + u − half.
                let mut offs = Vec::with_capacity(pe.inputs.len() * u_n * c_n);
                for &i in &pe.inputs {
                    for u in 0..u_n {
                        for c in 0..c_n {
                            offs.push((i * c_n + c) * r + 1 + u - half);
                        }
                    }
                }
                if use_direct(pe, n_cols) {
                    direct_conv(self.isa, pe, &offs, &xs.data, o_n, yj, r, n_cols);
                } else if pe.small_to > 0 {
                    small_conv(self.isa, pe.small_to, pe.small_weights(), &offs, &xs.data, o_n, yj, r, &frames);
                } else {
                    let n_cols = n_cols.div_ceil(NB) * NB;
                    let k = offs.len();
                    SCRATCH.with(|cell| {
                        let mut col = cell.borrow_mut();
                        if col.len() < k * n_cols {
                            col.resize(k * n_cols, 0.0);
                        }
                        for (kk, &off) in offs.iter().enumerate() {
                            col[kk * n_cols..(kk + 1) * n_cols].copy_from_slice(&xs.data[off..off + n_cols]);
                        }
                        // Output rows start at index 1 of each y row: write through a strided view.
                        let mut tmp = vec![0.0f32; o_n * n_cols];
                        gemm(o_n, k, n_cols, &pe.w, &col[..k * n_cols], n_cols, &mut tmp, 0.0);
                        for o in 0..o_n {
                            yj[o * r + 1..o * r + 1 + n_cols].copy_from_slice(&tmp[o * n_cols..(o + 1) * n_cols]);
                        }
                    });
                }
                let t = x.frames;
                yj.chunks_mut(r).for_each(|row| zero_row_pads(row, x.batch, t));
                // The demodulation's statistics while the entity's rows are in cache.
                EntityStats::unless_no(finish, yj, o_n, x.batch, t)
            })
            .collect();
        finish_conv(&mut y, &layer.bias, &stats, finish);
        y
    }
}

/// The end of a conv with the entities' statistics `stats` (empty for [`Finish::No`]): demod + bias + lrelu now, or
/// left pending for the next conv's modulation.
pub(crate) fn finish_conv(y: &mut Act, bias: &[f32], stats: &[EntityStats], finish: Finish) {
    match finish {
        Finish::No => {}
        Finish::Now => demod_bias_lrelu_with(y, bias, stats),
        Finish::Deferred => y.pending = Some(Pending { inv_std: inverse_std(y, stats), bias: bias.to_vec() }),
    }
}
