//! A generation: one upload, the mapping, W+ composition and synthesis of every chunk recorded into one command
//! encoder, one submission and one readback (motion, W+, sub-motions); results beyond one buffer's size are split
//! into several such forwards.

use modi_core::latent::{Latents, Mix, Request, Synthesis};
use modi_core::meta::MOTION_CHANNELS;

use crate::buffers::{div_ceil, f32_bytes, storage_f32};
use crate::kernels::Dispatch;
use crate::params::{COMPOSE_FROM_W, COMPOSE_FROM_WPLUS, ComposeParams, mapping_params};
use crate::{GpuError, GpuGenerator};

impl GpuGenerator {
    /// The full forward pass for a validated request, in one submission with one readback.
    pub(crate) fn forward(&mut self, req: &Request) -> Result<Synthesis, GpuError> {
        let meta = self.model.meta.clone();
        let (d, n) = (meta.latent_dim, meta.n_latent);
        let b = req.batch;
        // A result larger than one buffer may hold (max_buffer_size, 256 MiB by default: ~3000 motions with
        // sub-motions) is produced by several forwards, each still one submission with one readback.
        let per_motion = MOTION_CHANNELS * meta.finest().topology.entities * meta.finest().frames
            + n * d
            + if req.sub_motions { meta.levels.iter().map(|l| MOTION_CHANNELS * l.topology.entities * l.frames).sum() } else { 0 };
        let max_motions = (self.device.limits().max_buffer_size / (per_motion as u64 * 4)).max(1) as usize;
        if b > max_motions {
            let first = (max_motions / self.chunk).max(1) * self.chunk;
            let first = first.min(max_motions).min(b - 1);
            let (r1, r2) = split_request(req, first, d, n);
            let mut a = self.forward(&r1)?;
            let c = self.forward(&r2)?;
            a.motion.extend_from_slice(&c.motion);
            a.wplus.extend_from_slice(&c.wplus);
            for (x, y) in a.sub_motions.iter_mut().zip(&c.sub_motions) {
                x.extend_from_slice(y);
            }
            return Ok(a);
        }
        let chunk = self.chunk;
        let sizes: Vec<usize> = (0..b).step_by(chunk).map(|s| (b - s).min(chunk)).collect();
        for &s in &sizes {
            self.ensure_plan(s);
        }
        let motion_len = MOTION_CHANNELS * meta.finest().topology.entities * meta.finest().frames;
        let level_lens: Vec<usize> = meta.levels.iter().map(|l| MOTION_CHANNELS * l.topology.entities * l.frames).collect();
        self.scoped(|g| {
            // Inputs: one upload, copied per chunk into the plan's buffers.
            let (upload, second, map_mode): (Vec<f32>, bool, bool) = match &req.latents {
                Latents::Z { z, mix } => {
                    let mut u = z.clone();
                    if let Some(m) = mix {
                        u.extend_from_slice(&m.other);
                    }
                    (u, mix.is_some(), true)
                }
                Latents::W { w, mix } => {
                    let mut u = w.clone();
                    if let Some(m) = mix {
                        u.extend_from_slice(&m.other);
                    }
                    (u, mix.is_some(), false)
                }
                Latents::WPlus(wp) => (wp.clone(), false, false),
            };
            let wplus_mode = matches!(req.latents, Latents::WPlus(_));
            let inject = match &req.latents {
                Latents::Z { mix: Some(m), .. } | Latents::W { mix: Some(m), .. } => m.inject_index,
                _ => n,
            };
            let (truncate, psi) = match &req.truncation {
                Some(t) => {
                    g.queue.write_buffer(&g.weights.mean, 0, f32_bytes(&t.mean));
                    (1u32, t.psi)
                }
                None => (0, 0.0),
            };
            let upload_buf = storage_f32(&g.device, "upload", &upload);
            let subs: usize = if req.sub_motions { level_lens.iter().sum() } else { 0 };
            let total = b * (motion_len + n * d + subs);
            let readback = g.readback_buffer(total)?;
            let mut enc = g.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("modi forward") });
            let mut start = 0usize;
            for &cb in &sizes {
                let plan = &g.plans[&cb];
                debug_assert_eq!(plan.batch, cb);
                let rows = if second { 2 * cb } else { cb };
                for (k, pbuf) in plan.map_params.iter().enumerate() {
                    g.queue.write_buffer(pbuf, 0, bytemuck::bytes_of(&mapping_params(rows, d, k)));
                }
                let cp = ComposeParams {
                    batch: cb as u32,
                    n_latent: n as u32,
                    d4: (d / 4) as u32,
                    mode: if wplus_mode { COMPOSE_FROM_WPLUS } else { COMPOSE_FROM_W },
                    inject: inject as u32,
                    truncate,
                    psi,
                    _pad: 0,
                };
                g.queue.write_buffer(&plan.compose_params, 0, bytemuck::bytes_of(&cp));
                let fb = 4u64;
                if wplus_mode {
                    enc.copy_buffer_to_buffer(&upload_buf, (start * n * d) as u64 * fb, &plan.latent_in, 0, (cb * n * d) as u64 * fb);
                } else {
                    let dst = if map_mode { &plan.z } else { &plan.latent_in };
                    enc.copy_buffer_to_buffer(&upload_buf, (start * d) as u64 * fb, dst, 0, (cb * d) as u64 * fb);
                    if second {
                        enc.copy_buffer_to_buffer(&upload_buf, ((b + start) * d) as u64 * fb, dst, (cb * d) as u64 * fb, (cb * d) as u64 * fb);
                    }
                }
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("modi"), timestamp_writes: None });
                    if map_mode {
                        g.encode_mapping(&mut pass, plan.mapping_for(rows), rows);
                    }
                    g.record_dispatches(&mut pass, std::slice::from_ref(&plan.compose), None);
                    g.record_dispatches(&mut pass, &plan.synth, None);
                }
                // Outputs: motion, W+, sub-motions, each region ordered by motion.
                let last = plan.motions.last().expect("levels");
                enc.copy_buffer_to_buffer(last, 0, &readback, (start * motion_len) as u64 * fb, (cb * motion_len) as u64 * fb);
                let wp_off = b * motion_len;
                enc.copy_buffer_to_buffer(&plan.wplus, 0, &readback, ((wp_off + start * n * d) * 4) as u64, (cb * n * d * 4) as u64);
                if req.sub_motions {
                    let mut off = wp_off + b * n * d;
                    for (lb, &len) in plan.motions.iter().zip(&level_lens) {
                        enc.copy_buffer_to_buffer(lb, 0, &readback, ((off + start * len) * 4) as u64, (cb * len * 4) as u64);
                        off += b * len;
                    }
                }
                start += cb;
            }
            let data = g.finish_and_read(enc, &readback, total)?;
            let motion = data[..b * motion_len].to_vec();
            let wplus = data[b * motion_len..b * (motion_len + n * d)].to_vec();
            let mut sub_motions = Vec::new();
            if req.sub_motions {
                let mut off = b * (motion_len + n * d);
                for &len in &level_lens {
                    sub_motions.push(data[off..off + b * len].to_vec());
                    off += b * len;
                }
            }
            Ok(Synthesis { motion, wplus, sub_motions })
        })
    }

    /// Mapping network only: z `(B, d)` → w `(B, d)`.
    pub(crate) fn run_mapping(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GpuError> {
        let d = self.packed.d;
        let chunk = self.chunk;
        let sizes: Vec<usize> = (0..batch).step_by(chunk).map(|s| (batch - s).min(chunk)).collect();
        for &s in &sizes {
            self.ensure_plan(s);
        }
        self.scoped(|g| {
            let upload = storage_f32(&g.device, "upload z", z);
            let readback = g.readback_buffer(batch * d)?;
            let mut enc = g.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("modi mapping") });
            let mut start = 0;
            for &cb in &sizes {
                let plan = &g.plans[&cb];
                for (k, pbuf) in plan.map_params.iter().enumerate() {
                    g.queue.write_buffer(pbuf, 0, bytemuck::bytes_of(&mapping_params(cb, d, k)));
                }
                enc.copy_buffer_to_buffer(&upload, (start * d * 4) as u64, &plan.z, 0, (cb * d * 4) as u64);
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("mapping"), timestamp_writes: None });
                    g.encode_mapping(&mut pass, plan.mapping_for(cb), cb);
                }
                enc.copy_buffer_to_buffer(&plan.latent_in, 0, &readback, (start * d * 4) as u64, (cb * d * 4) as u64);
                start += cb;
            }
            g.finish_and_read(enc, &readback, batch * d)
        })
    }

    /// Encodes the mapping for `rows` rows.
    pub(crate) fn encode_mapping(&self, pass: &mut wgpu::ComputePass<'_>, dispatches: &[Dispatch], rows: usize) {
        for disp in dispatches {
            pass.set_pipeline(self.kernels.get(disp.kernel));
            pass.set_bind_group(0, &disp.bind, &[]);
            pass.dispatch_workgroups(disp.groups.0, div_ceil(rows, 4) as u32, 1);
        }
    }
}

/// Splits a request into its first `first` motions and the rest.
pub(crate) fn split_request(req: &Request, first: usize, d: usize, n: usize) -> (Request, Request) {
    let cut = |v: &[f32], row: usize| (v[..first * row].to_vec(), v[first * row..].to_vec());
    let cut_mix = |m: &Option<Mix>| match m {
        Some(m) => {
            let (a, b) = cut(&m.other, d);
            (Some(Mix { other: a, inject_index: m.inject_index }), Some(Mix { other: b, inject_index: m.inject_index }))
        }
        None => (None, None),
    };
    let (l1, l2) = match &req.latents {
        Latents::Z { z, mix } => {
            let (a, b) = cut(z, d);
            let (ma, mb) = cut_mix(mix);
            (Latents::Z { z: a, mix: ma }, Latents::Z { z: b, mix: mb })
        }
        Latents::W { w, mix } => {
            let (a, b) = cut(w, d);
            let (ma, mb) = cut_mix(mix);
            (Latents::W { w: a, mix: ma }, Latents::W { w: b, mix: mb })
        }
        Latents::WPlus(wp) => {
            let (a, b) = cut(wp, n * d);
            (Latents::WPlus(a), Latents::WPlus(b))
        }
    };
    let part = |latents, batch| Request { latents, batch, truncation: req.truncation.clone(), sub_motions: req.sub_motions };
    (part(l1, first), part(l2, req.batch - first))
}
