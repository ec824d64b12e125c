//! The style of a modulated layer (`convs.N.conv.modulation`; GPU twin `shaders/styles.wgsl`, which computes all
//! layers' at once): `s (B, C) = w_row (B, d) · Mᵀ + bias`, row = the layer's W+ row.

use super::CpuGenerator;
use super::linear::linear;
use crate::model::LayerWeights;

impl CpuGenerator {
    /// Style of a layer: `s (B, C) = w_row (B, d) · modulationᵀ + bias`.
    pub(crate) fn style(&self, layer: &LayerWeights, wplus: &[f32], batch: usize) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let n_latent = self.model.meta.n_latent;
        let row = layer.spec.latent_row;
        let w: Vec<f32> = (0..batch).flat_map(|b| wplus[(b * n_latent + row) * d..(b * n_latent + row + 1) * d].iter().copied()).collect();
        linear(&w, &layer.modulation_weight, &layer.modulation_bias, batch, d, layer.spec.in_channels, false)
    }
}
