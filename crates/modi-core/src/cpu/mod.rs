//! The CPU backend: plain Rust, f32, threads over entities (rayon), every convolution as one GEMM per output entity
//! over the sparse neighbour structure (no dense masked weights).
//!
//! Internal activations are entity-major rows `[j][c]` holding every sample's frames with a zero frame of padding
//! on both sides, so a temporal tap is a plain offset: convolutions with many columns run a register-tiled direct
//! kernel (AVX-512 / AVX2+FMA when the CPU has them) that reads the shifted rows in place — no im2col, no packing;
//! small ones (B = 1 at coarse levels) go through im2col + `matrixmultiply`. The public API is `(B, C, J, T)`.
//!
//! The instruction set of the hand-written kernels is an explicit [`Isa`]: detected once by [`CpuGenerator::new`],
//! or chosen with [`CpuGenerator::with_isa`] (so every path the machine supports can be tested and benchmarked, not
//! only the one it prefers).
//!
//! One file per op, named like its GPU twin (`modi_gpu::ops::<op>`, `shaders/<op>*.wgsl`) and with the same op
//! boundaries: `linear` (mapping, predictor), `styles`, `keep_conv` (and conv1 on the constant), `up_conv`
//! (tap products), `demod` (overlap-add + blur for up layers, then demod + bias + lrelu), `to_motion`,
//! [`encoder`] (the encoder's plain skeletal convs), [`minibatch_stddev`] and [`discriminator`] (D's head); `kernels` holds the ISA-specific microkernels they share,
//! `act` the activation layout, [`ops`] the op-level API. The forward fuses an up layer's taps and blur per entity
//! (cache locality); the op API exposes them separately.

mod act;
mod demod;
pub mod discriminator;
pub mod encoder;
#[macro_use]
mod f16_weights; // first: its `load_f16_*` macros serve `kernels` too
mod gemm;
mod keep_conv;
mod kernels;
mod linear;
pub mod minibatch_stddev;
pub mod ops;
mod styles;
mod to_motion;
mod up_conv;

use std::cell::RefCell;

pub use gemm::gemm;

use act::{Act, Finish, to_bcjt};
use f16_weights::HalfWeights;
use kernels::{PackedLayer, pack};
use linear::{linear, linear_f16};

use crate::encoder::FrameMask;
use crate::latent::{
    Backend, GenerateError, Latents, Request, Synthesis, compose_wplus, truncate_wplus, validate_discriminate, validate_encode, validate_request,
};
use crate::meta::LayerKind;
use crate::model::Model;

pub(crate) const SQRT2: f32 = std::f32::consts::SQRT_2;
/// Largest batch processed at once; larger requests are split (bounds memory to a few hundred MiB).
pub const MAX_CHUNK: usize = 32;

thread_local! {
    pub(crate) static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Instruction set of the hand-written CPU kernels (the GEMMs of `matrixmultiply` choose their own).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Isa {
    /// x86-64 AVX-512F + FMA: 16-float vectors, 32 registers (direct kernel and 64/32-channel small-batch tiles).
    Avx512,
    /// x86-64 AVX2 + FMA: 8-float vectors, 16 registers (direct kernel and 16-channel small-batch tiles).
    Avx2,
    /// Plain Rust (whatever the compiler vectorises for the target's baseline, no FMA on x86-64).
    Portable,
}

impl Isa {
    /// Every variant, fastest first.
    pub const ALL: [Isa; 3] = [Isa::Avx512, Isa::Avx2, Isa::Portable];

    /// Whether this CPU can run the kernels of `self`.
    pub fn is_supported(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx512 | Isa::Avx2 => false,
            Isa::Portable => true,
        }
    }

    /// The fastest variant this CPU supports.
    pub fn detect() -> Isa {
        Isa::ALL.into_iter().find(|i| i.is_supported()).unwrap_or(Isa::Portable)
    }

    /// Every variant this CPU supports, fastest first (always ends with `Portable`).
    pub fn supported() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|i| i.is_supported()).collect()
    }

    /// Lower-case name: `avx512`, `avx2`, `portable` (what [`Isa::from_name`] reads).
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Portable => "portable",
        }
    }

    /// Parses [`Isa::name`]'s form.
    pub fn from_name(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name)
    }

    /// Output channels per tile of the small-batch kernel for `rows` output rows (0: that kernel does not apply).
    fn small_tile(self, rows: usize) -> usize {
        let widths: &[usize] = match self {
            Isa::Avx2 => &[16],
            Isa::Avx512 | Isa::Portable => &[64, 32],
        };
        widths.iter().copied().find(|&w| rows.is_multiple_of(w)).unwrap_or(0)
    }
}

/// Storage precision of the weights that batches of up to [`F16_MAX_BATCH`] motions stream from memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum WeightPrecision {
    /// f32, exactly the model file's values (the default).
    #[default]
    F32,
    /// Opt-in: the mapping, style, conv1-constant and small-batch conv weights rounded to IEEE half at load time and
    /// widened to f32 in registers (f32 accumulation). Halves the bytes a B = 1 forward reads; the parity error
    /// against f32 is stated in the README (and tested in `reference_forward.rs`). Larger batches read f32.
    F16,
}

/// Largest batch (per chunk) that reads the f16 weights of [`WeightPrecision::F16`]; larger ones are compute-bound.
pub const F16_MAX_BATCH: usize = 4;

impl WeightPrecision {
    /// Lower-case name: `f32`, `f16`.
    pub fn name(self) -> &'static str {
        match self {
            WeightPrecision::F32 => "f32",
            WeightPrecision::F16 => "f16",
        }
    }

    /// Whether the kernels of `isa` can read weights of this precision on this CPU: f16 needs the AVX-512 kernels
    /// or the AVX2 ones with F16C (the portable kernels would widen every weight in software, slower than reading
    /// f32: measured 23.7 against 10.6 ms at B = 1, so they refuse it).
    pub fn is_supported(self, isa: Isa) -> bool {
        match (self, isa) {
            (WeightPrecision::F32, _) => true,
            (WeightPrecision::F16, Isa::Portable) => false,
            #[cfg(target_arch = "x86_64")]
            (WeightPrecision::F16, Isa::Avx2) => is_x86_feature_detected!("f16c"),
            (WeightPrecision::F16, _) => true,
        }
    }
}

/// The CPU generator for one model.
pub struct CpuGenerator {
    model: Model,
    packed: Vec<PackedLayer>,
    /// The first layer only ever sees the learned constant, so its modulated conv is a linear map of the style:
    /// `pre_demod[b] = s[b] · const_response`, with `const_response` `(C0, J0·O0·T0)` (entity, channel, frame order).
    const_response: Vec<f32>,
    /// `const_response` transposed into the small-batch kernel's tiles (rows `J0·O0·T0`, `K = C0`), in the
    /// precision of the small-batch weights, for batches of 2 to 32 ([`Self::first_layer`]); no tiles when the
    /// row count does not tile.
    const_tiles: kernels::PackedEntity,
    /// The encoder, repacked, when the model has one.
    encoder: Option<encoder::CpuEncoder>,
    /// The discriminator, repacked, when the model has one.
    discriminator: Option<discriminator::CpuDiscriminator>,
    /// Instruction set of the hand-written kernels (supported by this CPU).
    isa: Isa,
    /// f16 copies of the matrix-vector weights with [`WeightPrecision::F16`].
    half: Option<HalfWeights>,
}

impl CpuGenerator {
    /// Repacks the model's weights for the CPU kernels of the fastest instruction set this CPU has.
    pub fn new(model: Model) -> Self {
        Self::build(model, Isa::detect(), WeightPrecision::F32)
    }

    /// Like [`CpuGenerator::new`] with the kernels of `isa`; an error if this CPU cannot run them.
    pub fn with_isa(model: Model, isa: Isa) -> Result<Self, GenerateError> {
        Self::with_precision(model, isa, WeightPrecision::F32)
    }

    /// Like [`CpuGenerator::with_isa`], storing the small-batch weights in `precision` (see [`WeightPrecision`]).
    pub fn with_precision(model: Model, isa: Isa, precision: WeightPrecision) -> Result<Self, GenerateError> {
        if !isa.is_supported() {
            return Err(GenerateError::Unsupported(format!(
                "this CPU cannot run the {} kernels (it supports: {})",
                isa.name(),
                Isa::supported().iter().map(|i| i.name()).collect::<Vec<_>>().join(", ")
            )));
        }
        if !precision.is_supported(isa) {
            return Err(GenerateError::Unsupported(format!(
                "{} weights need the avx512 kernels, or avx2 with F16C; not the {} kernels on this CPU",
                precision.name(),
                isa.name()
            )));
        }
        Ok(Self::build(model, isa, precision))
    }

    fn build(model: Model, isa: Isa, precision: WeightPrecision) -> Self {
        let packed = model.layers.iter().map(|l| pack(l, model.meta.levels[l.spec.level].topology.entities, isa, precision)).collect();
        let const_response = Self::constant_response(&model);
        let encoder = model.encoder.as_ref().map(|e| encoder::CpuEncoder::with_isa(&model.meta, e, isa));
        let discriminator = model.discriminator.as_ref().map(|d| discriminator::CpuDiscriminator::with_isa(&model.meta, d, isa));
        let half = (precision == WeightPrecision::F16).then(|| HalfWeights::new(&model, &const_response));
        let const_tiles = Self::constant_tiles(&model, &const_response, isa, precision);
        Self { model, packed, const_response, const_tiles, encoder, discriminator, isa, half }
    }

    /// The storage precision of the small-batch weights.
    pub fn precision(&self) -> WeightPrecision {
        if self.half.is_some() { WeightPrecision::F16 } else { WeightPrecision::F32 }
    }

    /// The instruction set the kernels run with.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Mapping network on z `(B, d)` → w `(B, d)`: PixelNorm, then the EqualLinear layers.
    pub fn mapping(&self, z: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        crate::latent::check_latent("z", z, batch.saturating_mul(self.model.meta.latent_dim))?;
        Ok(self.mapping_unchecked(z, batch))
    }

    fn mapping_unchecked(&self, z: &[f32], batch: usize) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let mut x: Vec<f32> = z.to_vec();
        for row in x.chunks_exact_mut(d) {
            let ms = row.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>() / d as f64;
            let inv = (1.0 / (ms + 1e-8).sqrt()) as f32;
            row.iter_mut().for_each(|v| *v *= inv);
        }
        for (i, m) in self.model.mapping.iter().enumerate() {
            x = match &self.half {
                Some(h) if batch <= F16_MAX_BATCH => linear_f16(&x, &h.mapping[i], &m.bias, batch, d, d, true, self.isa),
                _ => linear(&x, &m.weight, &m.bias, batch, d, d, true, self.isa),
            };
        }
        x
    }

    /// Mean of `n` mapped latents drawn from the project RNG starting at `seed` (the official code uses n = 4096).
    pub fn mean_latent(&self, n: usize, seed: u64) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let mapped: Result<Vec<f32>, std::convert::Infallible> = crate::latent::mean_latent(d, n, seed, |z, m| Ok(self.mapping_unchecked(z, m)));
        mapped.unwrap_or_else(|never| match never {})
    }

    /// Synthesis network on W+ `(B, n_latent, d)`; returns per level the to-motion outputs `(B, 4, J_l, T_l)`.
    pub fn synthesize(&self, wplus: &[f32], batch: usize) -> Result<Vec<Vec<f32>>, GenerateError> {
        let meta = &self.model.meta;
        let expected = batch.saturating_mul(meta.n_latent * meta.latent_dim);
        crate::latent::check_latent("W+", wplus, expected)?;
        Ok(rayon::scope(|_| self.synthesize_unchecked(wplus, batch, None)))
    }

    /// Wall time of every layer (style + convolution, index = `model.layers`) of one synthesis of `batch` W+
    /// `(B, n_latent, latent_dim)` (B ≤ [`MAX_CHUNK`], one chunk), for profiling; the motions are discarded. Each
    /// layer's style is computed with it here (the forward computes all styles of a batch ≤ [`F16_MAX_BATCH`] in one
    /// pass first).
    pub fn profile_layers(&self, wplus: &[f32], batch: usize) -> Result<Vec<std::time::Duration>, GenerateError> {
        let meta = &self.model.meta;
        if batch == 0 || batch > MAX_CHUNK {
            return Err(GenerateError::Shape { what: "profiled batch (1..=MAX_CHUNK)".into(), expected: MAX_CHUNK, found: batch });
        }
        crate::latent::check_latent("W+", wplus, batch * meta.n_latent * meta.latent_dim)?;
        let mut times = Vec::with_capacity(self.model.layers.len());
        rayon::scope(|_| self.synthesize_unchecked(wplus, batch, Some(&mut times)));
        Ok(times)
    }

    fn synthesize_unchecked(&self, wplus: &[f32], batch: usize, mut times: Option<&mut Vec<std::time::Duration>>) -> Vec<Vec<f32>> {
        let meta = &self.model.meta;
        let mut levels_out: Vec<Vec<f32>> = Vec::new();
        let l0 = &meta.levels[0];
        let (c0, j0, t0) = (l0.channels, l0.topology.entities, l0.frames);
        // The constant, repeated over the batch.
        let mut x = Act::zeros(c0, j0, t0, batch);
        let r = x.row();
        for j in 0..j0 {
            for c in 0..c0 {
                for b in 0..batch {
                    let dst = (j * c0 + c) * r + x.at(b, 0);
                    let src = (c * j0 + j) * t0;
                    x.data[dst..dst + t0].copy_from_slice(&self.model.constant[src..src + t0]);
                }
            }
        }
        let mut skip: Option<Act> = None;
        // A conv whose only consumer is the next conv leaves its demodulation to that conv's modulation pass; one
        // that also feeds a to-motion layer (the level's last) finishes now.
        let layers = &self.model.layers;
        let finish_for = |i: usize| match layers.get(i + 1).map(|l| l.spec.kind) {
            Some(LayerKind::Keep | LayerKind::Up) => Finish::Deferred,
            _ => Finish::Now,
        };
        // Small batches: every layer's style in one parallel pass first; profiling computes each with its layer, so
        // that the layer's time includes it.
        let mut styles = if batch <= F16_MAX_BATCH && times.is_none() { self.styles_small_batch(wplus, batch) } else { Vec::new() };
        for (index, (layer, packed)) in self.model.layers.iter().zip(&self.packed).enumerate() {
            let started = std::time::Instant::now();
            let s = if styles.is_empty() { self.style(index, wplus, batch) } else { std::mem::take(&mut styles[index]) };
            match layer.spec.kind {
                LayerKind::Keep if index == 0 => x = self.first_layer(&s, batch),
                LayerKind::Keep => x = self.keep_conv(layer, packed, x, &s, finish_for(index)),
                LayerKind::Up => x = self.up_conv(layer, packed, x, &s, finish_for(index)),
                LayerKind::ToMotion => {
                    let out = self.to_motion(layer, packed, &x, &s, skip.as_ref());
                    levels_out.push(to_bcjt(&out));
                    skip = Some(out);
                }
            }
            if let Some(t) = times.as_deref_mut() {
                t.push(started.elapsed());
            }
        }
        levels_out
    }
}

impl CpuGenerator {
    /// Like [`Backend::encode`], also returning every intermediate of the encoder in `(B, C, J, T)` layout by name
    /// (see `encoder::CpuEncoder::encode`), for op-level parity tests.
    pub fn encode_trace(&self, motion: &[f32], batch: usize, mask: FrameMask) -> Result<(Vec<f32>, encoder::Trace), GenerateError> {
        validate_encode(&self.model.meta, motion, batch, mask)?;
        let mut trace = Vec::new();
        let wp = self.encoder.as_ref().expect("validated").encode(motion, batch, mask, Some(&mut trace));
        Ok((wp, trace))
    }

    /// Like [`Backend::discriminate`], also returning every intermediate of the discriminator by name (see
    /// `discriminator::CpuDiscriminator::discriminate`), for op-level parity tests.
    pub fn discriminate_trace(&self, motion: &[f32], batch: usize) -> Result<(Vec<f32>, encoder::Trace), GenerateError> {
        let g = validate_discriminate(&self.model.meta, motion, batch)?;
        let mut trace = Vec::new();
        let logits = self.discriminator.as_ref().expect("validated").discriminate(motion, batch, g, Some(&mut trace));
        Ok((logits, trace))
    }
}

impl Backend for CpuGenerator {
    fn name(&self) -> String {
        let f16 = if self.half.is_some() { ", f16 weights" } else { "" };
        format!("cpu ({}{f16}, {} threads)", self.isa.name(), rayon::current_num_threads())
    }

    fn map(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        self.mapping(z, batch)
    }

    fn generate(&mut self, req: &Request) -> Result<Synthesis, GenerateError> {
        // One entry into the thread pool for the whole call: every op's parallel loop then starts from a worker
        // thread instead of handing the caller's thread off to the pool and back (two context switches per op,
        // measured as a third of the B = 1 time).
        let this = &*self;
        rayon::scope(|_| this.generate_in_pool(req))
    }

    fn encode(&mut self, motion: &[f32], batch: usize, mask: FrameMask) -> Result<Vec<f32>, GenerateError> {
        let this = &*self;
        rayon::scope(|_| this.encode_in_pool(motion, batch, mask))
    }

    fn discriminate(&mut self, motion: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        let this = &*self;
        rayon::scope(|_| this.discriminate_in_pool(motion, batch))
    }
}

impl CpuGenerator {
    fn generate_in_pool(&self, req: &Request) -> Result<Synthesis, GenerateError> {
        let meta = &self.model.meta;
        let (d, n_latent) = (meta.latent_dim, meta.n_latent);
        validate_request(req, d, n_latent)?;
        let b = req.batch;
        let wplus = match &req.latents {
            Latents::WPlus(wp) => truncate_wplus(wp, req.truncation.as_ref(), d),
            Latents::Z { z, mix } => {
                let w = self.mapping_unchecked(z, b); // validate_request checked the shapes
                let w2 = mix.as_ref().map(|m| (self.mapping_unchecked(&m.other, b), m.inject_index));
                compose_wplus(&w, w2.as_ref().map(|(o, i)| (o.as_slice(), *i)), req.truncation.as_ref(), b, n_latent, d)
            }
            Latents::W { w, mix } => {
                compose_wplus(w, mix.as_ref().map(|m| (m.other.as_slice(), m.inject_index)), req.truncation.as_ref(), b, n_latent, d)
            }
        };
        let n_levels = meta.levels.len();
        let mut levels: Vec<Vec<f32>> = vec![Vec::new(); n_levels];
        let row = n_latent * d;
        for start in (0..b).step_by(MAX_CHUNK) {
            let end = (start + MAX_CHUNK).min(b);
            let outs = self.synthesize_unchecked(&wplus[start * row..end * row], end - start, None);
            for (acc, o) in levels.iter_mut().zip(outs) {
                acc.extend_from_slice(&o);
            }
        }
        let motion = levels.pop().expect("at least one level");
        if let Some(index) = motion.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite {
                what: "generated motion (a constant feature map makes the data demodulation divide by zero)".into(),
                index,
            });
        }
        let sub_motions = if req.sub_motions {
            levels.push(motion.clone());
            levels
        } else {
            Vec::new()
        };
        Ok(Synthesis { motion, wplus, sub_motions })
    }

    fn encode_in_pool(&self, motion: &[f32], batch: usize, mask: FrameMask) -> Result<Vec<f32>, GenerateError> {
        validate_encode(&self.model.meta, motion, batch, mask)?;
        let wp = self.encoder.as_ref().expect("validated: the model has an encoder").encode(motion, batch, mask, None);
        if let Some(index) = wp.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite { what: "encoded W+ (the motion's values overflow the encoder)".into(), index });
        }
        Ok(wp)
    }

    fn discriminate_in_pool(&self, motion: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        let g = validate_discriminate(&self.model.meta, motion, batch)?;
        let logits = self.discriminator.as_ref().expect("validated: the model has a discriminator").discriminate(motion, batch, g, None);
        if let Some(index) = logits.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite { what: "discriminator logits (the motion's values overflow the network)".into(), index });
        }
        Ok(logits)
    }
}
