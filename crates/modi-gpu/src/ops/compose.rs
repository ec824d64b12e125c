//! W+ composition (`shaders/compose.wgsl`; CPU twin `modi_core::latent::compose_wplus`): broadcast w over the
//! latent rows, style mixing from `inject` on, truncation `mean + ψ (w − mean)`; or W+ passed through.

use crate::GpuGenerator;
use crate::buffers::params_buffer;
use crate::kernels::{Dispatch, Kernel};
use crate::params::{COMPOSE_FROM_W, ComposeParams};

/// Composition of `batch` motions from `latent_in` (`(2B, d)` w rows or `(B, n_latent, d)` W+) into `wplus`; the
/// returned parameter block is rewritten per request (mode, mixing index, truncation).
pub(crate) fn dispatch(g: &GpuGenerator, batch: usize, latent_in: &wgpu::Buffer, wplus: &wgpu::Buffer) -> (Dispatch, wgpu::Buffer) {
    let (d, n) = (g.packed.d, g.packed.n_latent);
    let params = params_buffer(
        &g.device,
        "compose",
        &ComposeParams { batch: batch as u32, n_latent: n as u32, d4: (d / 4) as u32, mode: COMPOSE_FROM_W, inject: n as u32, ..Default::default() },
    );
    let disp = Dispatch {
        label: "compose".into(),
        kernel: Kernel::Compose,
        bind: g.bind(Kernel::Compose, &[&params, latent_in, &g.weights.mean, wplus]),
        groups: ((d / 4).div_ceil(64) as u32, (batch * n) as u32),
    };
    (disp, params)
}
