// Data demodulation fused with the scaler's blur, the bias and the leaky ReLU (MODEL_FORMAT.md §4, spec §3.2):
// out[b,o] = lrelu_0.2(y[b,o] / std(y[b,o]) + bias[o]) · √2, std unbiased over the J·T values, no epsilon,
// mean and variance in one pass with Welford's update (as accurate as two passes, one read of the map fewer: on
// lavapipe every storage load here goes lane by lane).
// mode 0: y is the keep conv's output (B, O, J, T).
// mode 1: y is the up conv's blurred transposed conv, formed on the fly from P (B, 3, O, J, T/2) (up_conv.wgsl):
//         z[2t+u] += P[u][t] (length T+1), y[n] = .25 z[n-1] + .75 z[n] + .75 z[n+1] + .25 z[n+2].
//         flags bit 1 (replicate time padding): t also runs over -1 and T/2 with the edge frames' taps
//         (P[-1] = P[0], P[T/2] = P[T/2-1]: the taps are pointwise in time), which fills z[-1] and z[T+1].
// raw (flags bit 0 clear): write y itself (the pre-demod tensor, for parity tests).
// One invocation per (b, o), serial over its J·T values (no barriers: they are costly on CPU adapters).

struct Params {
    o: u32,      // channels
    j: u32,      // entities
    t: u32,      // output frames
    mode: u32,
    flags: u32,
    batch: u32,
    o_real: u32, // channels >= o_real are padding (zero weights): written as exact zeros
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;        // (O)
@group(0) @binding(3) var<storage, read_write> out: array<f32>;   // (B, O, J, T)
// The same (B, O, J, T) as an activation texture (modi-gpu buffers::activation_texture): floats 4q .. 4q + 3 at
// texel (q & 4095, q >> 12). The conv kernels read their input from it (a texel fetch is vectorised on lavapipe,
// a storage load inside a loop is not); the to-motion layer and the op tests read the buffer.
@group(0) @binding(4) var xt: texture_storage_2d<rgba32float, write>;

fn xstore(q: u32, v: vec4<f32>) {
    textureStore(xt, vec2<u32>(q & 4095u, q >> 12u), v);
}

const SQRT2: f32 = 1.4142135623730951;

// Invocations per workgroup, set by modi-gpu at pipeline creation (kernels.rs, WORKGROUP): 64, or 16 on CPU
// adapters (one workgroup runs on one thread: a batch-1 layer of 32 channels then spreads over two).
override WORKGROUP: u32 = 64u;

// Welford's update of (count, mean, M2) with the value v.
fn welford(st: ptr<function, vec3<f32>>, v: f32) {
    let c = (*st).x + 1.0;
    let d = v - (*st).y;
    let m = (*st).y + d / c;
    *st = vec3<f32>(c, m, (*st).z + d * (v - m));
}

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.batch * p.o) {
        return;
    }
    let b = gid.x / p.o;
    let o = gid.x % p.o;
    let n = p.j * p.t;
    let obase = (b * p.o + o) * n;
    if (o >= p.o_real) {
        for (var k = 0u; k < n; k++) {
            out[obase + k] = 0.0;
        }
        for (var q = 0u; q < n / 4u; q++) {
            xstore(obase / 4u + q, vec4<f32>(0.0));
        }
        return;
    }
    var st = vec3<f32>(0.0);
    if (p.mode == 0u) {
        if ((p.flags & 1u) == 0u) {
            for (var k = 0u; k < n; k++) {
                out[obase + k] = src[obase + k];
            }
            return; // raw: the texture is not written (no conv reads a pre-demod tensor)
        }
        for (var k = 0u; k < n; k++) {
            welford(&st, src[obase + k]);
        }
    } else {
        // Blur the transposed conv into out (the pre-demod tensor), accumulating the statistics on the way. Sliding window over the
        // coarse frames s: z[2s+2] = P0[s+1] + P2[s], z[2s+3] = P1[s+1] (3 loads per 2 outputs);
        // y[2s] = .25 z[2s-1] + .75 z[2s] + .75 z[2s+1] + .25 z[2s+2], y[2s+1] = .25 z[2s] + ... + .25 z[2s+3].
        let tc = p.t / 2u;
        let plane = p.o * p.j * tc;
        for (var f = 0u; f < p.j; f++) {
            let base = ((b * 3u) * p.o + o) * p.j * tc + f * tc;
            let ob = obase + f * p.t;
            let replicate = (p.flags & 2u) != 0u;
            var zm1 = 0.0;                       // z[2s-1]
            var z0 = src[base];                  // z[2s] = P0[0]
            var z1 = src[base + plane];          // z[2s+1] = P1[0]
            if (replicate) {
                zm1 = z1;                        // z[-1] = P1[-1]
                z0 += src[base + 2u * plane];    // z[0] += P2[-1]
            }
            for (var sc = 0u; sc < tc; sc++) {
                var z2 = src[base + 2u * plane + sc];    // P2[s]
                var z3 = 0.0;
                if (sc + 1u < tc) {
                    z2 += src[base + sc + 1u];           // + P0[s+1]
                    z3 = src[base + plane + sc + 1u];    // P1[s+1]
                } else if (replicate) {
                    z2 += src[base + sc];                // + P0[T/2]
                    z3 = src[base + plane + sc];         // P1[T/2]
                }
                let y0 = 0.25 * zm1 + 0.75 * z0 + 0.75 * z1 + 0.25 * z2;
                let y1 = 0.25 * z0 + 0.75 * z1 + 0.75 * z2 + 0.25 * z3;
                out[ob + 2u * sc] = y0;
                out[ob + 2u * sc + 1u] = y1;
                welford(&st, y0);
                welford(&st, y1);
                zm1 = z1;
                z0 = z2;
                z1 = z3;
            }
        }
        if ((p.flags & 1u) == 0u) {
            return;
        }
    }
    let inv = 1.0 / sqrt(st.z / f32(n - 1u));
    let bo = bias[o];
    // J·T is a multiple of 4 (T is), so each (b, o) map is whole texels.
    for (var q = 0u; q < n / 4u; q++) {
        var y: vec4<f32>;
        let k = obase + 4u * q;
        if (p.mode == 0u) {
            y = vec4<f32>(src[k], src[k + 1u], src[k + 2u], src[k + 3u]);
        } else {
            y = vec4<f32>(out[k], out[k + 1u], out[k + 2u], out[k + 3u]);
        }
        let v = y * inv + bo;
        let r = select(SQRT2 * v, 0.2 * SQRT2 * v, v < vec4<f32>(0.0));
        out[k] = r.x;
        out[k + 1u] = r.y;
        out[k + 2u] = r.z;
        out[k + 3u] = r.w;
        xstore(k / 4u, r);
    }
}
