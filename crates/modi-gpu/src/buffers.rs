//! Device buffers: the model's weights as uploaded ([`Weights`]), storage / scratch / uniform helpers, and the
//! channel padding between the public `(B, C, …)` tensors and the kernels' multiples of 4.

use wgpu::util::DeviceExt;

use crate::pack::PackedModel;

/// The model's weights on the device.
pub(crate) struct LayerBuffers {
    pub(crate) weight: wgpu::Buffer,
    pub(crate) bias: wgpu::Buffer,
    pub(crate) table: wgpu::Buffer,
}

pub(crate) struct Weights {
    pub(crate) mapping: Vec<(wgpu::Buffer, wgpu::Buffer)>,
    pub(crate) styles_mt: wgpu::Buffer,
    pub(crate) styles_bias: wgpu::Buffer,
    pub(crate) styles_rows: wgpu::Buffer,
    pub(crate) layers: Vec<LayerBuffers>,
    /// conv1 on the constant, `K (C0, O·J0·T0)`, and a zero bias of `O·J0·T0`.
    pub(crate) conv1_k: wgpu::Buffer,
    pub(crate) conv1_zero: wgpu::Buffer,
    /// (latent_dim) mean latent for truncation, written per request.
    pub(crate) mean: wgpu::Buffer,
    /// Bound where a kernel's optional input is unused.
    pub(crate) dummy: wgpu::Buffer,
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

pub(crate) fn scratch(device: &wgpu::Device, label: &str, floats: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (floats.max(4) * 4) as u64,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

/// A uniform block holding one `#[repr(C)]` parameter struct (typed twin of a WGSL `Params`).
pub(crate) fn uniform_pod<T: bytemuck::Pod>(device: &wgpu::Device, label: &str, params: &T) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::bytes_of(params),
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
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

pub(crate) fn upload_weights(device: &wgpu::Device, p: &PackedModel) -> Weights {
    Weights {
        mapping: p.mapping.iter().map(|(w, b)| (storage_f32(device, "mapping.weight", w), storage_f32(device, "mapping.bias", b))).collect(),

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
