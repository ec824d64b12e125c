// The whole mapping network in one dispatch (MODEL_FORMAT.md §4): z -> PixelNorm -> L × [x · Wᵀ + b -> lrelu 0.2 × √2].
// One workgroup per 4 rows; the 4 hidden rows live in workgroup memory between layers (8 KiB for d = 512), so the
// L layers cost one dispatch instead of L (dispatches dominate small batches on CPU adapters).
// Each of the 128 invocations computes 4 columns × 4 rows; d is a multiple of 4, at most 512 (larger latents use
// linear.wgsl layer by layer).

struct Params {
    rows: u32,
    d: u32,
    layers: u32,
    _p0: u32,
}

const MAX_D4: u32 = 128u; // d ≤ 512
const SQRT2: f32 = 1.4142135623730951;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> z: array<vec4<f32>>;        // (R, d/4)
@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;       // (L, d, d/4): transposed weights
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;     // (L, d/4)
@group(0) @binding(4) var<storage, read_write> w: array<vec4<f32>>;  // (R, d/4)

var<workgroup> h: array<vec4<f32>, 512>; // 4 rows × MAX_D4

fn act(v: vec4<f32>) -> vec4<f32> {
    return select(v * SQRT2, v * (0.2 * SQRT2), v < vec4<f32>(0.0));
}

@compute @workgroup_size(128)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let d4 = p.d / 4u;
    let r0 = wg.x * 4u;
    let last = p.rows - 1u;
    // Load the 4 z rows (rows past the end repeat the last one; they are never written back).
    for (var q = li; q < 4u * d4; q += 128u) {
        let r = min(r0 + q / d4, last);
        h[(q / d4) * MAX_D4 + q % d4] = z[r * d4 + q % d4];
    }
    workgroupBarrier();
    // PixelNorm factors of the 4 rows, folded in after layer 0's dot products.
    var ss = vec4<f32>(0.0);
    for (var kk = 0u; kk < d4; kk++) {
        let a = h[kk];
        let b = h[MAX_D4 + kk];
        let c = h[2u * MAX_D4 + kk];
        let e = h[3u * MAX_D4 + kk];
        ss += vec4<f32>(dot(a, a), dot(b, b), dot(c, c), dot(e, e));
    }
    let inv0 = 1.0 / sqrt(ss / f32(p.d) + 1e-8);
    for (var l = 0u; l < p.layers; l++) {
        var inv = vec4<f32>(1.0);
        if (l == 0u) {
            inv = inv0;
        }
        // Each invocation owns columns col, col + 128, ... (d4 ≤ 128: at most one).
        let col = li;
        var o0 = vec4<f32>(0.0);
        var o1 = vec4<f32>(0.0);
        var o2 = vec4<f32>(0.0);
        var o3 = vec4<f32>(0.0);
        if (col < d4) {
            let wbase = l * p.d * d4;
            var a0 = vec4<f32>(0.0);
            var a1 = vec4<f32>(0.0);
            var a2 = vec4<f32>(0.0);
            var a3 = vec4<f32>(0.0);
            for (var kk = 0u; kk < d4; kk++) {
                let x0 = h[kk];
                let x1 = h[MAX_D4 + kk];
                let x2 = h[2u * MAX_D4 + kk];
                let x3 = h[3u * MAX_D4 + kk];
                let wi = wbase + 4u * kk * d4 + col;
                let w0 = wt[wi];
                let w1 = wt[wi + d4];
                let w2 = wt[wi + 2u * d4];
                let w3 = wt[wi + 3u * d4];
                a0 += x0.x * w0 + x0.y * w1 + x0.z * w2 + x0.w * w3;
                a1 += x1.x * w0 + x1.y * w1 + x1.z * w2 + x1.w * w3;
                a2 += x2.x * w0 + x2.y * w1 + x2.z * w2 + x2.w * w3;
                a3 += x3.x * w0 + x3.y * w1 + x3.z * w2 + x3.w * w3;
            }
            let bv = bias[l * d4 + col];
            o0 = act(a0 * inv.x + bv);
            o1 = act(a1 * inv.y + bv);
            o2 = act(a2 * inv.z + bv);
            o3 = act(a3 * inv.w + bv);
        }
        workgroupBarrier();
        if (col < d4) {
            h[col] = o0;
            h[MAX_D4 + col] = o1;
            h[2u * MAX_D4 + col] = o2;
            h[3u * MAX_D4 + col] = o3;
        }
        workgroupBarrier();
    }
    for (var q = li; q < 4u * d4; q += 128u) {
        let r = r0 + q / d4;
        if (r < p.rows) {
            w[r * d4 + q % d4] = h[(q / d4) * MAX_D4 + q % d4];
        }
    }
}
