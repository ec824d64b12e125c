//! modi-gpu: the MoDi generator on the GPU, as WGSL compute shaders (`shaders/` at the repository root) on wgpu.
//!
//! [`GpuGenerator`] uploads a [`modi_core::Model`]'s weights once (repacked, see `pack`), and implements
//! [`modi_core::latent::Backend`]: a generation runs the mapping network, the W+ composition (style mixing,
//! truncation) and the synthesis network in **one** command submission and reads back **one** buffer (motion, W+ and
//! the optional sub-motions). Batches are processed in chunks of at most [`MAX_CHUNK`] motions inside that submission
//! so every storage binding stays within `wgpu::Limits::default()` (128 MiB).
//!
//! Every kernel stays within the WebGPU default limits (64 invocations per workgroup, ≤ 7 storage buffers per stage,
//! 512 B of workgroup memory, no optional features), so the same shaders run on lavapipe, native GPUs and WebGPU.
//!
//! Tensor layouts of the public API are those of `modi_core`: activations `(B, C, J, T)`, styles `(B, C)`,
//! z / w `(B, latent_dim)`, W+ `(B, n_latent, latent_dim)`, all f32, row-major.

pub mod bench;
mod pack;
pub mod shaders;

use std::collections::HashMap;
use std::sync::mpsc;

use modi_core::latent::{Backend, GenerateError, Latents, Request, Synthesis, validate_request};
use modi_core::meta::{LayerKind, MOTION_CHANNELS};
use modi_core::Model;
use wgpu::util::DeviceExt;

use pack::{PackedLayer, PackedModel};

/// Largest number of motions processed by one pass through the network; larger batches are split into chunks
/// (inside the same submission).
pub const MAX_CHUNK: usize = 256;

/// Errors of the GPU backend.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (backends tried: {backends}; {reason}). Choose others with WGPU_BACKEND \
         (vulkan, metal, dx12, gl); on Linux without a GPU install lavapipe (apt-get install mesa-vulkan-drivers). \
         The CPU backend is still available."
    )]
    NoAdapter { backends: String, reason: String },
    #[error("requesting a device from adapter {adapter} failed: {reason}")]
    Device { adapter: String, reason: String },
    #[error("model not supported by the GPU backend: {0}")]
    Unsupported(String),
    #[error("no layer named {0:?} in the model")]
    UnknownLayer(String),
    #[error("{what}: expected {expected} values, found {found}")]
    Shape { what: String, expected: usize, found: usize },
    #[error("GPU runtime error: {0}")]
    Runtime(String),
}

impl From<GpuError> for GenerateError {
    fn from(e: GpuError) -> Self {
        GenerateError::Gpu(e.to_string())
    }
}

/// The compute pipelines, one per shader.
struct Kernels {
    linear: wgpu::ComputePipeline,
    compose: wgpu::ComputePipeline,
    styles: wgpu::ComputePipeline,
    /// One per `shaders::CONV` variant, compiled on first use (CPU adapters take a while to compile the large ones).
    conv: Vec<std::sync::OnceLock<wgpu::ComputePipeline>>,
    device: wgpu::Device,
    demod: wgpu::ComputePipeline,
    to_motion: wgpu::ComputePipeline,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kernel {
    Linear,
    Compose,
    Styles,
    /// Keep or up conv: index into `shaders::CONV`.
    Conv(usize),
    Demod,
    ToMotion,
}

impl Kernels {
    fn get(&self, k: Kernel) -> &wgpu::ComputePipeline {
        match k {
            Kernel::Linear => &self.linear,
            Kernel::Compose => &self.compose,
            Kernel::Styles => &self.styles,
            Kernel::Conv(v) => self.conv[v].get_or_init(|| make_pipeline(&self.device, shaders::CONV[v].shader)),
            Kernel::Demod => &self.demod,
            Kernel::ToMotion => &self.to_motion,
        }
    }
}

/// One recorded dispatch: kernel, bind group, workgroup counts.
struct Dispatch {
    /// What it computes, for profiles, e.g. `convs.4 (keep)`.
    label: String,
    kernel: Kernel,
    bind: wgpu::BindGroup,
    groups: (u32, u32),
}

/// The model's weights on the device.
struct LayerBuffers {
    weight: wgpu::Buffer,
    bias: wgpu::Buffer,
    table: wgpu::Buffer,
}

struct Weights {
    mapping: Vec<(wgpu::Buffer, wgpu::Buffer)>,
    styles_mt: wgpu::Buffer,
    styles_bias: wgpu::Buffer,
    styles_rows: wgpu::Buffer,
    layers: Vec<LayerBuffers>,
    /// conv1 on the constant, `K (C0, O·J0·T0)`, and a zero bias of `O·J0·T0`.
    conv1_k: wgpu::Buffer,
    conv1_zero: wgpu::Buffer,
    /// (latent_dim) mean latent for truncation, written per request.
    mean: wgpu::Buffer,
    /// Bound where a kernel's optional input is unused.
    dummy: wgpu::Buffer,
}

/// Buffers, parameters and bind groups for one chunk size.
struct Plan {
    batch: usize,
    /// (2B, d) z rows (first latent, then the mixing latent).
    z: wgpu::Buffer,
    /// Mapping output / W-mode input `(2B, d)`, or W+-mode input `(B, n_latent, d)`.
    latent_in: wgpu::Buffer,
    /// (B, n_latent, d).
    wplus: wgpu::Buffer,
    /// Per level, the to-motion output (B, 4, J_l, T_l).
    motions: Vec<wgpu::Buffer>,
    map_params: Vec<wgpu::Buffer>,
    compose_params: wgpu::Buffer,
    mapping: Vec<Dispatch>,
    compose: Dispatch,
    synth: Vec<Dispatch>,
}

/// The GPU generator for one model.
pub struct GpuGenerator {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    model: Model,
    packed: PackedModel,
    kernels: Kernels,
    weights: Weights,
    plans: HashMap<usize, Plan>,
    chunk: usize,
}

fn f32_bytes(v: &[f32]) -> &[u8] {
    bytemuck::cast_slice(v)
}

/// WGSL kernels need non-empty bindings: pads to at least 4 values.
fn padded<T: Copy + Default>(v: &[T]) -> Vec<T> {
    let mut out = v.to_vec();
    while out.len() < 4 {
        out.push(T::default());
    }
    out
}

fn storage_init(device: &wgpu::Device, label: &str, bytes: &[u8]) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytes,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
    })
}

fn storage_f32(device: &wgpu::Device, label: &str, v: &[f32]) -> wgpu::Buffer {
    storage_init(device, label, f32_bytes(&padded(v)))
}

fn storage_u32(device: &wgpu::Device, label: &str, v: &[u32]) -> wgpu::Buffer {
    storage_init(device, label, bytemuck::cast_slice(&padded(v)))
}

fn scratch(device: &wgpu::Device, label: &str, floats: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (floats.max(4) * 4) as u64,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

/// A uniform parameter block of u32 words (padded to a multiple of 4 words).
fn uniform(device: &wgpu::Device, label: &str, words: &[u32]) -> wgpu::Buffer {
    let mut w = words.to_vec();
    while w.len() % 4 != 0 || w.is_empty() {
        w.push(0);
    }
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::cast_slice(&w),
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
    })
}

/// Parameters of mapping layer `k` for `rows` rows of size `d` (PixelNorm on layer 0, leaky ReLU everywhere).
fn map_words(rows: usize, d: usize, k: usize) -> [u32; 8] {
    [rows as u32, d as u32, d as u32, if k == 0 { 3 } else { 2 }, (d / 4) as u32, 0, 0, 0]
}

fn div_ceil(a: usize, b: usize) -> usize {
    a.div_ceil(b)
}

/// Creates an instance (honouring `WGPU_BACKEND`), picks an adapter and requests a device with default limits.
fn open_device() -> Result<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo), GpuError> {
    let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    let backends = format!("{:?}", desc.backends);
    let instance = wgpu::Instance::new(desc);
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        ..Default::default()
    }))
    .map_err(|e| GpuError::NoAdapter { backends, reason: e.to_string() })?;
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("modi-gpu"),
        required_features: wgpu::Features::empty(),
        required_limits: wgpu::Limits::default(),
        ..Default::default()
    }))
    .map_err(|e| GpuError::Device { adapter: format!("{} ({:?})", info.name, info.backend), reason: e.to_string() })?;
    Ok((device, queue, info))
}

impl GpuGenerator {
    /// Creates its own wgpu instance, adapter and device (`WGPU_BACKEND` respected) and uploads the model.
    pub fn new(model: &Model) -> Result<Self, GpuError> {
        pack::check_supported(model)?;
        let (device, queue, info) = open_device()?;
        Self::build(model, device, queue, info)
    }

    /// Uses the caller's device and queue (e.g. eframe's); the device must offer at least the WebGPU default limits.
    pub fn with_device(model: &Model, device: wgpu::Device, queue: wgpu::Queue) -> Result<Self, GpuError> {
        pack::check_supported(model)?;
        let info = device.adapter_info();
        Self::build(model, device, queue, info)
    }

    fn build(model: &Model, device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo) -> Result<Self, GpuError> {
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let packed = pack::pack(model);
        let kernels = create_kernels(&device);
        let weights = upload_weights(&device, &packed);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Runtime(format!("creating pipelines and weight buffers: {e}")));
        }
        let limits = device.limits();
        let per_motion = max_binding_floats_per_motion(&model.meta, &packed) as u64 * 4;
        let by_binding = (limits.max_storage_buffer_binding_size / per_motion.max(1)) as usize;
        let chunk = MAX_CHUNK.min(by_binding);
        if chunk == 0 {
            return Err(GpuError::Unsupported(format!(
                "one motion needs a {per_motion}-byte storage binding, above the device limit {}",
                limits.max_storage_buffer_binding_size
            )));
        }
        let max_groups = limits.max_compute_workgroups_per_dimension as usize;
        for l in &packed.layers {
            let x = match l.kind {
                LayerKind::Keep => div_ceil(l.o / 4 * l.j_out * l.t_out / 4, 64),
                LayerKind::Up => div_ceil(3 * l.o / 4 * l.j_out * l.t_in / 4, 64),
                LayerKind::ToMotion => div_ceil(l.j_out * l.t_out / 4, 64),
            };
            if x > max_groups || l.o > max_groups {
                return Err(GpuError::Unsupported(format!("layer {} needs {x} workgroups, above the limit {max_groups}", l.name)));
            }
        }
        Ok(Self { device, queue, info, model: model.clone(), packed, kernels, weights, plans: HashMap::new(), chunk })
    }

    /// The adapter the generator runs on.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The device and queue (cheap clones of the handles).
    pub fn device(&self) -> (&wgpu::Device, &wgpu::Queue) {
        (&self.device, &self.queue)
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Largest chunk of motions per pass (≤ [`MAX_CHUNK`], less where the device's binding limit requires it).
    pub fn chunk_size(&self) -> usize {
        self.chunk
    }

    fn bind(&self, kernel: Kernel, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let layout = self.kernels.get(kernel).get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor { label: None, layout: &layout, entries: &entries })
    }

    /// Dispatches of one conv / to-motion layer from `x` into `out` (keep, to-motion) or through `pre` (keep, up).
    #[allow(clippy::too_many_arguments)]
    fn layer_dispatches(
        &self,
        li: usize,
        batch: usize,
        x: &wgpu::Buffer,
        x_bstride: usize,
        s: &wgpu::Buffer,
        s_stride: usize,
        s_offset: usize,
        pre: &wgpu::Buffer,
        out: &wgpu::Buffer,
        skip: Option<&wgpu::Buffer>,
        demod_flags: u32,
        force_variant: Option<usize>,
    ) -> Vec<Dispatch> {
        let l = &self.packed.layers[li];
        let wb = &self.weights.layers[li];
        let b = batch as u32;
        let mut v = Vec::new();
        match l.kind {
            LayerKind::Keep | LayerKind::Up => {
                let up = l.kind == LayerKind::Up;
                let t = if up { l.t_in } else { l.t_out };
                let variant = force_variant.unwrap_or_else(|| conv_variant(up, t, l.o, l.j_out, batch));
                let (tb, ob) = (shaders::CONV[variant].frames, shaders::CONV[variant].channels);
                let params = uniform(
                    &self.device,
                    &l.name,
                    &[
                        l.c as u32,
                        (l.o / 4) as u32,
                        l.j_out as u32,
                        l.j_in as u32,
                        t as u32,
                        (t / tb) as u32,
                        x_bstride as u32,
                        s_stride as u32,
                        s_offset as u32,
                    ],
                );
                let kernel = Kernel::Conv(variant);
                let threads = if up { 3 } else { 1 } * l.o / ob * l.j_out * t / tb;
                v.push(Dispatch {
                    label: format!("{} ({})", l.name, if up { "up" } else { "keep" }),
                    kernel,
                    bind: self.bind(kernel, &[&params, x, s, &wb.weight, &wb.table, pre]),
                    groups: (div_ceil(threads, 64) as u32, b),
                });
                let dp = uniform(
                    &self.device,
                    "demod",
                    &[l.o as u32, l.j_out as u32, l.t_out as u32, up as u32, demod_flags, b, l.o_real as u32],
                );
                v.push(Dispatch {
                    label: format!("{} (demod)", l.name),
                    kernel: Kernel::Demod,
                    bind: self.bind(Kernel::Demod, &[&dp, pre, &wb.bias, out]),
                    groups: (div_ceil(batch * l.o, 64) as u32, 1),
                });
            }
            LayerKind::ToMotion => {
                let (jc, tc) = if l.level > 0 {
                    let c = &self.model.meta.levels[l.level - 1];
                    (c.topology.entities, c.frames)
                } else {
                    (0, 0)
                };
                let has_skip = skip.is_some() && l.level > 0;
                let params = uniform(
                    &self.device,
                    &l.name,
                    &[
                        l.c as u32,
                        l.j_out as u32,
                        l.t_out as u32,
                        (l.t_out / 4) as u32,
                        s_stride as u32,
                        s_offset as u32,
                        has_skip as u32,
                        jc as u32,
                        tc as u32,
                    ],
                );
                let skip_buf = if has_skip { skip.expect("checked") } else { &self.weights.dummy };
                v.push(Dispatch {
                    label: l.name.clone(),
                    kernel: Kernel::ToMotion,
                    bind: self.bind(Kernel::ToMotion, &[&params, x, s, &wb.weight, &wb.bias, &wb.table, skip_buf, out]),
                    groups: (div_ceil(l.j_out * l.t_out / 4, 64) as u32, b),
                });
            }
        }
        v
    }

    /// Builds (once per chunk size) the buffers and bind groups of a full forward for `batch` motions.
    fn make_plan(&self, batch: usize) -> Plan {
        let meta = &self.model.meta;
        let p = &self.packed;
        let (d, n) = (p.d, p.n_latent);
        let dev = &self.device;
        let z = scratch(dev, "z", 2 * batch * d);
        let m1 = scratch(dev, "map1", 2 * batch * d);
        let m2 = scratch(dev, "map2", 2 * batch * d);
        let latent_in = scratch(dev, "latent_in", batch * n * d);
        let wplus = scratch(dev, "wplus", batch * n * d);
        let styles = scratch(dev, "styles", batch * p.s_total);
        let act_len = meta
            .levels
            .iter()
            .zip(&p.level_channels)
            .map(|(l, c)| c * l.topology.entities * l.frames)
            .max()
            .unwrap_or(0);
        let pre_len = pre_floats_per_motion(p);
        let act_a = scratch(dev, "act_a", batch * act_len);
        let act_b = scratch(dev, "act_b", batch * act_len);
        let pre = scratch(dev, "pre", batch * pre_len);
        let motions: Vec<wgpu::Buffer> = meta
            .levels
            .iter()
            .map(|l| scratch(dev, "motion", batch * MOTION_CHANNELS * l.topology.entities * l.frames))
            .collect();

        // Mapping: z -> m1 -> m2 -> ... -> latent_in.
        let layers = p.mapping.len();
        let map_params: Vec<wgpu::Buffer> = (0..layers)
            .map(|k| uniform(dev, "mapping", &map_words(batch, d, k)))
            .collect();
        let mut mapping = Vec::new();
        for k in 0..layers {
            let src = if k == 0 { &z } else if (k - 1) % 2 == 0 { &m1 } else { &m2 };
            let dst = if k + 1 == layers { &latent_in } else if k % 2 == 0 { &m1 } else { &m2 };
            let (wt, bias) = &self.weights.mapping[k];
            mapping.push(Dispatch {
                label: format!("mapping.{k}"),
                kernel: Kernel::Linear,
                bind: self.bind(Kernel::Linear, &[&map_params[k], src, wt, bias, dst]),
                groups: (div_ceil(d / 4, 64) as u32, 0), // y set per call from the row count
            });
        }
        let compose_params = uniform(dev, "compose", &[batch as u32, n as u32, (d / 4) as u32, 0, n as u32, 0, 0, 0]);
        let compose = Dispatch {
            label: "compose".into(),
            kernel: Kernel::Compose,
            bind: self.bind(Kernel::Compose, &[&compose_params, &latent_in, &self.weights.mean, &wplus]),
            groups: (div_ceil(d / 4, 64) as u32, (batch * n) as u32),
        };

        let mut synth = Vec::new();
        let sp = uniform(dev, "styles", &[batch as u32, n as u32, (d / 4) as u32, (p.s_total / 4) as u32]);
        synth.push(Dispatch {
            label: "styles".into(),
            kernel: Kernel::Styles,
            bind: self.bind(
                Kernel::Styles,
                &[&sp, &wplus, &self.weights.styles_mt, &self.weights.styles_bias, &self.weights.styles_rows, &styles],
            ),
            groups: (div_ceil(p.s_total / 4, 64) as u32, div_ceil(batch, 4) as u32),
        });
        // Which buffer holds the current activation: None = the constant input.
        let mut cur: Option<bool> = None; // Some(false) = act_a, Some(true) = act_b
        for (li, l) in p.layers.iter().enumerate() {
            let (x, bstride) = match cur {
                None => (&self.weights.dummy, 0), // conv1 reads the constant through K
                Some(false) => (&act_a, l.c * l.j_in * l.t_in),
                Some(true) => (&act_b, l.c * l.j_in * l.t_in),
            };
            match l.kind {
                LayerKind::Keep if cur.is_none() => {
                    // conv1 on the constant: pre = s · K (linear.wgsl), then demod.
                    let nk = l.o * l.j_out * l.t_out;
                    let words = [batch as u32, l.c as u32, nk as u32, 0, (p.s_total / 4) as u32, (l.s_offset / 4) as u32, 0, 0];
                    let lp = uniform(dev, "conv1", &words);
                    synth.push(Dispatch {
                        label: format!("{} (s·K)", l.name),
                        kernel: Kernel::Linear,
                        bind: self.bind(Kernel::Linear, &[&lp, &styles, &self.weights.conv1_k, &self.weights.conv1_zero, &pre]),
                        groups: (div_ceil(nk / 4, 64) as u32, div_ceil(batch, 4) as u32),
                    });
                    let mut ds = self.layer_dispatches(li, batch, x, bstride, &styles, p.s_total, l.s_offset, &pre, &act_a, None, 1, None);
                    synth.push(ds.pop().expect("demod dispatch"));
                    cur = Some(false);
                }
                LayerKind::Keep | LayerKind::Up => {
                    let next = !cur.unwrap_or(true);
                    let out = if next { &act_b } else { &act_a };
                    synth.extend(self.layer_dispatches(li, batch, x, bstride, &styles, p.s_total, l.s_offset, &pre, out, None, 1, None));
                    cur = Some(next);
                }
                LayerKind::ToMotion => {
                    let skip = if l.level > 0 { Some(&motions[l.level - 1]) } else { None };
                    synth.extend(self.layer_dispatches(
                        li,
                        batch,
                        x,
                        bstride,
                        &styles,
                        p.s_total,
                        l.s_offset,
                        &pre,
                        &motions[l.level],
                        skip,
                        1,
                        None,
                    ));
                }
            }
        }
        Plan { batch, z, latent_in, wplus, motions, map_params, compose_params, mapping, compose, synth }
    }

    fn ensure_plan(&mut self, batch: usize) {
        if !self.plans.contains_key(&batch) {
            let plan = self.make_plan(batch);
            self.plans.insert(batch, plan);
        }
    }

    fn encode(&self, pass: &mut wgpu::ComputePass<'_>, dispatches: &[Dispatch], y_override: Option<u32>) {
        for d in dispatches {
            pass.set_pipeline(self.kernels.get(d.kernel));
            pass.set_bind_group(0, &d.bind, &[]);
            pass.dispatch_workgroups(d.groups.0, y_override.unwrap_or(d.groups.1), 1);
        }
    }

    /// Submits `encoder`, then maps `readback` and returns its `floats` values.
    fn finish_and_read(
        &self,
        encoder: wgpu::CommandEncoder,
        readback: &wgpu::Buffer,
        floats: usize,
    ) -> Result<Vec<f32>, GpuError> {
        self.queue.submit(Some(encoder.finish()));
        let slice = readback.slice(..(floats * 4) as u64);
        let (tx, rx) = mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Runtime(format!("waiting for the GPU: {e}")))?;
        rx.recv()
            .map_err(|_| GpuError::Runtime("buffer mapping callback was dropped".into()))?
            .map_err(|e| GpuError::Runtime(format!("mapping the readback buffer: {e}")))?;
        let out = {
            let view = slice.get_mapped_range().map_err(|e| GpuError::Runtime(format!("reading back: {e}")))?;
            bytemuck::cast_slice::<u8, f32>(&view).to_vec()
        };
        readback.unmap();
        Ok(out)
    }

    fn readback_buffer(&self, floats: usize) -> Result<wgpu::Buffer, GpuError> {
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
    fn scoped<T>(&self, f: impl FnOnce(&Self) -> Result<T, GpuError>) -> Result<T, GpuError> {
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

    /// The full forward pass for a validated request, in one submission with one readback.
    fn forward(&mut self, req: &Request) -> Result<Synthesis, GpuError> {
        let meta = self.model.meta.clone();
        let (d, n) = (meta.latent_dim, meta.n_latent);
        let b = req.batch;
        let chunk = self.chunk;
        let sizes: Vec<usize> = (0..b).step_by(chunk).map(|s| (b - s).min(chunk)).collect();
        for &s in &sizes {
            self.ensure_plan(s);
        }
        let motion_len = MOTION_CHANNELS * meta.finest().topology.entities * meta.finest().frames;
        let level_lens: Vec<usize> =
            meta.levels.iter().map(|l| MOTION_CHANNELS * l.topology.entities * l.frames).collect();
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
                    g.queue.write_buffer(pbuf, 0, bytemuck::cast_slice(&map_words(rows, d, k)));
                }
                let cp: [u32; 8] =
                    [cb as u32, n as u32, (d / 4) as u32, wplus_mode as u32, inject as u32, truncate, psi.to_bits(), 0];
                g.queue.write_buffer(&plan.compose_params, 0, bytemuck::cast_slice(&cp));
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
                        g.encode(&mut pass, &plan.mapping, Some(div_ceil(rows, 4) as u32));
                    }
                    g.encode(&mut pass, std::slice::from_ref(&plan.compose), None);
                    g.encode(&mut pass, &plan.synth, None);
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

    /// Per-dispatch wall times of one forward of `batch` (≤ chunk size) motions from z: each dispatch is submitted
    /// alone and waited for, `reps` times after a warm-up; returns (label, mean wall seconds, mean process CPU seconds
    /// where the OS reports them, else 0). Includes a submission's overhead (~0.1–0.2 ms on lavapipe), so it
    /// over-counts small kernels. Process CPU time is the useful measure for software adapters on a shared machine.
    pub fn profile(&mut self, batch: usize, reps: usize) -> Result<Vec<(String, f64, f64)>, GpuError> {
        self.check_op_batch(batch)?;
        let d = self.packed.d;
        // Fill the plan's buffers with one real forward first, so every kernel sees realistic data.
        let req = Request {
            latents: Latents::Z { z: modi_core::rng::z_for_seeds(1, batch, d), mix: None },
            batch,
            truncation: None,
            sub_motions: false,
        };
        self.forward(&req)?;
        let plan = &self.plans[&batch];
        let all: Vec<(&Dispatch, Option<u32>)> = plan
            .mapping
            .iter()
            .map(|x| (x, Some(div_ceil(batch, 4) as u32)))
            .chain(std::iter::once((&plan.compose, None)))
            .chain(plan.synth.iter().map(|x| (x, None)))
            .collect();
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
                    self.encode(&mut pass, std::slice::from_ref(disp), y);
                }
                self.queue.submit(Some(enc.finish()));
                self.device
                    .poll(wgpu::PollType::wait_indefinitely())
                    .map_err(|e| GpuError::Runtime(format!("waiting for the GPU: {e}")))?;
                if rep > 0 {
                    times += t.elapsed().as_secs_f64();
                    cpu += bench::process_cpu_seconds() - c0;
                }
            }
            out.push((disp.label.clone(), times / reps.max(1) as f64, cpu / reps.max(1) as f64));
        }
        Ok(out)
    }

    /// Mapping network only: z `(B, d)` → w `(B, d)`.
    fn run_mapping(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GpuError> {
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
                    g.queue.write_buffer(pbuf, 0, bytemuck::cast_slice(&map_words(cb, d, k)));
                }
                enc.copy_buffer_to_buffer(&upload, (start * d * 4) as u64, &plan.z, 0, (cb * d * 4) as u64);
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("mapping"), timestamp_writes: None });
                    g.encode(&mut pass, &plan.mapping, Some(div_ceil(cb, 4) as u32));
                }
                enc.copy_buffer_to_buffer(&plan.latent_in, 0, &readback, (start * d * 4) as u64, (cb * d * 4) as u64);
                start += cb;
            }
            g.finish_and_read(enc, &readback, batch * d)
        })
    }

    fn layer_index(&self, name: &str) -> Result<usize, GpuError> {
        self.packed.layers.iter().position(|l| l.name == name).ok_or_else(|| GpuError::UnknownLayer(name.into()))
    }

    fn check_len(what: &str, v: &[f32], expected: usize) -> Result<(), GpuError> {
        if v.len() != expected {
            return Err(GpuError::Shape { what: what.into(), expected, found: v.len() });
        }
        Ok(())
    }

    fn check_op_batch(&self, batch: usize) -> Result<(), GpuError> {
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
            let wp = storage_f32(&g.device, "op wplus", wplus);
            let s = scratch(&g.device, "op styles", batch * s_total);
            let sp = uniform(&g.device, "styles", &[batch as u32, n as u32, (d / 4) as u32, (s_total / 4) as u32]);
            let w = &g.weights;
            let disp = Dispatch {
                label: "styles".into(),
                kernel: Kernel::Styles,
                bind: g.bind(Kernel::Styles, &[&sp, &wp, &w.styles_mt, &w.styles_bias, &w.styles_rows, &s]),
                groups: (div_ceil(s_total / 4, 64) as u32, div_ceil(batch, 4) as u32),
            };
            g.run_ops(&[disp], &[(&s, batch * s_total)]).map(|mut v| v.remove(0))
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
            if cv.up != (l.kind == LayerKind::Up) || t % cv.frames != 0 || l.o % cv.channels != 0 {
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
            let x = storage_f32(&g.device, "op x", &input);
            let s = storage_f32(&g.device, "op s", &style);
            let pre = scratch(&g.device, "op pre", batch * pre_floats(&l));
            let raw = scratch(&g.device, "op raw", batch * out_len);
            let out = scratch(&g.device, "op out", batch * out_len);
            let mut disp = g.layer_dispatches(li, batch, &x, in_len, &s, l.c, 0, &pre, &out, None, 1, variant);
            // A second demod pass in raw mode gives the pre-demod tensor (for up: after the blur).
            let raw_pass = g.layer_dispatches(li, batch, &x, in_len, &s, l.c, 0, &pre, &raw, None, 0, variant);
            disp.push(raw_pass.into_iter().nth(1).expect("demod dispatch"));
            let mut r = g.run_ops(&disp, &[(&raw, batch * out_len), (&out, batch * out_len)])?;
            let o = r.pop().expect("two outputs");
            let p = r.pop().expect("two outputs");
            Ok((unpad(p), unpad(o)))
        })
    }

    /// Op-level: to-motion `name` on input `(B, C, J, T)`, style `(B, C)` and, for levels > 0, the coarser skip
    /// `(B, 4, J_c, T/2)`; returns `(B, 4, J, T)` — the contract of `modi_core::cpu::ops::to_motion`.
    pub fn op_to_motion(
        &mut self,
        name: &str,
        input: &[f32],
        style: &[f32],
        skip: Option<&[f32]>,
        batch: usize,
    ) -> Result<Vec<f32>, GpuError> {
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
            let x = storage_f32(&g.device, "op x", &input);
            let s = storage_f32(&g.device, "op s", &style);
            let sk = skip.map(|v| storage_f32(&g.device, "op skip", v));
            let out = scratch(&g.device, "op out", batch * out_len);
            let disp = g.layer_dispatches(li, batch, &x, in_len, &s, l.c, 0, &g.weights.dummy, &out, sk.as_ref(), 1, None);
            g.run_ops(&disp, &[(&out, batch * out_len)]).map(|mut v| v.remove(0))
        })
    }

    /// Runs dispatches in one submission and reads back the given buffers (one readback buffer).
    fn run_ops(&self, disp: &[Dispatch], outputs: &[(&wgpu::Buffer, usize)]) -> Result<Vec<Vec<f32>>, GpuError> {
        let total: usize = outputs.iter().map(|o| o.1).sum();
        let readback = self.readback_buffer(total)?;
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("op") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("op"), timestamp_writes: None });
            self.encode(&mut pass, disp, None);
        }
        let mut off = 0;
        for (buf, len) in outputs {
            enc.copy_buffer_to_buffer(buf, 0, &readback, (off * 4) as u64, (len * 4) as u64);
            off += len;
        }
        let data = self.finish_and_read(enc, &readback, total)?;
        let mut out = Vec::new();
        let mut off = 0;
        for (_, len) in outputs {
            out.push(data[off..off + len].to_vec());
            off += len;
        }
        Ok(out)
    }
}

/// Invocations a conv dispatch should keep at least, so a batch still spreads over several workgroups and cores
/// (override: `MODI_GPU_MIN_INVOCATIONS`).
fn min_invocations() -> usize {
    std::env::var("MODI_GPU_MIN_INVOCATIONS").ok().and_then(|v| v.parse().ok()).unwrap_or(256)
}

/// The conv kernel for a layer with `t` (input) frames, `o` output channels and `j` output entities at batch size
/// `batch`: the most frames per invocation dividing `t`, then the most channels dividing `o` (at most
/// `MODI_GPU_MAX_OB`, default 32) that still leave [`min_invocations`] invocations; larger register blocks need fewer
/// loads per multiply-add, which is what limits CPU adapters.
fn conv_variant(up: bool, t: usize, o: usize, j: usize, batch: usize) -> usize {
    let cap: usize = std::env::var("MODI_GPU_MAX_OB").ok().and_then(|v| v.parse().ok()).unwrap_or(32);
    let mut fits: Vec<usize> = (0..shaders::CONV.len())
        .filter(|&i| {
            let v = &shaders::CONV[i];
            v.up == up && t % v.frames == 0 && o % v.channels == 0 && (v.channels <= cap || v.channels == 4)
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

/// `(B, c, rest…)` → `(B, c_pad, rest…)` with zeros in the added channels (rest = the per-channel block).
fn pad_channels(v: &[f32], batch: usize, c: usize, c_pad: usize) -> Vec<f32> {
    if c == c_pad {
        return v.to_vec();
    }
    let per = v.len() / batch;
    let block = per / c;
    let mut out = vec![0.0f32; batch * c_pad * block];
    for b in 0..batch {
        out[b * c_pad * block..][..c * block].copy_from_slice(&v[b * per..][..per]);
    }
    out
}

/// Inverse of [`pad_channels`].
fn unpad_channels(v: &[f32], batch: usize, c_pad: usize, c: usize) -> Vec<f32> {
    if c == c_pad {
        return v.to_vec();
    }
    let per = v.len() / batch;
    let block = per / c_pad;
    (0..batch).flat_map(|b| v[b * per..][..c * block].iter().copied()).collect()
}

/// Floats of the `pre` scratch one motion needs for a layer: keep `O·J·T`, up `3·O·J_f·T_c`.
fn pre_floats(l: &PackedLayer) -> usize {
    match l.kind {
        LayerKind::Keep => l.o * l.j_out * l.t_out,
        LayerKind::Up => 3 * l.o * l.j_out * l.t_in,
        LayerKind::ToMotion => 0,
    }
}

fn pre_floats_per_motion(p: &PackedModel) -> usize {
    p.layers.iter().map(pre_floats).max().unwrap_or(0)
}

/// The largest storage binding one motion needs, in floats.
fn max_binding_floats_per_motion(meta: &modi_core::ModelMeta, p: &PackedModel) -> usize {
    let act = meta.levels.iter().zip(&p.level_channels).map(|(l, c)| c * l.topology.entities * l.frames).max().unwrap_or(0);
    [act, pre_floats_per_motion(p), p.n_latent * p.d, 2 * p.d, p.s_total].into_iter().max().unwrap_or(1)
}

fn make_pipeline(device: &wgpu::Device, s: shaders::Shader) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(s.file),
        source: wgpu::ShaderSource::Wgsl(s.source.into()),
    });
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(s.file),
        layout: None,
        module: &module,
        entry_point: Some(s.entry),
        compilation_options: Default::default(),
        cache: None,
    })
}

fn create_kernels(device: &wgpu::Device) -> Kernels {
    let make = |s: shaders::Shader| make_pipeline(device, s);
    Kernels {
        linear: make(shaders::LINEAR),
        compose: make(shaders::COMPOSE),
        styles: make(shaders::STYLES),
        demod: make(shaders::DEMOD),
        to_motion: make(shaders::TO_MOTION),
        conv: shaders::CONV.iter().map(|_| std::sync::OnceLock::new()).collect(),
        device: device.clone(),
    }
}

fn upload_weights(device: &wgpu::Device, p: &PackedModel) -> Weights {
    Weights {
        mapping: p
            .mapping
            .iter()
            .map(|(w, b)| (storage_f32(device, "mapping.weight", w), storage_f32(device, "mapping.bias", b)))
            .collect(),
        styles_mt: storage_f32(device, "styles.weight", &p.styles_mt),
        styles_bias: storage_f32(device, "styles.bias", &p.styles_bias),
        styles_rows: storage_u32(device, "styles.rows", &p.styles_rows),
        layers: p
            .layers
            .iter()
            .map(|l| LayerBuffers {
                weight: storage_f32(device, &l.name, &l.weight),
                bias: storage_f32(device, &l.name, &l.bias),
                table: storage_u32(device, &l.name, &l.table),
            })
            .collect(),
        conv1_k: storage_f32(device, "conv1 on const", &p.conv1_k),
        conv1_zero: scratch(device, "zeros", p.conv1_k.len() / p.layers[0].c),
        mean: scratch(device, "mean latent", p.d),
        dummy: scratch(device, "dummy", 4),
    }
}

impl Backend for GpuGenerator {
    fn name(&self) -> String {
        format!("gpu: {} ({:?})", self.info.name, self.info.backend)
    }

    fn map(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        if batch == 0 {
            return Err(GenerateError::EmptyBatch);
        }
        modi_core::latent::check_input("z", z, batch * self.model.meta.latent_dim)?;
        Ok(self.run_mapping(z, batch)?)
    }

    fn generate(&mut self, req: &Request) -> Result<Synthesis, GenerateError> {
        validate_request(req, self.model.meta.latent_dim, self.model.meta.n_latent)?;
        let out = self.forward(req)?;
        if let Some(index) = out.motion.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite {
                what: "generated motion (a constant feature map makes the data demodulation divide by zero)".into(),
                index,
            });
        }
        Ok(out)
    }
}
