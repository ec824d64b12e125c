// Mapping network layer (MODEL_FORMAT.md §4): y (R, N) = act(norm(x) (R, K) · Wt (K, N) + bias (N)).
// norm (flag bit 0) is PixelNorm x · 1/sqrt(mean(x²) + 1e-8), folded in after the dot products
// (norm(x)·W = inv · (x·W)); act (flag bit 1) is lrelu 0.2 × √2.
// Also used for the first conv, whose input is the learned constant: conv1(s ⊙ const) = s · K with K (C, O·J·T)
// precomputed at load time, so y (B, O·J·T) = s (B, C) · K (x rows strided within the styles buffer).
// Each invocation computes a 4-row × 4-column block; K and N are multiples of 4. A layer too large for one storage
// binding (the encoder's predictor) runs as column pieces, each writing its columns of y through y_stride4/y_offset4.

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

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;      // (R, K/4)
@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;     // (K, N/4), transposed weight
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;   // (N/4)
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>; // (R, N/4)

const SQRT2: f32 = 1.4142135623730951;

fn act(v: vec4<f32>) -> vec4<f32> {
    return select(v * SQRT2, v * (0.2 * SQRT2), v < vec4<f32>(0.0));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nb = p.n / 4u;
    let kb = p.k / 4u;
    let col = gid.x;
    let r0 = gid.y * 4u;
    if (col >= nb || r0 >= p.rows) {
        return;
    }
    if (p.rows == 1u) {
        // A single row (batch 1): no row blocking, so no wasted loads.
        let r = p.x_offset4;
        var a = vec4<f32>(0.0);
        var qq = 0.0;
        for (var kk = 0u; kk < kb; kk++) {
            let x0 = x[r + kk];
            let wi = 4u * kk * nb + col;
            a += x0.x * wt[wi] + x0.y * wt[wi + nb] + x0.z * wt[wi + 2u * nb] + x0.w * wt[wi + 3u * nb];
            qq += dot(x0, x0);
        }
        var inv1 = 1.0;
        if ((p.flags & 1u) != 0u) {
            inv1 = 1.0 / sqrt(qq / f32(p.k) + 1e-8);
        }
        var o = a * inv1 + bias[col];
        if ((p.flags & 2u) != 0u) {
            o = act(o);
        }
        y[p.y_offset4 + col] = o;
        return;
    }
    let last = p.rows - 1u;
    let ra = r0 * p.x_stride4 + p.x_offset4;
    let rb = min(r0 + 1u, last) * p.x_stride4 + p.x_offset4;
    let rc = min(r0 + 2u, last) * p.x_stride4 + p.x_offset4;
    let rd = min(r0 + 3u, last) * p.x_stride4 + p.x_offset4;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    var q = vec4<f32>(0.0);
    for (var kk = 0u; kk < kb; kk++) {
        let x0 = x[ra + kk];
        let x1 = x[rb + kk];
        let x2 = x[rc + kk];
        let x3 = x[rd + kk];
        let wi = 4u * kk * nb + col;
        let w0 = wt[wi];
        let w1 = wt[wi + nb];
        let w2 = wt[wi + 2u * nb];
        let w3 = wt[wi + 3u * nb];
        a0 += x0.x * w0 + x0.y * w1 + x0.z * w2 + x0.w * w3;
        a1 += x1.x * w0 + x1.y * w1 + x1.z * w2 + x1.w * w3;
        a2 += x2.x * w0 + x2.y * w1 + x2.z * w2 + x2.w * w3;
        a3 += x3.x * w0 + x3.y * w1 + x3.z * w2 + x3.w * w3;
        q += vec4<f32>(dot(x0, x0), dot(x1, x1), dot(x2, x2), dot(x3, x3));
    }
    var inv = vec4<f32>(1.0);
    if ((p.flags & 1u) != 0u) {
        inv = 1.0 / sqrt(q / f32(p.k) + 1e-8);
    }
    let bv = bias[col];
    var o0 = a0 * inv.x + bv;
    var o1 = a1 * inv.y + bv;
    var o2 = a2 * inv.z + bv;
    var o3 = a3 * inv.w + bv;
    if ((p.flags & 2u) != 0u) {
        o0 = act(o0);
        o1 = act(o1);
        o2 = act(o2);
        o3 = act(o3);
    }
    let ys = select(nb, p.y_stride4, p.y_stride4 != 0u);
    let yc = p.y_offset4 + col;
    y[r0 * ys + yc] = o0;
    if (r0 + 1u < p.rows) { y[(r0 + 1u) * ys + yc] = o1; }
    if (r0 + 2u < p.rows) { y[(r0 + 2u) * ys + yc] = o2; }
    if (r0 + 3u < p.rows) { y[(r0 + 3u) * ys + yc] = o3; }
}
