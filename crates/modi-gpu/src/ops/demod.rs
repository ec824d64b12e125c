//! The conv epilogue (`shaders/demod.wgsl`; CPU twin `modi_core::cpu::demod`): for up layers first
//! `z[2t+u] += P[u][t]` (length 2T+1; replicate padding also adds the edge frames' taps at t = −1 and T) and the
//! [1,3,3,1]/4 blur, then data demodulation (each (b, o) map divided by
//! its unbiased std over (J, T), no epsilon), bias and `lrelu_0.2 · √2`. `DEMOD_RAW` stops after the blur.

use crate::GpuGenerator;
use crate::buffers::params_buffer;
use crate::kernels::{Dispatch, Kernel, Resource};
use crate::params::{DEMOD_KEEP, DEMOD_REPLICATE, DEMOD_UP, DemodParams};

/// The epilogue of keep or up layer `li` on the activation texture `pre` (keep `(B, O, J, T)`, up
/// `(B, 3, O, J, T/2)`): with `DEMOD_FULL`, the activation `(B, O, J, T)` into the activation texture `out`;
/// with `DEMOD_RAW`, the pre-demod tensor `(B, O, J, T)` into the buffer `raw` (parity tests). The output the
/// mode does not write may be any texture / buffer.
pub(crate) fn dispatch(
    g: &GpuGenerator,
    li: usize,
    batch: usize,
    pre: &wgpu::TextureView,
    (out, raw): (&wgpu::TextureView, &wgpu::Buffer),
    flags: u32,
) -> Dispatch {
    let l = &g.packed.layers[li];
    let up = l.kind == modi_core::meta::LayerKind::Up;
    let replicate = up && g.model.meta.time_padding() == modi_core::meta::TimePadding::Replicate;
    let params = params_buffer(
        &g.device,
        "demod",
        &DemodParams {
            o: l.o as u32,
            j: l.j_out as u32,
            t: l.t_out as u32,
            mode: if up { DEMOD_UP } else { DEMOD_KEEP },
            flags: flags | if replicate { DEMOD_REPLICATE } else { 0 },
            batch: batch as u32,
            o_real: l.o_real as u32,
            _p2: 0,
        },
    );
    Dispatch {
        label: format!("{} (demod)", l.name),
        kernel: Kernel::Demod,
        bind: g.bind_resources(
            Kernel::Demod,
            &[
                Resource::Buffer(&params),
                Resource::Texture(pre),
                Resource::Buffer(&g.weights.layers[li].bias),
                Resource::Buffer(raw),
                Resource::Texture(out),
            ],
        ),
        groups: ((batch * l.o).div_ceil(g.kernels.workgroup as usize) as u32, 1),
    }
}
