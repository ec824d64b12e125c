//! MoDi generator core: the model file (docs/MODEL_FORMAT.md), the skeleton hierarchy, latents and the project RNG,
//! and the plain-Rust CPU backend, which is both the oracle of the GPU backend and the production path where no GPU
//! exists. This crate does not depend on wgpu.
//!
//! Tensor layout conventions: generator activations and outputs are `(B, C, J, T)` (batch, channels, entities,
//! frames), float32, C order; latents are `(B, latent_dim)` (z, w) or `(B, n_latent, latent_dim)` (W+).

pub mod bench;
pub mod builder;
pub mod cpu;
pub mod discriminator;
pub mod encoder;
pub mod hierarchy;
pub mod io;
pub mod latent;
pub mod meta;
pub mod model;
/// The plain f64 reference of the generator, the oracle of the backends' tests (feature `reference`).
#[cfg(any(test, feature = "reference"))]
pub mod reference;
pub mod rng;

pub use discriminator::{Discriminator, DiscriminatorMeta};
pub use encoder::{Encoder, EncoderMeta, FrameMask};
pub use hierarchy::{LevelTopology, build_hierarchy};
pub use meta::{LayerKind, LayerSpec, ModelMeta};
pub use model::{Model, ModelError};
