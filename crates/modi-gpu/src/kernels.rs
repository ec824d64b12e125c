//! The compute pipelines (one per registered shader, conv variants and the encoder's kernel compiled on first use),
//! the [`Dispatch`] record every op builder returns, and binding / recording of dispatches.

use crate::{GpuGenerator, shaders};

/// The compute pipelines, one per shader.
pub(crate) struct Kernels {
    pub(crate) linear: wgpu::ComputePipeline,
    pub(crate) linear_row: wgpu::ComputePipeline,
    pub(crate) linear_row_uniform: wgpu::ComputePipeline,
    pub(crate) compose: wgpu::ComputePipeline,
    pub(crate) styles: wgpu::ComputePipeline,
    pub(crate) styles_one: wgpu::ComputePipeline,
    /// One per `shaders::CONV` variant, compiled on first use (CPU adapters take a while to compile the large ones).
    pub(crate) conv: Vec<std::sync::OnceLock<wgpu::ComputePipeline>>,
    pub(crate) device: wgpu::Device,
    pub(crate) demod: wgpu::ComputePipeline,
    pub(crate) to_motion: wgpu::ComputePipeline,
    /// The encoder's plain skeletal conv, compiled on first use.
    pub(crate) skel_conv: std::sync::OnceLock<wgpu::ComputePipeline>,
    /// The discriminator's minibatch stddev, compiled on first use.
    pub(crate) minibatch_stddev: std::sync::OnceLock<wgpu::ComputePipeline>,
    /// Invocations per workgroup of the kernels with a `WORKGROUP` override (conv variants, demod, linear's
    /// `main`, skel_conv): [`workgroup_size`] of the adapter.
    pub(crate) workgroup: u32,
}

/// The `WORKGROUP` of the kernels that declare it: 64 on GPUs; 16 on CPU adapters (lavapipe, llvmpipe, SwiftShader),
/// which run each workgroup on one thread, so a batch-1 layer (40 invocations at the coarse levels) needs small
/// workgroups to use more than one core. Measured on lavapipe, AMD EPYC, 2 threads: a batch-1 keep conv
/// 3.9 -> 3.0 ms; 8 gained nothing over 16.
pub(crate) fn workgroup_size(device_type: wgpu::DeviceType) -> u32 {
    let [cpu, gpu] = shaders::WORKGROUP_SIZES;
    if device_type == wgpu::DeviceType::Cpu { cpu } else { gpu }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kernel {
    /// Linear layer, blocks of 4 rows.
    Linear,
    /// Linear layer, one row.
    LinearRow,
    /// Linear layer, one row read from a uniform block ([`Resource::Uniform`]).
    LinearRowUniform,
    Compose,
    /// Styles, several motions.
    Styles,
    /// Styles, one motion.
    StylesOne,
    /// Keep or up conv: index into `shaders::CONV`.
    Conv(usize),
    Demod,
    ToMotion,
    SkelConv,
    MinibatchStddev,
}

impl Kernels {
    pub(crate) fn get(&self, k: Kernel) -> &wgpu::ComputePipeline {
        match k {
            Kernel::Linear => &self.linear,
            Kernel::LinearRow => &self.linear_row,
            Kernel::LinearRowUniform => &self.linear_row_uniform,
            Kernel::Compose => &self.compose,
            Kernel::Styles => &self.styles,
            Kernel::StylesOne => &self.styles_one,
            Kernel::Conv(v) => self.conv[v].get_or_init(|| make_pipeline(&self.device, shaders::CONV[v].shader, self.workgroup)),
            Kernel::Demod => &self.demod,
            Kernel::ToMotion => &self.to_motion,
            Kernel::SkelConv => self.skel_conv.get_or_init(|| make_pipeline(&self.device, shaders::SKEL_CONV, self.workgroup)),
            Kernel::MinibatchStddev => self.minibatch_stddev.get_or_init(|| make_pipeline(&self.device, shaders::MINIBATCH_STDDEV, self.workgroup)),
        }
    }
}

/// One binding of a bind group: a buffer, the first [`UNIFORM_BLOCK_BYTES`] of a buffer as a uniform block, or a
/// texture (weight or activation, [`crate::buffers`]).
#[derive(Clone, Copy)]
pub(crate) enum Resource<'a> {
    Buffer(&'a wgpu::Buffer),
    Uniform(&'a wgpu::Buffer),
    Texture(&'a wgpu::TextureView),
}

/// Bytes of the uniform blocks kernels read their small inputs from (`array<vec4<f32>, 4096>`): WebGPU's default
/// `max_uniform_buffer_binding_size`.
pub(crate) const UNIFORM_BLOCK_BYTES: u64 = 65536;

/// Whether `buffer` may be bound as a [`Resource::Uniform`] whose kernel reads vec4s `0 .. end4`.
pub(crate) fn fits_uniform_block(buffer: &wgpu::Buffer, end4: usize) -> bool {
    buffer.usage().contains(wgpu::BufferUsages::UNIFORM) && buffer.size() >= UNIFORM_BLOCK_BYTES && end4 as u64 * 16 <= UNIFORM_BLOCK_BYTES
}

/// One recorded dispatch: kernel, bind group, workgroup counts.
pub(crate) struct Dispatch {
    /// What it computes, for profiles, e.g. `convs.4 (keep)`.
    pub(crate) label: String,
    pub(crate) kernel: Kernel,
    pub(crate) bind: wgpu::BindGroup,
    pub(crate) groups: (u32, u32),
}

/// The pipeline of `s`'s entry point; a shader declaring `override WORKGROUP` gets `workgroup` for it.
pub(crate) fn make_pipeline(device: &wgpu::Device, s: shaders::Shader, workgroup: u32) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some(s.file), source: wgpu::ShaderSource::Wgsl(s.source.into()) });
    let constants = [("WORKGROUP", f64::from(workgroup))];
    let overrides: &[(&str, f64)] = if s.source.contains("override WORKGROUP") { &constants } else { &[] };
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(s.file),
        layout: None,
        module: &module,
        entry_point: Some(s.entry),
        compilation_options: wgpu::PipelineCompilationOptions { constants: overrides, ..Default::default() },
        cache: None,
    })
}

pub(crate) fn create_kernels(device: &wgpu::Device, workgroup: u32) -> Kernels {
    let make = |s: shaders::Shader| make_pipeline(device, s, workgroup);
    Kernels {
        linear: make(shaders::LINEAR),
        linear_row: make(shaders::LINEAR_ROW),
        linear_row_uniform: make(shaders::LINEAR_ROW_UNIFORM),
        compose: make(shaders::COMPOSE),
        styles: make(shaders::STYLES),
        styles_one: make(shaders::STYLES_ONE),
        demod: make(shaders::DEMOD),
        to_motion: make(shaders::TO_MOTION),
        skel_conv: std::sync::OnceLock::new(),
        minibatch_stddev: std::sync::OnceLock::new(),
        conv: shaders::CONV.iter().map(|_| std::sync::OnceLock::new()).collect(),
        device: device.clone(),
        workgroup,
    }
}

impl GpuGenerator {
    /// A bind group of `buffers` at bindings 0, 1, … of `kernel`'s layout.
    pub(crate) fn bind(&self, kernel: Kernel, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let resources: Vec<Resource<'_>> = buffers.iter().map(|b| Resource::Buffer(b)).collect();
        self.bind_resources(kernel, &resources)
    }

    /// A bind group of buffers and textures at bindings 0, 1, … of `kernel`'s layout.
    pub(crate) fn bind_resources(&self, kernel: Kernel, resources: &[Resource<'_>]) -> wgpu::BindGroup {
        let layout = self.kernels.get(kernel).get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry<'_>> = resources
            .iter()
            .enumerate()
            .map(|(i, r)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: match r {
                    Resource::Buffer(b) => b.as_entire_binding(),
                    Resource::Uniform(b) => wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: b,
                        offset: 0,
                        size: std::num::NonZeroU64::new(UNIFORM_BLOCK_BYTES),
                    }),
                    Resource::Texture(t) => wgpu::BindingResource::TextureView(t),
                },
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor { label: None, layout: &layout, entries: &entries })
    }

    pub(crate) fn record_dispatches(&self, pass: &mut wgpu::ComputePass<'_>, dispatches: &[Dispatch], y_override: Option<u32>) {
        for d in dispatches {
            pass.set_pipeline(self.kernels.get(d.kernel));
            pass.set_bind_group(0, &d.bind, &[]);
            pass.dispatch_workgroups(d.groups.0, y_override.unwrap_or(d.groups.1), 1);
        }
    }
}
