//! The MoDi discriminator D (normalised motion → one realism logit per motion) as stored in a model file: its
//! metadata, its conv sequence, its weights and the minibatch-stddev grouping (docs/MODEL_FORMAT.md §7, spec §4.1).
//!
//! D is the official `Discriminator` with `n_inplace_conv = 2`: the encoder's trunk ([`crate::encoder::trunk_specs`])
//! run down to level 0, a minibatch-stddev channel, a final keep conv `C0 + 1 → C0` and two EqualLinear layers
//! `C0·J0·T0 → C0 → 1`. The backends (`cpu::discriminator`, `modi-gpu`) compute it; this module only describes it.

use serde::{Deserialize, Serialize};

use crate::encoder::{SkelConvKind, SkelConvSpec, SkelConvWeights, skel_conv_tensors, trunk_specs};
use crate::meta::ModelMeta;
use crate::model::LinearWeights;

/// Added inside the square root of the minibatch variance (official `1e-8`).
pub const STDDEV_EPS: f32 = 1e-8;

/// The `"discriminator"` object of the metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiscriminatorMeta {
    /// Feature channels per level, coarse → fine (official D: the generator's).
    pub channels: Vec<usize>,
    /// Keep convs (U = 3) per residual block before its downsampling conv (official D: 2).
    pub keep_convs: usize,
    /// Minibatch-stddev group size G (official 4); a call's group is `min(B, stddev_group)`.
    pub stddev_group: usize,
    /// Informational: iterations, notes.
    #[serde(default)]
    pub training: serde_json::Map<String, serde_json::Value>,
}

/// Upper bounds of the discriminator's metadata numbers, checked before anything is sized from them.
pub mod discriminator_limits {
    pub const MAX_KEEP_CONVS: usize = 16;
    pub const MAX_STDDEV_GROUP: usize = 4096;
    /// Largest `final_linear.0` weight (floats): the official 256 × 4096 is 1 M.
    pub const MAX_LINEAR_FLOATS: usize = 1 << 26;
}

/// The minibatch-stddev group of a call with `batch` motions: `G = min(B, stddev_group)`, and B must be a multiple
/// of G (the official `view` fails otherwise). Returns G, or a message naming the batch.
pub fn stddev_group(batch: usize, group: usize) -> Result<usize, String> {
    let g = batch.min(group);
    if batch == 0 || g == 0 {
        return Err(format!("the discriminator needs at least one motion (batch {batch}, group {group})"));
    }
    if !batch.is_multiple_of(g) {
        return Err(format!(
            "the discriminator scores motions in minibatch-stddev groups of {g}: batch {batch} is not a multiple of {g} \
             (use a batch of at most {group} or a multiple of {group})"
        ));
    }
    Ok(g)
}

/// The discriminator's conv sequence in execution order: the trunk down to level 0 (names `discriminator.*`),
/// then `discriminator.final_conv` (a keep conv at level 0 from `C0 + 1` channels, the last being the stddev one).
pub fn discriminator_conv_specs(meta: &ModelMeta, d: &DiscriminatorMeta) -> Vec<SkelConvSpec> {
    let mut specs = trunk_specs(meta, "discriminator", &d.channels, 0, d.keep_convs);
    if specs.is_empty() {
        return specs;
    }
    let c0 = d.channels[0];
    specs.push(SkelConvSpec {
        name: "discriminator.final_conv".into(),
        kind: SkelConvKind::Keep,
        level: 0,
        in_channels: c0 + 1,
        out_channels: c0,
        kernel: 3,
        in_frames: meta.levels[0].frames,
        out_entities: meta.levels[0].topology.entities,
        in_entities: meta.levels[0].topology.entities,
    });
    specs
}

/// Flattened feature size `C0·J0·T0` (the input of `final_linear.0`).
pub fn final_flat_size(meta: &ModelMeta, d: &DiscriminatorMeta) -> usize {
    d.channels[0] * meta.levels[0].topology.entities * meta.levels[0].frames
}

/// Expected shape of every discriminator tensor.
pub fn expected_discriminator_tensors(meta: &ModelMeta, d: &DiscriminatorMeta) -> Vec<(String, Vec<usize>)> {
    let mut t = skel_conv_tensors(meta, &discriminator_conv_specs(meta, d));
    let c0 = d.channels[0];
    t.push(("discriminator.final_linear.0.weight".into(), vec![c0, final_flat_size(meta, d)]));
    t.push(("discriminator.final_linear.0.bias".into(), vec![c0]));
    t.push(("discriminator.final_linear.1.weight".into(), vec![1, c0]));
    t.push(("discriminator.final_linear.1.bias".into(), vec![1]));
    t
}

/// Problems of a discriminator section's metadata (before any tensor is sized from it).
pub fn check_discriminator_meta(meta: &ModelMeta, d: &DiscriminatorMeta, problems: &mut Vec<String>) {
    use crate::model::meta_limits::MAX_CHANNELS;
    use discriminator_limits::*;
    let n = meta.levels.len();
    let before = problems.len();
    if d.channels.len() != n {
        problems.push(format!("discriminator: channels has {} entries, expected {n} (one per level)", d.channels.len()));
    }
    if d.channels.iter().any(|&c| c == 0 || c > MAX_CHANNELS) {
        problems.push(format!("discriminator: channels {:?} must each be in 1..={MAX_CHANNELS}", d.channels));
    }
    if d.keep_convs > MAX_KEEP_CONVS {
        problems.push(format!("discriminator: keep_convs {} exceeds {MAX_KEEP_CONVS}", d.keep_convs));
    }
    if d.stddev_group == 0 || d.stddev_group > MAX_STDDEV_GROUP {
        problems.push(format!("discriminator: stddev_group {} must be in 1..={MAX_STDDEV_GROUP}", d.stddev_group));
    }
    if problems.len() > before || n == 0 {
        return;
    }
    let floats = final_flat_size(meta, d).checked_mul(d.channels[0]);
    if floats.is_none_or(|f| f > MAX_LINEAR_FLOATS) {
        problems.push(format!(
            "discriminator: final_linear.0 of {} × {} floats exceeds the limit of {MAX_LINEAR_FLOATS}",
            d.channels[0],
            final_flat_size(meta, d)
        ));
    }
}

/// A validated discriminator: its metadata, convs in execution order (trunk, then `final_conv`) and the two final
/// linears.
#[derive(Clone, Debug)]
pub struct Discriminator {
    pub meta: DiscriminatorMeta,
    /// Trunk convs then `final_conv` (last).
    pub convs: Vec<SkelConvWeights>,
    /// `final_linear[0]`: (C0, C0·J0·T0) + lrelu; `final_linear[1]`: (1, C0).
    pub final_linear: [LinearWeights; 2],
}

impl Discriminator {
    /// Stored floats.
    pub fn parameter_count(&self) -> usize {
        self.convs.iter().map(|c| c.weight.len() + c.bias.len()).sum::<usize>()
            + self.final_linear.iter().map(|p| p.weight.len() + p.bias.len()).sum::<usize>()
    }
}
