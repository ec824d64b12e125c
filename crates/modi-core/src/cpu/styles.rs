//! The style of a modulated layer (`convs.N.conv.modulation`; GPU twin `shaders/styles.wgsl`, which computes all
//! layers' at once): `s (B, C) = w_row (B, d) · Mᵀ + bias`, row = the layer's W+ row.

use super::linear::{linear, linear_f16};
use super::{CpuGenerator, F16_MAX_BATCH};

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
}
