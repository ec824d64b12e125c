//! A loaded, validated MoDi generator: metadata plus float32 weights in the layout of docs/MODEL_FORMAT.md.
//!
//! [`Model::from_bytes`] checks every tensor name, shape, dtype and value, and the metadata's consistency with the
//! tensors and with the hierarchy recomputed from the skeleton, and reports **all** problems at once.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::discriminator::{Discriminator, check_discriminator_meta, discriminator_conv_specs, expected_discriminator_tensors};
use crate::encoder::{Encoder, SkelConvWeights, check_encoder_meta, expected_encoder_tensors, skel_conv_edges, skel_conv_specs};
use crate::hierarchy::build_hierarchy;
use crate::meta::{
    DISCRIMINATOR_VERSION, ENCODER_VERSION, FORMAT_NAME, FORMAT_VERSION, LayerKind, LayerSpec, ModelMeta, READABLE_VERSIONS, TIME_PADDING_VERSION,
};

/// Errors of loading or saving a model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read model file {path}: {error}")]
    Read { path: String, error: std::io::Error },
    #[error("cannot write model file {path}: {error}")]
    Write { path: String, error: std::io::Error },
    #[error("{file} is not a valid safetensors file (truncated or corrupt?): {reason}")]
    Corrupt { file: String, reason: String },
    #[error("{file} has no `modi` entry in its safetensors __metadata__: it is not a modi-model file")]
    NoMetadata { file: String },
    #[error("{file}: the `modi` metadata is not valid JSON for format {FORMAT_NAME} v{FORMAT_VERSION}: {reason}")]
    BadMetadata { file: String, reason: String },
    #[error("{file} has {} problem(s):\n  - {}", problems.len(), problems.join("\n  - "))]
    Invalid { file: String, problems: Vec<String> },
}

/// One layer's weights (shapes from [`LayerSpec`]: C in, O out, U kernel, E edges).
#[derive(Clone, Debug)]
pub struct LayerWeights {
    pub spec: LayerSpec,
    /// (output entity, input entity) per edge; see `ModelMeta::edges`.
    pub edges: Vec<(usize, usize)>,
    /// (E, U, O, C) effective weight.
    pub weight: Vec<f32>,
    /// (O) activation bias, or the to-motion bias (O = 4).
    pub bias: Vec<f32>,
    /// (C, latent_dim), already scaled by 1/√latent_dim.
    pub modulation_weight: Vec<f32>,
    /// (C).
    pub modulation_bias: Vec<f32>,
}

impl LayerWeights {
    /// Floats of this layer: conv weight, bias, modulation weight and bias.
    pub fn parameter_count(&self) -> usize {
        self.weight.len() + self.bias.len() + self.modulation_weight.len() + self.modulation_bias.len()
    }
}

/// One EqualLinear layer of the mapping network, scales baked in.
#[derive(Clone, Debug)]
pub struct LinearWeights {
    /// (out, in) row-major.
    pub weight: Vec<f32>,
    /// (out).
    pub bias: Vec<f32>,
}

/// A validated generator.
#[derive(Clone, Debug)]
pub struct Model {
    pub meta: ModelMeta,
    /// The 8 (or `mapping_layers`) EqualLinear layers, each (latent_dim, latent_dim).
    pub mapping: Vec<LinearWeights>,
    /// (C0, J0, T0) learned constant.
    pub constant: Vec<f32>,
    /// Layers in execution order.
    pub layers: Vec<LayerWeights>,
    /// The encoder E (motion → W+), when the file has one (MODEL_FORMAT.md §6).
    pub encoder: Option<Encoder>,
    /// The discriminator D (motion → realism logit), when the file has one (MODEL_FORMAT.md §7).
    pub discriminator: Option<Discriminator>,
}

/// Expected shape of every tensor of a model described by `meta`.
pub fn expected_tensors(meta: &ModelMeta) -> BTreeMap<String, Vec<usize>> {
    let mut t = BTreeMap::new();
    let d = meta.latent_dim;
    for k in 0..meta.mapping_layers {
        t.insert(format!("mapping.{k}.weight"), vec![d, d]);
        t.insert(format!("mapping.{k}.bias"), vec![d]);
    }
    if let Some(l0) = meta.levels.first() {
        t.insert("const".into(), vec![l0.channels, l0.topology.entities, l0.frames]);
    }
    for spec in meta.layer_specs() {
        let e = meta.edges(&spec).len();
        let n = &spec.name;
        t.insert(format!("{n}.weight"), vec![e, spec.kernel, spec.out_channels, spec.in_channels]);
        t.insert(format!("{n}.bias"), vec![spec.out_channels]);
        t.insert(format!("{n}.modulation.weight"), vec![spec.in_channels, d]);
        t.insert(format!("{n}.modulation.bias"), vec![spec.in_channels]);
    }
    if let Some(enc) = &meta.encoder {
        t.extend(expected_encoder_tensors(meta, enc));
    }
    if let Some(d) = &meta.discriminator {
        t.extend(expected_discriminator_tensors(meta, d));
    }
    t
}

/// Problems of the metadata on its own (format, sizes, hierarchy, skeleton, normalisation).
/// Bounds on the numbers in a model's metadata, checked before anything is sized from them (a file claiming
/// `mapping_layers: 1000000000` must fail with a message, not allocate). Each is far above any MoDi model: the
/// official one has latent 512, 8 mapping layers, 5 levels of <= 256 channels and <= 64 frames, 23 joints.
pub mod meta_limits {
    pub const MAX_LATENT_DIM: usize = 4096;
    pub const MAX_MAPPING_LAYERS: usize = 64;
    pub const MAX_LEVELS: usize = 12;
    pub const MAX_CHANNELS: usize = 4096;
    pub const MAX_FRAMES: usize = 65_536;
    pub const MAX_JOINTS: usize = 1024;
    /// Frame rate range in frames per second (outside it, exported clips are not valid glTF timelines).
    pub const FPS_RANGE: (f32, f32) = (1.0, 1000.0);
    /// Largest |offset| component in the skeleton's unit (1e6 cm = 10 km).
    pub const MAX_OFFSET: f32 = 1e6;
    /// Largest |mean| and std of the normalisation tables (a std of 1.8e19 once overflowed a decoded quaternion's
    /// norm to infinity, an error far from the file).
    pub const MAX_NORMALISATION: f32 = 1e6;
}

fn check_meta(meta: &ModelMeta, problems: &mut Vec<String>) {
    use meta_limits::*;
    let bounded = [
        ("latent_dim", meta.latent_dim, MAX_LATENT_DIM),
        ("mapping_layers", meta.mapping_layers, MAX_MAPPING_LAYERS),
        ("levels", meta.levels.len(), MAX_LEVELS),
        ("skeleton.joint_names", meta.skeleton.joint_names.len(), MAX_JOINTS),
    ];
    let mut out_of_range = false;
    for (what, value, max) in bounded {
        if value > max {
            problems.push(format!("metadata: {what} is {value}, at most {max} is supported"));
            out_of_range = true;
        }
    }
    for (l, level) in meta.levels.iter().enumerate().take(MAX_LEVELS) {
        if level.channels > MAX_CHANNELS || level.frames > MAX_FRAMES {
            problems.push(format!(
                "levels[{l}]: channels {} / frames {}, at most {MAX_CHANNELS} / {MAX_FRAMES} are supported",
                level.channels, level.frames
            ));
            out_of_range = true;
        }
    }
    if out_of_range {
        return; // everything below sizes tables from these numbers
    }
    let sk = &meta.skeleton;
    if !(sk.fps >= FPS_RANGE.0 && sk.fps <= FPS_RANGE.1) {
        problems.push(format!("skeleton: fps {} is outside {} ..= {} frames per second", sk.fps, FPS_RANGE.0, FPS_RANGE.1));
    }
    if sk.offsets.iter().flatten().any(|v| v.is_finite() && v.abs() > MAX_OFFSET) {
        problems.push(format!("skeleton: an offset component exceeds {MAX_OFFSET} {}", sk.offset_unit));
    }
    if meta.format != FORMAT_NAME || !READABLE_VERSIONS.contains(&meta.version) {
        problems.push(format!(
            "metadata: format {:?} version {}, expected {FORMAT_NAME:?} version {}",
            meta.format,
            meta.version,
            READABLE_VERSIONS.map(|v| v.to_string()).join(" or ")
        ));
    }
    if meta.version < ENCODER_VERSION && meta.encoder.is_some() {
        problems.push(format!("metadata: version {} cannot have an encoder section (version {ENCODER_VERSION} added it)", meta.version));
    }
    if meta.version < TIME_PADDING_VERSION && meta.time_padding_key.is_some() {
        problems.push(format!(
            "metadata: version {} cannot have time_padding (version {TIME_PADDING_VERSION} added it), found {:?}",
            meta.version,
            meta.time_padding().name()
        ));
    }
    if meta.version < DISCRIMINATOR_VERSION && meta.discriminator.is_some() {
        problems.push(format!("metadata: version {} cannot have a discriminator section (version {DISCRIMINATOR_VERSION} added it)", meta.version));
    }
    if meta.latent_dim == 0 || meta.mapping_layers == 0 {
        problems.push(format!("metadata: latent_dim {} and mapping_layers {} must be > 0", meta.latent_dim, meta.mapping_layers));
    }
    let n_levels = meta.levels.len();
    if n_levels < 2 {
        problems.push(format!("metadata: levels has {n_levels} entries, expected at least 2"));
        return;
    }
    if meta.n_latent != 3 * (n_levels - 1) + 2 {
        problems.push(format!("metadata: n_latent is {}, expected 3 * (levels - 1) + 2 = {}", meta.n_latent, 3 * (n_levels - 1) + 2));
    }
    for (l, level) in meta.levels.iter().enumerate() {
        if level.channels == 0 || level.frames == 0 {
            problems.push(format!("levels[{l}]: channels {} and frames {} must be > 0", level.channels, level.frames));
        }
        if l > 0 && level.frames != 2 * meta.levels[l - 1].frames {
            problems.push(format!("levels[{l}]: frames {} must be twice the coarser level's {}", level.frames, meta.levels[l - 1].frames));
        }
    }
    let nj = sk.joint_names.len();
    if sk.parents.len() != nj || sk.offsets.len() != nj {
        problems.push(format!("skeleton: {nj} joint_names but {} parents and {} offsets", sk.parents.len(), sk.offsets.len()));
    }
    if sk.metres_per_unit().is_none() {
        problems.push(format!("skeleton: offset_unit {:?}, expected \"cm\" or \"m\"", sk.offset_unit));
    }
    if sk.up_axis != "y" {
        problems.push(format!("skeleton: up_axis {:?}, only \"y\" is supported", sk.up_axis));
    }
    if sk.offsets.iter().flatten().any(|v| !v.is_finite()) {
        problems.push("skeleton: offsets contain NaN or infinity".into());
    }
    let mut seen = std::collections::HashSet::new();
    for n in &sk.joint_names {
        if !seen.insert(n) {
            problems.push(format!("skeleton: joint name {n:?} appears twice"));
        }
    }
    let mut feet = Vec::new();
    for f in &sk.foot_joints {
        match sk.joint_names.iter().position(|n| n == f) {
            Some(i) => feet.push(i),
            None => problems.push(format!("skeleton: foot joint {f:?} is not among joint_names")),
        }
    }
    if feet.len() == sk.foot_joints.len() {
        match build_hierarchy(&sk.parents, &feet) {
            Err(e) => problems.push(format!("skeleton: {e}")),
            Ok(h) if h.len() != n_levels => {
                problems.push(format!("levels: the skeleton pools into {} levels but the metadata lists {n_levels}", h.len()))
            }
            Ok(h) => {
                for (l, (want, got)) in h.iter().zip(&meta.levels).enumerate() {
                    if want != &got.topology {
                        problems.push(format!(
                            "levels[{l}]: topology differs from the hierarchy computed from the skeleton \
                             (expected {}, found {})",
                            serde_json::to_string(want).unwrap_or_default(),
                            serde_json::to_string(&got.topology).unwrap_or_default()
                        ));
                    }
                }
            }
        }
    }
    if let Some(enc) = &meta.encoder {
        check_encoder_meta(meta, enc, problems);
    }
    if let Some(d) = &meta.discriminator {
        check_discriminator_meta(meta, d, problems);
    }
    let j = meta.levels[n_levels - 1].topology.entities;
    let norm = &meta.normalisation;
    if norm.mean.len() != j || norm.std.len() != j {
        problems.push(format!("normalisation: mean has {} rows and std {}, expected {j} (finest-level entities)", norm.mean.len(), norm.std.len()));
    }
    if norm.mean.iter().flatten().any(|v| !(v.is_finite() && v.abs() <= MAX_NORMALISATION)) {
        problems.push(format!("normalisation: mean must be finite and within ±{MAX_NORMALISATION:e} everywhere"));
    }
    if norm.std.iter().flatten().any(|v| !(v.is_finite() && *v > 0.0 && *v <= MAX_NORMALISATION)) {
        problems.push(format!("normalisation: std must be finite, > 0 and at most {MAX_NORMALISATION:e} everywhere"));
    }
}

fn dtype_name(d: Dtype) -> String {
    format!("{d:?}")
}

/// Largest model file `Model::load` reads (checked from the file's size before reading): the official-size network
/// is ~40 MB as float32, so 1 GiB leaves room for far wider models while a wrong path fails at once.
pub const MAX_MODEL_FILE_BYTES: u64 = 1 << 30;

impl Model {
    /// The first layer's response to the learned constant, `K (C0, O0, J0, T0)` in f64: its input is always the
    /// constant, so its pre-demod output is linear in the style, `pre[b, o, j, t] = Σ_c s[b, c] · K[c, o, j, t]` with
    /// `K[c, o, j, t] = Σ_{e=(j,i), u} W[e,u,o,c] · const[c, i, t+u−U/2]` (spec §3.2: the style scales input channels).
    /// Both backends fold conv1 into this product (each rearranges K into its own layout once, at load time).
    pub fn constant_response(&self) -> Vec<f64> {
        let layer = &self.layers[0];
        let spec = &layer.spec;
        let l0 = &self.meta.levels[0];
        let (c_n, o_n, u_n, j_n, t_n) = (spec.in_channels, spec.out_channels, spec.kernel, l0.topology.entities, l0.frames);
        let half = (u_n / 2) as isize;
        let replicate = self.meta.time_padding() == crate::meta::TimePadding::Replicate;
        let mut k = vec![0.0f64; c_n * o_n * j_n * t_n];
        for (e, &(j, i)) in layer.edges.iter().enumerate() {
            for u in 0..u_n {
                for c in 0..c_n {
                    let cst = &self.constant[(c * j_n + i) * t_n..(c * j_n + i + 1) * t_n];
                    for o in 0..o_n {
                        let w = layer.weight[((e * u_n + u) * o_n + o) * c_n + c] as f64;
                        let dst = &mut k[((c * o_n + o) * j_n + j) * t_n..][..t_n];
                        for (t, d) in dst.iter_mut().enumerate() {
                            let mut src = t as isize + u as isize - half;
                            if replicate {
                                src = src.clamp(0, t_n as isize - 1);
                            }
                            if src >= 0 && (src as usize) < t_n {
                                *d += w * cst[src as usize] as f64;
                            }
                        }
                    }
                }
            }
        }
        k
    }
    /// Reads and validates a model file (at most `MAX_MODEL_FILE_BYTES`, a regular file).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let bytes =
            crate::io::read_input(path, MAX_MODEL_FILE_BYTES).map_err(|error| ModelError::Read { path: path.display().to_string(), error })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses and validates a model from the bytes of a safetensors file; `file` names it in errors.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self, ModelError> {
        let corrupt = |e: safetensors::SafeTensorError| ModelError::Corrupt { file: file.into(), reason: e.to_string() };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(corrupt)?;
        let json = header.metadata().as_ref().and_then(|m| m.get("modi")).ok_or_else(|| ModelError::NoMetadata { file: file.into() })?;
        let meta: ModelMeta = serde_json::from_str(json).map_err(|e| ModelError::BadMetadata { file: file.into(), reason: e.to_string() })?;
        let st = SafeTensors::deserialize(bytes).map_err(corrupt)?;
        let mut problems = Vec::new();
        check_meta(&meta, &mut problems);
        if !problems.is_empty() {
            // Shapes derive from the metadata: with broken metadata, tensor checks would only add noise.
            return Err(ModelError::Invalid { file: file.into(), problems });
        }
        let expected = expected_tensors(&meta);
        let present: HashMap<String, safetensors::tensor::TensorView<'_>> = st.tensors().into_iter().collect();
        let mut data: HashMap<String, Vec<f32>> = HashMap::new();
        for (name, shape) in &expected {
            let Some(view) = present.get(name) else {
                problems.push(format!("tensor {name}: missing (expected shape {shape:?})"));
                continue;
            };
            if view.dtype() != Dtype::F32 {
                problems.push(format!("tensor {name}: dtype {}, expected F32", dtype_name(view.dtype())));
                continue;
            }
            if view.shape() != shape.as_slice() {
                problems.push(format!("tensor {name}: shape {:?}, expected {shape:?}", view.shape()));
                continue;
            }
            let values: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            let bad = values.iter().filter(|v| !v.is_finite()).count();
            if bad > 0 {
                problems.push(format!("tensor {name}: {bad} NaN or infinite value(s)"));
                continue;
            }
            data.insert(name.clone(), values);
        }
        let mut extra: Vec<&String> = present.keys().filter(|k| !expected.contains_key(*k)).collect();
        extra.sort();
        for name in extra {
            problems.push(format!("tensor {name}: unexpected (not part of this architecture)"));
        }
        if !problems.is_empty() {
            return Err(ModelError::Invalid { file: file.into(), problems });
        }
        let mut take = |n: &str| data.remove(n).expect("validated tensor present");
        let mapping = (0..meta.mapping_layers)
            .map(|k| LinearWeights { weight: take(&format!("mapping.{k}.weight")), bias: take(&format!("mapping.{k}.bias")) })
            .collect();
        let constant = take("const");
        let layers = meta
            .layer_specs()
            .into_iter()
            .map(|spec| {
                let n = spec.name.clone();
                LayerWeights {
                    edges: meta.edges(&spec),
                    weight: take(&format!("{n}.weight")),
                    bias: take(&format!("{n}.bias")),
                    modulation_weight: take(&format!("{n}.modulation.weight")),
                    modulation_bias: take(&format!("{n}.modulation.bias")),
                    spec,
                }
            })
            .collect();
        let mut convs = |specs: Vec<crate::encoder::SkelConvSpec>| -> Vec<SkelConvWeights> {
            specs
                .into_iter()
                .map(|spec| SkelConvWeights {
                    edges: skel_conv_edges(&meta, &spec),
                    weight: take(&format!("{}.weight", spec.name)),
                    bias: if spec.has_bias() { take(&format!("{}.bias", spec.name)) } else { Vec::new() },
                    spec,
                })
                .collect()
        };
        let encoder_convs = meta.encoder.as_ref().map(|e| convs(skel_conv_specs(&meta, e)));
        let discriminator_convs = meta.discriminator.as_ref().map(|d| convs(discriminator_conv_specs(&meta, d)));
        let mut linear = |name: &str| LinearWeights { weight: take(&format!("{name}.weight")), bias: take(&format!("{name}.bias")) };
        let encoder = meta.encoder.clone().zip(encoder_convs).map(|(enc_meta, convs)| Encoder {
            meta: enc_meta,
            convs,
            predictor: [linear("encoder.predictor.0"), linear("encoder.predictor.1")],
        });
        let discriminator = meta.discriminator.clone().zip(discriminator_convs).map(|(d_meta, convs)| Discriminator {
            meta: d_meta,
            convs,
            final_linear: [linear("discriminator.final_linear.0"), linear("discriminator.final_linear.1")],
        });
        Ok(Model { meta, mapping, constant, layers, encoder, discriminator })
    }

    /// Serialises the model as a modi-model safetensors file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut tensors: Vec<(String, Vec<usize>, &[f32])> = Vec::new();
        let d = self.meta.latent_dim;
        for (k, m) in self.mapping.iter().enumerate() {
            tensors.push((format!("mapping.{k}.weight"), vec![d, d], &m.weight));
            tensors.push((format!("mapping.{k}.bias"), vec![d], &m.bias));
        }
        let l0 = &self.meta.levels[0];
        tensors.push(("const".into(), vec![l0.channels, l0.topology.entities, l0.frames], &self.constant));
        for l in &self.layers {
            let s = &l.spec;
            let n = &s.name;
            tensors.push((format!("{n}.weight"), vec![l.edges.len(), s.kernel, s.out_channels, s.in_channels], &l.weight));
            tensors.push((format!("{n}.bias"), vec![s.out_channels], &l.bias));
            tensors.push((format!("{n}.modulation.weight"), vec![s.in_channels, d], &l.modulation_weight));
            tensors.push((format!("{n}.modulation.bias"), vec![s.in_channels], &l.modulation_bias));
        }
        let convs = self.encoder.iter().flat_map(|e| &e.convs).chain(self.discriminator.iter().flat_map(|d| &d.convs));
        for c in convs {
            let s = &c.spec;
            tensors.push((format!("{}.weight", s.name), vec![c.edges.len(), s.kernel, s.out_channels, s.in_channels], &c.weight));
            if s.has_bias() {
                tensors.push((format!("{}.bias", s.name), vec![s.out_channels], &c.bias));
            }
        }
        let linears = self.encoder.iter().flat_map(|e| e.predictor.iter().zip(["encoder.predictor.0", "encoder.predictor.1"])).chain(
            self.discriminator.iter().flat_map(|d| d.final_linear.iter().zip(["discriminator.final_linear.0", "discriminator.final_linear.1"])),
        );
        for (p, name) in linears {
            let out = p.bias.len();
            tensors.push((format!("{name}.weight"), vec![out, p.weight.len() / out.max(1)], &p.weight));
            tensors.push((format!("{name}.bias"), vec![out], &p.bias));
        }
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> =
            tensors.into_iter().map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect())).collect();
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
            .iter()
            .map(|(n, s, b)| (n.clone(), safetensors::tensor::TensorView::new(Dtype::F32, s.clone(), b).expect("consistent view")))
            .collect();
        let mut md = HashMap::new();
        md.insert("modi".to_string(), serde_json::to_string(&self.meta).expect("metadata serialises"));
        safetensors::serialize(views, Some(md)).expect("in-memory serialisation")
    }

    /// Writes the model atomically (temporary file in the same folder, then rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), ModelError> {
        let path = path.as_ref();
        crate::io::write_atomic(path, &self.to_bytes()).map_err(|error| ModelError::Write { path: path.display().to_string(), error })
    }

    /// Layers of one kind, in order.
    pub fn layers_of(&self, kind: LayerKind) -> impl Iterator<Item = &LayerWeights> {
        self.layers.iter().filter(move |l| l.spec.kind == kind)
    }

    /// Parameter count (floats) of the stored generator (the encoder's is `Encoder::parameter_count`).
    pub fn parameter_count(&self) -> usize {
        self.mapping.iter().map(|m| m.weight.len() + m.bias.len()).sum::<usize>()
            + self.constant.len()
            + self.layers.iter().map(LayerWeights::parameter_count).sum::<usize>()
    }

    /// Floating-point operations of one motion's forward pass over the sparse edges (2 per multiply-add): the
    /// mapping network plus every layer's [`Model::layer_flops`]. Demodulation, bias and activation are not counted
    /// (< 1 %). This is the count `modi bench` divides by time for GFLOP/s; masked-out zeros of the official dense
    /// layout are not included.
    pub fn flops_per_motion(&self) -> u64 {
        let mapping: u64 = self.mapping.iter().map(|m| m.weight.len() as u64).sum();
        2 * mapping + (0..self.layers.len()).map(|i| self.layer_flops(i)).sum::<u64>()
    }

    /// Floating-point operations of layer `index` (of `layers`) for one motion: its style (modulation linear) and
    /// its convolution at the real frame count (an up conv's transposed taps run at the coarse frames).
    pub fn layer_flops(&self, index: usize) -> u64 {
        let l = &self.layers[index];
        let s = &l.spec;
        let frames = self.meta.levels[s.level].frames as u64;
        let t = if s.kind == crate::meta::LayerKind::Up { frames / 2 } else { frames };
        let conv = (l.edges.len() * s.kernel * s.out_channels * s.in_channels) as u64 * t;
        2 * (conv + (s.in_channels * self.meta.latent_dim) as u64)
    }

    /// Output shape (4, J, T) of one motion.
    pub fn motion_shape(&self) -> [usize; 3] {
        self.meta.motion_shape()
    }
}
