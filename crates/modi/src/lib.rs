//! # modi — MoDi motion synthesis for Rust tools
//!
//! An embeddable implementation of MoDi (Raab et al., CVPR 2023), the skeleton-aware StyleGAN2-style generator of
//! 3D character motion. Load a model file ([`Model::load`], or the embedded [`default_model`]), open a
//! [`Generator`] on the CPU or a wgpu GPU, and generate normalised motions `(B, 4, J, T)`.
//!
//! ```no_run
//! use modi::{Generator, BackendChoice};
//! let model = modi::default_model()?;
//! let mut g = Generator::new(model, BackendChoice::Auto)?;
//! let out = g.sample_seeds(42, 4, None)?; // 4 motions from seeds 42..45, no truncation
//! assert_eq!(out.motion.len(), 4 * g.model_meta().motion_shape().iter().product::<usize>());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! ## Speed
//! On a 2-core AMD EPYC (Zen 5, AVX-512; 2 threads) the CPU backend generates an official-size motion (10.2 M
//! parameters) in 2.1 ms at B = 1, 823 motions/s at B = 16 and 967 at B = 256: 31.8× and 101× the fastest path
//! of the official code (`--conv3fast` at B = 1, `--conv3` at B = 16) timed in the same `modi bench` run; the
//! README's "Speed" section has the table, the bandwidth floor and FMA peak it is compared to, and the other
//! machines measured. For batches of one where the weights' bytes bound the time, [`BackendChoice::CpuF16`]
//! (opt-in f16 weights, 1.3e-3 relative error) halves what is read: 1.65 ms at B = 1 in the same run. On a 2-core
//! AMD EPYC with AVX2 only (Zen 3) the CPU backend took 2.9 ms at B = 1 (24.7× the official fast path of the same
//! run; 2.5–2.8 ms with f16 weights), 514 motions/s at B = 16 (89× the official code) and 490 at B = 256.

pub mod generator;
pub mod invert;
pub mod motion;
pub mod npy;

pub use generator::{BackendChoice, Generator, GeneratorError, MEAN_LATENT_SAMPLES, MEAN_LATENT_SEED};
pub use modi_core as core;
pub use modi_core::latent::{Backend, GenerateError, Latents, Mix, Request, Synthesis, Truncation};
pub use modi_core::{
    Discriminator, DiscriminatorMeta, Encoder, EncoderMeta, FrameMask, Model, ModelError, ModelMeta, builder, discriminator, encoder, hierarchy,
    meta, rng,
};
#[cfg(feature = "gpu")]
pub use modi_gpu as gpu;

/// Whether this build embeds a default model (`assets/default.modi.safetensors` existed at build time).
pub const HAS_DEFAULT_MODEL: bool = cfg!(modi_default_model);

#[cfg(modi_default_model)]
static DEFAULT_MODEL_BYTES: &[u8] = include_bytes!(env!("MODI_DEFAULT_MODEL"));

/// The bytes of the embedded default model, if this build has one.
pub fn default_model_bytes() -> Option<&'static [u8]> {
    #[cfg(modi_default_model)]
    {
        Some(DEFAULT_MODEL_BYTES)
    }
    #[cfg(not(modi_default_model))]
    {
        None
    }
}

/// Loads the embedded default model (trained on the Bandai Namco Research Motion Dataset, CC BY-NC 4.0: see
/// `assets/README.md`).
pub fn default_model() -> Result<Model, ModelError> {
    match default_model_bytes() {
        Some(b) => Model::from_bytes(b, "<embedded default model>"),
        None => Err(ModelError::Invalid {
            file: "<embedded default model>".into(),
            problems: vec![
                "this build has no embedded default model (assets/default.modi.safetensors was missing at build time and MODI_DEFAULT_MODEL_PATH unset); pass --model".into(),
            ],
        }),
    }
}
