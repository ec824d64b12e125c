//! The JSON description stored in a model file's safetensors `__metadata__["modi"]` (docs/MODEL_FORMAT.md §1),
//! and the fixed layer sequence derived from it (§2).

use serde::{Deserialize, Serialize};

use crate::hierarchy::LevelTopology;

/// The format name written in every model file.
pub const FORMAT_NAME: &str = "modi-model";
/// The newest format version (2 added the optional encoder section, MODEL_FORMAT.md §6, 3 the optional
/// discriminator section, §7, 4 the generator's `time_padding`, §1). Writers emit the lowest version that holds the
/// file: 4 for a generator that pads replicate, else 1 for a generator alone, 2 with an encoder, 3 with a
/// discriminator (as the Python writers do); see [`ModelMeta::lowest_version`].
pub const FORMAT_VERSION: u32 = 4;
/// The version of a generator-only file.
pub const GENERATOR_ONLY_VERSION: u32 = 1;
/// The first version with an encoder section.
pub const ENCODER_VERSION: u32 = 2;
/// The first version with a discriminator section.
pub const DISCRIMINATOR_VERSION: u32 = 3;
/// The first version with the `time_padding` key.
pub const TIME_PADDING_VERSION: u32 = 4;
/// Every version this crate reads; a version-1 file has no encoder, a version-2 file no discriminator, a file below
/// version 4 no `time_padding`.
pub const READABLE_VERSIONS: [u32; 4] = [1, 2, 3, 4];
/// Channels per entity of the motion representation (a quaternion; velocity and contacts padded to 4).
pub const MOTION_CHANNELS: usize = 4;

/// The whole metadata object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    pub format: String,
    pub version: u32,
    #[serde(default)]
    pub name: String,
    /// Size of z and w.
    pub latent_dim: usize,
    /// EqualLinear layers of the mapping network (after PixelNorm).
    pub mapping_layers: usize,
    /// Rows of W+ (3 · (levels − 1) + 2).
    pub n_latent: usize,
    /// Levels, coarse → fine.
    pub levels: Vec<LevelMeta>,
    pub skeleton: SkeletonMeta,
    pub normalisation: Normalisation,
    #[serde(default)]
    pub provenance: serde_json::Map<String, serde_json::Value>,
    /// The optional encoder E (motion → W+), MODEL_FORMAT.md §6.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder: Option<crate::encoder::EncoderMeta>,
    /// The optional discriminator D (motion → realism logit), MODEL_FORMAT.md §7.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub discriminator: Option<crate::discriminator::DiscriminatorMeta>,
    /// How the generator's keep convs, up convs and skip upsampling pad in time (MODEL_FORMAT.md §1, version ≥ 4);
    /// absent = [`TimePadding::Zeros`], the official code. Writers omit it for zeros. Read it through
    /// [`ModelMeta::time_padding`].
    #[serde(default, rename = "time_padding", skip_serializing_if = "Option::is_none")]
    pub time_padding_key: Option<TimePadding>,
}

/// How the generator pads its activations in time (the encoder and the discriminator always pad with zeros).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimePadding {
    /// Zeros outside the clip: the official code.
    #[default]
    Zeros,
    /// The edge frame repeated outside the clip (`x[−1] = x[0]`, `x[T] = x[T−1]`): keep convs read it, up convs
    /// compute their transposed-conv outputs one step beyond each end from it, skip upsampling reads it.
    Replicate,
}

impl TimePadding {
    /// The name used in the metadata and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            TimePadding::Zeros => "zeros",
            TimePadding::Replicate => "replicate",
        }
    }
}

/// One level: its size and its topology.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelMeta {
    /// Feature channels C of the level's activations.
    pub channels: usize,
    /// Frames T of the level.
    pub frames: usize,
    #[serde(flatten)]
    pub topology: LevelTopology,
}

/// The finest level's skeleton: entity `i` is the edge whose child joint is `i`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkeletonMeta {
    pub joint_names: Vec<String>,
    pub parents: Vec<i32>,
    /// Offset of each joint from its parent, in `offset_unit`.
    pub offsets: Vec<[f32; 3]>,
    /// "cm" or "m".
    pub offset_unit: String,
    #[serde(default = "default_up_axis")]
    pub up_axis: String,
    /// Frames per second of the motion.
    pub fps: f32,
    /// Names of the joints with foot contacts (order = contact entities).
    pub foot_joints: Vec<String>,
}

fn default_up_axis() -> String {
    "y".into()
}

impl SkeletonMeta {
    /// Metres per offset unit (0.01 for "cm"), or `None` for an unknown unit.
    pub fn metres_per_unit(&self) -> Option<f32> {
        match self.offset_unit.as_str() {
            "cm" => Some(0.01),
            "m" => Some(1.0),
            _ => None,
        }
    }
}

/// Per-(entity, channel) normalisation of the finest level, entity-major (J, 4): `raw = x · std + mean`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    pub mean: Vec<[f32; 4]>,
    pub std: Vec<[f32; 4]>,
}

/// What a layer computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerKind {
    /// Same-level modulated skeletal conv, U = 3, data demod, bias + leaky ReLU.
    Keep,
    /// Convolutional scaler: transposed stride-2 conv into the next finer level, blur, data demod, bias + leaky ReLU.
    Up,
    /// To-motion (U = 1, 4 output channels, no demod) plus the upsampled, unpooled skip.
    ToMotion,
}

/// One layer of the fixed sequence (MODEL_FORMAT.md §2).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LayerSpec {
    /// Tensor-name prefix, e.g. `conv1`, `convs.3`, `to_motion.2`.
    pub name: String,
    pub kind: LayerKind,
    /// Level of the layer's output.
    pub level: usize,
    /// Input channels C.
    pub in_channels: usize,
    /// Output channels O.
    pub out_channels: usize,
    /// Temporal kernel width U.
    pub kernel: usize,
    /// W+ row whose style modulates the layer.
    pub latent_row: usize,
}

impl ModelMeta {
    /// The lowest format version that holds this metadata's sections (what writers emit).
    pub fn lowest_version(&self) -> u32 {
        if self.time_padding_key.is_some() {
            TIME_PADDING_VERSION
        } else if self.discriminator.is_some() {
            DISCRIMINATOR_VERSION
        } else if self.encoder.is_some() {
            ENCODER_VERSION
        } else {
            GENERATOR_ONLY_VERSION
        }
    }

    /// The generator's time padding (zeros when the key is absent).
    pub fn time_padding(&self) -> TimePadding {
        self.time_padding_key.unwrap_or_default()
    }

    /// Sets the time padding the way writers store it (the key only for replicate) and the version to the lowest
    /// that holds the result.
    pub fn set_time_padding(&mut self, padding: TimePadding) {
        self.time_padding_key = (padding != TimePadding::Zeros).then_some(padding);
        self.version = self.lowest_version();
    }

    /// The layer sequence, in execution order.
    pub fn layer_specs(&self) -> Vec<LayerSpec> {
        let ch = |l: usize| self.levels[l].channels;
        let mut specs = Vec::new();
        if self.levels.is_empty() {
            return specs;
        }
        let spec =
            |name: String, kind, level, i, o, k, row| LayerSpec { name, kind, level, in_channels: i, out_channels: o, kernel: k, latent_row: row };
        specs.push(spec("conv1".into(), LayerKind::Keep, 0, ch(0), ch(0), 3, 0));
        specs.push(spec("to_motion.0".into(), LayerKind::ToMotion, 0, ch(0), MOTION_CHANNELS, 1, 1));
        for l in 1..self.levels.len() {
            let n = 3 * (l - 1);
            specs.push(spec(format!("convs.{n}"), LayerKind::Up, l, ch(l - 1), ch(l), 3, 3 * l - 2));
            specs.push(spec(format!("convs.{}", n + 1), LayerKind::Keep, l, ch(l), ch(l), 3, 3 * l - 2));
            specs.push(spec(format!("convs.{}", n + 2), LayerKind::Keep, l, ch(l), ch(l), 3, 3 * l - 1));
            specs.push(spec(format!("to_motion.{l}"), LayerKind::ToMotion, l, ch(l), MOTION_CHANNELS, 1, 3 * l + 1));
        }
        specs
    }

    /// Edges (output entity, input entity) of a layer, in the order of the weight tensor's first axis.
    pub fn edges(&self, spec: &LayerSpec) -> Vec<(usize, usize)> {
        let level = &self.levels[spec.level].topology;
        match spec.kind {
            LayerKind::Keep => level.neighbours.iter().enumerate().flat_map(|(j, n)| n.iter().map(move |&i| (j, i))).collect(),
            LayerKind::ToMotion => (0..level.entities).map(|j| (j, j)).collect(),
            LayerKind::Up => {
                let pool = level.pool.as_deref().unwrap_or(&[]);
                let mut e = Vec::new();
                for f in 0..level.entities {
                    for (c, group) in pool.iter().enumerate() {
                        if group.contains(&f) {
                            e.push((f, c));
                        }
                    }
                }
                e
            }
        }
    }

    /// The skip unpooling of level `l` ≥ 1 as (fine entity, coarse entity, weight) triples:
    /// weight = 1 / |{c : f ∈ pool[c]}|; fine entities without a coarse parent get no entry (a zero row).
    pub fn unpool(&self, l: usize) -> Vec<(usize, usize, f32)> {
        let level = &self.levels[l].topology;
        let pool = level.pool.as_deref().unwrap_or(&[]);
        let mut out = Vec::new();
        for f in 0..level.entities {
            let parents: Vec<usize> = (0..pool.len()).filter(|&c| pool[c].contains(&f)).collect();
            for &c in &parents {
                out.push((f, c, 1.0 / parents.len() as f32));
            }
        }
        out
    }

    /// Finest level.
    pub fn finest(&self) -> &LevelMeta {
        self.levels.last().expect("validated model has levels")
    }

    /// Output shape (4, J, T) of one motion.
    pub fn motion_shape(&self) -> [usize; 3] {
        let f = self.finest();
        [MOTION_CHANNELS, f.topology.entities, f.frames]
    }
}
