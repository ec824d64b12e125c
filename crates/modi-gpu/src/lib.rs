//! modi-gpu: the MoDi generator on the GPU, as WGSL compute shaders (`shaders/` at the repository root) on wgpu.
//!
//! [`GpuGenerator`] uploads a [`modi_core::Model`]'s weights once (repacked, see `pack`), and implements
//! [`modi_core::latent::Backend`]: a generation runs the mapping network, the W+ composition (style mixing,
//! truncation) and the synthesis network in **one** command submission and reads back **one** buffer (motion, W+ and
//! the optional sub-motions). Batches are processed in chunks of at most [`MAX_CHUNK`] motions inside that submission
//! so every storage binding stays within `wgpu::Limits::default()` (128 MiB).
//!
//! Every kernel stays within the WebGPU default limits (64 invocations per workgroup, ≤ 7 storage buffers per stage,
//! workgroup memory only in the stddev reduction (256 B), no optional features; checked by `tests/shaders.rs`), so the same shaders run
//! on lavapipe, native GPUs and WebGPU.
//!
//! Layout: one dispatch builder per op in `ops/` (named like its shader and its CPU twin in `modi_core::cpu`, same op
//! boundaries: `linear` (mapping layers; conv1 as `s · K` since its input is the learned constant), `compose` (W+:
//! mixing, truncation), `styles` (all layers' styles in one dispatch), `keep_conv` / `up_conv` (modulated skeletal
//! convs over the sparse edge lists, register-blocked over frames × output channels; the variants of
//! `shaders/generated/` are written by `cargo xtask codegen` and picked per layer and batch size), `demod` (the up
//! layers' overlap-add + blur, data demod, bias, leaky ReLU), `to_motion` (with the upsampled, unpooled skip),
//! `skel_conv` (the encoder and discriminator convs), `minibatch_stddev` (the discriminator's batch channel)); `plan` chains them into a chunk size's forward, `forward` runs a generation,
//! `device` owns the one submit-and-read-back path (counted: [`GpuGenerator::transfers`]), `ops::api` is the
//! op-level test API. Channel counts are padded to multiples of 4 internally; frame counts and the latent size must
//! be multiples of 4.
//!
//! Tuning knobs (environment, for experiments): `MODI_GPU_MAX_OB` (largest channel block, default 32),
//! `MODI_GPU_MIN_INVOCATIONS` (smallest conv dispatch, default 64; measured on lavapipe, bigger register blocks beat
//! more parallelism down to about one workgroup), `MODI_GPU_TRACE` (print submit / wait times),
//! `MODI_GPU_PROFILE_IN_PASS` (see [`GpuGenerator::profile`]); in the API, [`GpuGenerator::set_workgroup_size`].
//!
//! Weights live in `rgba32float` textures read with `textureLoad` (`buffers::weight_texture`), the synthesis
//! activations and the convs' pre-demod outputs in activation textures of the same layout
//! (`buffers::activation_texture`, written with `textureStore`), and the one-row kernels read their small inputs
//! as uniform blocks: lavapipe accesses texels as vectors and loads a lane-uniform uniform value once, but goes lane
//! by lane and float by float through storage buffers inside loops.
//!
//! Tensor layouts of the public API are those of `modi_core`: activations `(B, C, J, T)`, styles `(B, C)`,
//! z / w `(B, latent_dim)`, W+ `(B, n_latent, latent_dim)`, all f32, row-major.

mod buffers;
mod device;
mod discriminator;
mod encoder;
mod error;
mod forward;
mod kernels;
mod ops;
mod pack;
mod params;
mod plan;
mod profile;
pub mod shaders;

use std::collections::HashMap;

use modi_core::Model;
use modi_core::latent::{Backend, GenerateError, Request, Synthesis, validate_request};
use modi_core::meta::LayerKind;

pub use device::Transfers;
pub use error::GpuError;

use buffers::{Weights, div_ceil, upload_weights};
use device::open_device;
use kernels::{Kernels, create_kernels};
use pack::PackedModel;
use plan::{Plan, max_binding_floats_per_motion, texture_floats_per_motion};

/// Largest number of motions processed by one pass through the network; larger batches are split into chunks
/// (inside the same submission).
pub const MAX_CHUNK: usize = 256;

/// Refuses a model whose conv layers would need more workgroups than `limits` allow at `workgroup` invocations each.
fn check_workgroups(packed: &PackedModel, workgroup: u32, limits: &wgpu::Limits) -> Result<(), GpuError> {
    let max_groups = limits.max_compute_workgroups_per_dimension as usize;
    let wg = workgroup as usize;
    for l in &packed.layers {
        let x = match l.kind {
            LayerKind::Keep => div_ceil(l.o / 4 * l.j_out * l.t_out / 4, wg),
            LayerKind::Up => div_ceil(3 * l.o / 4 * l.j_out * l.t_in / 4, wg),
            LayerKind::ToMotion => div_ceil(l.j_out * l.t_out / 4, 64),
        };
        if x > max_groups || l.o > max_groups {
            return Err(GpuError::Unsupported(format!("layer {} needs {x} workgroups, above the limit {max_groups}", l.name)));
        }
    }
    Ok(())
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
    /// The encoder's weights and plans, uploaded on the first encode.
    encoder: Option<encoder::GpuEncoder>,
    /// The discriminator's weights and plans, uploaded on the first discriminate.
    discriminator: Option<discriminator::GpuDiscriminator>,
    /// Test / experiment override of the predictor's weight piece size (bytes).
    encoder_piece_bytes: Option<u64>,
    /// Command submissions and buffer readbacks so far ([`GpuGenerator::transfers`]).
    transfers: device::TransferCounters,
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
        let kernels = create_kernels(&device, kernels::workgroup_size(info.device_type));
        let limits = device.limits();
        let weights = upload_weights(&device, &queue, &packed);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Runtime(format!("creating pipelines and weight buffers: {e}")));
        }
        let weights = weights?;
        let per_motion = max_binding_floats_per_motion(&model.meta, &packed) as u64 * 4;
        let by_binding = (limits.max_storage_buffer_binding_size / per_motion.max(1)) as usize;
        if by_binding == 0 {
            return Err(GpuError::Unsupported(format!(
                "one motion needs a {per_motion}-byte storage binding, above the device limit {}",
                limits.max_storage_buffer_binding_size
            )));
        }
        let act_floats = texture_floats_per_motion(&model.meta, &packed);
        let by_texture = buffers::activation_texture_motions(&device, act_floats);
        if by_texture == 0 {
            return Err(GpuError::Unsupported(format!(
                "one motion's activation of {act_floats} floats needs an activation texture taller than the device limit {}",
                limits.max_texture_dimension_2d
            )));
        }
        let chunk = MAX_CHUNK.min(by_binding).min(by_texture);
        check_workgroups(&packed, kernels.workgroup, &limits)?;
        Ok(Self {
            device,
            queue,
            info,
            model: model.clone(),
            packed,
            kernels,
            weights,
            plans: HashMap::new(),
            chunk,
            encoder: None,
            discriminator: None,
            encoder_piece_bytes: None,
            transfers: Default::default(),
        })
    }

    /// Invocations per workgroup of the kernels with a `WORKGROUP` override (conv variants, demod, linear's blocks,
    /// skel_conv):
    /// chosen from the adapter type at creation (`shaders::WORKGROUP_SIZES`: 16 on CPU adapters, 64 on GPUs).
    pub fn workgroup_size(&self) -> u32 {
        self.kernels.workgroup
    }

    /// Recompiles those kernels for `workgroup` invocations per workgroup (1 to the device's
    /// `max_compute_invocations_per_workgroup` and `max_compute_workgroup_size_x`) and drops every plan, the encoder
    /// and the discriminator (rebuilt on next use). For tests (CI's only adapter is a CPU one, which would otherwise
    /// never run the GPU size) and experiments.
    pub fn set_workgroup_size(&mut self, workgroup: u32) -> Result<(), GpuError> {
        let limits = self.device.limits();
        let max = limits.max_compute_invocations_per_workgroup.min(limits.max_compute_workgroup_size_x);
        if workgroup == 0 || workgroup > max {
            return Err(GpuError::Unsupported(format!("workgroup size {workgroup}: expected 1 to {max}")));
        }
        check_workgroups(&self.packed, workgroup, &limits)?;
        self.kernels = create_kernels(&self.device, workgroup);
        self.plans.clear();
        self.encoder = None;
        self.discriminator = None;
        Ok(())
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

    /// Largest chunk of motions per pass (≤ [`MAX_CHUNK`], less where the device's storage-binding or texture-size
    /// limit requires it).
    pub fn chunk_size(&self) -> usize {
        self.chunk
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
        modi_core::latent::check_latent("z", z, batch * self.model.meta.latent_dim)?;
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

    fn encode(&mut self, motion: &[f32], batch: usize, mask: modi_core::FrameMask) -> Result<Vec<f32>, GenerateError> {
        let wp = self.encode_motion(motion, batch, mask)?;
        if let Some(index) = wp.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite { what: "encoded W+ (the motion's values overflow the encoder)".into(), index });
        }
        Ok(wp)
    }

    fn discriminate(&mut self, motion: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        let logits = self.discriminate_motion(motion, batch)?;
        if let Some(index) = logits.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite { what: "discriminator logits (the motion's values overflow the network)".into(), index });
        }
        Ok(logits)
    }
}
