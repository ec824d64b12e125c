// Convolutional scaler, first half (MODEL_FORMAT.md §4, reference §3.2): the per-tap products of the transposed
// stride-2 conv, P[b,u,o,f,t] = Σ_{e=(f,c)} Σ_c' W[e,c',u,o] · s[b,c'] · x[b,c',c,t], on the coarse frame grid.
// demod.wgsl (mode 1) then forms z[2t+u] += P[u][t] (length 2T+1), the [1,3,3,1]/4 blur, the data demod,
// bias and leaky ReLU. Fine entities with no coarse parent have no edges and get P = 0.
// Each invocation computes 4 output channels × 4 coarse frames of one (b, u, f); b = workgroup_id.y.

struct Params {
    c: u32,          // input channels
    o4: u32,         // output channels / 4
    j_out: u32,      // fine entities
    j_in: u32,       // coarse entities
    t: u32,          // coarse frames
    t4: u32,         // coarse frames / 4
    x_bstride: u32,  // floats between motions of x
    s_stride: u32,
    s_offset: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;          // (B, C, J_in, T)
@group(0) @binding(2) var<storage, read> s: array<f32>;          // (B, s_stride)
@group(0) @binding(3) var<storage, read> w: array<vec4<f32>>;    // [e][c][u][O/4]
@group(0) @binding(4) var<storage, read> tab: array<u32>;        // [j_out + 1] edge starts, then coarse entity per edge
@group(0) @binding(5) var<storage, read_write> y: array<vec4<f32>>; // (B, 3, O, J_out, T/4)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let b = wg.y;
    let idx = wg.x * 64u + li;
    let tb = idx % p.t4;
    let rest = idx / p.t4;
    let f = rest % p.j_out;
    let r2 = rest / p.j_out;
    let ob = r2 % p.o4;
    let u = r2 / p.o4;
    if (u >= 3u) {
        return;
    }
    let t0 = tb * 4u;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    let e0 = tab[f];
    let e1 = tab[f + 1u];
    let cstride = p.j_in * p.t;
    let sb = b * p.s_stride + p.s_offset;
    let wstep = 3u * p.o4;
    for (var e = e0; e < e1; e++) {
        let i = tab[p.j_out + 1u + e];
        var xo = b * p.x_bstride + i * p.t + t0;
        var wi = e * p.c * wstep + u * p.o4 + ob;
        for (var c = 0u; c < p.c; c++) {
            let sv = s[sb + c];
            let v = vec4<f32>(x[xo], x[xo + 1u], x[xo + 2u], x[xo + 3u]) * sv;
            let wv = w[wi];
            acc0 += wv.x * v;
            acc1 += wv.y * v;
            acc2 += wv.z * v;
            acc3 += wv.w * v;
            xo += cstride;
            wi += wstep;
        }
    }
    let o_n = p.o4 * 4u;
    let ostride = p.j_out * p.t4;
    let base = (((b * 3u + u) * o_n + ob * 4u) * p.j_out + f) * p.t4 + tb;
    y[base] = acc0;
    y[base + ostride] = acc1;
    y[base + 2u * ostride] = acc2;
    y[base + 3u * ostride] = acc3;
}
