//! The discriminator D on the GPU (docs/MODEL_FORMAT.md §7): `skel_conv.wgsl` for the trunk and the final conv,
//! `minibatch_stddev.wgsl` for the batch channel, `linear.wgsl` for the two final layers.
//!
//! Weights are uploaded on the first `discriminate`. A call of B motions that fits one chunk (the binding limit on
//! the largest activation) is one submission and one readback: trunk, stddev, final conv and linears in one pass.
//! Larger calls run the trunk chunk by chunk (one submission and readback of the level-0 features each; the stddev
//! channel needs every motion's features), then the head once on all of them.

use std::collections::HashMap;

use modi_core::discriminator::final_flat_size;
use modi_core::latent::{GenerateError, validate_discriminate};
use modi_core::meta::MOTION_CHANNELS;

use crate::buffers::{scratch, scratch_uniform};
use crate::encoder::{EncoderConv, LinearPiece, check_skel_conv, linear_pieces, upload_skel_conv};
use crate::kernels::Dispatch;
use crate::ops::skel_conv::up4;
use crate::params::LINEAR_LRELU;
use crate::{GpuError, GpuGenerator, ops};

/// What a plan computes: the whole network for B motions, the trunk alone for a chunk, or the head alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum PlanKind {
    Full,
    Trunk,
    Head,
}

struct Plan {
    /// `(B, 4, J, T)` motions (Full, Trunk) or `(B, C0, J0, T0)` features (Head).
    input: wgpu::Buffer,
    /// `(B, 4)` padded logits (Full, Head) or `(B, C0, J0, T0)` features (Trunk).
    out: wgpu::Buffer,
    out_floats: usize,
    dispatches: Vec<Dispatch>,
    /// Keeps the activation and uniform buffers alive with the bind groups.
    _buffers: Vec<wgpu::Buffer>,
}

/// The discriminator's device state.
pub(crate) struct GpuDiscriminator {
    trunk: Vec<EncoderConv>,
    final_conv: EncoderConv,
    /// `final_linear[0]` (C0·J0·T0 → C0 rounded up to 4, leaky ReLU), `final_linear[1]` (→ 4 columns, the first
    /// being the logit).
    linear: [Vec<LinearPiece>; 2],
    /// C0·J0·T0.
    flat: usize,
    c0: usize,
    /// J0·T0.
    plane0: usize,
    stddev_group: usize,
    /// Largest trunk chunk of one submission.
    chunk: usize,
    plans: HashMap<(PlanKind, usize), Plan>,
}

impl GpuGenerator {
    fn ensure_discriminator(&mut self) -> Result<(), GpuError> {
        if self.discriminator.is_some() {
            return Ok(());
        }
        let d = self.model.discriminator.as_ref().ok_or_else(|| GpuError::Unsupported("the model has no discriminator".into()))?;
        let limits = self.device.limits();
        let max_groups = limits.max_compute_workgroups_per_dimension as usize;
        for c in &d.convs {
            check_skel_conv(&c.spec, max_groups, self.kernels.workgroup)?;
        }
        let meta = &self.model.meta;
        let flat = final_flat_size(meta, &d.meta);
        if !flat.is_multiple_of(4) {
            return Err(GpuError::Unsupported(format!("discriminator flat size {flat} must be a multiple of 4")));
        }
        let biggest = d
            .convs
            .iter()
            .map(|c| c.spec.out_channels.max(c.spec.in_channels) * c.spec.in_entities.max(c.spec.out_entities) * c.spec.in_frames)
            .max()
            .unwrap_or(1) as u64
            * 4;
        let chunk = (limits.max_storage_buffer_binding_size / biggest).clamp(1, crate::MAX_CHUNK as u64) as usize;
        let limit = self.encoder_piece_limit();
        let dev = self.device.clone();
        let queue = self.queue.clone();
        let d = d.clone();
        let (c0, l0) = (d.meta.channels[0], &meta.levels[0]);
        let plane0 = l0.topology.entities * l0.frames;
        let state = self.scoped(|_| {
            let mut convs: Vec<EncoderConv> = d.convs.iter().map(|c| upload_skel_conv(&dev, &queue, c)).collect::<Result<_, _>>()?;
            let final_conv = convs.pop().expect("a discriminator has a final conv");
            let [w0, w1] = &d.final_linear;
            let c0_4 = up4(c0);
            let linear = [
                linear_pieces(&dev, &queue, "discriminator.final_linear.0", &w0.weight, &w0.bias, c0, flat, c0_4, flat, limit)?,
                linear_pieces(&dev, &queue, "discriminator.final_linear.1", &w1.weight, &w1.bias, 1, c0, 4, c0_4, limit)?,
            ];
            Ok(GpuDiscriminator {
                trunk: convs,
                final_conv,
                linear,
                flat,
                c0,
                plane0,
                stddev_group: d.meta.stddev_group,
                chunk,
                plans: HashMap::new(),
            })
        })?;
        self.discriminator = Some(state);
        Ok(())
    }

    /// The head's dispatches (stddev, final conv, two linears) for `batch` motions' features in `features`; returns
    /// them, the buffers to keep and the `(B, 4)` output (logit in column 0).
    fn discriminator_head(&self, batch: usize, features: &wgpu::Buffer) -> (Vec<Dispatch>, Vec<wgpu::Buffer>, wgpu::Buffer) {
        let d = self.discriminator.as_ref().expect("uploaded");
        let dev = &self.device;
        let g = batch.min(d.stddev_group);
        let with_stddev = scratch(dev, "discriminator stddev.output", batch * (d.flat + d.plane0));
        let (sd, sd_pb) = ops::minibatch_stddev::dispatch(self, batch, g, d.flat, d.plane0, features, &with_stddev);
        // Inputs of the two linears: uniform-capable (a batch-1 linear reads its row as a uniform block).
        let conv_out = scratch_uniform(dev, "discriminator final_conv.output", batch * d.flat);
        let (fc, fc_pb) = ops::skel_conv::dispatch(self, &d.final_conv, batch, &with_stddev, &self.weights.dummy, &conv_out);
        let c0_4 = up4(d.c0);
        let hidden = scratch_uniform(dev, "discriminator final_linear.0.output", batch * c0_4);
        let out = scratch(dev, "discriminator logits", batch * 4);
        let mut dispatches = vec![sd, fc];
        let mut buffers = vec![sd_pb, fc_pb];
        for (layer, (src, k, dst, n_total, flags)) in
            [(&conv_out, d.flat, &hidden, c0_4, LINEAR_LRELU), (&hidden, c0_4, &out, 4, 0)].into_iter().enumerate()
        {
            let name = format!("discriminator.final_linear.{layer}");
            let (dl, bl) = self.linear_pieces_dispatches(&name, batch, src, k, &d.linear[layer], dst, n_total, flags);
            dispatches.extend(dl);
            buffers.extend(bl);
        }
        buffers.extend([with_stddev, conv_out, hidden, features.clone()]);
        (dispatches, buffers, out)
    }

    fn make_discriminator_plan(&self, kind: PlanKind, batch: usize) -> Plan {
        let d = self.discriminator.as_ref().expect("uploaded");
        let [_, j, t] = self.model.meta.motion_shape();
        let motion_floats = batch * MOTION_CHANNELS * j * t;
        match kind {
            PlanKind::Full | PlanKind::Trunk => {
                let input = scratch(&self.device, "discriminator input", motion_floats);
                let (mut dispatches, mut buffers, features) = self.skel_conv_chain(&d.trunk, batch, &input);
                if kind == PlanKind::Trunk {
                    return Plan { input, out: features, out_floats: batch * d.flat, dispatches, _buffers: buffers };
                }
                let (head, head_buffers, out) = self.discriminator_head(batch, &features);
                dispatches.extend(head);
                buffers.extend(head_buffers);
                Plan { input, out, out_floats: batch * 4, dispatches, _buffers: buffers }
            }
            PlanKind::Head => {
                let input = scratch(&self.device, "discriminator features", batch * d.flat);
                let (dispatches, buffers, out) = self.discriminator_head(batch, &input);
                Plan { input, out, out_floats: batch * 4, dispatches, _buffers: buffers }
            }
        }
    }

    /// Runs plan `(kind, batch)` (built on first use) on `input`: one submission, one readback of its output.
    fn run_discriminator_plan(&mut self, kind: PlanKind, batch: usize, input: &[f32]) -> Result<Vec<f32>, GpuError> {
        if !self.discriminator.as_ref().expect("uploaded").plans.contains_key(&(kind, batch)) {
            let plan = self.scoped(|g| Ok(g.make_discriminator_plan(kind, batch)))?;
            self.discriminator.as_mut().expect("uploaded").plans.insert((kind, batch), plan);
        }
        self.scoped(|g| {
            let plan = &g.discriminator.as_ref().expect("uploaded").plans[&(kind, batch)];
            g.queue.write_buffer(&plan.input, 0, bytemuck::cast_slice(input));
            let readback = g.readback_buffer(plan.out_floats)?;
            let mut enc = g.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("modi discriminate") });
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("discriminate"), timestamp_writes: None });
                g.record_dispatches(&mut pass, &plan.dispatches, None);
            }
            enc.copy_buffer_to_buffer(&plan.out, 0, &readback, 0, (plan.out_floats * 4) as u64);
            g.finish_and_read(enc, &readback, plan.out_floats)
        })
    }

    /// Discriminator forward on the GPU: normalised motions `(B, 4, J, T)` → logits `(B)` (scored together: the
    /// minibatch-stddev channel couples them, MODEL_FORMAT.md §7).
    pub fn discriminate_motion(&mut self, motion: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        validate_discriminate(&self.model.meta, motion, batch)?;
        self.ensure_discriminator()?;
        let chunk = self.discriminator.as_ref().expect("uploaded").chunk;
        let padded = if batch <= chunk {
            self.run_discriminator_plan(PlanKind::Full, batch, motion)?
        } else {
            let per = motion.len() / batch;
            let mut features = Vec::new();
            for start in (0..batch).step_by(chunk) {
                let n = (batch - start).min(chunk);
                features.extend(self.run_discriminator_plan(PlanKind::Trunk, n, &motion[start * per..(start + n) * per])?);
            }
            self.run_discriminator_plan(PlanKind::Head, batch, &features)?
        };
        Ok(padded.chunks_exact(4).map(|r| r[0]).collect())
    }

    /// Lowers the discriminator's trunk chunk (motions per submission, ≥ 1), e.g. to exercise the chunked path with
    /// a small batch; drops the uploaded plans.
    pub fn set_discriminator_chunk(&mut self, chunk: usize) -> Result<(), GpuError> {
        self.ensure_discriminator()?;
        let d = self.discriminator.as_mut().expect("uploaded");
        d.chunk = chunk.max(1);
        d.plans.clear();
        Ok(())
    }
}
