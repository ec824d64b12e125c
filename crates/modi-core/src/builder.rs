//! Building architectures and random models in code: the official Jasper skeleton, metadata from a skeleton and a
//! channel table, and randomly initialised weights (for tests and benchmarks; trained weights come from files).

use crate::encoder::{SkelConvSpec, SkelConvWeights, skel_conv_edges};
use crate::hierarchy::{HierarchyError, build_hierarchy};
use crate::meta::{FORMAT_NAME, GENERATOR_ONLY_VERSION, LevelMeta, ModelMeta, Normalisation, SkeletonMeta};
use crate::model::{LayerWeights, LinearWeights, Model};
use crate::rng::SplitMix64;

/// Channels per level of the published model, coarse → fine.
pub const OFFICIAL_CHANNELS: [usize; 5] = [256, 128, 64, 64, 32];

/// The official 20-joint Mixamo "Jasper" skeleton (spec §1.3), offsets in cm: the spec's table (3 decimals, the
/// right arm the mirrored left arm), the same as `python/modi_py/hierarchy.py` `JASPER_OFFSETS_CM`, which the golden
/// models carry. `modi_motion::skeleton::JASPER_OFFSETS_CM` is the unrounded table of the official generated BVH
/// (its right arm differs by up to 0.05 cm), for comparisons with that file.
pub fn jasper_skeleton() -> SkeletonMeta {
    let names = [
        "Hips",
        "Spine",
        "Spine1",
        "Spine2",
        "Neck",
        "Head",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "RightShoulder",
        "RightArm",
        "RightForeArm",
        "RightHand",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "RightUpLeg",
        "RightLeg",
        "RightFoot",
    ];
    let offsets = [
        [0.0, 0.0, 0.0],
        [0.0051, 8.712, -0.691],
        [-0.0092, 8.660, -1.275],
        [0.0063, 9.853, -1.857],
        [0.0163, 11.421, -0.263],
        [-0.0192, 9.262, 2.363],
        [5.617, 6.732, -0.346],
        [10.665, -0.183, -2.441],
        [27.459, 0.0, 0.0],
        [21.307, 0.0, 0.0],
        [-5.617, 6.732, -0.346],
        [-10.665, -0.183, -2.441],
        [-27.459, 0.0, 0.0],
        [-21.307, 0.0, 0.0],
        [6.858, -6.740, 0.312],
        [-0.368, -34.732, -4.572],
        [0.368, -34.657, -6.067],
        [-6.876, -6.733, 0.301],
        [0.347, -34.795, -4.516],
        [-0.347, -34.589, -6.070],
    ];
    SkeletonMeta {
        joint_names: names.iter().map(|s| s.to_string()).collect(),
        parents: vec![-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 0, 14, 15, 0, 17, 18],
        offsets: offsets.to_vec(),
        offset_unit: "cm".into(),
        up_axis: "y".into(),
        fps: 30.0,
        foot_joints: vec!["LeftFoot".into(), "RightFoot".into()],
    }
}

/// Metadata for a skeleton, channels per level (coarse → fine, one per pooling level) and coarsest frame count.
/// Normalisation defaults to mean 0 / std 1.
pub fn meta_for(skeleton: SkeletonMeta, channels: &[usize], coarsest_frames: usize, latent_dim: usize) -> Result<ModelMeta, String> {
    let feet: Vec<usize> = skeleton
        .foot_joints
        .iter()
        .map(|f| skeleton.joint_names.iter().position(|n| n == f).ok_or_else(|| format!("foot joint {f:?} not in the skeleton")))
        .collect::<Result<_, _>>()?;
    let levels = build_hierarchy(&skeleton.parents, &feet).map_err(|e: HierarchyError| e.to_string())?;
    if levels.len() != channels.len() {
        return Err(format!("the skeleton pools into {} levels but {} channel counts were given", levels.len(), channels.len()));
    }
    let j = levels.last().expect("levels").entities;
    let levels: Vec<LevelMeta> =
        levels.into_iter().enumerate().map(|(l, topology)| LevelMeta { channels: channels[l], frames: coarsest_frames << l, topology }).collect();
    Ok(ModelMeta {
        format: FORMAT_NAME.into(),
        version: GENERATOR_ONLY_VERSION,
        name: "random".into(),
        latent_dim,
        mapping_layers: 8,
        n_latent: 3 * (levels.len() - 1) + 2,
        levels,
        skeleton,
        normalisation: Normalisation { mean: vec![[0.0; 4]; j], std: vec![[1.0; 4]; j] },
        provenance: Default::default(),
        encoder: None,
        discriminator: None,
        time_padding_key: None,
    })
}

/// A model with random weights of the official initialisation's scale (after equalised-lr scaling):
/// mapping weights N(0, 1/d), modulation weights N(0, 1/d) with bias 1, conv weights N(0, 1/fan_in).
pub fn random_model(meta: ModelMeta, seed: u64) -> Model {
    let mut rng = SplitMix64::new(seed);
    let mut normal = |n: usize, scale: f32| -> Vec<f32> { (0..n).map(|_| rng.next_normal() as f32 * scale).collect() };
    let d = meta.latent_dim;
    let inv_sqrt_d = 1.0 / (d as f32).sqrt();
    let mapping = (0..meta.mapping_layers).map(|_| LinearWeights { weight: normal(d * d, inv_sqrt_d), bias: normal(d, 0.1) }).collect();
    let l0 = &meta.levels[0];
    let constant = normal(l0.channels * l0.topology.entities * l0.frames, 1.0);
    let layers = meta
        .layer_specs()
        .into_iter()
        .map(|spec| {
            let edges = meta.edges(&spec);
            let fan_in = (spec.in_channels * spec.kernel * 3) as f32;
            LayerWeights {
                weight: normal(edges.len() * spec.kernel * spec.out_channels * spec.in_channels, 1.0 / fan_in.sqrt()),
                bias: normal(spec.out_channels, 0.1),
                modulation_weight: normal(spec.in_channels * d, inv_sqrt_d),
                modulation_bias: normal(spec.in_channels, 0.1).into_iter().map(|v| v + 1.0).collect(),
                edges,
                spec,
            }
        })
        .collect();
    Model { meta, mapping, constant, layers, encoder: None, discriminator: None }
}

/// Random weights of plain skeletal convs (encoder, discriminator): N(0, 1/fan_in) weights, N(0, 0.1) biases, drawn
/// in `specs` order from `normal(count, scale)`.
fn random_skel_convs(meta: &ModelMeta, specs: Vec<SkelConvSpec>, normal: &mut impl FnMut(usize, f32) -> Vec<f32>) -> Vec<SkelConvWeights> {
    specs
        .into_iter()
        .map(|spec| {
            let edges = skel_conv_edges(meta, &spec);
            let fan_in = (spec.in_channels * spec.kernel * 3) as f32;
            SkelConvWeights {
                weight: normal(edges.len() * spec.kernel * spec.out_channels * spec.in_channels, 1.0 / fan_in.sqrt()),
                bias: if spec.has_bias() { normal(spec.out_channels, 0.1) } else { Vec::new() },
                edges,
                spec,
            }
        })
        .collect()
}

/// Adds a random encoder (MODEL_FORMAT.md §6) to `model`: conv weights N(0, 1/fan_in), biases N(0, 0.1), predictor
/// weights N(0, 1/in). `channels` per level coarse → fine; the official encoder is `stop_level` 1, 1 keep conv and
/// `hidden` = n_latent · latent_dim.
pub fn add_random_encoder(model: &mut Model, channels: Vec<usize>, stop_level: usize, hidden: usize, seed: u64) {
    use crate::encoder::{Encoder, EncoderMeta, flat_size, skel_conv_specs};
    let mut rng = SplitMix64::new(seed);
    let mut normal = |n: usize, scale: f32| -> Vec<f32> { (0..n).map(|_| rng.next_normal() as f32 * scale).collect() };
    let enc_meta = EncoderMeta { channels, stop_level, keep_convs: 1, hidden, n_latent: model.meta.n_latent, training: Default::default() };
    let convs = random_skel_convs(&model.meta, skel_conv_specs(&model.meta, &enc_meta), &mut normal);
    let flat = flat_size(&model.meta, &enc_meta);
    let out = enc_meta.n_latent * model.meta.latent_dim;
    let predictor = [
        LinearWeights { weight: normal(hidden * flat, 1.0 / (flat as f32).sqrt()), bias: normal(hidden, 0.1) },
        LinearWeights { weight: normal(out * hidden, 1.0 / (hidden as f32).sqrt()), bias: normal(out, 0.1) },
    ];
    model.meta.encoder = Some(enc_meta.clone());
    model.meta.version = model.meta.lowest_version();
    model.encoder = Some(Encoder { meta: enc_meta, convs, predictor });
}

/// Adds a random discriminator (MODEL_FORMAT.md §7) to `model`: conv weights N(0, 1/fan_in), biases N(0, 0.1),
/// final linear weights N(0, 1/in). `channels` per level coarse → fine; the official D has 2 keep convs per block
/// and a stddev group of 4.
pub fn add_random_discriminator(model: &mut Model, channels: Vec<usize>, keep_convs: usize, stddev_group: usize, seed: u64) {
    use crate::discriminator::{Discriminator, DiscriminatorMeta, discriminator_conv_specs, final_flat_size};
    let mut rng = SplitMix64::new(seed);
    let mut normal = |n: usize, scale: f32| -> Vec<f32> { (0..n).map(|_| rng.next_normal() as f32 * scale).collect() };
    let d_meta = DiscriminatorMeta { channels, keep_convs, stddev_group, training: Default::default() };
    let convs = random_skel_convs(&model.meta, discriminator_conv_specs(&model.meta, &d_meta), &mut normal);
    let flat = final_flat_size(&model.meta, &d_meta);
    let c0 = d_meta.channels[0];
    let final_linear = [
        LinearWeights { weight: normal(c0 * flat, 1.0 / (flat as f32).sqrt()), bias: normal(c0, 0.1) },
        LinearWeights { weight: normal(c0, 1.0 / (c0 as f32).sqrt()), bias: normal(1, 0.1) },
    ];
    model.meta.discriminator = Some(d_meta.clone());
    model.meta.version = model.meta.lowest_version();
    model.discriminator = Some(Discriminator { meta: d_meta, convs, final_linear });
}
