//! CPU discriminator D (MODEL_FORMAT.md §7): the encoder's trunk of plain skeletal convs down to level 0
//! ([`super::encoder::run_trunk`]), the minibatch-stddev channel ([`super::minibatch_stddev`]), the final keep conv
//! (op `skel_conv`) and the two final EqualLinear layers (op `linear`): normalised motion `(B, 4, J, T)` → logits
//! `(B)`.
//!
//! The trunk runs in chunks of at most `MAX_CHUNK` motions; the stddev channel needs the whole call's level-0
//! features, so the head (stddev, final conv, linears) runs once on all of them (they are small: C0·J0·T0 floats a
//! motion).

use super::encoder::{EncAct, PackedSkelConv, Trace, pack_skel_conv, record_into, run_trunk, skel_conv};
use super::minibatch_stddev::minibatch_stddev;
use super::{Isa, MAX_CHUNK, linear};
use crate::discriminator::{Discriminator, final_flat_size};
use crate::meta::{MOTION_CHANNELS, ModelMeta};
use crate::model::LinearWeights;

/// The discriminator repacked for the CPU.
#[derive(Clone, Debug)]
pub struct CpuDiscriminator {
    /// Trunk convs (the final conv is separate).
    trunk: Vec<PackedSkelConv>,
    final_conv: PackedSkelConv,
    final_linear: [LinearWeights; 2],
    /// C0·J0·T0.
    flat: usize,
    /// (C0, J0, T0).
    level0: [usize; 3],
    motion_shape: [usize; 3],
    /// Kernels of the final linears' matrix-vector products.
    isa: Isa,
}

impl CpuDiscriminator {
    /// With the best kernels this CPU has ([`Isa::detect`]).
    pub fn new(meta: &ModelMeta, d: &Discriminator) -> Self {
        Self::with_isa(meta, d, Isa::detect())
    }

    /// With the kernels of `isa` (which the CPU must support, as `CpuGenerator::with_isa` checks).
    pub fn with_isa(meta: &ModelMeta, d: &Discriminator, isa: Isa) -> Self {
        let (last, trunk) = d.convs.split_last().expect("a discriminator has a final conv");
        let l0 = &meta.levels[0];
        Self {
            isa,
            trunk: trunk.iter().map(pack_skel_conv).collect(),
            final_conv: pack_skel_conv(last),
            final_linear: d.final_linear.clone(),
            flat: final_flat_size(meta, &d.meta),
            level0: [d.meta.channels[0], l0.topology.entities, l0.frames],
            motion_shape: meta.motion_shape(),
        }
    }

    /// Logits `(B)` of normalised motions `(B, 4, J, T)` scored together with minibatch-stddev group `g` (shapes and
    /// `g` checked by the caller, `latent::validate_discriminate`). With `trace`, every intermediate is recorded in
    /// `(B, C, J, T)` layout under the golden files' names (`from_motion.output`, `down.{l}.keep.{k}.output`,
    /// `down.{l}.skip.output`, `down.{l}.conv.output`, `down.{l}.output`, `stddev.output`, `final_conv.output`,
    /// `flat`, `final_linear.0.output`).
    pub fn discriminate(&self, motion: &[f32], batch: usize, g: usize, mut trace: Option<&mut Trace>) -> Vec<f32> {
        let [c, j, t] = self.motion_shape;
        let per = c * j * t;
        let mut features = Vec::with_capacity(batch * self.flat);
        for start in (0..batch).step_by(MAX_CHUNK) {
            let end = (start + MAX_CHUNK).min(batch);
            let x = EncAct::from_bcjt(&motion[start * per..end * per], end - start, MOTION_CHANNELS, j, t);
            features.extend(run_trunk(&self.trunk, x, "discriminator.", &mut trace).to_bcjt());
        }
        let [c0, j0, t0] = self.level0;
        let with_stddev = minibatch_stddev(&features, batch, c0, j0, t0, g);
        record_into(&mut trace, "stddev.output", with_stddev.clone());
        let h = skel_conv(&self.final_conv, &EncAct::from_bcjt(&with_stddev, batch, c0 + 1, j0, t0), None).to_bcjt();
        record_into(&mut trace, "final_conv.output", h.clone());
        record_into(&mut trace, "flat", h.clone());
        let [l0, l1] = &self.final_linear;
        let f = linear(&h, &l0.weight, &l0.bias, batch, self.flat, c0, true, self.isa);
        record_into(&mut trace, "final_linear.0.output", f.clone());
        linear(&f, &l1.weight, &l1.bias, batch, c0, 1, false, self.isa)
    }
}
