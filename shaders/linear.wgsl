// Mapping network layer (MODEL_FORMAT.md §4): y (R, N) = act(norm(x) (R, K) · Wt (K, N) + bias (N)).
// norm (flag bit 0) is PixelNorm x · 1/sqrt(mean(x²) + 1e-8), folded in after the dot products
// (norm(x)·W = inv · (x·W)); act (flag bit 1) is lrelu 0.2 × √2.
// Also used for the first conv, whose input is the learned constant: conv1(s ⊙ const) = s · K with K (C, O·J·T)
// precomputed at load time, so y (B, O·J·T) = s (B, C) · K (x rows strided within the styles buffer).
// K and N are multiples of 4. Two entry points (ops/linear.rs picks by row count):
// - `main`, several rows: each invocation computes 4 rows × 4 vec4 columns (col, col + q, col + 2q, col + 3q with
//   q = ⌈N/16⌉, so neighbouring invocations read neighbouring texels), loading each x value once per 16 weight
//   columns (on lavapipe x's storage loads cost more than the texel fetches: a B = 16 mapping layer 4.1 -> 1.3 ms).
//   Workgroups of WORKGROUP (64, or 16 on CPU adapters, where a row block's ⌈N/16⌉ invocations, 32 for the
//   mapping, would otherwise leave half of each workgroup idle).
// - `row`, one row (batch 1): one vec4 column per invocation, a kernel of its own (the same loop inside `main`'s
//   larger body measured 1.7-2.3 vs 2.9-4.3 ms per mapping layer on lavapipe).
// - `row_uniform`: `row` with x read from a 64 KiB uniform block (ops/linear.rs takes it when the row fits one). The
//   row index is the same in every lane, and lavapipe loads such a uniform value once for all lanes where a storage
//   load inside a loop goes lane by lane: a 512 x 512 layer ~0.44 -> ~0.2 ms. A layer too large for one binding
// (the encoder's predictor) runs as column pieces, each writing its columns of y through y_stride4/y_offset4.
// Wt is a weight texture (modi-gpu buffers::weight_texture): vec4 i of the row-major (K, N/4) array at texel
// (i & 4095, i >> 12), read with textureLoad (lavapipe fetches texels as vectors, storage loads lane by lane).

struct Params {
    rows: u32,
    k: u32,
    n: u32,
    flags: u32,
    x_stride4: u32,  // vec4s between rows of x
    x_offset4: u32,  // vec4s before row 0 of x
    y_stride4: u32, // vec4s between rows of y (0: n/4); lets column pieces of one layer share an output
    y_offset4: u32, // vec4s before column 0 of y
}

// Parameters: a read-only storage binding copied once into `p`, not a uniform block (why: modi-gpu buffers::params_buffer).
@group(0) @binding(0) var<storage, read> params: Params;
var<private> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;      // (R, K/4)
// The same binding as a uniform block, for `row_uniform` only (an entry point uses one of the two): x_offset4 + K/4
// <= 4096, the 64 KiB of WebGPU's default max_uniform_buffer_binding_size.
@group(0) @binding(1) var<uniform> xu: array<vec4<f32>, 4096>;
@group(0) @binding(2) var wt: texture_2d<f32>;                     // (K, N/4), transposed weight, as a weight texture
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;   // (N/4)
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>; // (R, N/4)
// flags bit 2: y goes to this activation texture instead (vec4 i at texel (i & 4095, i >> 12), modi-gpu
// buffers::activation_texture; conv1's pre-demod output, which demod.wgsl reads as texels).
@group(0) @binding(5) var yt: texture_storage_2d<rgba32float, write>;

const SQRT2: f32 = 1.4142135623730951;

fn wload(i: u32) -> vec4<f32> {
    return textureLoad(wt, vec2<u32>(i & 4095u, i >> 12u), 0);
}

fn put(i: u32, v: vec4<f32>) {
    if ((p.flags & 4u) != 0u) {
        textureStore(yt, vec2<u32>(i & 4095u, i >> 12u), v);
    } else {
        y[i] = v;
    }
}

fn act(v: vec4<f32>) -> vec4<f32> {
    return select(v * SQRT2, v * (0.2 * SQRT2), v < vec4<f32>(0.0));
}

// Writes one output vec4 (leaky ReLU when flag bit 1 is set) where `keep`: column blocks past N and rows past the
// last are computed on clamped inputs and dropped here.
fn store(i: u32, keep: bool, v: vec4<f32>) {
    if (keep) {
        var o = v;
        if ((p.flags & 2u) != 0u) {
            o = act(o);
        }
        put(i, o);
    }
}

// One row's columns 4·col .. 4·col + 3 (the entry points `row` and `row_uniform` differ only in where x0, the
// row's vec4 kk, comes from): a += x0 · Wt[4kk .. 4kk + 3][col], qq += x0 · x0.
fn row_step(kk: u32, col: u32, nb: u32, x0: vec4<f32>, a: ptr<function, vec4<f32>>, qq: ptr<function, f32>) {
    let wi = 4u * kk * nb + col;
    *a += x0.x * wload(wi) + x0.y * wload(wi + nb) + x0.z * wload(wi + 2u * nb) + x0.w * wload(wi + 3u * nb);
    *qq += dot(x0, x0);
}

// One row's output vec4 col: PixelNorm (flag bit 0, from qq = Σ x²), bias, activation (flag bit 1).
fn row_finish(col: u32, a: vec4<f32>, qq: f32) {
    var inv = 1.0;
    if ((p.flags & 1u) != 0u) {
        inv = 1.0 / sqrt(qq / f32(p.k) + 1e-8);
    }
    var o = a * inv + bias[col];
    if ((p.flags & 2u) != 0u) {
        o = act(o);
    }
    put(p.y_offset4 + col, o);
}

@compute @workgroup_size(64)
fn row(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    if (gid.x >= p.n / 4u) {
        return;
    }
    var a = vec4<f32>(0.0);
    var qq = 0.0;
    for (var kk = 0u; kk < p.k / 4u; kk++) {
        row_step(kk, gid.x, p.n / 4u, x[p.x_offset4 + kk], &a, &qq);
    }
    row_finish(gid.x, a, qq);
}

@compute @workgroup_size(64)
fn row_uniform(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    if (gid.x >= p.n / 4u) {
        return;
    }
    var a = vec4<f32>(0.0);
    var qq = 0.0;
    for (var kk = 0u; kk < p.k / 4u; kk++) {
        row_step(kk, gid.x, p.n / 4u, xu[p.x_offset4 + kk], &a, &qq);
    }
    row_finish(gid.x, a, qq);
}

// Invocations per workgroup of `main`, set by modi-gpu at pipeline creation (kernels.rs, WORKGROUP).
override WORKGROUP: u32 = 64u;

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    let nb = p.n / 4u;
    let kb = p.k / 4u;
    let q = (nb + 3u) / 4u;
    let col = gid.x;
    let r0 = gid.y * 4u;
    if (col >= q || r0 >= p.rows) {
        return;
    }
    let c0 = col;
    let c1 = col + q;
    let c2 = col + 2u * q;
    let c3 = col + 3u * q;
    let last = p.rows - 1u;
    let ra = r0 * p.x_stride4 + p.x_offset4;
    let rb = min(r0 + 1u, last) * p.x_stride4 + p.x_offset4;
    let rc = min(r0 + 2u, last) * p.x_stride4 + p.x_offset4;
    let rd = min(r0 + 3u, last) * p.x_stride4 + p.x_offset4;
    // a{c}{r}: column block c, row r0 + r.
    var a00 = vec4<f32>(0.0);
    var a01 = vec4<f32>(0.0);
    var a02 = vec4<f32>(0.0);
    var a03 = vec4<f32>(0.0);
    var a10 = vec4<f32>(0.0);
    var a11 = vec4<f32>(0.0);
    var a12 = vec4<f32>(0.0);
    var a13 = vec4<f32>(0.0);
    var a20 = vec4<f32>(0.0);
    var a21 = vec4<f32>(0.0);
    var a22 = vec4<f32>(0.0);
    var a23 = vec4<f32>(0.0);
    var a30 = vec4<f32>(0.0);
    var a31 = vec4<f32>(0.0);
    var a32 = vec4<f32>(0.0);
    var a33 = vec4<f32>(0.0);
    var qv = vec4<f32>(0.0);
    for (var kk = 0u; kk < kb; kk++) {
        let x0 = x[ra + kk];
        let x1 = x[rb + kk];
        let x2 = x[rc + kk];
        let x3 = x[rd + kk];
        let wi = 4u * kk * nb;
        let w00 = wload(wi + c0);
        let w01 = wload(wi + nb + c0);
        let w02 = wload(wi + 2u * nb + c0);
        let w03 = wload(wi + 3u * nb + c0);
        a00 += x0.x * w00 + x0.y * w01 + x0.z * w02 + x0.w * w03;
        a01 += x1.x * w00 + x1.y * w01 + x1.z * w02 + x1.w * w03;
        a02 += x2.x * w00 + x2.y * w01 + x2.z * w02 + x2.w * w03;
        a03 += x3.x * w00 + x3.y * w01 + x3.z * w02 + x3.w * w03;
        let w10 = wload(wi + c1);
        let w11 = wload(wi + nb + c1);
        let w12 = wload(wi + 2u * nb + c1);
        let w13 = wload(wi + 3u * nb + c1);
        a10 += x0.x * w10 + x0.y * w11 + x0.z * w12 + x0.w * w13;
        a11 += x1.x * w10 + x1.y * w11 + x1.z * w12 + x1.w * w13;
        a12 += x2.x * w10 + x2.y * w11 + x2.z * w12 + x2.w * w13;
        a13 += x3.x * w10 + x3.y * w11 + x3.z * w12 + x3.w * w13;
        let w20 = wload(wi + c2);
        let w21 = wload(wi + nb + c2);
        let w22 = wload(wi + 2u * nb + c2);
        let w23 = wload(wi + 3u * nb + c2);
        a20 += x0.x * w20 + x0.y * w21 + x0.z * w22 + x0.w * w23;
        a21 += x1.x * w20 + x1.y * w21 + x1.z * w22 + x1.w * w23;
        a22 += x2.x * w20 + x2.y * w21 + x2.z * w22 + x2.w * w23;
        a23 += x3.x * w20 + x3.y * w21 + x3.z * w22 + x3.w * w23;
        let w30 = wload(wi + c3);
        let w31 = wload(wi + nb + c3);
        let w32 = wload(wi + 2u * nb + c3);
        let w33 = wload(wi + 3u * nb + c3);
        a30 += x0.x * w30 + x0.y * w31 + x0.z * w32 + x0.w * w33;
        a31 += x1.x * w30 + x1.y * w31 + x1.z * w32 + x1.w * w33;
        a32 += x2.x * w30 + x2.y * w31 + x2.z * w32 + x2.w * w33;
        a33 += x3.x * w30 + x3.y * w31 + x3.z * w32 + x3.w * w33;
        qv += vec4<f32>(dot(x0, x0), dot(x1, x1), dot(x2, x2), dot(x3, x3));
    }
    var inv = vec4<f32>(1.0);
    if ((p.flags & 1u) != 0u) {
        inv = 1.0 / sqrt(qv / f32(p.k) + 1e-8);
    }
    let ys = select(nb, p.y_stride4, p.y_stride4 != 0u);
    let b0 = bias[min(c0, nb - 1u)];
    let b1 = bias[min(c1, nb - 1u)];
    let b2 = bias[min(c2, nb - 1u)];
    let b3 = bias[min(c3, nb - 1u)];
    let y0 = (r0 + 0u) * ys + p.y_offset4;
    let in0 = r0 + 0u < p.rows;
    store(y0 + c0, in0 && c0 < nb, a00 * inv[0] + b0);
    store(y0 + c1, in0 && c1 < nb, a10 * inv[0] + b1);
    store(y0 + c2, in0 && c2 < nb, a20 * inv[0] + b2);
    store(y0 + c3, in0 && c3 < nb, a30 * inv[0] + b3);
    let y1 = (r0 + 1u) * ys + p.y_offset4;
    let in1 = r0 + 1u < p.rows;
    store(y1 + c0, in1 && c0 < nb, a01 * inv[1] + b0);
    store(y1 + c1, in1 && c1 < nb, a11 * inv[1] + b1);
    store(y1 + c2, in1 && c2 < nb, a21 * inv[1] + b2);
    store(y1 + c3, in1 && c3 < nb, a31 * inv[1] + b3);
    let y2 = (r0 + 2u) * ys + p.y_offset4;
    let in2 = r0 + 2u < p.rows;
    store(y2 + c0, in2 && c0 < nb, a02 * inv[2] + b0);
    store(y2 + c1, in2 && c1 < nb, a12 * inv[2] + b1);
    store(y2 + c2, in2 && c2 < nb, a22 * inv[2] + b2);
    store(y2 + c3, in2 && c3 < nb, a32 * inv[2] + b3);
    let y3 = (r0 + 3u) * ys + p.y_offset4;
    let in3 = r0 + 3u < p.rows;
    store(y3 + c0, in3 && c0 < nb, a03 * inv[3] + b0);
    store(y3 + c1, in3 && c1 < nb, a13 * inv[3] + b1);
    store(y3 + c2, in3 && c2 < nb, a23 * inv[3] + b2);
    store(y3 + c3, in3 && c3 < nb, a33 * inv[3] + b3);
}
