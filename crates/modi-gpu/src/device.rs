//! The device: opening an adapter within `wgpu::Limits::default()`, error scopes, and the one submit-and-read-back
//! path every generate, encode and op call goes through (counted, see [`GpuGenerator::submissions`]).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;

use crate::{GpuError, GpuGenerator};

/// Creates an instance (honouring `WGPU_BACKEND`), picks an adapter and requests a device with default limits.
pub(crate) fn open_device() -> Result<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo), GpuError> {
    let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    let backends = format!("{:?}", desc.backends);
    let instance = wgpu::Instance::new(desc);
    let adapter = pollster::block_on(
        instance.request_adapter(&wgpu::RequestAdapterOptions { power_preference: wgpu::PowerPreference::HighPerformance, ..Default::default() }),
    )
    .map_err(|e| GpuError::NoAdapter { backends, reason: e.to_string() })?;
    let info = adapter.get_info();
    // Timestamp queries only where the adapter has them (for `GpuGenerator::pass_times`); nothing else needs them.
    let optional = adapter.features() & wgpu::Features::TIMESTAMP_QUERY;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("modi-gpu"),
        required_features: optional,
        required_limits: wgpu::Limits::default(),
        ..Default::default()
    }))
    .map_err(|e| GpuError::Device { adapter: format!("{} ({:?})", info.name, info.backend), reason: e.to_string() })?;
    Ok((device, queue, info))
}

/// Command submissions and buffer readbacks a [`GpuGenerator`] has made since it was created.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Transfers {
    /// `queue.submit` calls.
    pub submissions: u64,
    /// Buffers mapped and read back to the host.
    pub readbacks: u64,
}

/// The counters behind [`Transfers`] (atomics, so counting needs only `&self`).
#[derive(Debug, Default)]
pub(crate) struct TransferCounters {
    submissions: AtomicU64,
    readbacks: AtomicU64,
}

impl TransferCounters {
    pub(crate) fn submitted(&self) {
        self.submissions.fetch_add(1, Ordering::Relaxed);
    }

    fn read_back(&self) {
        self.readbacks.fetch_add(1, Ordering::Relaxed);
    }
}

impl GpuGenerator {
    /// Submissions and readbacks so far: a `generate` costs one of each (per forward of at most one buffer's worth
    /// of results, `max_buffer_size`), an `encode` one of each per chunk, an op-level call one of each.
    pub fn transfers(&self) -> Transfers {
        Transfers { submissions: self.transfers.submissions.load(Ordering::Relaxed), readbacks: self.transfers.readbacks.load(Ordering::Relaxed) }
    }

    /// Submits `encoder`, then maps `readback` and returns its `floats` values.
    pub(crate) fn finish_and_read(&self, encoder: wgpu::CommandEncoder, readback: &wgpu::Buffer, floats: usize) -> Result<Vec<f32>, GpuError> {
        let trace = std::env::var_os("MODI_GPU_TRACE").is_some();
        let t0 = std::time::Instant::now();
        let cmd = encoder.finish();
        let t1 = std::time::Instant::now();
        self.queue.submit(Some(cmd));
        self.transfers.submitted();
        let t2 = std::time::Instant::now();
        let slice = readback.slice(..(floats * 4) as u64);
        let (tx, rx) = mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Runtime(format!("waiting for the GPU: {e}")))?;
        rx.recv()
            .map_err(|_| GpuError::Runtime("buffer mapping callback was dropped".into()))?
            .map_err(|e| GpuError::Runtime(format!("mapping the readback buffer: {e}")))?;
        let out = {
            let view = slice.get_mapped_range().map_err(|e| GpuError::Runtime(format!("reading back: {e}")))?;
            bytemuck::cast_slice::<u8, f32>(&view).to_vec()
        };
        readback.unmap();
        self.transfers.read_back();
        if trace {
            let ms = |a: std::time::Instant, b: std::time::Instant| (b - a).as_secs_f64() * 1e3;
            let t3 = std::time::Instant::now();
            eprintln!("modi-gpu: finish {:.2} ms, submit {:.2} ms, wait + read {:.2} ms", ms(t0, t1), ms(t1, t2), ms(t2, t3));
        }
        Ok(out)
    }

    pub(crate) fn readback_buffer(&self, floats: usize) -> Result<wgpu::Buffer, GpuError> {
        let size = (floats.max(4) * 4) as u64;
        if size > self.device.limits().max_buffer_size {
            return Err(GpuError::Unsupported(format!(
                "result of {size} bytes exceeds the device's max buffer size {}; request fewer motions at once",
                self.device.limits().max_buffer_size
            )));
        }
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        }))
    }

    /// Runs `f` inside validation and out-of-memory error scopes.
    pub(crate) fn scoped<T>(&self, f: impl FnOnce(&Self) -> Result<T, GpuError>) -> Result<T, GpuError> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let r = f(self);
        let v = pollster::block_on(val.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = v.or(o) {
            return Err(GpuError::Runtime(e.to_string()));
        }
        r
    }
}
