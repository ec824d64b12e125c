//! The encoder's plain (unmodulated) skeletal conv (`Discriminator.convs`; `shaders/skel_conv.wgsl`; CPU twin
//! `modi_core::cpu::encoder::skel_conv`): from-motion and keep convs with bias + leaky ReLU, the blur + stride-2
//! down conv with the residual `(main + skip)/√2`, and the 1×1 skip.

use modi_core::encoder::SkelConvKind;

use crate::GpuGenerator;
use crate::buffers::params_buffer;
use crate::encoder::EncoderConv;
use crate::kernels::{Dispatch, Kernel, Resource};
use crate::params::{FLAG_BIAS_LRELU, FLAG_RESIDUAL, SkelConvParams};

/// Output channels rounded up to a multiple of 4 (the kernel writes channel quads).
pub(crate) fn up4(n: usize) -> usize {
    n.div_ceil(4) * 4
}

/// Conv `c` of `batch` motions from `x` into `y`; `residual` is the skip branch for a down conv (else unused).
/// Returns the dispatch and its parameter block.
pub(crate) fn dispatch(
    g: &GpuGenerator,
    c: &EncoderConv,
    batch: usize,
    x: &wgpu::Buffer,
    residual: &wgpu::Buffer,
    y: &wgpu::Buffer,
) -> (Dispatch, wgpu::Buffer) {
    let s = &c.spec;
    let (mode, flags) = match s.kind {
        SkelConvKind::FromMotion | SkelConvKind::Keep => (0, FLAG_BIAS_LRELU),
        SkelConvKind::Down => (1, FLAG_BIAS_LRELU | FLAG_RESIDUAL),
        SkelConvKind::Skip => (2, 0),
    };
    let params = SkelConvParams {
        c: s.in_channels as u32,
        o: s.out_channels as u32,
        o4: up4(s.out_channels) as u32,
        j_in: s.in_entities as u32,
        j_out: s.out_entities as u32,
        t_in: s.in_frames as u32,
        t_out: s.out_frames() as u32,
        u: s.kernel as u32,
        mode,
        flags,
        edge_base: c.edge_base,
        _pad: 0,
    };
    let pb = params_buffer(&g.device, &s.name, &params);
    let bias = if s.has_bias() { &c.bias } else { &g.weights.dummy };
    let d = Dispatch {
        label: format!("{} ({:?})", s.name, s.kind),
        kernel: Kernel::SkelConv,
        bind: g.bind_resources(
            Kernel::SkelConv,
            &[
                Resource::Buffer(&pb),
                Resource::Buffer(x),
                Resource::Texture(&c.weight),
                Resource::Buffer(&c.table),
                Resource::Buffer(bias),
                Resource::Buffer(residual),
                Resource::Buffer(y),
            ],
        ),
        groups: ((s.out_entities * up4(s.out_channels) / 4 * s.out_frames() / 4).div_ceil(g.kernels.workgroup as usize) as u32, batch as u32),
    };
    (d, pb)
}
