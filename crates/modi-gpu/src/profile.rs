//! Per-dispatch timing of a forward ([`GpuGenerator::profile`]), for `modi bench --profile` and the `profile` example.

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
        let plan = &self.plans[&batch];
        let all: Vec<(&Dispatch, Option<u32>)> = plan
            .mapping
            .iter()
            .map(|x| (x, Some(div_ceil(batch, 4) as u32)))
            .chain(std::iter::once((&plan.compose, None)))
            .chain(plan.synth.iter().map(|x| (x, None)))
            .collect();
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
