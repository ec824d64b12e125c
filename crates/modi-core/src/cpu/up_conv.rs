//! Convolutional scaler (`convs.{0,3,6,9}`; GPU twin `shaders/generated/up_conv_t*_o*.wgsl` + `shaders/demod.wgsl`):
//! the per-tap products of the transposed stride-2 conv on the coarse grid,
//! `P[b,u,o,f,t] = Σ_{e=(f,c)} Σ_c' W[e,c',u,o] · s[b,c'] · x[b,c',c,t]`. [`super::demod`] overlap-adds them
//! (`z[2t+u] += P[u][t]`, with replicate padding also from the edge frames' taps at t = −1 and T), blurs ([1,3,3,1]/4) and finishes; the forward runs taps and blur entity by entity.

use rayon::prelude::*;

use super::act::{Act, Finish};
use super::demod::{EntityStats, overlap_add_blur};
use super::gemm::gemm;
use super::keep_conv::finish_conv;
use super::kernels::{PackedEntity, PackedLayer, direct_conv, frame_indices, small_conv, use_direct};
use super::{CpuGenerator, SCRATCH};
use crate::meta::TimePadding;
use crate::model::LayerWeights;

impl CpuGenerator {
    /// The tap products of one fine entity `f` into `p` (`U·O` rows of the coarse padded row length, row `u·O + o`),
    /// from the modulated coarse input `xs`; `col` is im2col scratch of `E_f·C` coarse rows (unused for one input).
    #[allow(clippy::too_many_arguments)]
    fn entity_taps(&self, pe: &PackedEntity, spec: (usize, usize, usize), xs: &Act, frames: &[usize], p: &mut [f32], col: &mut [f32]) {
        let (c_n, o_n, u_n) = spec;
        let (rc, batch, tc) = (xs.row(), xs.batch, xs.frames);
        let k = pe.inputs.len() * c_n;
        if !use_direct(pe, Act::padded_columns(batch, tc)) && pe.small_to > 0 {
            let offs: Vec<usize> = pe.inputs.iter().flat_map(|&i| (0..c_n).map(move |c| (i * c_n + c) * rc + 1)).collect();
            small_conv(self.isa, pe.small_to, pe.small_weights(), &offs, &xs.data, u_n * o_n, p, rc, frames);
        } else if !pe.w_tiles.is_empty() {
            let offs: Vec<usize> = pe.inputs.iter().flat_map(|&i| (0..c_n).map(move |c| (i * c_n + c) * rc + 1)).collect();
            direct_conv(self.isa, pe, &offs, &xs.data, u_n * o_n, p, rc, Act::padded_columns(batch, tc));
        } else if pe.inputs.len() == 1 {
            let i = pe.inputs[0];
            gemm(u_n * o_n, k, rc, &pe.w, &xs.data[i * c_n * rc..(i + 1) * c_n * rc], rc, p, 0.0);
        } else {
            for (el, &i) in pe.inputs.iter().enumerate() {
                col[el * c_n * rc..(el + 1) * c_n * rc].copy_from_slice(&xs.data[i * c_n * rc..(i + 1) * c_n * rc]);
            }
            gemm(u_n * o_n, k, rc, &pe.w, col, rc, p, 0.0);
        }
    }

    /// Up conv into the finer level: per fine entity the tap products ([`Self::entity_taps`]) and, while they are in
    /// cache, the overlap-add + blur of the epilogue ([`overlap_add_blur`]); then demod + bias + lrelu as `finish` says.
    pub(crate) fn up_conv(&self, layer: &LayerWeights, packed: &PackedLayer, x: Act, s: &[f32], finish: Finish) -> Act {
        let spec = &layer.spec;
        let fine = &self.model.meta.levels[spec.level];
        let (c_n, o_n, u_n, tc, batch) = (spec.in_channels, spec.out_channels, spec.kernel, x.frames, x.batch);
        let (jf, tf) = (fine.topology.entities, fine.frames);
        debug_assert_eq!(tf, 2 * tc);
        let padding = self.model.meta.time_padding();
        let xs = Self::modulate(x, s, TimePadding::Zeros); // the taps are pointwise in time: pads unused
        let rc = xs.row();
        let mut y = Act::zeros(o_n, jf, tf, batch);
        let rf = y.row();
        let frames = frame_indices(batch, tc);
        let stats: Vec<EntityStats> = y
            .data
            .par_chunks_mut(o_n * rf)
            .enumerate()
            .map(|(f, yf)| {
                let pe = &packed.per_entity[f];
                // A fine entity without coarse inputs keeps its zero rows.
                if !pe.inputs.is_empty() {
                    SCRATCH.with(|cell| {
                        let mut buf = cell.borrow_mut();
                        let p_len = u_n * o_n * rc;
                        let col_len = if pe.inputs.len() == 1 { 0 } else { pe.inputs.len() * c_n * rc };
                        if buf.len() < p_len + col_len {
                            buf.resize(p_len + col_len, 0.0);
                        }
                        let (p, rest) = buf.split_at_mut(p_len);
                        self.entity_taps(pe, (c_n, o_n, u_n), &xs, &frames, p, &mut rest[..col_len]);
                        overlap_add_blur(p, (o_n, u_n), padding, batch, tc, yf);
                    });
                }
                // The demodulation's statistics while the entity's rows are in cache.
                EntityStats::unless_no(finish, yf, o_n, batch, tf)
            })
            .collect();
        finish_conv(&mut y, &layer.bias, &stats, finish);
        y
    }

    /// The tap products alone (the `up_conv` op without the epilogue), public layout `(B, U, O, J_fine, T_coarse)`.
    pub(crate) fn up_taps(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32]) -> Vec<f32> {
        let spec = &layer.spec;
        let jf = self.model.meta.levels[spec.level].topology.entities;
        let (c_n, o_n, u_n, tc, batch) = (spec.in_channels, spec.out_channels, spec.kernel, x.frames, x.batch);
        let xs = Self::modulate(x.clone(), s, TimePadding::Zeros);
        let rc = xs.row();
        let frames = frame_indices(batch, tc);
        let mut out = vec![0.0f32; batch * u_n * o_n * jf * tc];
        for f in 0..jf {
            let pe = &packed.per_entity[f];
            if pe.inputs.is_empty() {
                continue;
            }
            let mut p = vec![0.0f32; u_n * o_n * rc];
            let mut col = vec![0.0f32; if pe.inputs.len() == 1 { 0 } else { pe.inputs.len() * c_n * rc }];
            self.entity_taps(pe, (c_n, o_n, u_n), &xs, &frames, &mut p, &mut col);
            for b in 0..batch {
                for uo in 0..u_n * o_n {
                    let src = uo * rc + 2 + b * (tc + 2);
                    let dst = ((b * u_n * o_n + uo) * jf + f) * tc;
                    out[dst..dst + tc].copy_from_slice(&p[src..src + tc]);
                }
            }
        }
        out
    }
}
