// Modulated skeletal keep conv, U = 3, pre-demodulation (MODEL_FORMAT.md §4, reference §3.2):
// y[b,o,j,t] = Σ_{e=(j,i)} Σ_u Σ_c W[e,c,u,o] · s[b,c] · x[b,c,i,t+u-1], zero padding in time.
// The modulation s is applied while loading x (data demodulation keeps the weights sample-independent).
// Only the layer's edges (the sparse neighbour structure) are visited.
// Each invocation computes 4 output channels × 4 frames of one (b, j); b = workgroup_id.y.
// C, O, T are multiples of 4.

struct Params {
    c: u32,          // input channels
    o4: u32,         // output channels / 4
    j_out: u32,      // output entities
    j_in: u32,       // input entities
    t: u32,          // frames
    t4: u32,         // frames / 4
    x_bstride: u32,  // floats between motions of x (0: the constant input, shared by all motions)
    s_stride: u32,   // floats between motions of s
    s_offset: u32,   // this layer's first style column
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;          // (B, C, J_in, T)
@group(0) @binding(2) var<storage, read> s: array<f32>;          // (B, s_stride)
@group(0) @binding(3) var<storage, read> w: array<vec4<f32>>;    // [e][c][u][O/4]
@group(0) @binding(4) var<storage, read> tab: array<u32>;        // [j_out + 1] edge starts, then input entity per edge
@group(0) @binding(5) var<storage, read_write> y: array<vec4<f32>>; // (B, O, J_out, T/4)

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let b = wg.y;
    let idx = wg.x * 64u + li;
    let tb = idx % p.t4;
    let rest = idx / p.t4;
    let j = rest % p.j_out;
    let ob = rest / p.j_out;
    if (ob >= p.o4) {
        return;
    }
    let t0 = tb * 4u;
    // Halo frames t0 - 1 and t0 + 4: read a valid address and zero the value outside [0, T).
    let lo = select(0.0, 1.0, t0 > 0u);
    let hi = select(0.0, 1.0, t0 + 4u < p.t);
    let dm = select(0u, 1u, t0 > 0u);
    let dp = select(3u, 4u, t0 + 4u < p.t);
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    let e0 = tab[j];
    let e1 = tab[j + 1u];
    let cstride = p.j_in * p.t;
    let sb = b * p.s_stride + p.s_offset;
    let wstep = 3u * p.o4;
    for (var e = e0; e < e1; e++) {
        let i = tab[p.j_out + 1u + e];
        var xo = b * p.x_bstride + i * p.t + t0;
        var wi = e * p.c * wstep + ob;
        for (var c = 0u; c < p.c; c++) {
            let sv = s[sb + c];
            let xm = x[xo - dm] * (sv * lo);
            let x0 = x[xo] * sv;
            let x1 = x[xo + 1u] * sv;
            let x2 = x[xo + 2u] * sv;
            let x3 = x[xo + 3u] * sv;
            let xp = x[xo + dp] * (sv * hi);
            let v0 = vec4<f32>(xm, x0, x1, x2);
            let v1 = vec4<f32>(x0, x1, x2, x3);
            let v2 = vec4<f32>(x1, x2, x3, xp);
            let w0 = w[wi];
            let w1 = w[wi + p.o4];
            let w2 = w[wi + 2u * p.o4];
            acc0 += w0.x * v0 + w1.x * v1 + w2.x * v2;
            acc1 += w0.y * v0 + w1.y * v1 + w2.y * v2;
            acc2 += w0.z * v0 + w1.z * v1 + w2.z * v2;
            acc3 += w0.w * v0 + w1.w * v1 + w2.w * v2;
            xo += cstride;
            wi += wstep;
        }
    }
    let ostride = p.j_out * p.t4;
    let base = ((b * p.o4 * 4u + ob * 4u) * p.j_out + j) * p.t4 + tb;
    y[base] = acc0;
    y[base + ostride] = acc1;
    y[base + 2u * ostride] = acc2;
    y[base + 3u * ostride] = acc3;
}
