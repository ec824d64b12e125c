//! The forward plan of one chunk size: every buffer, parameter block and bind group of the mapping, the W+
//! composition and the synthesis network, built once by chaining the op builders of [`crate::ops`].

use modi_core::meta::{LayerKind, MOTION_CHANNELS};

use crate::buffers::{activation_texture, scratch, scratch_uniform};
use crate::kernels::Dispatch;
use crate::pack::{PackedLayer, PackedModel};
use crate::params::DEMOD_FULL;
use crate::{GpuGenerator, ops};

/// Buffers, parameters and bind groups for one chunk size.
pub(crate) struct Plan {
    pub(crate) batch: usize,
    /// (2B, d) z rows (first latent, then the mixing latent).
    pub(crate) z: wgpu::Buffer,
    /// Mapping output / W-mode input `(2B, d)`, or W+-mode input `(B, n_latent, d)`.
    pub(crate) latent_in: wgpu::Buffer,
    /// (B, n_latent, d).
    pub(crate) wplus: wgpu::Buffer,
    /// Per level, the to-motion output (B, 4, J_l, T_l).
    pub(crate) motions: Vec<wgpu::Buffer>,
    pub(crate) map_params: Vec<wgpu::Buffer>,
    pub(crate) compose_params: wgpu::Buffer,
    /// The mapping for several rows, and for one row (batch 1 without mixing; empty for larger chunks): pick with
    /// [`Plan::mapping_for`].
    pub(crate) mapping: Vec<Dispatch>,
    pub(crate) mapping_row: Vec<Dispatch>,
    pub(crate) compose: Dispatch,
    pub(crate) synth: Vec<Dispatch>,
}

impl Plan {
    /// The mapping's dispatches for `rows` rows (the request's motions, twice that with style mixing).
    pub(crate) fn mapping_for(&self, rows: usize) -> &[Dispatch] {
        if rows == 1 { &self.mapping_row } else { &self.mapping }
    }
}

impl GpuGenerator {
    /// Builds (once per chunk size) the buffers and bind groups of a full forward for `batch` motions.
    pub(crate) fn make_plan(&self, batch: usize) -> Plan {
        let meta = &self.model.meta;
        let p = &self.packed;
        let (d, n) = (p.d, p.n_latent);
        let dev = &self.device;
        // Inputs of the one-row kernels (mapping, styles, conv1 on the constant) may be read as uniform blocks.
        let z = scratch_uniform(dev, "z", 2 * batch * d);
        let m1 = scratch_uniform(dev, "map1", 2 * batch * d);
        let m2 = scratch_uniform(dev, "map2", 2 * batch * d);
        let latent_in = scratch(dev, "latent_in", batch * n * d);
        let wplus = scratch_uniform(dev, "wplus", batch * n * d);
        let styles = scratch_uniform(dev, "styles", batch * p.s_total);
        // Activations and the convs' pre-demod outputs live in activation textures (buffers::activation_texture).
        let act_len = activation_floats_per_motion(meta, p);
        let act_a = activation_texture(dev, &self.queue, "act_a", batch * act_len, None);
        let act_b = activation_texture(dev, &self.queue, "act_b", batch * act_len, None);
        let pre = activation_texture(dev, &self.queue, "pre", batch * pre_floats_per_motion(p), None);
        let motions: Vec<wgpu::Buffer> =
            meta.levels.iter().map(|l| scratch(dev, "motion", batch * MOTION_CHANNELS * l.topology.entities * l.frames)).collect();

        // Mapping, layer by layer: z -> m1 -> m2 -> ... -> latent_in. (A single fused dispatch keeping the rows in
        // workgroup memory was measured 1.4-2x slower on lavapipe: its workgroup-memory loads are slow.)
        let (mapping, mapping_row, map_params) = ops::linear::mapping(self, batch, &z, [&m1, &m2], &latent_in);
        let (compose, compose_params) = ops::compose::dispatch(self, batch, &latent_in, &wplus);
        let (styles_dispatch, _) = ops::styles::dispatch(self, batch, &wplus, &styles);
        let mut synth = vec![styles_dispatch];
        // Which buffer holds the current activation: None = the constant input.
        let mut cur: Option<bool> = None; // Some(false) = act_a, Some(true) = act_b
        for (li, l) in p.layers.iter().enumerate() {
            let (x, x_bstride) = match cur {
                None => (&act_b, 0), // conv1 reads the constant through K
                Some(false) => (&act_a, l.c * l.j_in * l.t_in),
                Some(true) => (&act_b, l.c * l.j_in * l.t_in),
            };
            let input = ops::LayerInput { x, x_bstride, s: &styles, s_stride: p.s_total, s_offset: l.s_offset };
            match l.kind {
                LayerKind::Keep if cur.is_none() => {
                    // conv1 on the constant: pre = s · K (linear.wgsl), then demod.
                    synth.push(ops::linear::conv1(self, batch, &styles, &pre).0);
                    synth.push(ops::demod::dispatch(self, li, batch, &pre, (&act_a, &self.weights.dummy), DEMOD_FULL));
                    cur = Some(false);
                }
                LayerKind::Keep | LayerKind::Up => {
                    let next = !cur.unwrap_or(true);
                    let out = if next { &act_b } else { &act_a };
                    synth.extend(self.conv_layer(li, batch, input, &pre, (out, &self.weights.dummy), DEMOD_FULL, None));
                    cur = Some(next);
                }
                LayerKind::ToMotion => {
                    let skip = if l.level > 0 { Some(&motions[l.level - 1]) } else { None };
                    synth.push(ops::to_motion::dispatch(self, li, batch, input, skip, &motions[l.level]));
                }
            }
        }
        Plan { batch, z, latent_in, wplus, motions, map_params, compose_params, mapping, mapping_row, compose, synth }
    }

    pub(crate) fn ensure_plan(&mut self, batch: usize) {
        if !self.plans.contains_key(&batch) {
            let plan = self.make_plan(batch);
            self.plans.insert(batch, plan);
        }
    }

    /// The two dispatches of keep or up layer `li`: its conv from `input` into the activation texture `pre`, then
    /// the epilogue into `out` (the activation texture with `DEMOD_FULL`, the buffer with `DEMOD_RAW`, see
    /// [`ops::demod::dispatch`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn conv_layer(
        &self,
        li: usize,
        batch: usize,
        input: ops::LayerInput<'_>,
        pre: &wgpu::TextureView,
        out: (&wgpu::TextureView, &wgpu::Buffer),
        demod_flags: u32,
        force_variant: Option<usize>,
    ) -> [Dispatch; 2] {
        let conv = match self.packed.layers[li].kind {
            LayerKind::Up => ops::up_conv::dispatch(self, li, batch, input, pre, force_variant),
            _ => ops::keep_conv::dispatch(self, li, batch, input, pre, force_variant),
        };
        [conv, ops::demod::dispatch(self, li, batch, pre, out, demod_flags)]
    }
}

/// Floats of the `pre` scratch one motion needs for a layer: keep `O·J·T`, up `3·O·J_f·T_c`.
pub(crate) fn pre_floats(l: &PackedLayer) -> usize {
    match l.kind {
        LayerKind::Keep => l.o * l.j_out * l.t_out,
        LayerKind::Up => 3 * l.o * l.j_out * l.t_in,
        LayerKind::ToMotion => 0,
    }
}

pub(crate) fn pre_floats_per_motion(p: &PackedModel) -> usize {
    p.layers.iter().map(pre_floats).max().unwrap_or(0)
}

/// The largest activation `(C, J, T)` of one motion, in floats.
pub(crate) fn activation_floats_per_motion(meta: &modi_core::ModelMeta, p: &PackedModel) -> usize {
    meta.levels.iter().zip(&p.level_channels).map(|(l, c)| c * l.topology.entities * l.frames).max().unwrap_or(0)
}

/// The largest activation texture one motion needs (an activation or a conv's pre-demod output), in floats.
pub(crate) fn texture_floats_per_motion(meta: &modi_core::ModelMeta, p: &PackedModel) -> usize {
    activation_floats_per_motion(meta, p).max(pre_floats_per_motion(p))
}

/// The largest storage binding one motion needs, in floats: W+, the mapping rows, the styles, the finest motion
/// (activations are textures: [`texture_floats_per_motion`]).
pub(crate) fn max_binding_floats_per_motion(meta: &modi_core::ModelMeta, p: &PackedModel) -> usize {
    let motion = MOTION_CHANNELS * meta.finest().topology.entities * meta.finest().frames;
    [p.n_latent * p.d, 2 * p.d, p.s_total, motion].into_iter().max().unwrap_or(1)
}
