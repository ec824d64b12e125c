// Data demodulation fused with the scaler's blur, the bias and the leaky ReLU (MODEL_FORMAT.md §4, reference §3.2):
// out[b,o] = lrelu_0.2(y[b,o] / std(y[b,o]) + bias[o]) · √2, std unbiased over the J·T values, no epsilon,
// computed in two passes (mean, then squared deviations) for accuracy.
// mode 0: y is the keep conv's output (B, O, J, T).
// mode 1: y is the up conv's blurred transposed conv, formed on the fly from P (B, 3, O, J, T/2) (up_conv.wgsl):
//         z[2t+u] += P[u][t] (length T+1), y[n] = .25 z[n-1] + .75 z[n] + .75 z[n+1] + .25 z[n+2].
// raw (flags bit 0 clear): write y itself (the pre-demod tensor, for parity tests).
// One workgroup per (o, b) = (workgroup_id.x, workgroup_id.y).

struct Params {
    o: u32,      // channels
    j: u32,      // entities
    t: u32,      // output frames
    mode: u32,
    flags: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;        // (O)
@group(0) @binding(3) var<storage, read_write> out: array<f32>;   // (B, O, J, T)

const SQRT2: f32 = 1.4142135623730951;
const WG: u32 = 64u;

var<workgroup> red_sum: array<f32, 64>;
var<workgroup> red_sq: array<f32, 64>;

// z[m] of the transposed conv for one (b, o, f): base indexes P[b, 0, o, f, 0], plane = O·J·tc.
fn zval(base: u32, plane: u32, tc: u32, m: i32) -> f32 {
    if (m < 0 || m > i32(2u * tc)) {
        return 0.0;
    }
    let mu = u32(m);
    let h = mu / 2u;
    if ((mu & 1u) == 1u) {
        return src[base + plane + h];
    }
    var v = 0.0;
    if (h < tc) {
        v += src[base + h];
    }
    if (h >= 1u) {
        v += src[base + 2u * plane + h - 1u];
    }
    return v;
}

fn yval(b: u32, o: u32, idx: u32) -> f32 {
    if (p.mode == 0u) {
        return src[(b * p.o + o) * p.j * p.t + idx];
    }
    let tc = p.t / 2u;
    let f = idx / p.t;
    let n = i32(idx % p.t);
    let plane = p.o * p.j * tc;
    let base = ((b * 3u) * p.o + o) * p.j * tc + f * tc;
    return 0.25 * zval(base, plane, tc, n - 1) + 0.75 * zval(base, plane, tc, n)
        + 0.75 * zval(base, plane, tc, n + 1) + 0.25 * zval(base, plane, tc, n + 2);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let o = wg.x;
    let b = wg.y;
    let n = p.j * p.t;
    let obase = (b * p.o + o) * n;
    if ((p.flags & 1u) == 0u) {
        for (var k = li; k < n; k += WG) {
            out[obase + k] = yval(b, o, k);
        }
        return;
    }
    var sum = 0.0;
    for (var k = li; k < n; k += WG) {
        sum += yval(b, o, k);
    }
    red_sum[li] = sum;
    workgroupBarrier();
    var total = 0.0;
    for (var k = 0u; k < WG; k++) {
        total += red_sum[k];
    }
    let mean = total / f32(n);
    var sq = 0.0;
    for (var k = li; k < n; k += WG) {
        let d = yval(b, o, k) - mean;
        sq += d * d;
    }
    red_sq[li] = sq;
    workgroupBarrier();
    var ss = 0.0;
    for (var k = 0u; k < WG; k++) {
        ss += red_sq[k];
    }
    let inv = 1.0 / sqrt(ss / f32(n - 1u));
    let bo = bias[o];
    for (var k = li; k < n; k += WG) {
        let v = yval(b, o, k) * inv + bo;
        out[obase + k] = select(SQRT2 * v, 0.2 * SQRT2 * v, v < 0.0);
    }
}
