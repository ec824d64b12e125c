//! EqualLinear rows (`shaders/linear.wgsl`; CPU twin `modi_core::cpu::linear`): `y = x Wᵀ + b` with optional
//! PixelNorm of the input and fused leaky ReLU. Used by the mapping network (`style.N`), by conv1 on the learned
//! constant (`s · K`, the constant folded into K at load time) and by the encoder's latent predictor.

use crate::GpuGenerator;
use crate::buffers::params_buffer;
use crate::kernels::{Dispatch, Kernel, Resource, fits_uniform_block};
use crate::params::{LINEAR_TO_TEXTURE, LinearParams, mapping_params};

/// Where a linear dispatch writes y: a storage buffer, or (with `LINEAR_TO_TEXTURE` in its flags) an activation
/// texture.
#[derive(Clone, Copy)]
pub(crate) enum LinearOut<'a> {
    Buffer(&'a wgpu::Buffer),
    Texture(&'a wgpu::TextureView),
}

/// One linear dispatch over `rows` rows (`params.rows`): x, the weight texture `Wt (K, N)`, bias, y; the one row of
/// a single-row dispatch ends at vec4 `x_end4` of x (`x_offset4 + K/4`). One row takes the `row_uniform` entry
/// point where x fits a uniform block ([`fits_uniform_block`]: a buffer made by `buffers::scratch_uniform`), else
/// `row`; more rows the 4-row blocks of `main`, whose y workgroup count is `⌈rows / 4⌉` (the mapping's is set per
/// call from the request's row count, see [`crate::forward`]).
pub(crate) fn dispatch(
    g: &GpuGenerator,
    label: String,
    params: &wgpu::Buffer,
    (x, w, b, y): (&wgpu::Buffer, &wgpu::TextureView, &wgpu::Buffer, LinearOut<'_>),
    (n, rows, x_end4): (usize, usize, usize),
) -> Dispatch {
    use Resource::{Buffer, Texture, Uniform};
    let (kernel, groups) = if rows == 1 {
        let kernel = if fits_uniform_block(x, x_end4) { Kernel::LinearRowUniform } else { Kernel::LinearRow };
        (kernel, ((n / 4).div_ceil(64) as u32, 1))
    } else {
        // 4 vec4 columns per invocation (shaders/linear.wgsl).
        (Kernel::Linear, ((n / 4).div_ceil(4).div_ceil(g.kernels.workgroup as usize) as u32, rows.div_ceil(4) as u32))
    };
    let xr = if kernel == Kernel::LinearRowUniform { Uniform(x) } else { Buffer(x) };
    let (yb, yt) = match y {
        LinearOut::Buffer(buf) => (buf, &g.weights.dummy_texture),
        LinearOut::Texture(t) => (&g.weights.dummy, t),
    };
    Dispatch { label, kernel, bind: g.bind_resources(kernel, &[Buffer(params), xr, Texture(w), Buffer(b), Buffer(yb), Texture(yt)]), groups }
}

/// The mapping network for up to `2 · batch` rows: `z → m1 → m2 → … → latent_in`; returns the dispatches for
/// several rows, for one row (batch 1 without mixing; empty for larger batches), and their parameter blocks
/// (rewritten per request with the row count).
pub(crate) fn mapping(
    g: &GpuGenerator,
    batch: usize,
    z: &wgpu::Buffer,
    ping_pong: [&wgpu::Buffer; 2],
    latent_in: &wgpu::Buffer,
) -> (Vec<Dispatch>, Vec<Dispatch>, Vec<wgpu::Buffer>) {
    let d = g.packed.d;
    let layers = g.packed.mapping.len();
    let params: Vec<wgpu::Buffer> = (0..layers).map(|k| params_buffer(&g.device, "mapping", &mapping_params(batch, d, k))).collect();
    let [m1, m2] = ping_pong;
    let layer = |k: usize, rows: usize| {
        let src = if k == 0 {
            z
        } else if (k - 1).is_multiple_of(2) {
            m1
        } else {
            m2
        };
        let dst = if k + 1 == layers {
            latent_in
        } else if k.is_multiple_of(2) {
            m1
        } else {
            m2
        };
        let (wt, bias) = &g.weights.mapping[k];
        dispatch(g, format!("mapping.{k}"), &params[k], (src, wt, bias, LinearOut::Buffer(dst)), (d, rows, d / 4))
    };
    let blocks = (0..layers).map(|k| layer(k, 2)).collect();
    let row = if batch == 1 { (0..layers).map(|k| layer(k, 1)).collect() } else { Vec::new() };
    (blocks, row, params)
}

/// conv1 on the learned constant, pre-demod: `pre (B, O·J0·T0) = s (B, C) · K` into the activation texture `pre`, reading layer 0's style columns of
/// `styles` `(B, s_total)`; returns the dispatch and its parameter block.
pub(crate) fn conv1(g: &GpuGenerator, batch: usize, styles: &wgpu::Buffer, pre: &wgpu::TextureView) -> (Dispatch, wgpu::Buffer) {
    let p = &g.packed;
    let l = &p.layers[0];
    let nk = l.o * l.j_out * l.t_out;
    let params = params_buffer(
        &g.device,
        "conv1",
        &LinearParams {
            rows: batch as u32,
            k: l.c as u32,
            n: nk as u32,
            flags: LINEAR_TO_TEXTURE,
            x_stride4: (p.s_total / 4) as u32,
            x_offset4: (l.s_offset / 4) as u32,
            ..Default::default()
        },
    );
    let w = &g.weights;
    let x_end4 = (l.s_offset + l.c) / 4;
    let d = dispatch(g, format!("{} (s·K)", l.name), &params, (styles, &w.conv1_k, &w.conv1_zero, LinearOut::Texture(pre)), (nk, batch, x_end4));
    (d, params)
}
