//! Device buffers: the model's weights as uploaded ([`Weights`]), storage / scratch / uniform helpers, weight
//! textures ([`weight_texture`]), and the channel padding between the public `(B, C, …)` tensors and the kernels'
//! multiples of 4.

use wgpu::util::DeviceExt;

use crate::GpuError;
use crate::pack::PackedModel;

/// One synthesis layer's weights on the device: the weight texture, bias and edge table.
pub(crate) struct LayerBuffers {
    pub(crate) weight: wgpu::TextureView,
    pub(crate) bias: wgpu::Buffer,
    pub(crate) table: wgpu::Buffer,
}

pub(crate) struct Weights {
    /// Per mapping layer: `Wt (d, d)` as a weight texture, bias `(d)`.
    pub(crate) mapping: Vec<(wgpu::TextureView, wgpu::Buffer)>,
    /// Transposed modulation weights `(d, S)` as a weight texture.
    pub(crate) styles_mt: wgpu::TextureView,
    pub(crate) styles_bias: wgpu::Buffer,
    pub(crate) styles_rows: wgpu::Buffer,
    pub(crate) layers: Vec<LayerBuffers>,
    /// conv1 on the constant, `K (C0, O·J0·T0)` as a weight texture, and a zero bias of `O·J0·T0`.
    pub(crate) conv1_k: wgpu::TextureView,
    pub(crate) conv1_zero: wgpu::Buffer,
    /// (latent_dim) mean latent for truncation, written per request.
    pub(crate) mean: wgpu::Buffer,
    /// Bound where a kernel's optional input or output is unused.
    pub(crate) dummy: wgpu::Buffer,
    /// The same for a texture binding (an activation texture of one texel).
    pub(crate) dummy_texture: wgpu::TextureView,
}

pub(crate) fn f32_bytes(v: &[f32]) -> &[u8] {
    bytemuck::cast_slice(v)
}

/// WGSL kernels need non-empty bindings: pads to at least 4 values.
pub(crate) fn padded<T: Copy + Default>(v: &[T]) -> Vec<T> {
    let mut out = v.to_vec();
    while out.len() < 4 {
        out.push(T::default());
    }
    out
}

pub(crate) fn storage_init(device: &wgpu::Device, label: &str, bytes: &[u8]) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytes,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
    })
}

pub(crate) fn storage_f32(device: &wgpu::Device, label: &str, v: &[f32]) -> wgpu::Buffer {
    storage_init(device, label, f32_bytes(&padded(v)))
}

pub(crate) fn storage_u32(device: &wgpu::Device, label: &str, v: &[u32]) -> wgpu::Buffer {
    storage_init(device, label, bytemuck::cast_slice(&padded(v)))
}

/// Width in texels (vec4s) of every weight texture; a power of two, so kernels find texel `i` at
/// `(i & (WIDTH - 1), i >> log2 WIDTH)` (`wload` in the shaders).
pub(crate) const WEIGHT_TEXTURE_WIDTH: usize = 4096;

/// A weight array as an `rgba32float` texture: vec4 `i` of `v` (a multiple of 4 floats) at texel
/// `(i % WEIGHT_TEXTURE_WIDTH, i / WEIGHT_TEXTURE_WIDTH)`, the last row zero-padded. Kernels read weights through
/// `textureLoad` because lavapipe (Mesa 22.3's software Vulkan, the CI adapter) fetches texels as vectors while it
/// loads storage buffers inside loops lane by lane and component by component: per float, a divergent vec4
/// storage load measured ~16x a texel fetch's cost, and moving the weights of the mapping, styles and convs here
/// (with the one-row kernels and the CPU-adapter workgroup size of `kernels`) took a batch-16 forward from ~770-990
/// to ~380-490 ms and batch 1 from ~90-130 to ~44-53 ms (AMD EPYC Zen 3, 2 threads). At most
/// `WEIGHT_TEXTURE_WIDTH × max_texture_dimension_2d` vec4s (512 MiB with the default limits): a larger array, or a
/// device whose texture limit is below the width, is an `Unsupported` error naming the array.
pub(crate) fn weight_texture(device: &wgpu::Device, queue: &wgpu::Queue, label: &str, v: &[f32]) -> Result<wgpu::TextureView, GpuError> {
    assert!(v.len().is_multiple_of(4), "{label}: weight texture of {} floats, not a multiple of 4", v.len());
    let (_, rows) = activation_texture_size(v.len());
    let max_rows = device.limits().max_texture_dimension_2d as usize;
    if max_rows < WEIGHT_TEXTURE_WIDTH {
        return Err(GpuError::Unsupported(format!(
            "{label}: weight textures are {WEIGHT_TEXTURE_WIDTH} texels wide, above the device limit {max_rows} \
             (WebGPU guarantees 8192)"
        )));
    }
    if rows > max_rows {
        return Err(GpuError::Unsupported(format!(
            "{label}: {} weights need a weight texture of {rows} rows, above the device limit {max_rows}",
            v.len()
        )));
    }
    Ok(texture_4096(device, queue, label, v.len(), Some(v), wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST))
}

/// Texels needed for `floats` floats (a multiple of 4) in a weight or activation texture: `(width, rows)`.
pub(crate) fn activation_texture_size(floats: usize) -> (usize, usize) {
    (WEIGHT_TEXTURE_WIDTH, (floats / 4).max(1).div_ceil(WEIGHT_TEXTURE_WIDTH))
}

/// Motions whose largest activation (`floats_per_motion`) still fits one activation texture on `device`.
pub(crate) fn activation_texture_motions(device: &wgpu::Device, floats_per_motion: usize) -> usize {
    let max_rows = device.limits().max_texture_dimension_2d as usize;
    max_rows * WEIGHT_TEXTURE_WIDTH * 4 / floats_per_motion.max(1)
}

/// An activation `(B, C, J, T)` (T a multiple of 4) as an `rgba32float` texture laid out like a weight texture
/// (floats `4q .. 4q + 3` at texel `(q % 4096, q / 4096)`): every synthesis activation lives in one (the conv
/// kernels write their pre-demod output with `textureStore`, `demod.wgsl` reads it and writes the activation, the
/// next conv and the to-motion layer read that with `textureLoad`). On lavapipe a texel access is one vector access
/// per lane, where the storage accesses it replaced went lane by lane and float by float: conv inputs as textures
/// took a batch-1 forward's GPU time (`modi bench --profile`) 44.3 -> 31.7 ms, its keep convs 1.3-2.3x faster
/// (AMD EPYC Zen 3, 2 threads). `data`, when given, is uploaded (the op
/// tests); otherwise the texture starts zeroed. Callers bound the size first ([`activation_texture_motions`]).
pub(crate) fn activation_texture(device: &wgpu::Device, queue: &wgpu::Queue, label: &str, floats: usize, data: Option<&[f32]>) -> wgpu::TextureView {
    let usage =
        wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_DST | wgpu::TextureUsages::COPY_SRC;
    texture_4096(device, queue, label, floats, data, usage)
}

/// The `rgba32float` texture of weight and activation textures: `floats` floats as vec4s in rows of
/// `WEIGHT_TEXTURE_WIDTH` texels, `data` (when given) uploaded with the last row zero-padded, else zeroed.
fn texture_4096(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    label: &str,
    floats: usize,
    data: Option<&[f32]>,
    usage: wgpu::TextureUsages,
) -> wgpu::TextureView {
    let (width, rows) = activation_texture_size(floats);
    let desc = wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d { width: width as u32, height: rows as u32, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage,
        view_formats: &[],
    };
    let texture = match data {
        Some(v) => {
            let mut padded = v.to_vec();
            padded.resize(rows * width * 4, 0.0);
            device.create_texture_with_data(queue, &desc, wgpu::util::TextureDataOrder::LayerMajor, f32_bytes(&padded))
        }
        None => device.create_texture(&desc),
    };
    texture.create_view(&wgpu::TextureViewDescriptor::default())
}

pub(crate) fn scratch(device: &wgpu::Device, label: &str, floats: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (floats.max(4) * 4) as u64,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

/// A scratch buffer that kernels may also read as a uniform block (`kernels::Resource::Uniform`): usage
/// `STORAGE | UNIFORM`, at least `kernels::UNIFORM_BLOCK_BYTES` long.
pub(crate) fn scratch_uniform(device: &wgpu::Device, label: &str, floats: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: ((floats.max(4) * 4) as u64).max(crate::kernels::UNIFORM_BLOCK_BYTES),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

/// A kernel's parameter block: one `#[repr(C)]` struct (typed twin of a WGSL `Params`) in a storage buffer, which
/// the kernel copies once into a private variable. Not a uniform block: lavapipe inlines uniform values that bound
/// loops and recompiles the shader whenever they change (a 4-channel model's batch-1 forward took 139 ms for it,
/// 1.9 ms now).
pub(crate) fn params_buffer<T: bytemuck::Pod>(device: &wgpu::Device, label: &str, params: &T) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::bytes_of(params),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
    })
}

pub(crate) fn div_ceil(a: usize, b: usize) -> usize {
    a.div_ceil(b)
}

/// `(B, c, rest…)` → `(B, c_pad, rest…)` with zeros in the added channels (rest = the per-channel block).
pub(crate) fn pad_channels(v: &[f32], batch: usize, c: usize, c_pad: usize) -> Vec<f32> {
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
pub(crate) fn unpad_channels(v: &[f32], batch: usize, c_pad: usize, c: usize) -> Vec<f32> {
    if c == c_pad {
        return v.to_vec();
    }
    let per = v.len() / batch;
    let block = per / c_pad;
    (0..batch).flat_map(|b| v[b * per..][..c * block].iter().copied()).collect()
}

pub(crate) fn upload_weights(device: &wgpu::Device, queue: &wgpu::Queue, p: &PackedModel) -> Result<Weights, GpuError> {
    Ok(Weights {
        mapping: p
            .mapping
            .iter()
            .map(|(w, b)| Ok((weight_texture(device, queue, "mapping.weight", w)?, storage_f32(device, "mapping.bias", b))))
            .collect::<Result<_, GpuError>>()?,
        styles_mt: weight_texture(device, queue, "styles.weight", &p.styles_mt)?,
        styles_bias: storage_f32(device, "styles.bias", &p.styles_bias),
        styles_rows: storage_u32(device, "styles.rows", &p.styles_rows),
        layers: p
            .layers
            .iter()
            .map(|l| {
                Ok(LayerBuffers {
                    weight: weight_texture(device, queue, &l.name, &l.weight)?,
                    bias: storage_f32(device, &l.name, &l.bias),
                    table: storage_u32(device, &l.name, &l.table),
                })
            })
            .collect::<Result<_, GpuError>>()?,
        conv1_k: weight_texture(device, queue, "conv1 on const", &p.conv1_k)?,
        conv1_zero: scratch(device, "zeros", p.conv1_k.len() / p.layers[0].c),
        mean: scratch(device, "mean latent", p.d),
        dummy: scratch(device, "dummy", 4),
        dummy_texture: activation_texture(device, queue, "dummy", 4, None),
    })
}
