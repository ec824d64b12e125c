//! The op-level API: one op of one layer on public `(B, C, J, T)` tensors, each in one submission with one
//! readback, for the parity tests against the CPU backend (`modi_core::cpu::ops`, same contracts) and the goldens.

use modi_core::meta::{LayerKind, MOTION_CHANNELS};

use crate::buffers::{
    WEIGHT_TEXTURE_WIDTH, activation_texture, activation_texture_size, f32_bytes, pad_channels, scratch, scratch_uniform, storage_f32, unpad_channels,
};
use crate::kernels::Dispatch;
use crate::params::{DEMOD_FULL, DEMOD_RAW};
use crate::plan::pre_floats;
use crate::{GpuError, GpuGenerator, ops, shaders};

impl GpuGenerator {
    pub(crate) fn layer_index(&self, name: &str) -> Result<usize, GpuError> {
        self.packed.layers.iter().position(|l| l.name == name).ok_or_else(|| GpuError::UnknownLayer(name.into()))
    }

    pub(crate) fn check_len(what: &str, v: &[f32], expected: usize) -> Result<(), GpuError> {
        if v.len() != expected {
            return Err(GpuError::Shape { what: what.into(), expected, found: v.len() });
        }
        Ok(())
    }

    pub(crate) fn check_op_batch(&self, batch: usize) -> Result<(), GpuError> {
        if batch == 0 || batch > self.chunk {
            return Err(GpuError::Unsupported(format!("op batch {batch} outside 1..={}", self.chunk)));
        }
        Ok(())
    }

    /// Op-level: style `(B, C)` of layer `name` for W+ `(B, n_latent, d)` (computes all layers' styles on the GPU).
    pub fn op_style(&mut self, name: &str, wplus: &[f32], batch: usize) -> Result<Vec<f32>, GpuError> {
        let li = self.layer_index(name)?;
        self.check_op_batch(batch)?;
        let (d, n, s_total) = (self.packed.d, self.packed.n_latent, self.packed.s_total);
        Self::check_len("W+", wplus, batch * n * d)?;
        let l = &self.packed.layers[li];
        let (off, c) = (l.s_offset, l.c_real);
        let all = self.scoped(|g| {
            // Uniform-capable, so batch 1 takes the same `one` entry point as a forward.
            let wp = scratch_uniform(&g.device, "op wplus", wplus.len());
            g.queue.write_buffer(&wp, 0, f32_bytes(wplus));
            let s = scratch(&g.device, "op styles", batch * s_total);
            let (disp, _params) = ops::styles::dispatch(g, batch, &wp, &s);
            g.run_ops(&[disp], &[OpOutput::Buffer(&s, batch * s_total)]).map(|mut v| v.remove(0))
        })?;
        Ok((0..batch).flat_map(|b| all[b * s_total + off..b * s_total + off + c].iter().copied()).collect())
    }

    /// Op-level: keep or up conv `name` on input `(B, C, J_in, T_in)` with style `(B, C)`; returns
    /// (pre-demod, output), both `(B, O, J_out, T_out)` — the same contract as `modi_core::cpu::ops::conv`.
    pub fn op_conv(&mut self, name: &str, input: &[f32], style: &[f32], batch: usize) -> Result<(Vec<f32>, Vec<f32>), GpuError> {
        self.op_conv_variant(name, input, style, batch, None)
    }

    /// [`Self::op_conv`] with a chosen kernel variant (index into [`shaders::CONV`]; `None`: the automatic choice),
    /// so tests can check every variant. A variant that does not fit the layer is an error.
    pub fn op_conv_variant(
        &mut self,
        name: &str,
        input: &[f32],
        style: &[f32],
        batch: usize,
        variant: Option<usize>,
    ) -> Result<(Vec<f32>, Vec<f32>), GpuError> {
        let li = self.layer_index(name)?;
        if let Some(v) = variant {
            let l = &self.packed.layers[li];
            let cv = shaders::CONV.get(v).ok_or_else(|| GpuError::Unsupported(format!("no conv variant {v}")))?;
            let t = if l.kind == LayerKind::Up { l.t_in } else { l.t_out };
            if cv.up != (l.kind == LayerKind::Up) || t % cv.frames != 0 || !l.o.is_multiple_of(cv.channels) {
                return Err(GpuError::Unsupported(format!("conv variant {} does not fit layer {name}", cv.shader.file)));
            }
        }
        self.check_op_batch(batch)?;
        let l = self.packed.layers[li].clone();
        if l.kind == LayerKind::ToMotion {
            return Err(GpuError::Unsupported(format!("{name} is a to-motion layer; use op_to_motion")));
        }
        let in_len = l.c * l.j_in * l.t_in;
        let out_len = l.o * l.j_out * l.t_out;
        Self::check_len("conv input", input, batch * l.c_real * l.j_in * l.t_in)?;
        Self::check_len("style", style, batch * l.c_real)?;
        let input = pad_channels(input, batch, l.c_real, l.c);
        let style = pad_channels(style, batch, l.c_real, l.c);
        let unpad = |v: Vec<f32>| unpad_channels(&v, batch, l.o, l.o_real);
        self.scoped(|g| {
            let x = activation_texture(&g.device, &g.queue, "op x", input.len(), Some(&input));
            let s = storage_f32(&g.device, "op s", &style);
            let pre = activation_texture(&g.device, &g.queue, "op pre", batch * pre_floats(&l), None);
            let raw = scratch(&g.device, "op raw", batch * out_len);
            let out = activation_texture(&g.device, &g.queue, "op out", batch * out_len, None);
            let input = ops::LayerInput { x: &x, x_bstride: in_len, s: &s, s_stride: l.c, s_offset: 0 };
            let [conv, demod] = g.conv_layer(li, batch, input, &pre, (&out, &g.weights.dummy), DEMOD_FULL, variant);
            // A second epilogue in raw mode gives the pre-demod tensor (for up: after the overlap-add and blur).
            let raw_pass = ops::demod::dispatch(g, li, batch, &pre, (&g.weights.dummy_texture, &raw), DEMOD_RAW);
            let disp = [conv, demod, raw_pass];
            let mut r = g.run_ops(&disp, &[OpOutput::Buffer(&raw, batch * out_len), OpOutput::Texture(&out, batch * out_len)])?;
            let o = r.pop().expect("two outputs");
            let p = r.pop().expect("two outputs");
            Ok((unpad(p), unpad(o)))
        })
    }

    /// Op-level: the tap products of up layer `name` (the `up_conv` op alone, before the overlap-add and blur of
    /// `demod`) on input `(B, C, J_coarse, T_coarse)` with style `(B, C)`; returns `(B, 3, O, J_fine, T_coarse)` —
    /// the contract of `modi_core::cpu::ops::up_taps`.
    pub fn op_up_taps(&mut self, name: &str, input: &[f32], style: &[f32], batch: usize) -> Result<Vec<f32>, GpuError> {
        let li = self.layer_index(name)?;
        self.check_op_batch(batch)?;
        let l = self.packed.layers[li].clone();
        if l.kind != LayerKind::Up {
            return Err(GpuError::Unsupported(format!("{name} is not an up layer")));
        }
        Self::check_len("up input", input, batch * l.c_real * l.j_in * l.t_in)?;
        Self::check_len("style", style, batch * l.c_real)?;
        let input = pad_channels(input, batch, l.c_real, l.c);
        let style = pad_channels(style, batch, l.c_real, l.c);
        let taps = self.scoped(|g| {
            let x = activation_texture(&g.device, &g.queue, "op x", input.len(), Some(&input));
            let s = storage_f32(&g.device, "op s", &style);
            let pre = activation_texture(&g.device, &g.queue, "op taps", batch * pre_floats(&l), None);
            let input = ops::LayerInput { x: &x, x_bstride: l.c * l.j_in * l.t_in, s: &s, s_stride: l.c, s_offset: 0 };
            let disp = ops::up_conv::dispatch(g, li, batch, input, &pre, None);
            g.run_ops(&[disp], &[OpOutput::Texture(&pre, batch * pre_floats(&l))]).map(|mut v| v.remove(0))
        })?;
        // (B, 3, O_pad, J, T) → (B, 3, O, J, T): the padding is per tap.
        Ok(unpad_channels(&taps, 3 * batch, l.o, l.o_real))
    }

    /// Op-level: to-motion `name` on input `(B, C, J, T)`, style `(B, C)` and, for levels > 0, the coarser skip
    /// `(B, 4, J_c, T/2)`; returns `(B, 4, J, T)` — the contract of `modi_core::cpu::ops::to_motion`.
    pub fn op_to_motion(&mut self, name: &str, input: &[f32], style: &[f32], skip: Option<&[f32]>, batch: usize) -> Result<Vec<f32>, GpuError> {
        let li = self.layer_index(name)?;
        self.check_op_batch(batch)?;
        let l = self.packed.layers[li].clone();
        if l.kind != LayerKind::ToMotion {
            return Err(GpuError::Unsupported(format!("{name} is not a to-motion layer; use op_conv")));
        }
        let in_len = l.c * l.j_in * l.t_in;
        let out_len = MOTION_CHANNELS * l.j_out * l.t_out;
        Self::check_len("to-motion input", input, batch * l.c_real * l.j_in * l.t_in)?;
        Self::check_len("style", style, batch * l.c_real)?;
        let input = pad_channels(input, batch, l.c_real, l.c);
        let style = pad_channels(style, batch, l.c_real, l.c);
        let skip = if l.level > 0 { skip } else { None };
        if let Some(sk) = skip {
            let c = &self.model.meta.levels[l.level - 1];
            Self::check_len("skip", sk, batch * MOTION_CHANNELS * c.topology.entities * c.frames)?;
        }
        self.scoped(|g| {
            let x = activation_texture(&g.device, &g.queue, "op x", input.len(), Some(&input));
            let s = storage_f32(&g.device, "op s", &style);
            let sk = skip.map(|v| storage_f32(&g.device, "op skip", v));
            let out = scratch(&g.device, "op out", batch * out_len);
            let input = ops::LayerInput { x: &x, x_bstride: in_len, s: &s, s_stride: l.c, s_offset: 0 };
            let disp = ops::to_motion::dispatch(g, li, batch, input, sk.as_ref(), &out);
            g.run_ops(&[disp], &[OpOutput::Buffer(&out, batch * out_len)]).map(|mut v| v.remove(0))
        })
    }

    /// Runs dispatches in one submission and reads back the first floats of the given buffers and activation
    /// textures (one readback buffer).
    pub(crate) fn run_ops(&self, disp: &[Dispatch], outputs: &[OpOutput<'_>]) -> Result<Vec<Vec<f32>>, GpuError> {
        // Each output's region of the readback: a buffer's floats, or an activation texture's whole rows; regions
        // start at multiples of 256 bytes (copy alignment).
        let region = |o: &OpOutput<'_>| match *o {
            OpOutput::Buffer(_, len) => len.div_ceil(64) * 64,
            OpOutput::Texture(_, len) => activation_texture_size(len).1 * WEIGHT_TEXTURE_WIDTH * 4,
        };
        let total: usize = outputs.iter().map(region).sum();
        let readback = self.readback_buffer(total)?;
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("op") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("op"), timestamp_writes: None });
            self.record_dispatches(&mut pass, disp, None);
        }
        let mut off = 0;
        for o in outputs {
            match *o {
                OpOutput::Buffer(buf, len) => enc.copy_buffer_to_buffer(buf, 0, &readback, (off * 4) as u64, (len * 4) as u64),
                OpOutput::Texture(view, len) => {
                    let (width, rows) = activation_texture_size(len);
                    enc.copy_texture_to_buffer(
                        view.texture().as_image_copy(),
                        wgpu::TexelCopyBufferInfo {
                            buffer: &readback,
                            layout: wgpu::TexelCopyBufferLayout {
                                offset: (off * 4) as u64,
                                bytes_per_row: Some((width * 16) as u32),
                                rows_per_image: None,
                            },
                        },
                        wgpu::Extent3d { width: width as u32, height: rows as u32, depth_or_array_layers: 1 },
                    );
                }
            }
            off += region(o);
        }
        let data = self.finish_and_read(enc, &readback, total)?;
        let mut out = Vec::new();
        let mut off = 0;
        for o in outputs {
            let len = match *o {
                OpOutput::Buffer(_, len) | OpOutput::Texture(_, len) => len,
            };
            out.push(data[off..off + len].to_vec());
            off += region(o);
        }
        Ok(out)
    }
}

/// One result [`GpuGenerator::run_ops`] reads back: the first `len` floats of a buffer or of an activation texture.
pub(crate) enum OpOutput<'a> {
    Buffer(&'a wgpu::Buffer, usize),
    Texture(&'a wgpu::TextureView, usize),
}
