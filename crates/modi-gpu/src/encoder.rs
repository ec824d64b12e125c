//! The encoder E on the GPU (docs/MODEL_FORMAT.md §6): `skel_conv.wgsl` for every plain skeletal conv (from-motion,
//! keep, blur + stride-2 down conv with the residual fused, 1×1 skip) and `linear.wgsl` for the two predictor layers.
//!
//! Weights are uploaded on the first `encode` (a generator-only user never pays for them). A predictor layer whose
//! transposed weight exceeds one storage binding (the official 7168 × 7168 is 205 MB, the WebGPU default binding is
//! 128 MiB) is split into column pieces that write their columns of one output buffer. An encode is one submission
//! and one readback per chunk of at most `chunk` motions. Activations use the public `(B, C, J, T)` layout, so the
//! stop level's output is the flattened predictor input as it stands.

use std::collections::HashMap;

use modi_core::encoder::{Encoder, FrameMask, SkelConvKind, SkelConvSpec, SkelConvWeights, flat_size};
use modi_core::latent::{GenerateError, validate_encode};

use crate::buffers::{WEIGHT_TEXTURE_WIDTH, params_buffer, scratch, scratch_uniform, storage_f32, storage_u32, weight_texture};
use crate::kernels::Dispatch;
use crate::ops::skel_conv::up4;
use crate::params::{LINEAR_LRELU, LinearParams};
use crate::{GpuError, GpuGenerator, ops};

/// One encoder conv's weights on the device.
pub(crate) struct EncoderConv {
    pub(crate) spec: SkelConvSpec,
    /// `(E', U, C, O4)` as a weight texture.
    pub(crate) weight: wgpu::TextureView,
    pub(crate) table: wgpu::Buffer,
    pub(crate) bias: wgpu::Buffer,
    pub(crate) edge_base: u32,
}

/// One column piece of a predictor layer: transposed weight `(K, n)` for output columns `n0 .. n0 + n`.
pub(crate) struct LinearPiece {
    /// `(K, n)` as a weight texture.
    pub(crate) wt: wgpu::TextureView,
    pub(crate) bias: wgpu::Buffer,
    pub(crate) n0: usize,
    pub(crate) n: usize,
}

struct Plan {
    input: wgpu::Buffer,
    /// (B, n_latent·d) output.
    out: wgpu::Buffer,
    dispatches: Vec<Dispatch>,
    /// Keeps the activation buffers alive with the bind groups.
    _buffers: Vec<wgpu::Buffer>,
}

/// The encoder's device state.
pub(crate) struct GpuEncoder {
    convs: Vec<EncoderConv>,
    /// `predictor[0]` (flat → hidden4, leaky ReLU), `predictor[1]` (hidden4 → n_latent·d).
    predictor: [Vec<LinearPiece>; 2],
    flat: usize,
    /// Hidden width rounded up to a multiple of 4 (zero rows / columns).
    hidden4: usize,
    out: usize,
    plans: HashMap<usize, Plan>,
}

/// Splits a linear `(out, in)` weight into transposed column pieces, each at most `max_bytes`; `out_pad` and
/// `in_pad` (≥ out / in, multiples of 4) add zero rows / columns.
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_pieces(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    name: &str,
    w: &[f32],
    b: &[f32],
    out: usize,
    inp: usize,
    out_pad: usize,
    in_pad: usize,
    max_bytes: u64,
) -> Result<Vec<LinearPiece>, GpuError> {
    let cols_per_piece = ((max_bytes / (in_pad as u64 * 4)) as usize / 4 * 4).clamp(4, out_pad);
    let mut pieces = Vec::new();
    let mut n0 = 0;
    while n0 < out_pad {
        let n = cols_per_piece.min(out_pad - n0);
        let mut wt = vec![0.0f32; in_pad * n];
        let mut bias = vec![0.0f32; n];
        for (col, o) in (n0..n0 + n).enumerate() {
            if o < out {
                for k in 0..inp {
                    wt[k * n + col] = w[o * inp + k];
                }
                bias[col] = b[o];
            }
        }
        pieces.push(LinearPiece {
            wt: weight_texture(device, queue, &format!("{name}.weight[{n0}..]"), &wt)?,
            bias: storage_f32(device, &format!("{name}.bias[{n0}..]"), &bias),
            n0,
            n,
        });
        n0 += n;
    }
    Ok(pieces)
}

/// Uploads one plain skeletal conv: `(E, U, O, C)` → `(E', U, C, O4)` with the edges sorted by output entity, and
/// its table (per output entity: first edge, edge count; then each edge's input entity from `edge_base`).
pub(crate) fn upload_skel_conv(device: &wgpu::Device, queue: &wgpu::Queue, c: &SkelConvWeights) -> Result<EncoderConv, GpuError> {
    let s = &c.spec;
    let o4 = up4(s.out_channels);
    let (u_n, c_n, o_n) = (s.kernel, s.in_channels, s.out_channels);
    let mut order: Vec<usize> = (0..c.edges.len()).collect();
    order.sort_by_key(|&e| (c.edges[e].0, e));
    let mut w = vec![0.0f32; order.len() * u_n * c_n * o4];
    for (ne, &e) in order.iter().enumerate() {
        for u in 0..u_n {
            for o in 0..o_n {
                for ci in 0..c_n {
                    w[((ne * u_n + u) * c_n + ci) * o4 + o] = c.weight[((e * u_n + u) * o_n + o) * c_n + ci];
                }
            }
        }
    }
    let mut table = vec![0u32; 2 * s.out_entities];
    for &e in &order {
        table[2 * c.edges[e].0 + 1] += 1;
    }
    let mut start = 0;
    for j in 0..s.out_entities {
        table[2 * j] = start;
        start += table[2 * j + 1];
    }
    let edge_base = table.len() as u32;
    table.extend(order.iter().map(|&e| c.edges[e].1 as u32));
    Ok(EncoderConv {
        spec: s.clone(),
        weight: weight_texture(device, queue, &s.name, &w)?,
        table: storage_u32(device, &s.name, &table),
        bias: storage_f32(device, &s.name, &c.bias),
        edge_base,
    })
}

/// Checks that the GPU conv kernel can run `s` (output frames a multiple of 4, workgroups of `workgroup`
/// invocations within `max_groups`).
pub(crate) fn check_skel_conv(s: &SkelConvSpec, max_groups: usize, workgroup: u32) -> Result<(), GpuError> {
    if !s.out_frames().is_multiple_of(4) {
        return Err(GpuError::Unsupported(format!("{}: {} output frames, the GPU skeletal conv needs a multiple of 4", s.name, s.out_frames())));
    }
    let groups = (s.out_entities * up4(s.out_channels) / 4 * s.out_frames() / 4).div_ceil(workgroup as usize);
    if groups > max_groups {
        return Err(GpuError::Unsupported(format!("{} needs {groups} workgroups, above the limit {max_groups}", s.name)));
    }
    Ok(())
}

impl GpuEncoder {
    fn upload(device: &wgpu::Device, queue: &wgpu::Queue, meta: &modi_core::ModelMeta, enc: &Encoder, max_bytes: u64) -> Result<Self, GpuError> {
        let convs = enc.convs.iter().map(|c| upload_skel_conv(device, queue, c)).collect::<Result<_, _>>()?;
        let flat = flat_size(meta, &enc.meta);
        let hidden = enc.meta.hidden;
        let hidden4 = up4(hidden);
        let out = enc.meta.n_latent * meta.latent_dim;
        let [p0, p1] = &enc.predictor;
        let predictor = [
            linear_pieces(device, queue, "encoder.predictor.0", &p0.weight, &p0.bias, hidden, flat, hidden4, flat, max_bytes)?,
            linear_pieces(device, queue, "encoder.predictor.1", &p1.weight, &p1.bias, out, hidden, out, hidden4, max_bytes)?,
        ];
        Ok(Self { convs, predictor, flat, hidden4, out, plans: HashMap::new() })
    }

    /// Column pieces per predictor layer (for tests of the splitting).
    pub(crate) fn pieces(&self) -> [usize; 2] {
        [self.predictor[0].len(), self.predictor[1].len()]
    }
}

impl GpuGenerator {
    /// The dispatches of a chain of plain skeletal convs (the encoder's, or the discriminator's trunk) on `batch`
    /// motions in `input`, in the order of `modi_core::encoder::trunk_specs`: each skip's output is held until its
    /// block's down conv adds it. Returns the dispatches, the buffers to keep alive and the last output buffer.
    pub(crate) fn skel_conv_chain(
        &self,
        convs: &[EncoderConv],
        batch: usize,
        input: &wgpu::Buffer,
    ) -> (Vec<Dispatch>, Vec<wgpu::Buffer>, wgpu::Buffer) {
        let mut buffers = Vec::new();
        let mut dispatches = Vec::new();
        let mut cur = input.clone();
        let mut skip: Option<wgpu::Buffer> = None;
        for c in convs {
            let s = &c.spec;
            // Uniform-capable: the last one is the predictor's input, which a batch-1 linear reads as a uniform block.
            let y = scratch_uniform(&self.device, &s.name, batch * s.out_channels * s.out_entities * s.out_frames());
            let res = match s.kind {
                SkelConvKind::Down => skip.take().expect("skip precedes its down conv"),
                _ => self.weights.dummy.clone(),
            };
            let (disp, pb) = ops::skel_conv::dispatch(self, c, batch, &cur, &res, &y);
            dispatches.push(disp);
            buffers.push(pb);
            buffers.push(res);
            if s.kind == SkelConvKind::Skip {
                skip = Some(y);
            } else {
                buffers.push(cur);
                cur = y;
            }
        }
        (dispatches, buffers, cur)
    }

    /// The dispatches of one linear layer split into column pieces: `batch` rows of `k` floats in `src` → the
    /// pieces' columns of `dst` (`n_total` columns, a multiple of 4), with `flags` (e.g. leaky ReLU). Returns the
    /// dispatches and their parameter blocks.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn linear_pieces_dispatches(
        &self,
        name: &str,
        batch: usize,
        src: &wgpu::Buffer,
        k: usize,
        pieces: &[LinearPiece],
        dst: &wgpu::Buffer,
        n_total: usize,
        flags: u32,
    ) -> (Vec<Dispatch>, Vec<wgpu::Buffer>) {
        let mut dispatches = Vec::new();
        let mut buffers = Vec::new();
        for piece in pieces {
            let params = LinearParams {
                rows: batch as u32,
                k: k as u32,
                n: piece.n as u32,
                flags,
                x_stride4: (k / 4) as u32,
                x_offset4: 0,
                y_stride4: (n_total / 4) as u32,
                y_offset4: (piece.n0 / 4) as u32,
            };
            let pb = params_buffer(&self.device, name, &params);
            let label = format!("{name}[{}..{}]", piece.n0, piece.n0 + piece.n);
            dispatches.push(ops::linear::dispatch(
                self,
                label,
                &pb,
                (src, &piece.wt, &piece.bias, ops::linear::LinearOut::Buffer(dst)),
                (piece.n, batch, k / 4),
            ));
            buffers.push(pb);
        }
        (dispatches, buffers)
    }

    /// Largest bytes of one predictor weight piece: the device's storage binding limit unless lowered by
    /// [`GpuGenerator::set_encoder_piece_bytes`].
    pub(crate) fn encoder_piece_limit(&self) -> u64 {
        let l = self.device.limits();
        // A piece's weights are one weight texture: at most WEIGHT_TEXTURE_WIDTH × max_texture_dimension_2d vec4s.
        let texture = (WEIGHT_TEXTURE_WIDTH as u64) * u64::from(l.max_texture_dimension_2d) * 16;
        let dev = l.max_storage_buffer_binding_size.min(l.max_buffer_size).min(texture);
        self.encoder_piece_bytes.map_or(dev, |b| b.min(dev))
    }

    /// Lowers the size of the predictor's weight pieces (bytes, ≥ 16), e.g. to exercise the column splitting with
    /// a small model; takes effect on the next upload (drops the uploaded encoder).
    pub fn set_encoder_piece_bytes(&mut self, bytes: u64) {
        self.encoder_piece_bytes = Some(bytes.max(16));
        self.encoder = None;
    }

    /// Column pieces of the two predictor layers as uploaded (uploads the encoder if needed).
    pub fn encoder_pieces(&mut self) -> Result<[usize; 2], GpuError> {
        self.ensure_encoder()?;
        Ok(self.encoder.as_ref().expect("uploaded").pieces())
    }

    fn ensure_encoder(&mut self) -> Result<(), GpuError> {
        if self.encoder.is_some() {
            return Ok(());
        }
        let enc = self.model.encoder.as_ref().ok_or_else(|| GpuError::Unsupported("the model has no encoder".into()))?;
        let limit = self.encoder_piece_limit();
        let max_groups = self.device.limits().max_compute_workgroups_per_dimension as usize;
        for c in &enc.convs {
            check_skel_conv(&c.spec, max_groups, self.kernels.workgroup)?;
        }
        let flat = flat_size(&self.model.meta, &enc.meta);
        if !flat.is_multiple_of(4) || (flat as u64) * 16 > limit {
            return Err(GpuError::Unsupported(format!("encoder flat size {flat} must be a multiple of 4 and fit a storage binding")));
        }
        let dev = self.device.clone();
        let meta = self.model.meta.clone();
        let enc = enc.clone();
        let queue = self.queue.clone();
        let state = self.scoped(|_| GpuEncoder::upload(&dev, &queue, &meta, &enc, limit))?;
        self.encoder = Some(state);
        Ok(())
    }

    fn make_encoder_plan(&self, batch: usize) -> Plan {
        let e = self.encoder.as_ref().expect("uploaded");
        let dev = &self.device;
        let [_, j, t] = self.model.meta.motion_shape();
        let input = scratch(dev, "encoder input", batch * modi_core::meta::MOTION_CHANNELS * j * t);
        let (mut dispatches, mut buffers, cur) = self.skel_conv_chain(&e.convs, batch, &input);
        let hidden = scratch_uniform(dev, "encoder hidden", batch * e.hidden4);
        let out = scratch(dev, "encoder W+", batch * e.out);
        for (layer, (src, k, dst, n_total, flags)) in
            [(&cur, e.flat, &hidden, e.hidden4, LINEAR_LRELU), (&hidden, e.hidden4, &out, e.out, 0)].into_iter().enumerate()
        {
            let name = format!("encoder.predictor.{layer}");
            let (d, b) = self.linear_pieces_dispatches(&name, batch, src, k, &e.predictor[layer], dst, n_total, flags);
            dispatches.extend(d);
            buffers.extend(b);
        }
        buffers.push(cur);
        buffers.push(hidden);
        Plan { input, out, dispatches, _buffers: buffers }
    }

    /// Encoder forward on the GPU: normalised motion `(B, 4, J, T)` → W+ `(B, n_latent·latent_dim)`, the frames
    /// `mask` drops zeroed first (on the host, before upload).
    pub fn encode_motion(&mut self, motion: &[f32], batch: usize, mask: FrameMask) -> Result<Vec<f32>, GenerateError> {
        validate_encode(&self.model.meta, motion, batch, mask)?;
        self.ensure_encoder()?;
        let [c, j, t] = self.model.meta.motion_shape();
        let per = c * j * t;
        let out_per = self.encoder.as_ref().expect("uploaded").out;
        // Activations per motion bound the chunk by the binding limit.
        let biggest = self
            .model
            .encoder
            .as_ref()
            .expect("has encoder")
            .convs
            .iter()
            .map(|c| c.spec.out_channels.max(c.spec.in_channels) * c.spec.in_entities.max(c.spec.out_entities) * c.spec.in_frames)
            .max()
            .unwrap_or(1)
            .max(out_per) as u64
            * 4;
        let chunk = (self.device.limits().max_storage_buffer_binding_size / biggest).clamp(1, crate::MAX_CHUNK as u64) as usize;
        let mut wplus = Vec::with_capacity(batch * out_per);
        for start in (0..batch).step_by(chunk) {
            let n = (batch - start).min(chunk);
            let mut x = motion[start * per..(start + n) * per].to_vec();
            mask.apply(&mut x, t);
            if !self.encoder.as_ref().expect("uploaded").plans.contains_key(&n) {
                let plan = self.scoped(|g| Ok(g.make_encoder_plan(n)))?;
                self.encoder.as_mut().expect("uploaded").plans.insert(n, plan);
            }
            let out = self.scoped(|g| {
                let plan = &g.encoder.as_ref().expect("uploaded").plans[&n];
                g.queue.write_buffer(&plan.input, 0, bytemuck::cast_slice(&x));
                let readback = g.readback_buffer(n * out_per)?;
                let mut enc = g.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("modi encode") });
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("encode"), timestamp_writes: None });
                    g.record_dispatches(&mut pass, &plan.dispatches, None);
                }
                enc.copy_buffer_to_buffer(&plan.out, 0, &readback, 0, (n * out_per * 4) as u64);
                g.finish_and_read(enc, &readback, n * out_per)
            })?;
            wplus.extend_from_slice(&out);
        }
        Ok(wplus)
    }
}
