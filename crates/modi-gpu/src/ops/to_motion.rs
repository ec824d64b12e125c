//! To-motion layer (`to_xyz*`): U = 1 modulated conv to the 4 motion channels, bias, plus the coarser level's output
//! upsampled ×2 in time (FIR [1,3,3,1]/4) and unpooled (`shaders/to_motion.wgsl`; CPU twin
//! `modi_core::cpu::to_motion`).

use crate::GpuGenerator;
use crate::buffers::params_buffer;
use crate::kernels::{Dispatch, Kernel, Resource};
use crate::params::ToMotionParams;

use super::LayerInput;

/// To-motion layer `li` from `input` (and `skip` `(B, 4, J_c, T/2)` at levels > 0) into `out` `(B, 4, J, T)`.
pub(crate) fn dispatch(
    g: &GpuGenerator,
    li: usize,
    batch: usize,
    input: LayerInput<'_>,
    skip: Option<&wgpu::Buffer>,
    out: &wgpu::Buffer,
) -> Dispatch {
    let l = &g.packed.layers[li];
    let wb = &g.weights.layers[li];
    let (jc, tc) = if l.level > 0 {
        let c = &g.model.meta.levels[l.level - 1];
        (c.topology.entities, c.frames)
    } else {
        (0, 0)
    };
    let has_skip = skip.is_some() && l.level > 0;
    let params = params_buffer(
        &g.device,
        &l.name,
        &ToMotionParams {
            c: l.c as u32,
            j: l.j_out as u32,
            t: l.t_out as u32,
            t4: (l.t_out / 4) as u32,
            s_stride: input.s_stride as u32,
            s_offset: input.s_offset as u32,
            has_skip: has_skip as u32,
            jc: jc as u32,
            tc: tc as u32,
            replicate: (g.model.meta.time_padding() == modi_core::meta::TimePadding::Replicate) as u32,
            ..Default::default()
        },
    );
    let skip_buf = match skip {
        Some(b) if has_skip => b,
        _ => &g.weights.dummy,
    };
    Dispatch {
        label: l.name.clone(),
        kernel: Kernel::ToMotion,
        bind: g.bind_resources(
            Kernel::ToMotion,
            &[
                Resource::Buffer(&params),
                Resource::Texture(input.x),
                Resource::Buffer(input.s),
                Resource::Texture(&wb.weight),
                Resource::Buffer(&wb.bias),
                Resource::Buffer(&wb.table),
                Resource::Buffer(skip_buf),
                Resource::Buffer(out),
            ],
        ),
        groups: ((l.j_out * l.t_out / 4).div_ceil(64) as u32, batch as u32),
    }
}
