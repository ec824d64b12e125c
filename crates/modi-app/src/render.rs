//! The 3D viewport on wgpu, drawn through an `egui_wgpu` paint callback.
//!
//! [`ViewportRenderer`] lives in the egui renderer's `callback_resources`. Each frame the UI builds a
//! [`crate::scene::Scene`] and hands it to a [`ViewportCallback`]: its `prepare` draws the scene into an
//! offscreen colour + depth target (4× MSAA by default) of the viewport's pixel size (on egui's command encoder), and its `paint`
//! blits the resolved image into egui's render pass inside the callback's rect. Capsules are instanced from one
//! unit-capsule template (two hemispheres joined by a cylinder) and lit in the fragment shader; the grid and the
//! trajectory are a line list. [`render_offscreen`] draws the same scene into an image without a window (tests).

use eframe::egui;
use eframe::egui_wgpu::{self, CallbackResources, CallbackTrait, ScreenDescriptor};
use eframe::wgpu;
use wgpu::util::DeviceExt;

use crate::scene::{Capsule, LineVertex, Scene};

const SHADER: &str = include_str!("../shaders/viewport.wgsl");
const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Segments around a capsule and rings per hemisphere of the template.
const SEG: u32 = 16;
const HALF: u32 = 6;

/// Unit-capsule template: `(x, y, z, side)` per vertex (see `shaders/viewport.wgsl`) and triangle indices
/// ([`modi_motion::capsule::unit_capsule`], the glTF export's capsules at a finer tessellation).
pub fn capsule_template() -> (Vec<[f32; 4]>, Vec<u32>) {
    modi_motion::capsule::unit_capsule(SEG, HALF)
}

struct Targets {
    size: [u32; 2],
    /// The multisampled colour target (`None` without MSAA: draw straight into `resolve`).
    msaa: Option<wgpu::TextureView>,
    resolve_tex: wgpu::Texture,
    resolve: wgpu::TextureView,
    depth: wgpu::TextureView,
    blit_bind: Option<wgpu::BindGroup>,
}

/// GPU resources of the viewport.
pub struct ViewportRenderer {
    capsule_pipeline: wgpu::RenderPipeline,
    line_pipeline: wgpu::RenderPipeline,
    /// `None` when created for offscreen use only.
    blit_pipeline: Option<wgpu::RenderPipeline>,
    blit_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    uniforms: wgpu::Buffer,
    uniform_bind: wgpu::BindGroup,
    template_vb: wgpu::Buffer,
    template_ib: wgpu::Buffer,
    template_indices: u32,
    instances: wgpu::Buffer,
    instance_cap: usize,
    lines: wgpu::Buffer,
    line_cap: usize,
    targets: Option<Targets>,
    /// Counts drawn in the last prepared frame.
    counts: (u32, u32),
    /// MSAA samples of the offscreen target (1 or 4).
    samples: u32,
}

fn buffer(device: &wgpu::Device, label: &str, bytes: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size: bytes.max(16), usage, mapped_at_creation: false })
}

impl ViewportRenderer {
    /// Creates pipelines; `target_format` is egui's render target (for the blit), `None` for offscreen use;
    /// `samples`: MSAA of the 3D image, 4 (smooth edges) or 1 (cheapest on software rasterisers).
    pub fn new(device: &wgpu::Device, target_format: Option<wgpu::TextureFormat>, samples: u32) -> Self {
        let samples = if samples >= 4 { 4 } else { 1 };
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("modi-app viewport.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let uniform_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("viewport uniforms"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("viewport"),
            bind_group_layouts: &[Some(&uniform_layout)],
            immediate_size: 0,
        });
        let depth = Some(wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        });
        let msaa = wgpu::MultisampleState { count: samples, mask: !0, alpha_to_coverage_enabled: false };
        let colour_target = [Some(wgpu::ColorTargetState { format: COLOUR_FORMAT, blend: None, write_mask: wgpu::ColorWrites::ALL })];
        let v4 = |loc: u32, off: u64| wgpu::VertexAttribute { format: wgpu::VertexFormat::Float32x4, offset: off, shader_location: loc };
        let capsule_buffers = [
            Some(wgpu::VertexBufferLayout { array_stride: 16, step_mode: wgpu::VertexStepMode::Vertex, attributes: &[v4(0, 0)] }),
            Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Capsule>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &[v4(1, 0), v4(2, 16), v4(3, 32)],
            }),
        ];
        let capsule_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("capsules"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_capsule"),
                compilation_options: Default::default(),
                buffers: &capsule_buffers,
            },
            primitive: wgpu::PrimitiveState { cull_mode: Some(wgpu::Face::Back), ..Default::default() },
            depth_stencil: depth.clone(),
            multisample: msaa,
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_capsule"),
                compilation_options: Default::default(),
                targets: &colour_target,
            }),
            multiview_mask: None,
            cache: None,
        });
        let line_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<LineVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &[v4(0, 0), v4(1, 16)],
        })];
        let line_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("lines"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_line"),
                compilation_options: Default::default(),
                buffers: &line_buffers,
            },
            primitive: wgpu::PrimitiveState { topology: wgpu::PrimitiveTopology::LineList, ..Default::default() },
            depth_stencil: depth,
            multisample: msaa,
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_line"),
                compilation_options: Default::default(),
                targets: &colour_target,
            }),
            multiview_mask: None,
            cache: None,
        });
        let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("viewport blit"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let blit_pipeline = target_format.map(|format| {
            let blit_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("viewport blit"),
                bind_group_layouts: &[Some(&blit_layout)],
                immediate_size: 0,
            });
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("viewport blit"),
                layout: Some(&blit_pl),
                vertex: wgpu::VertexState { module: &module, entry_point: Some("vs_blit"), compilation_options: Default::default(), buffers: &[] },
                primitive: Default::default(),
                depth_stencil: None,
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_blit"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState { format, blend: None, write_mask: wgpu::ColorWrites::ALL })],
                }),
                multiview_mask: None,
                cache: None,
            })
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("viewport blit"),
            mag_filter: wgpu::FilterMode::Nearest,
            min_filter: wgpu::FilterMode::Nearest,
            ..Default::default()
        });
        let uniforms = buffer(
            device,
            "viewport uniforms",
            std::mem::size_of::<crate::scene::Uniforms>() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let uniform_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("viewport uniforms"),
            layout: &uniform_layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: uniforms.as_entire_binding() }],
        });
        let (tv, ti) = capsule_template();
        let template_vb = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("capsule template"),
            contents: bytemuck::cast_slice(&tv),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let template_ib = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("capsule template indices"),
            contents: bytemuck::cast_slice(&ti),
            usage: wgpu::BufferUsages::INDEX,
        });
        let vb = wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST;
        ViewportRenderer {
            capsule_pipeline,
            line_pipeline,
            blit_pipeline,
            blit_layout,
            sampler,
            uniforms,
            uniform_bind,
            template_vb,
            template_ib,
            template_indices: ti.len() as u32,
            instances: buffer(device, "capsules", 64 * 48, vb),
            instance_cap: 64,
            lines: buffer(device, "lines", 1024 * 32, vb),
            line_cap: 1024,
            targets: None,
            counts: (0, 0),
            samples,
        }
    }

    fn ensure_targets(&mut self, device: &wgpu::Device, size: [u32; 2]) {
        if self.targets.as_ref().is_some_and(|t| t.size == size) {
            return;
        }
        let extent = wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: 1 };
        let tex = |label: &str, format, samples, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: extent,
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let att = wgpu::TextureUsages::RENDER_ATTACHMENT;
        let msaa = (self.samples > 1).then(|| tex("viewport msaa", COLOUR_FORMAT, self.samples, att).create_view(&Default::default()));
        let depth = tex("viewport depth", DEPTH_FORMAT, self.samples, att).create_view(&Default::default());
        let resolve_tex = tex("viewport image", COLOUR_FORMAT, 1, att | wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_SRC);
        let resolve = resolve_tex.create_view(&Default::default());
        let blit_bind = self.blit_pipeline.as_ref().map(|_| {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("viewport blit"),
                layout: &self.blit_layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&resolve) },
                    wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::Sampler(&self.sampler) },
                ],
            })
        });
        self.targets = Some(Targets { size, msaa, resolve_tex, resolve, depth, blit_bind });
    }

    /// Uploads `scene` and draws it into the offscreen target of `size` pixels, recording into `encoder`.
    pub fn draw(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, encoder: &mut wgpu::CommandEncoder, scene: &Scene, size: [u32; 2]) {
        let size = [size[0].max(1), size[1].max(1)];
        self.ensure_targets(device, size);
        let vb = wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST;
        if scene.capsules.len() > self.instance_cap {
            self.instance_cap = scene.capsules.len().next_power_of_two();
            self.instances = buffer(device, "capsules", (self.instance_cap * std::mem::size_of::<Capsule>()) as u64, vb);
        }
        if scene.lines.len() > self.line_cap {
            self.line_cap = scene.lines.len().next_power_of_two();
            self.lines = buffer(device, "lines", (self.line_cap * std::mem::size_of::<LineVertex>()) as u64, vb);
        }
        queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&scene.uniforms));
        if !scene.capsules.is_empty() {
            queue.write_buffer(&self.instances, 0, bytemuck::cast_slice(&scene.capsules));
        }
        if !scene.lines.is_empty() {
            queue.write_buffer(&self.lines, 0, bytemuck::cast_slice(&scene.lines));
        }
        self.counts = (scene.capsules.len() as u32, scene.lines.len() as u32);
        let t = self.targets.as_ref().expect("targets");
        let [r, g, b, a] = scene.background.map(|c| c as f64);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("modi viewport"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: t.msaa.as_ref().unwrap_or(&t.resolve),
                depth_slice: None,
                resolve_target: t.msaa.as_ref().map(|_| &t.resolve),
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a }),
                    store: if t.msaa.is_some() { wgpu::StoreOp::Discard } else { wgpu::StoreOp::Store },
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &t.depth,
                depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
                stencil_ops: None,
            }),
            ..Default::default()
        });
        pass.set_bind_group(0, &self.uniform_bind, &[]);
        if self.counts.1 > 0 {
            pass.set_pipeline(&self.line_pipeline);
            pass.set_vertex_buffer(0, self.lines.slice(..));
            pass.draw(0..self.counts.1, 0..1);
        }
        if self.counts.0 > 0 {
            pass.set_pipeline(&self.capsule_pipeline);
            pass.set_vertex_buffer(0, self.template_vb.slice(..));
            pass.set_vertex_buffer(1, self.instances.slice(..));
            pass.set_index_buffer(self.template_ib.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..self.template_indices, 0, 0..self.counts.0);
        }
    }

    /// Draws the last image into egui's pass (the callback's viewport).
    pub fn blit(&self, pass: &mut wgpu::RenderPass<'static>) {
        let (Some(p), Some(t)) = (&self.blit_pipeline, &self.targets) else { return };
        let Some(bind) = &t.blit_bind else { return };
        pass.set_pipeline(p);
        pass.set_bind_group(0, bind, &[]);
        pass.draw(0..3, 0..1);
    }
}

/// Puts a [`ViewportRenderer`] into eframe's renderer (call once, at app creation).
pub fn install(rs: &egui_wgpu::RenderState, samples: u32) {
    let r = ViewportRenderer::new(&rs.device, Some(rs.target_format), samples);
    rs.renderer.write().callback_resources.insert(r);
}

/// The paint callback of one frame.
pub struct ViewportCallback {
    pub scene: Scene,
    /// Viewport size in physical pixels.
    pub size: [u32; 2],
}

impl CallbackTrait for ViewportCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(r) = resources.get_mut::<ViewportRenderer>() {
            r.draw(device, queue, encoder, &self.scene, self.size);
        }
        Vec::new()
    }

    fn paint(&self, _info: egui::PaintCallbackInfo, pass: &mut wgpu::RenderPass<'static>, resources: &CallbackResources) {
        if let Some(r) = resources.get::<ViewportRenderer>() {
            r.blit(pass);
        }
    }
}

/// Adds the viewport's paint callback for `rect` to `painter`.
pub fn paint_viewport(painter: &egui::Painter, rect: egui::Rect, pixels_per_point: f32, scene: Scene) {
    let size = [(rect.width() * pixels_per_point).round().max(1.0) as u32, (rect.height() * pixels_per_point).round().max(1.0) as u32];
    painter.add(egui_wgpu::Callback::new_paint_callback(rect, ViewportCallback { scene, size }));
}

/// Draws `scene` into a `size` image without a window; returns RGBA8 rows, `size[0] * 4` bytes each.
pub fn render_offscreen(device: &wgpu::Device, queue: &wgpu::Queue, scene: &Scene, size: [u32; 2], samples: u32) -> Result<Vec<u8>, String> {
    let mut r = ViewportRenderer::new(device, None, samples);
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("offscreen") });
    r.draw(device, queue, &mut enc, scene, size);
    let row = (size[0] * 4).div_ceil(256) * 256;
    let read = buffer(device, "readback", (row * size[1]) as u64, wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ);
    let t = r.targets.as_ref().expect("targets");
    enc.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo { texture: &t.resolve_tex, mip_level: 0, origin: wgpu::Origin3d::ZERO, aspect: wgpu::TextureAspect::All },
        wgpu::TexelCopyBufferInfo {
            buffer: &read,
            layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row), rows_per_image: Some(size[1]) },
        },
        wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: 1 },
    );
    queue.submit(Some(enc.finish()));
    let slice = read.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |res| {
        let _ = tx.send(res);
    });
    device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| format!("waiting for the GPU: {e}"))?;
    rx.recv().map_err(|_| "map callback dropped".to_string())?.map_err(|e| format!("mapping: {e}"))?;
    let mut out = Vec::with_capacity((size[0] * size[1] * 4) as usize);
    {
        let view = slice.get_mapped_range().map_err(|e| format!("reading back: {e}"))?;
        for y in 0..size[1] as usize {
            let start = y * row as usize;
            out.extend_from_slice(&view[start..start + size[0] as usize * 4]);
        }
    }
    read.unmap();
    Ok(out)
}
