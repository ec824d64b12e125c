//! The style of a modulated layer (`convs.N.conv.modulation`; GPU twin `shaders/styles.wgsl`, which computes all
//! layers' at once): `s (B, C) = w_row (B, d) · Mᵀ + bias`, row = the layer's W+ row.

use rayon::prelude::*;

use super::f16_weights::dot_f16;
use super::gemm::dot_f32;
use super::linear::{by_sample, linear, linear_f16};
use super::{CpuGenerator, F16_MAX_BATCH};

/// Output rows per task of [`CpuGenerator::styles_small_batch`].
const ROWS_PER_TASK: usize = 64;

impl CpuGenerator {
    /// Style of layer `index`: `s (B, C) = w_row (B, d) · modulationᵀ + bias`.
    pub(crate) fn style(&self, index: usize, wplus: &[f32], batch: usize) -> Vec<f32> {
        let layer = &self.model.layers[index];
        let d = self.model.meta.latent_dim;
        let n_latent = self.model.meta.n_latent;
        let row = layer.spec.latent_row;
        let w: Vec<f32> = (0..batch).flat_map(|b| wplus[(b * n_latent + row) * d..(b * n_latent + row + 1) * d].iter().copied()).collect();
        match &self.half {
            Some(h) if batch <= F16_MAX_BATCH => {
                linear_f16(&w, &h.modulation[index], &layer.modulation_bias, batch, d, layer.spec.in_channels, false, self.isa)
            }
            _ => linear(&w, &layer.modulation_weight, &layer.modulation_bias, batch, d, layer.spec.in_channels, false, self.isa),
        }
    }

    /// Every layer's style at once for B ≤ [`F16_MAX_BATCH`] (`[layer] → (B, C)`, the values of [`Self::style`]), as
    /// the GPU's styles kernel does: one parallel pass over all layers' output rows instead of one per layer, where
    /// the layers of 32–128 channels ran on one thread.
    pub(crate) fn styles_small_batch(&self, wplus: &[f32], batch: usize) -> Vec<Vec<f32>> {
        debug_assert!(batch <= F16_MAX_BATCH);
        let (layers, d, n_latent) = (&self.model.layers, self.model.meta.latent_dim, self.model.meta.n_latent);
        // Per layer `st[o][b]`, transposed to `(B, C)` at the end: each weight row serves every sample while in cache.
        let mut st: Vec<Vec<f32>> = layers.iter().map(|l| vec![0.0f32; l.spec.in_channels * batch]).collect();
        let mut tasks: Vec<(usize, usize, &mut [f32])> = Vec::new();
        for (index, s) in st.iter_mut().enumerate() {
            for (chunk, rows) in s.chunks_mut(ROWS_PER_TASK * batch).enumerate() {
                tasks.push((index, chunk * ROWS_PER_TASK, rows));
            }
        }
        tasks.into_par_iter().for_each(|(index, o0, rows)| {
            let layer = &layers[index];
            for (i, yo) in rows.chunks_exact_mut(batch).enumerate() {
                let o = o0 + i;
                for (b, v) in yo.iter_mut().enumerate() {
                    let w = &wplus[(b * n_latent + layer.spec.latent_row) * d..][..d];
                    let dot = match &self.half {
                        Some(h) => dot_f16(self.isa, w, &h.modulation[index][o * d..(o + 1) * d]),
                        None => dot_f32(self.isa, w, &layer.modulation_weight[o * d..(o + 1) * d]),
                    };
                    *v = dot + layer.modulation_bias[o];
                }
            }
        });
        st.into_iter().map(|s| by_sample(s, batch)).collect()
    }
}
