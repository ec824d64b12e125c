//! The MoDi encoder E (motion → W+) as stored in a model file: its metadata, its fixed sequence of plain skeletal
//! convolutions, their weights, and the input frame masks (docs/MODEL_FORMAT.md §6, spec §4.2 and §11).
//!
//! E is the official `Discriminator` trunk with one keep conv per residual block, run from the finest level down to
//! `stop_level`, then a two-layer EqualLinear predictor: normalised motion `(B, 4, J_L, T_L)` →
//! W+ `(B, n_latent, latent_dim)`. The backends (`cpu::encoder`, `modi-gpu`) compute it; this module only
//! describes it.

use serde::{Deserialize, Serialize};

use crate::meta::{MOTION_CHANNELS, ModelMeta};
use crate::model::LinearWeights;

/// The `"encoder"` object of the metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderMeta {
    /// Feature channels per level, coarse → fine (one per generator level).
    pub channels: Vec<usize>,
    /// The residual blocks run from the finest level down to this level (official `latent_rec_idx = L − stop_level`).
    pub stop_level: usize,
    /// Keep convs (U = 3) per residual block before its downsampling conv (official encoder: 1).
    pub keep_convs: usize,
    /// Width of the predictor's first EqualLinear.
    pub hidden: usize,
    /// W+ rows predicted; equals the generator's `n_latent`.
    pub n_latent: usize,
    /// Informational: iterations, training mask, notes.
    #[serde(default)]
    pub training: serde_json::Map<String, serde_json::Value>,
}

/// Upper bounds of the encoder's metadata numbers, checked before anything is sized from them.
pub mod encoder_limits {
    pub const MAX_KEEP_CONVS: usize = 16;
    /// The official predictor is 7168 wide.
    pub const MAX_HIDDEN: usize = 65_536;
    /// Largest predictor weight (floats) accepted: the official 7168 × 7168 is 51 M.
    pub const MAX_PREDICTOR_FLOATS: usize = 1 << 28;
}

/// What one plain skeletal convolution of the encoder computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SkelConvKind {
    /// U = 1, 4 → C at the finest level, edges (j, j), bias + leaky ReLU (official `convs.0`).
    FromMotion,
    /// Same-level conv, U = 3, zero padding, bias + leaky ReLU.
    Keep,
    /// Blur [1,3,3,1]/8 with pad (2, 2), then a stride-2 valid conv, U = 3, into the next coarser level; bias + leaky
    /// ReLU, then `(y + skip) / √2` with the block's skip.
    Down,
    /// The residual block's 1×1 skip: blur with pad (1, 1), stride-2 valid conv, U = 1, one fine entity per coarse
    /// entity; no bias, no activation.
    Skip,
}

/// One conv of the encoder's fixed sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkelConvSpec {
    /// Tensor-name prefix, e.g. `encoder.from_motion`, `encoder.down.3.keep.0`, `encoder.down.3.skip`.
    pub name: String,
    pub kind: SkelConvKind,
    /// Level of the input (the finer level for `Down` / `Skip`).
    pub level: usize,
    /// Input channels C.
    pub in_channels: usize,
    /// Output channels O.
    pub out_channels: usize,
    /// Temporal kernel width U.
    pub kernel: usize,
    /// Input frames T (the output has T, or T / 2 for `Down` / `Skip`).
    pub in_frames: usize,
    /// Entities of the output level.
    pub out_entities: usize,
    /// Entities of the input level.
    pub in_entities: usize,
}

impl SkelConvSpec {
    /// Output frames.
    pub fn out_frames(&self) -> usize {
        match self.kind {
            SkelConvKind::Down | SkelConvKind::Skip => self.in_frames / 2,
            _ => self.in_frames,
        }
    }

    /// Whether the conv has a bias (then followed by leaky ReLU · √2).
    pub fn has_bias(&self) -> bool {
        self.kind != SkelConvKind::Skip
    }
}

/// An input frame mask, applied to the normalised motion before encoding (spec §11): the masked frames are set
/// to 0 (the dataset mean) in every channel of every entity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FrameMask {
    /// Inversion: every frame kept.
    #[default]
    None,
    /// Keep frames `0..K`.
    Prefix(usize),
    /// Keep the first and the last K frames.
    Inbetween(usize),
}

impl FrameMask {
    /// Whether frame `t` of `frames` is kept.
    pub fn keeps(&self, t: usize, frames: usize) -> bool {
        match *self {
            FrameMask::None => true,
            FrameMask::Prefix(k) => t < k,
            FrameMask::Inbetween(k) => t < k || t + k >= frames,
        }
    }

    /// Zeroes the masked frames of `x (B, C, J, T)` in place (`x.len()` a multiple of `frames`).
    pub fn apply(&self, x: &mut [f32], frames: usize) {
        if *self == FrameMask::None || frames == 0 {
            return;
        }
        for row in x.chunks_exact_mut(frames) {
            for (t, v) in row.iter_mut().enumerate() {
                if !self.keeps(t, frames) {
                    *v = 0.0;
                }
            }
        }
    }

    /// The metadata / CLI spelling: `none`, `prefix:K`, `inbetween:K`.
    pub fn label(&self) -> String {
        match self {
            FrameMask::None => "none".into(),
            FrameMask::Prefix(k) => format!("prefix:{k}"),
            FrameMask::Inbetween(k) => format!("inbetween:{k}"),
        }
    }
}

/// The encoder's conv sequence in execution order: `from_motion`, then per residual block (level l = L−1 down to
/// stop_level + 1) its skip (on the block's input), its keep convs and its down conv, which adds the skip:
/// `h ← (down(keep(h)) + skip(h)) / √2`.
pub fn skel_conv_specs(meta: &ModelMeta, enc: &EncoderMeta) -> Vec<SkelConvSpec> {
    trunk_specs(meta, "encoder", &enc.channels, enc.stop_level, enc.keep_convs)
}

/// The conv sequence of the official `Discriminator` trunk (shared by the encoder and the discriminator, whose
/// tensors differ only in their `prefix`): `{prefix}.from_motion` at the finest level, then per residual block
/// l = L−1 down to `stop_level + 1`: `{prefix}.down.{l}.skip`, `{prefix}.down.{l}.keep.{k}` (k < `keep_convs`),
/// `{prefix}.down.{l}.conv`. Empty when `channels` does not have one entry per level or `stop_level` is not a level.
pub fn trunk_specs(meta: &ModelMeta, prefix: &str, channels: &[usize], stop_level: usize, keep_convs: usize) -> Vec<SkelConvSpec> {
    let n = meta.levels.len();
    let mut specs = Vec::new();
    if n == 0 || channels.len() != n || stop_level >= n {
        return specs;
    }
    let ent = |l: usize| meta.levels[l].topology.entities;
    let frames = |l: usize| meta.levels[l].frames;
    let c = |l: usize| channels[l];
    let top = n - 1;
    specs.push(SkelConvSpec {
        name: format!("{prefix}.from_motion"),
        kind: SkelConvKind::FromMotion,
        level: top,
        in_channels: MOTION_CHANNELS,
        out_channels: c(top),
        kernel: 1,
        in_frames: frames(top),
        out_entities: ent(top),
        in_entities: ent(top),
    });
    for l in (stop_level + 1..n).rev() {
        let down = |kind, suffix: &str, kernel| SkelConvSpec {
            name: format!("{prefix}.down.{l}.{suffix}"),
            kind,
            level: l,
            in_channels: c(l),
            out_channels: c(l - 1),
            kernel,
            in_frames: frames(l),
            out_entities: ent(l - 1),
            in_entities: ent(l),
        };
        // The skip reads the block's input, so it runs before the keep convs replace it.
        specs.push(down(SkelConvKind::Skip, "skip", 1));
        for k in 0..keep_convs {
            specs.push(SkelConvSpec {
                name: format!("{prefix}.down.{l}.keep.{k}"),
                kind: SkelConvKind::Keep,
                level: l,
                in_channels: c(l),
                out_channels: c(l),
                kernel: 3,
                in_frames: frames(l),
                out_entities: ent(l),
                in_entities: ent(l),
            });
        }
        specs.push(down(SkelConvKind::Down, "conv", 3));
    }
    specs
}

/// Edges (output entity, input entity) of an encoder conv, in the order of its weight's first axis.
pub fn skel_conv_edges(meta: &ModelMeta, spec: &SkelConvSpec) -> Vec<(usize, usize)> {
    let level = &meta.levels[spec.level].topology;
    match spec.kind {
        SkelConvKind::FromMotion => (0..level.entities).map(|j| (j, j)).collect(),
        SkelConvKind::Keep => level.neighbours.iter().enumerate().flat_map(|(j, n)| n.iter().map(move |&i| (j, i))).collect(),
        SkelConvKind::Down => {
            let pool = level.pool.as_deref().unwrap_or(&[]);
            pool.iter().enumerate().flat_map(|(c, g)| g.iter().map(move |&f| (c, f))).collect()
        }
        SkelConvKind::Skip => {
            let pool = level.pool.as_deref().unwrap_or(&[]);
            pool.iter().enumerate().filter_map(|(c, g)| g.last().map(|&f| (c, f))).collect()
        }
    }
}

/// Flattened feature size `C·J·T` at the stop level (the predictor's input).
pub fn flat_size(meta: &ModelMeta, enc: &EncoderMeta) -> usize {
    let l = enc.stop_level;
    enc.channels[l] * meta.levels[l].topology.entities * meta.levels[l].frames
}

/// Expected `(name, shape)` of the weight `(E, U, O, C)` and bias `(O)` (if any) of every conv in `specs`.
pub fn skel_conv_tensors(meta: &ModelMeta, specs: &[SkelConvSpec]) -> Vec<(String, Vec<usize>)> {
    let mut t = Vec::new();
    for spec in specs {
        let e = skel_conv_edges(meta, spec).len();
        t.push((format!("{}.weight", spec.name), vec![e, spec.kernel, spec.out_channels, spec.in_channels]));
        if spec.has_bias() {
            t.push((format!("{}.bias", spec.name), vec![spec.out_channels]));
        }
    }
    t
}

/// Expected shape of every encoder tensor.
pub fn expected_encoder_tensors(meta: &ModelMeta, enc: &EncoderMeta) -> Vec<(String, Vec<usize>)> {
    let mut t = skel_conv_tensors(meta, &skel_conv_specs(meta, enc));
    let out = enc.n_latent * meta.latent_dim;
    t.push(("encoder.predictor.0.weight".into(), vec![enc.hidden, flat_size(meta, enc)]));
    t.push(("encoder.predictor.0.bias".into(), vec![enc.hidden]));
    t.push(("encoder.predictor.1.weight".into(), vec![out, enc.hidden]));
    t.push(("encoder.predictor.1.bias".into(), vec![out]));
    t
}

/// Problems of an encoder section's metadata (before any tensor is sized from it).
pub fn check_encoder_meta(meta: &ModelMeta, enc: &EncoderMeta, problems: &mut Vec<String>) {
    use crate::model::meta_limits::MAX_CHANNELS;
    use encoder_limits::*;
    let n = meta.levels.len();
    let before = problems.len();
    if enc.channels.len() != n {
        problems.push(format!("encoder: channels has {} entries, expected {n} (one per level)", enc.channels.len()));
    }
    if enc.channels.iter().any(|&c| c == 0 || c > MAX_CHANNELS) {
        problems.push(format!("encoder: channels {:?} must each be in 1..={MAX_CHANNELS}", enc.channels));
    }
    if enc.stop_level + 1 >= n.max(1) {
        problems.push(format!("encoder: stop_level {} must be below the finest level {}", enc.stop_level, n.saturating_sub(1)));
    }
    if enc.keep_convs > MAX_KEEP_CONVS {
        problems.push(format!("encoder: keep_convs {} exceeds {MAX_KEEP_CONVS}", enc.keep_convs));
    }
    if enc.hidden == 0 || enc.hidden > MAX_HIDDEN {
        problems.push(format!("encoder: hidden {} must be in 1..={MAX_HIDDEN}", enc.hidden));
    }
    if enc.n_latent != meta.n_latent {
        problems.push(format!("encoder: n_latent {} differs from the generator's n_latent {}", enc.n_latent, meta.n_latent));
    }
    if problems.len() > before {
        return;
    }
    let sizes = [flat_size(meta, enc), enc.n_latent * meta.latent_dim];
    for s in sizes {
        if s.checked_mul(enc.hidden).is_none_or(|f| f > MAX_PREDICTOR_FLOATS) {
            problems.push(format!("encoder: a predictor layer of {} × {s} floats exceeds the limit of {MAX_PREDICTOR_FLOATS}", enc.hidden));
        }
    }
}

/// One encoder conv's weights.
#[derive(Clone, Debug)]
pub struct SkelConvWeights {
    pub spec: SkelConvSpec,
    /// (output entity, input entity) per edge.
    pub edges: Vec<(usize, usize)>,
    /// (E, U, O, C) effective weight.
    pub weight: Vec<f32>,
    /// (O), empty for `Skip`.
    pub bias: Vec<f32>,
}

/// A validated encoder: its metadata, convs in execution order and the two predictor layers.
#[derive(Clone, Debug)]
pub struct Encoder {
    pub meta: EncoderMeta,
    pub convs: Vec<SkelConvWeights>,
    /// `predictor[0]`: (hidden, C·J·T) + lrelu; `predictor[1]`: (n_latent·latent_dim, hidden).
    pub predictor: [LinearWeights; 2],
}

impl Encoder {
    /// Stored floats.
    pub fn parameter_count(&self) -> usize {
        self.convs.iter().map(|c| c.weight.len() + c.bias.len()).sum::<usize>()
            + self.predictor.iter().map(|p| p.weight.len() + p.bias.len()).sum::<usize>()
    }
}
