// The styles of all layers in one dispatch (MODEL_FORMAT.md §4):
// s[b, col] = W+[b, row(col)] · Mt[:, col] + bias[col], for the concatenated columns of every layer
// (layer l occupies columns [offset_l, offset_l + C_l); row(col) is its W+ row).
// d and every C_l are multiples of 4.

struct Params {
    batch: u32,
    n_latent: u32,
    d4: u32,
    s4: u32,
}

// Parameters: a read-only storage binding copied once into `p`, not a uniform block (why: modi-gpu buffers::params_buffer).
@group(0) @binding(0) var<storage, read> params: Params;
var<private> p: Params;
@group(0) @binding(1) var<storage, read> wplus: array<vec4<f32>>;  // (B, n_latent, d/4)
// The same binding as a 64 KiB uniform block, for `one` only (an entry point uses one of the two): n_latent · d/4
// <= 4096 (ops/styles.rs checks it, else batch 1 runs `main`).
@group(0) @binding(1) var<uniform> wplus_u: array<vec4<f32>, 4096>;
@group(0) @binding(2) var mt: texture_2d<f32>;                     // (d, S/4): transposed modulation weights, a weight
                                                                   // texture (vec4 i at texel (i & 4095, i >> 12))
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;   // (S/4)
@group(0) @binding(4) var<storage, read> rows: array<u32>;         // (S/4): W+ row of each column block
@group(0) @binding(5) var<storage, read_write> s: array<vec4<f32>>; // (B, S/4)

fn wload(i: u32) -> vec4<f32> {
    return textureLoad(mt, vec2<u32>(i & 4095u, i >> 12u), 0);
}

// Batch 1 (entry point `one`, a kernel of its own: on lavapipe the batch-1 loop inside `main` ran ~4x slower, as
// measured for linear.wgsl's `row`): no row blocking; W+ from the uniform block (lavapipe gathers uniform loads as
// vectors, where storage loads inside loops go lane by lane).
@compute @workgroup_size(64)
fn one(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    let col = gid.x;
    if (col >= p.s4) {
        return;
    }
    var a = vec4<f32>(0.0);
    let xr = rows[col] * p.d4;
    for (var kk = 0u; kk < p.d4; kk++) {
        let x0 = wplus_u[xr + kk];
        let wi = 4u * kk * p.s4 + col;
        a += x0.x * wload(wi) + x0.y * wload(wi + p.s4) + x0.z * wload(wi + 2u * p.s4) + x0.w * wload(wi + 3u * p.s4);
    }
    s[col] = a + bias[col];
}

// Several motions (entry point `main`): 4 motions × 4 columns per invocation.
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    let col = gid.x;
    let b0 = gid.y * 4u;
    if (col >= p.s4 || b0 >= p.batch) {
        return;
    }
    let r = rows[col];
    let last = p.batch - 1u;
    let xa = (b0 * p.n_latent + r) * p.d4;
    let xb = (min(b0 + 1u, last) * p.n_latent + r) * p.d4;
    let xc = (min(b0 + 2u, last) * p.n_latent + r) * p.d4;
    let xd = (min(b0 + 3u, last) * p.n_latent + r) * p.d4;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    for (var kk = 0u; kk < p.d4; kk++) {
        let x0 = wplus[xa + kk];
        let x1 = wplus[xb + kk];
        let x2 = wplus[xc + kk];
        let x3 = wplus[xd + kk];
        let wi = 4u * kk * p.s4 + col;
        let w0 = wload(wi);
        let w1 = wload(wi + p.s4);
        let w2 = wload(wi + 2u * p.s4);
        let w3 = wload(wi + 3u * p.s4);
        a0 += x0.x * w0 + x0.y * w1 + x0.z * w2 + x0.w * w3;
        a1 += x1.x * w0 + x1.y * w1 + x1.z * w2 + x1.w * w3;
        a2 += x2.x * w0 + x2.y * w1 + x2.z * w2 + x2.w * w3;
        a3 += x3.x * w0 + x3.y * w1 + x3.z * w2 + x3.w * w3;
    }
    let bv = bias[col];
    s[b0 * p.s4 + col] = a0 + bv;
    if (b0 + 1u < p.batch) { s[(b0 + 1u) * p.s4 + col] = a1 + bv; }
    if (b0 + 2u < p.batch) { s[(b0 + 2u) * p.s4 + col] = a2 + bv; }
    if (b0 + 3u < p.batch) { s[(b0 + 3u) * p.s4 + col] = a3 + bv; }
}
