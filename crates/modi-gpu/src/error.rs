//! The GPU backend's error type (and its conversion into the backend-independent [`GenerateError`]).

use modi_core::latent::GenerateError;

/// Errors of the GPU backend.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (backends tried: {backends}; {reason}). Choose others with WGPU_BACKEND \
         (vulkan, metal, dx12, gl); on Linux without a GPU install lavapipe (apt-get install mesa-vulkan-drivers). \
         The CPU backend is still available."
    )]
    NoAdapter { backends: String, reason: String },
    #[error("requesting a device from adapter {adapter} failed: {reason}")]
    Device { adapter: String, reason: String },
    #[error("model not supported by the GPU backend: {0}")]
    Unsupported(String),
    #[error("no layer named {0:?} in the model")]
    UnknownLayer(String),
    #[error("{what}: expected {expected} values, found {found}")]
    Shape { what: String, expected: usize, found: usize },
    #[error("GPU runtime error: {0}")]
    Runtime(String),
}

impl From<GpuError> for GenerateError {
    fn from(e: GpuError) -> Self {
        GenerateError::Gpu(Box::new(e))
    }
}
