//! The register-blocked conv kernels shared by [`super::keep_conv`] and [`super::up_conv`]: which generated variant
//! (`shaders/generated/{keep,up}_conv_t{TB}_o{OB}.wgsl`) a layer uses, and its dispatch.

use crate::buffers::params_buffer;
use crate::kernels::{Dispatch, Kernel, Resource};
use crate::params::ConvParams;
use crate::{GpuGenerator, shaders};

use super::LayerInput;

/// Invocations a conv dispatch should keep at least, so a batch still spreads over several workgroups and cores
/// (override: `MODI_GPU_MIN_INVOCATIONS`).
fn min_invocations() -> usize {
    std::env::var("MODI_GPU_MIN_INVOCATIONS").ok().and_then(|v| v.parse().ok()).unwrap_or(64)
}

/// The conv kernel for a layer with `t` (input) frames, `o` output channels and `j` output entities at batch size
/// `batch`: the most frames per invocation dividing `t`, then the most channels dividing `o` (at most
/// `MODI_GPU_MAX_OB`, default 32) that still leave [`min_invocations`] invocations; larger register blocks need fewer
/// loads per multiply-add, which is what limits CPU adapters.
pub(crate) fn choose(up: bool, t: usize, o: usize, j: usize, batch: usize) -> usize {
    let cap: usize = std::env::var("MODI_GPU_MAX_OB").ok().and_then(|v| v.parse().ok()).unwrap_or(32);
    let mut fits: Vec<usize> = (0..shaders::CONV.len())
        .filter(|&i| {
            let v = &shaders::CONV[i];
            v.up == up && t.is_multiple_of(v.frames) && o.is_multiple_of(v.channels) && (v.channels <= cap || v.channels == 4)
        })
        .collect();
    fits.sort_by_key(|&i| std::cmp::Reverse((shaders::CONV[i].frames, shaders::CONV[i].channels)));
    let invocations = |i: usize| {
        let v = &shaders::CONV[i];
        (if up { 3 } else { 1 }) * o / v.channels * j * t / v.frames * batch
    };
    fits.iter()
        .copied()
        .find(|&i| invocations(i) >= min_invocations())
        .or_else(|| fits.iter().copied().max_by_key(|&i| invocations(i)))
        .expect("the 4-frame, 4-channel variant always fits")
}

/// The conv dispatch of layer `li` (keep or up) from `input` into the activation texture `pre`, with kernel
/// `force_variant` or the automatic choice.
pub(crate) fn dispatch(
    g: &GpuGenerator,
    li: usize,
    batch: usize,
    input: LayerInput<'_>,
    pre: &wgpu::TextureView,
    force_variant: Option<usize>,
) -> Dispatch {
    let l = &g.packed.layers[li];
    let wb = &g.weights.layers[li];
    let up = l.kind == modi_core::meta::LayerKind::Up;
    let t = if up { l.t_in } else { l.t_out };
    let variant = force_variant.unwrap_or_else(|| choose(up, t, l.o, l.j_out, batch));
    let (tb, ob) = (shaders::CONV[variant].frames, shaders::CONV[variant].channels);
    let params = params_buffer(
        &g.device,
        &l.name,
        &ConvParams {
            c: l.c as u32,
            o4: (l.o / 4) as u32,
            j_out: l.j_out as u32,
            j_in: l.j_in as u32,
            t: t as u32,
            tblocks: (t / tb) as u32,
            x_bstride: input.x_bstride as u32,
            s_stride: input.s_stride as u32,
            s_offset: input.s_offset as u32,
            replicate: (g.model.meta.time_padding() == modi_core::meta::TimePadding::Replicate) as u32,
            ..Default::default()
        },
    );
    let kernel = Kernel::Conv(variant);
    let threads = if up { 3 } else { 1 } * l.o / ob * l.j_out * t / tb;
    Dispatch {
        label: format!("{} ({})", l.name, if up { "up" } else { "keep" }),
        kernel,
        bind: g.bind_resources(
            kernel,
            &[
                Resource::Buffer(&params),
                Resource::Texture(input.x),
                Resource::Buffer(input.s),
                Resource::Texture(&wb.weight),
                Resource::Buffer(&wb.table),
                Resource::Texture(pre),
            ],
        ),
        groups: (threads.div_ceil(g.kernels.workgroup as usize) as u32, batch as u32),
    }
}
