//! Single-op entry points on public `(B, C, J, T)` tensors, for parity tests against goldens and the GPU backend
//! (`modi_gpu::GpuGenerator::op_*`, same contracts and op boundaries).

use super::CpuGenerator;
use super::act::{Finish, from_bcjt, to_bcjt};
use super::kernels::PackedLayer;
use crate::meta::{LayerKind, MOTION_CHANNELS};
use crate::model::LayerWeights;

/// The layer named `name` of the generator's model.
fn layer<'a>(g: &'a CpuGenerator, name: &str) -> Option<(&'a LayerWeights, &'a PackedLayer)> {
    let i = g.model.layers.iter().position(|l| l.spec.name == name)?;
    Some((&g.model.layers[i], &g.packed[i]))
}

/// Style `(B, C)` of layer `name` for W+ `(B, n_latent, d)`.
pub fn style(g: &CpuGenerator, name: &str, wplus: &[f32], batch: usize) -> Option<Vec<f32>> {
    let i = g.model.layers.iter().position(|l| l.spec.name == name)?;
    Some(g.style(i, wplus, batch))
}

/// Keep or up conv `name` on input `(B, C, J_in, T_in)` with style `(B, C)`: returns (pre-demod, output),
/// both `(B, O, J_out, T_out)`.
pub fn conv(g: &CpuGenerator, name: &str, input: &[f32], style: &[f32], batch: usize) -> Option<(Vec<f32>, Vec<f32>)> {
    let (l, p) = layer(g, name)?;
    let meta = &g.model.meta;
    let in_level = if l.spec.kind == LayerKind::Up { l.spec.level - 1 } else { l.spec.level };
    let lv = &meta.levels[in_level];
    let x = from_bcjt(input, batch, l.spec.in_channels, lv.topology.entities, lv.frames);
    let run = |finish| match l.spec.kind {
        LayerKind::Up => g.up_conv(l, p, x.clone(), style, finish),
        _ => g.keep_conv(l, p, x.clone(), style, finish),
    };
    Some((to_bcjt(&run(Finish::No)), to_bcjt(&run(Finish::Now))))
}

/// The tap products of up layer `name` (the `up_conv` op without the overlap-add and blur of `demod`) on input
/// `(B, C, J_coarse, T_coarse)` with style `(B, C)`: `(B, 3, O, J_fine, T_coarse)`.
pub fn up_taps(g: &CpuGenerator, name: &str, input: &[f32], style: &[f32], batch: usize) -> Option<Vec<f32>> {
    let (l, p) = layer(g, name)?;
    if l.spec.kind != LayerKind::Up {
        return None;
    }
    let lv = &g.model.meta.levels[l.spec.level - 1];
    let x = from_bcjt(input, batch, l.spec.in_channels, lv.topology.entities, lv.frames);
    Some(g.up_taps(l, p, &x, style))
}

/// To-motion `name` on input `(B, C, J, T)`, style `(B, C)` and the coarser skip `(B, 4, J_c, T/2)`.
pub fn to_motion(g: &CpuGenerator, name: &str, input: &[f32], style: &[f32], skip: Option<&[f32]>, batch: usize) -> Option<Vec<f32>> {
    let (l, p) = layer(g, name)?;
    let meta = &g.model.meta;
    let lv = &meta.levels[l.spec.level];
    let x = from_bcjt(input, batch, l.spec.in_channels, lv.topology.entities, lv.frames);
    let skip = match (skip, l.spec.level) {
        (Some(s), lvl) if lvl > 0 => {
            let c = &meta.levels[lvl - 1];
            Some(from_bcjt(s, batch, MOTION_CHANNELS, c.topology.entities, c.frames))
        }
        _ => None,
    };
    Some(to_bcjt(&g.to_motion(l, p, &x, style, skip.as_ref())))
}
