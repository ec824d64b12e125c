//! Per-dispatch timing of a forward: wall time of each dispatch submitted alone ([`GpuGenerator::profile`], the
//! `profile` example) and GPU time of each dispatch from timestamp queries ([`GpuGenerator::pass_times`],
//! `modi bench --profile`).

use modi_core::latent::{Latents, Request};

use crate::buffers::div_ceil;
use crate::kernels::Dispatch;
use crate::{GpuError, GpuGenerator};
use modi_core::bench;

impl GpuGenerator {
    /// Per-dispatch wall times of one forward of `batch` (≤ chunk size) motions from z: each dispatch is submitted
    /// alone and waited for, `reps` times after a warm-up; returns (label, mean wall seconds, mean process CPU seconds
    /// where the OS reports them, else 0). Includes a submission's overhead (~0.1–0.2 ms on lavapipe), so it
    /// over-counts small kernels. Process CPU time is the useful measure for software adapters on a shared machine.
    pub fn profile(&mut self, batch: usize, reps: usize) -> Result<Vec<(String, f64, f64)>, GpuError> {
        self.check_op_batch(batch)?;
        let d = self.packed.d;
        // Fill the plan's buffers with one real forward first, so every kernel sees realistic data.
        let req =
            Request { latents: Latents::Z { z: modi_core::rng::z_for_seeds(1, batch, d), mix: None }, batch, truncation: None, sub_motions: false };
        self.forward(&req)?;
        let all = self.forward_dispatches(batch);
        // MODI_GPU_PROFILE_IN_PASS = n encodes each dispatch n times in one pass (per-dispatch cost without the
        // per-submission cost); times are per dispatch.
        let in_pass: usize = std::env::var("MODI_GPU_PROFILE_IN_PASS").ok().and_then(|v| v.parse().ok()).unwrap_or(1).max(1);
        let mut out = Vec::new();
        for (disp, y) in all {
            let mut times = 0.0;
            let mut cpu = 0.0;
            for rep in 0..reps + 1 {
                let t = std::time::Instant::now();
                let c0 = bench::process_cpu_seconds();
                let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
                    for _ in 0..in_pass {
                        if disp.label.starts_with("mapping.") {
                            self.encode_mapping(&mut pass, std::slice::from_ref(disp), batch);
                        } else {
                            self.record_dispatches(&mut pass, std::slice::from_ref(disp), y);
                        }
                    }
                }
                self.queue.submit(Some(enc.finish()));
                self.transfers.submitted();
                self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Runtime(format!("waiting for the GPU: {e}")))?;
                if rep > 0 {
                    times += t.elapsed().as_secs_f64();
                    cpu += bench::process_cpu_seconds() - c0;
                }
            }
            let n = (reps.max(1) * in_pass) as f64;
            out.push((disp.label.clone(), times / n, cpu / n));
        }
        Ok(out)
    }
}

impl GpuGenerator {
    /// Dispatches of one forward of `batch` motions (≤ chunk size) in recording order: mapping, W+ composition,
    /// then the synthesis layers' (labels as in [`GpuGenerator::profile`]).
    fn forward_dispatches(&self, batch: usize) -> Vec<(&Dispatch, Option<u32>)> {
        let plan = &self.plans[&batch];
        plan.mapping_for(batch)
            .iter()
            .map(|x| (x, Some(div_ceil(batch, 4) as u32)))
            .chain(std::iter::once((&plan.compose, None)))
            .chain(plan.synth.iter().map(|x| (x, None)))
            .collect()
    }

    /// GPU time of every dispatch of one forward of `batch` (≤ chunk size) motions, from timestamp queries: the
    /// forward's dispatches recorded as one compute pass each (with begin and end timestamps) in one submission, so
    /// no submission overhead is counted. Returns (label, seconds) per dispatch, or `None` when the adapter has no
    /// timestamp queries (`wgpu::Features::TIMESTAMP_QUERY`).
    pub fn pass_times(&mut self, batch: usize) -> Result<Option<Vec<(String, f64)>>, GpuError> {
        self.check_op_batch(batch)?;
        if !self.device.features().contains(wgpu::Features::TIMESTAMP_QUERY) {
            return Ok(None);
        }
        let d = self.packed.d;
        let req =
            Request { latents: Latents::Z { z: modi_core::rng::z_for_seeds(1, batch, d), mix: None }, batch, truncation: None, sub_motions: false };
        self.forward(&req)?; // builds the plan and fills its buffers with real data
        let all = self.forward_dispatches(batch);
        let queries = 2 * all.len() as u32;
        if queries > wgpu::QUERY_SET_MAX_QUERIES {
            return Err(GpuError::Unsupported(format!("{} dispatches need more than {} timestamp queries", all.len(), wgpu::QUERY_SET_MAX_QUERIES)));
        }
        let bytes = queries as u64 * 8;
        let (set, resolve, readback) = self.scoped(|g| {
            let set =
                g.device.create_query_set(&wgpu::QuerySetDescriptor { label: Some("pass times"), ty: wgpu::QueryType::Timestamp, count: queries });
            let resolve = g.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps"),
                size: bytes,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            Ok((set, resolve, g.readback_buffer(2 * queries as usize)?))
        })?;
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pass times") });
        for (i, (disp, y)) in all.iter().enumerate() {
            let timestamp_writes = wgpu::ComputePassTimestampWrites {
                query_set: &set,
                beginning_of_pass_write_index: Some(2 * i as u32),
                end_of_pass_write_index: Some(2 * i as u32 + 1),
            };
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(&disp.label), timestamp_writes: Some(timestamp_writes) });
            if disp.label.starts_with("mapping.") {
                self.encode_mapping(&mut pass, std::slice::from_ref(*disp), batch);
            } else {
                self.record_dispatches(&mut pass, std::slice::from_ref(*disp), *y);
            }
        }
        enc.resolve_query_set(&set, 0..queries, &resolve, 0);
        enc.copy_buffer_to_buffer(&resolve, 0, &readback, 0, bytes);
        let words = self.finish_and_read(enc, &readback, 2 * queries as usize)?;
        // The readback is f32-typed: reassemble each little-endian u64 from its two 32-bit halves.
        let ticks: Vec<u64> = words.chunks_exact(2).map(|w| w[0].to_bits() as u64 | (w[1].to_bits() as u64) << 32).collect();
        let period = self.queue.get_timestamp_period() as f64 * 1e-9; // seconds per tick
        Ok(Some(
            all.iter()
                .enumerate()
                .map(|(i, (disp, _))| (disp.label.clone(), ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * period))
                .collect(),
        ))
    }

    /// Dispatches one forward of `batch` motions records (mapping, composition and synthesis; one compute pass).
    pub fn dispatch_count(&mut self, batch: usize) -> Result<usize, GpuError> {
        self.check_op_batch(batch)?;
        let d = self.packed.d;
        if !self.plans.contains_key(&batch) {
            let req = Request {
                latents: Latents::Z { z: modi_core::rng::z_for_seeds(1, batch, d), mix: None },
                batch,
                truncation: None,
                sub_motions: false,
            };
            self.forward(&req)?;
        }
        Ok(self.forward_dispatches(batch).len())
    }
}
