//! [`Generator`]: one model on one backend (CPU, or a wgpu GPU), with the conveniences every front end needs
//! (seeds → z, a reproducible mean latent for truncation, batched requests).

use modi_core::cpu::{CpuGenerator, Isa, WeightPrecision};
use modi_core::latent::{Backend, GenerateError, Latents, Request, Synthesis, Truncation};
use modi_core::{FrameMask, Model, ModelMeta};

/// Seed of the project RNG stream used for the mean latent (the official code re-samples it unseeded each run).
pub const MEAN_LATENT_SEED: u64 = 0x6D65_616E; // "mean"
/// Number of mapped samples averaged for the mean latent (as the official `--truncation_mean 4096`).
pub const MEAN_LATENT_SAMPLES: usize = 4096;

/// Which backend to open.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BackendChoice {
    /// A hardware GPU if one exists, else the CPU (a software adapter such as lavapipe is slower than the CPU
    /// backend, so `Auto` skips it; ask for `Gpu` to use it anyway).
    #[default]
    Auto,
    Cpu,
    Gpu,
    /// The CPU backend with the opt-in f16 weight storage ([`modi_core::cpu::WeightPrecision::F16`]: batches of up
    /// to 4 read half the weight bytes, 1.3e-3 relative error at official size); an error where this CPU's
    /// kernels cannot read f16 (they need AVX-512, or AVX2 with F16C).
    CpuF16,
}

/// Errors of opening or running a generator.
#[derive(Debug, thiserror::Error)]
pub enum GeneratorError {
    #[error(transparent)]
    Generate(#[from] GenerateError),
    #[error("GPU backend unavailable: {0}")]
    GpuUnavailable(String),
}

/// A model on a backend.
pub struct Generator {
    meta: ModelMeta,
    backend: Box<dyn Backend + Send>,
    /// Why `Auto` fell back to the CPU, if it did.
    fallback_reason: Option<String>,
    mean_latent: Option<Vec<f32>>,
}

impl Generator {
    /// Opens `model` on the chosen backend.
    pub fn new(model: Model, choice: BackendChoice) -> Result<Self, GeneratorError> {
        let meta = model.meta.clone();
        let (backend, fallback_reason): (Box<dyn Backend + Send>, Option<String>) = match choice {
            BackendChoice::Cpu => (Box::new(CpuGenerator::new(model)), None),
            BackendChoice::CpuF16 => (Box::new(CpuGenerator::with_precision(model, Isa::detect(), WeightPrecision::F16)?), None),
            BackendChoice::Gpu => (open_gpu(&model).map_err(GeneratorError::GpuUnavailable)?, None),
            BackendChoice::Auto => match open_hardware_gpu(&model) {
                Ok(b) => (b, None),
                Err(e) => (Box::new(CpuGenerator::new(model)), Some(e)),
            },
        };
        Ok(Self { meta, backend, fallback_reason, mean_latent: None })
    }

    /// Wraps a backend the caller built (e.g. a GPU generator on the app's own wgpu device).
    pub fn with_backend(meta: ModelMeta, backend: Box<dyn Backend + Send>) -> Self {
        Self { meta, backend, fallback_reason: None, mean_latent: None }
    }

    pub fn backend_name(&self) -> String {
        self.backend.name()
    }

    /// Why `BackendChoice::Auto` ended up on the CPU.
    pub fn fallback_reason(&self) -> Option<&str> {
        self.fallback_reason.as_deref()
    }

    pub fn model_meta(&self) -> &ModelMeta {
        &self.meta
    }

    /// Mapping network: z `(B, d)` → w `(B, d)`.
    pub fn map(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GeneratorError> {
        Ok(self.backend.map(z, batch)?)
    }

    /// Whether the model has an encoder (docs/MODEL_FORMAT.md §6).
    pub fn has_encoder(&self) -> bool {
        self.meta.encoder.is_some()
    }

    /// Encoder E: normalised motion `(B, 4, J, T)` (the layout `generate` returns) → W+ `(B, n_latent, latent_dim)`,
    /// after zeroing the frames `mask` drops (spec §11). `G(E(x))` is `generate` on `Latents::WPlus` of it.
    pub fn encode(&mut self, motion: &[f32], batch: usize, mask: FrameMask) -> Result<Vec<f32>, GeneratorError> {
        Ok(self.backend.encode(motion, batch, mask)?)
    }

    /// Whether the model has a discriminator (MODEL_FORMAT.md §7).
    pub fn has_discriminator(&self) -> bool {
        self.meta.discriminator.is_some()
    }

    /// Discriminator: normalised motions `(B, 4, J, T)` (the layout of `generate`'s output) → one realism logit per
    /// motion `(B)`, higher = more like the training data. The motions of one call are scored together (the
    /// minibatch-stddev channel couples them): B ≤ the stddev group (4) or a multiple of it; compare sets of motions
    /// with calls of the same size.
    pub fn discriminate(&mut self, motion: &[f32], batch: usize) -> Result<Vec<f32>, GeneratorError> {
        Ok(self.backend.discriminate(motion, batch)?)
    }

    /// Runs a request.
    pub fn generate(&mut self, request: &Request) -> Result<Synthesis, GeneratorError> {
        Ok(self.backend.generate(request)?)
    }

    /// The mean latent `(d)`: the mean of [`MEAN_LATENT_SAMPLES`] mapped z from the project RNG at
    /// [`MEAN_LATENT_SEED`], computed once and cached (reproducible, unlike the official code).
    pub fn mean_latent(&mut self) -> Result<Vec<f32>, GeneratorError> {
        if let Some(m) = &self.mean_latent {
            return Ok(m.clone());
        }
        let backend = &mut self.backend;
        let mean = modi_core::latent::mean_latent(self.meta.latent_dim, MEAN_LATENT_SAMPLES, MEAN_LATENT_SEED, |z, m| backend.map(z, m))?;
        self.mean_latent = Some(mean.clone());
        Ok(mean)
    }

    /// Uses a given mean latent instead of computing one.
    pub fn set_mean_latent(&mut self, mean: Vec<f32>) {
        self.mean_latent = Some(mean);
    }

    /// z `(count, d)` for seeds `seed .. seed + count` (project RNG).
    pub fn z_for_seeds(&self, seed: u64, count: usize) -> Vec<f32> {
        modi_core::rng::z_for_seeds(seed, count, self.meta.latent_dim)
    }

    /// Generates `count` motions from seeds `seed..`, with truncation `psi` toward the mean latent if given.
    pub fn sample_seeds(&mut self, seed: u64, count: usize, psi: Option<f32>) -> Result<Synthesis, GeneratorError> {
        let truncation = match psi {
            Some(psi) => Some(Truncation { psi, mean: self.mean_latent()? }),
            None => None,
        };
        let z = self.z_for_seeds(seed, count);
        self.generate(&Request { latents: Latents::Z { z, mix: None }, batch: count, truncation, sub_motions: false })
    }
}

/// Opens the GPU backend, or says why it cannot.
#[cfg(feature = "gpu")]
fn open_gpu(model: &Model) -> Result<Box<dyn Backend + Send>, String> {
    modi_gpu::GpuGenerator::new(model).map(|g| Box::new(g) as Box<dyn Backend + Send>).map_err(|e| e.to_string())
}

/// Opens the GPU backend only on a hardware adapter.
#[cfg(feature = "gpu")]
fn open_hardware_gpu(model: &Model) -> Result<Box<dyn Backend + Send>, String> {
    let g = modi_gpu::GpuGenerator::new(model).map_err(|e| e.to_string())?;
    let info = g.adapter_info();
    if info.device_type == wgpu::DeviceType::Cpu {
        return Err(format!(
            "only the software adapter {} was found, and the CPU backend is faster than it; use --backend gpu to force it",
            info.name
        ));
    }
    Ok(Box::new(g))
}

#[cfg(not(feature = "gpu"))]
fn open_hardware_gpu(model: &Model) -> Result<Box<dyn Backend + Send>, String> {
    open_gpu(model)
}

/// Without the `gpu` feature there is no GPU backend.
#[cfg(not(feature = "gpu"))]
fn open_gpu(_model: &Model) -> Result<Box<dyn Backend + Send>, String> {
    Err("this build of modi was compiled without the `gpu` feature".into())
}
