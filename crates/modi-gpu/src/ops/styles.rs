//! The styles of every modulated layer at once (`convs.N.conv.modulation`): `s[b, l] = w_{row(l)}[b] · Mᵀ + bias`
//! (`shaders/styles.wgsl`; CPU twin `modi_core::cpu::styles`).

use crate::GpuGenerator;
use crate::buffers::params_buffer;
use crate::kernels::{Dispatch, Kernel, Resource, fits_uniform_block};
use crate::params::StylesParams;

/// All layers' styles `(B, s_total)` into `out` from W+ `(B, n_latent, d)` in `wplus`; also returns the parameter block.
/// Batch 1 takes the `one` entry point, which reads W+ as a uniform block, where it fits one (`wplus` made by
/// `buffers::scratch_uniform`, `n_latent · d ≤ 16384`); otherwise `main`.
pub(crate) fn dispatch(g: &GpuGenerator, batch: usize, wplus: &wgpu::Buffer, out: &wgpu::Buffer) -> (Dispatch, wgpu::Buffer) {
    let p = &g.packed;
    let params = params_buffer(
        &g.device,
        "styles",
        &StylesParams { batch: batch as u32, n_latent: p.n_latent as u32, d4: (p.d / 4) as u32, s4: (p.s_total / 4) as u32 },
    );
    let w = &g.weights;
    let one = batch == 1 && fits_uniform_block(wplus, p.n_latent * p.d / 4);
    let kernel = if one { Kernel::StylesOne } else { Kernel::Styles };
    let d = Dispatch {
        label: "styles".into(),
        kernel,
        bind: g.bind_resources(
            kernel,
            &[
                Resource::Buffer(&params),
                if one { Resource::Uniform(wplus) } else { Resource::Buffer(wplus) },
                Resource::Texture(&w.styles_mt),
                Resource::Buffer(&w.styles_bias),
                Resource::Buffer(&w.styles_rows),
                Resource::Buffer(out),
            ],
        ),
        groups: ((p.s_total / 4).div_ceil(64) as u32, batch.div_ceil(4) as u32),
    };
    (d, params)
}
