//! Modulated skeletal keep conv (`conv1`, `convs.N` with U = 3), pre-demodulation:
//! `y[b,o,j,t] = Σ_{e=(j,i)} Σ_u Σ_c W[e,c,u,o] · s[b,c] · x[b,c,i,t+u−1]` over the layer's sparse edges
//! (`shaders/generated/keep_conv_t*_o*.wgsl`; CPU twin `modi_core::cpu::keep_conv`). [`super::demod`] finishes it.

use crate::GpuGenerator;
use crate::kernels::Dispatch;

use super::LayerInput;

/// The keep conv of layer `li` from `input` into `pre` `(B, O, J, T)`.
pub(crate) fn dispatch(
    g: &GpuGenerator,
    li: usize,
    batch: usize,
    input: LayerInput<'_>,
    pre: &wgpu::TextureView,
    force_variant: Option<usize>,
) -> Dispatch {
    debug_assert_eq!(g.packed.layers[li].kind, modi_core::meta::LayerKind::Keep);
    super::variant::dispatch(g, li, batch, input, pre, force_variant)
}
