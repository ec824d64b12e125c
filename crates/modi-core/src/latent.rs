//! Latent requests shared by every backend: z / w / W+ inputs, style mixing at an inject index, and truncation
//! toward a mean latent (spec §3.5), plus the [`Backend`] trait the CPU and GPU generators implement.
//!
//! Shapes: z and w are `(B, latent_dim)`, W+ is `(B, n_latent, latent_dim)`, all row-major f32.

/// Where a generation starts in latent space.
#[derive(Clone, Debug, PartialEq)]
pub enum Latents {
    /// Gaussian z `(B, latent_dim)`, mapped to w; optionally a second z mixed in from `inject_index` on.
    Z { z: Vec<f32>, mix: Option<Mix> },
    /// w `(B, latent_dim)` (already mapped); optionally a second w mixed in.
    W { w: Vec<f32>, mix: Option<Mix> },
    /// Full W+ `(B, n_latent, latent_dim)`, used as is (truncation still applies row-wise).
    WPlus(Vec<f32>),
}

/// Style mixing: rows `[0, inject_index)` come from the first latent, rows `[inject_index, n_latent)` from `other`.
#[derive(Clone, Debug, PartialEq)]
pub struct Mix {
    /// The second latent, same kind and shape as the first.
    pub other: Vec<f32>,
    /// In `1..n_latent` (official range [1, 13]).
    pub inject_index: usize,
}

/// Truncation `w' = mean + psi · (w − mean)`, applied to each style before broadcasting.
#[derive(Clone, Debug, PartialEq)]
pub struct Truncation {
    pub psi: f32,
    /// `(latent_dim)` mean latent, e.g. from [`crate::cpu::CpuGenerator::mean_latent`].
    pub mean: Vec<f32>,
}

/// One generation request for a batch of `batch` motions.
#[derive(Clone, Debug, PartialEq)]
pub struct Request {
    pub latents: Latents,
    pub batch: usize,
    pub truncation: Option<Truncation>,
    /// Also return the to-motion output of every level.
    pub sub_motions: bool,
}

/// What a backend returns.
#[derive(Clone, Debug, PartialEq)]
pub struct Synthesis {
    /// `(B, 4, J, T)` normalised motion (the last to-motion output).
    pub motion: Vec<f32>,
    /// `(B, n_latent, latent_dim)`: the W+ that was used.
    pub wplus: Vec<f32>,
    /// If requested: per level, coarse → fine, `(B, 4, J_l, T_l)`.
    pub sub_motions: Vec<Vec<f32>>,
}

/// Errors of a generation.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error("{what}: expected {expected} values, found {found}")]
    Shape { what: String, expected: usize, found: usize },
    #[error("{what} contains NaN or infinity (first at index {index})")]
    NonFinite { what: String, index: usize },
    /// A latent value far outside any latent space ([`MAX_ABS_LATENT`]): it would overflow the network.
    #[error("{what}: value {value:e} at index {index} is beyond ±{limit:e} (latents are of order 1)")]
    OutOfRange { what: String, index: usize, value: f32, limit: f32 },
    #[error("inject index {index} out of range 1..{n_latent}")]
    InjectIndex { index: usize, n_latent: usize },
    #[error("batch size must be at least 1")]
    EmptyBatch,
    #[error(
        "this model has no encoder (docs/MODEL_FORMAT.md §6): import one with `modi import-official --encoder E.pt` or train one with `python3 -m modi_py.train_encoder`"
    )]
    NoEncoder,
    #[error("this model has no discriminator (docs/MODEL_FORMAT.md §7): export one with `python3 -m modi_py.export_model --discriminator`")]
    NoDiscriminator,
    /// The batch does not split into minibatch-stddev groups (the message says how to size it).
    #[error("{0}")]
    StddevGroup(String),
    #[error("frame mask {mask} does not fit a {frames}-frame motion (prefix:K needs 1 <= K <= frames, inbetween:K needs 1 <= 2K <= frames)")]
    Mask { mask: String, frames: usize },
    /// The requested CPU kernels cannot run on this CPU (e.g. `Isa::Avx512` on an AVX2-only machine).
    #[error("{0}")]
    Unsupported(String),
    /// A failure of the GPU backend; the source is the backend's own typed error (`modi_gpu::GpuError`: no
    /// adapter, device request, out of memory, validation, ...), so callers can downcast it:
    /// `e.gpu_error().and_then(|g| g.downcast_ref::<modi_gpu::GpuError>())`.
    #[error("GPU backend: {0}")]
    Gpu(#[source] Box<dyn std::error::Error + Send + Sync + 'static>),
}

impl GenerateError {
    /// The GPU backend's error behind a [`GenerateError::Gpu`], for downcasting to its concrete type.
    pub fn gpu_error(&self) -> Option<&(dyn std::error::Error + Send + Sync + 'static)> {
        match self {
            GenerateError::Gpu(e) => Some(e.as_ref()),
            _ => None,
        }
    }
}

/// A generator backend (CPU or GPU). The GPU backend reads back once per call.
pub trait Backend {
    /// Human-readable backend description, e.g. "cpu (2 threads)" or "gpu: llvmpipe (Vulkan)".
    fn name(&self) -> String;
    /// Mapping network: z `(B, latent_dim)` → w `(B, latent_dim)`.
    fn map(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError>;
    /// Full generation.
    fn generate(&mut self, request: &Request) -> Result<Synthesis, GenerateError>;
    /// Encoder: normalised motion `(B, 4, J, T)` → W+ `(B, n_latent, latent_dim)`, after zeroing the frames `mask`
    /// drops ([`GenerateError::NoEncoder`] for a model without one).
    fn encode(&mut self, motion: &[f32], batch: usize, mask: crate::encoder::FrameMask) -> Result<Vec<f32>, GenerateError>;
    /// Discriminator: normalised motion `(B, 4, J, T)` → one realism logit per motion `(B)` (higher = more like the
    /// training data). The logits of one call depend on each other through the minibatch-stddev channel
    /// (MODEL_FORMAT.md §7); B must be ≤ the stddev group or a multiple of it. [`GenerateError::NoDiscriminator`]
    /// for a model without one.
    fn discriminate(&mut self, motion: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError>;
}

/// Validates an encode request: the model has an encoder, `motion` is `(batch, 4, J, T)` and finite, the mask fits T.
pub fn validate_encode(meta: &crate::meta::ModelMeta, motion: &[f32], batch: usize, mask: crate::encoder::FrameMask) -> Result<(), GenerateError> {
    use crate::encoder::FrameMask;
    if meta.encoder.is_none() {
        return Err(GenerateError::NoEncoder);
    }
    if batch == 0 {
        return Err(GenerateError::EmptyBatch);
    }
    let [c, j, t] = meta.motion_shape();
    let per = c * j * t;
    let expected = batch.checked_mul(per).ok_or(GenerateError::Shape { what: "motion".into(), expected: usize::MAX, found: motion.len() })?;
    check_input("motion", motion, expected)?;
    let fits = match mask {
        FrameMask::None => true,
        FrameMask::Prefix(k) => (1..=t).contains(&k),
        FrameMask::Inbetween(k) => k >= 1 && k.checked_mul(2).is_some_and(|k2| k2 <= t),
    };
    if !fits {
        return Err(GenerateError::Mask { mask: mask.label(), frames: t });
    }
    Ok(())
}

/// Validates a discriminate request: the model has a discriminator, `motion` is `(batch, 4, J, T)` and finite, and
/// the batch splits into minibatch-stddev groups ([`crate::discriminator::stddev_group`]). Returns the group size.
pub fn validate_discriminate(meta: &crate::meta::ModelMeta, motion: &[f32], batch: usize) -> Result<usize, GenerateError> {
    let Some(d) = &meta.discriminator else {
        return Err(GenerateError::NoDiscriminator);
    };
    if batch == 0 {
        return Err(GenerateError::EmptyBatch);
    }
    let per: usize = meta.motion_shape().iter().product();
    let expected = batch.checked_mul(per).ok_or(GenerateError::Shape { what: "motion".into(), expected: usize::MAX, found: motion.len() })?;
    check_input("motion", motion, expected)?;
    crate::discriminator::stddev_group(batch, d.stddev_group).map_err(GenerateError::StddevGroup)
}

/// Checks a slice's length and values.
pub fn check_input(what: &str, values: &[f32], expected: usize) -> Result<(), GenerateError> {
    if values.len() != expected {
        return Err(GenerateError::Shape { what: what.into(), expected, found: values.len() });
    }
    if let Some(index) = values.iter().position(|v| !v.is_finite()) {
        return Err(GenerateError::NonFinite { what: what.into(), index });
    }
    Ok(())
}

/// Largest |value| a latent (z, w, W+, a mixing or mean latent) may hold. z is standard normal and the mapped w and
/// encoded W+ are of order 1–10; a value of 3.4e38 once overflowed the network and was reported as a demodulation
/// divide-by-zero far from its cause.
pub const MAX_ABS_LATENT: f32 = 1e4;

/// [`check_input`] for latents: also every |value| ≤ [`MAX_ABS_LATENT`].
pub fn check_latent(what: &str, values: &[f32], expected: usize) -> Result<(), GenerateError> {
    check_input(what, values, expected)?;
    if let Some(index) = values.iter().position(|v| v.abs() > MAX_ABS_LATENT) {
        return Err(GenerateError::OutOfRange { what: what.into(), index, value: values[index], limit: MAX_ABS_LATENT });
    }
    Ok(())
}

/// Validates a request's shapes and values for a model with `latent_dim` and `n_latent`.
pub fn validate_request(req: &Request, latent_dim: usize, n_latent: usize) -> Result<(), GenerateError> {
    if req.batch == 0 {
        return Err(GenerateError::EmptyBatch);
    }
    let b = req.batch;
    let check_mix = |mix: &Option<Mix>, what: &str| -> Result<(), GenerateError> {
        if let Some(m) = mix {
            check_latent(what, &m.other, b * latent_dim)?;
            if m.inject_index == 0 || m.inject_index >= n_latent {
                return Err(GenerateError::InjectIndex { index: m.inject_index, n_latent });
            }
        }
        Ok(())
    };
    match &req.latents {
        Latents::Z { z, mix } => {
            check_latent("z", z, b * latent_dim)?;
            check_mix(mix, "mixing z")?;
        }
        Latents::W { w, mix } => {
            check_latent("w", w, b * latent_dim)?;
            check_mix(mix, "mixing w")?;
        }
        Latents::WPlus(wp) => check_latent("W+", wp, b * n_latent * latent_dim)?,
    }
    if let Some(t) = &req.truncation {
        check_latent("mean latent", &t.mean, latent_dim)?;
        if !t.psi.is_finite() {
            return Err(GenerateError::NonFinite { what: "truncation psi".into(), index: 0 });
        }
    }
    Ok(())
}

/// Builds W+ `(B, n_latent, d)` from one or two w `(B, d)` (already mapped) and an optional truncation.
pub fn compose_wplus(w: &[f32], mix: Option<(&[f32], usize)>, truncation: Option<&Truncation>, batch: usize, n_latent: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; batch * n_latent * d];
    for b in 0..batch {
        for r in 0..n_latent {
            let src = match mix {
                Some((other, inject)) if r >= inject => &other[b * d..(b + 1) * d],
                _ => &w[b * d..(b + 1) * d],
            };
            let dst = &mut out[(b * n_latent + r) * d..(b * n_latent + r + 1) * d];
            truncate_into(dst, src, truncation);
        }
    }
    out
}

/// Applies truncation row-wise to a W+ `(B, n_latent, d)`.
pub fn truncate_wplus(wplus: &[f32], truncation: Option<&Truncation>, d: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; wplus.len()];
    for (dst, src) in out.chunks_exact_mut(d).zip(wplus.chunks_exact(d)) {
        truncate_into(dst, src, truncation);
    }
    out
}

fn truncate_into(dst: &mut [f32], src: &[f32], truncation: Option<&Truncation>) {
    match truncation {
        Some(t) => {
            for ((o, &x), &m) in dst.iter_mut().zip(src).zip(&t.mean) {
                *o = m + t.psi * (x - m);
            }
        }
        None => dst.copy_from_slice(src),
    }
}

/// Linear interpolation `a + t (b − a)` of two equally long latents.
pub fn lerp(a: &[f32], b: &[f32], t: f32) -> Vec<f32> {
    a.iter().zip(b).map(|(&x, &y)| x + t * (y - x)).collect()
}

/// The mean of `n` mapped latents `(d)` from the project RNG: z rows for seeds `seed, seed + 1, …` mapped by `map`
/// (`(z (m, d), m) → w (m, d)`) in chunks of at most 1024 rows, averaged in f64. One implementation for every caller
/// (the library's cached truncation mean, the CPU backend's tests); the result does not depend on the chunking.
pub fn mean_latent<E>(d: usize, n: usize, seed: u64, mut map: impl FnMut(&[f32], usize) -> Result<Vec<f32>, E>) -> Result<Vec<f32>, E> {
    const CHUNK: usize = 1024;
    let mut sum = vec![0.0f64; d];
    for start in (0..n).step_by(CHUNK) {
        let m = CHUNK.min(n - start);
        let z = crate::rng::z_for_seeds(seed.wrapping_add(start as u64), m, d);
        for row in map(&z, m)?.chunks_exact(d) {
            sum.iter_mut().zip(row).for_each(|(s, &v)| *s += v as f64);
        }
    }
    Ok(sum.into_iter().map(|s| (s / n.max(1) as f64) as f32).collect())
}
