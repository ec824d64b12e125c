//! One file per op, named like its shader (`shaders/<op>*.wgsl`) and its CPU twin (`modi_core::cpu::<op>`): each
//! builds the [`Dispatch`]es of its kernel (parameter block, bind group, workgroup counts) for the forward plan
//! ([`crate::plan`]), the encoder plan and the op-level test API ([`api`]) alike, so an op is set up in exactly one
//! place. The table in ARCHITECTURE.md maps these files to the official code and the Python names.
//!
//! Op boundaries are the same in both backends: `styles`, `linear` (mapping layers and conv1 as `s · K`), `compose`,
//! `keep_conv` (pre-demod), `up_conv` (the per-tap products of the transposed conv), `demod` (for up layers first the
//! overlap-add of the taps and the [1,3,3,1]/4 blur, then data demod + bias + leaky ReLU), `to_motion` (+ skip),
//! `skel_conv` (the encoder's and discriminator's plain convs), `minibatch_stddev` (the discriminator's batch channel).
//!
//! [`Dispatch`]: crate::kernels::Dispatch

pub(crate) mod api;
pub(crate) mod compose;
pub(crate) mod demod;
pub(crate) mod keep_conv;
pub(crate) mod linear;
pub(crate) mod minibatch_stddev;
pub(crate) mod skel_conv;
pub(crate) mod styles;
pub(crate) mod to_motion;
pub(crate) mod up_conv;
mod variant;

/// Where a layer reads its input and its style: the activation texture `x` ([`crate::buffers::activation_texture`])
/// holds `(B, C, J_in, T_in)` motions `x_bstride` floats apart (0: one input shared by all motions), `s` holds
/// `(B, s_stride)` styles of which the layer's start at `s_offset`.
#[derive(Clone, Copy)]
pub(crate) struct LayerInput<'a> {
    pub(crate) x: &'a wgpu::TextureView,
    pub(crate) x_bstride: usize,
    pub(crate) s: &'a wgpu::Buffer,
    pub(crate) s_stride: usize,
    pub(crate) s_offset: usize,
}
