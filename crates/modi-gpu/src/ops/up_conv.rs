//! Convolutional scaler, first half (`convs.{0,3,6,9}`): the per-tap products of the transposed stride-2 conv,
//! `P[b,u,o,f,t] = Σ_{e=(f,c)} Σ_c' W[e,c',u,o] · s[b,c'] · x[b,c',c,t]` on the coarse frame grid
//! (`shaders/generated/up_conv_t*_o*.wgsl`; CPU twin `modi_core::cpu::up_conv`). [`super::demod`] overlap-adds the
//! taps, blurs and finishes.

use crate::GpuGenerator;
use crate::kernels::Dispatch;

use super::LayerInput;

/// The tap products of up layer `li` from `input` into `pre` `(B, 3, O, J_fine, T_coarse)`.
pub(crate) fn dispatch(
    g: &GpuGenerator,
    li: usize,
    batch: usize,
    input: LayerInput<'_>,
    pre: &wgpu::TextureView,
    force_variant: Option<usize>,
) -> Dispatch {
    debug_assert_eq!(g.packed.layers[li].kind, modi_core::meta::LayerKind::Up);
    super::variant::dispatch(g, li, batch, input, pre, force_variant)
}
