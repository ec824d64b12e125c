// Data demodulation fused with the scaler's blur, the bias and the leaky ReLU (MODEL_FORMAT.md §4, spec §3.2):
// out[b,o] = lrelu_0.2(y[b,o] / std(y[b,o]) + bias[o]) · √2, std unbiased over the J·T values, no epsilon.
// mode 0: y is the keep conv's output (B, O, J, T).
// mode 1: y is the up conv's blurred transposed conv, formed on the fly from P (B, 3, O, J, T/2) (up_conv.wgsl):
//         z[2t+u] += P[u][t] (length T+1), y[n] = .25 z[n-1] + .75 z[n] + .75 z[n+1] + .25 z[n+2].
//         flags bit 1 (replicate time padding): t also runs over -1 and T/2 with the edge frames' taps
//         (P[-1] = P[0], P[T/2] = P[T/2-1]: the taps are pointwise in time), which fills z[-1] and z[T+1].
// Inputs and outputs are activation textures (modi-gpu buffers::activation_texture: floats 4q .. 4q + 3 at texel
// (q & 4095, q >> 12)): on lavapipe a texel fetch or store is one vector access per lane, where storage accesses
// inside loops go lane by lane and float by float. T and T/2 are multiples of 4, so each (b, o, j) row is whole texels.
// full (flags bit 0 set): the demodulated activation into the texture xt (the next conv's and the to-motion
//         layer's input). raw (flags bit 0 clear): y itself into the buffer `raw` (the pre-demod tensor, for parity
//         tests). Whichever of the two a mode does not write is bound to a placeholder.
// Statistics: Welford's update per texel component (one division per 4 values), the 4 partial results merged with
// Chan's formula; up layers form y twice (statistics, then output) instead of storing and reloading it.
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

// Parameters: a read-only storage binding copied once into `p`, not a uniform block (why: modi-gpu buffers::params_buffer).
@group(0) @binding(0) var<storage, read> params: Params;
var<private> p: Params;
@group(0) @binding(1) var src: texture_2d<f32>;                   // keep: (B, O, J, T); up: (B, 3, O, J, T/2)
@group(0) @binding(2) var<storage, read> bias: array<f32>;        // (O)
@group(0) @binding(3) var<storage, read_write> raw: array<f32>;   // (B, O, J, T), raw mode
@group(0) @binding(4) var xt: texture_storage_2d<rgba32float, write>; // (B, O, J, T), full mode

const SQRT2: f32 = 1.4142135623730951;

// Invocations per workgroup, set by modi-gpu at pipeline creation (kernels.rs, WORKGROUP): 64, or 16 on CPU
// adapters (one workgroup runs on one thread: a batch-1 layer of 32 channels then spreads over two).
override WORKGROUP: u32 = 64u;

fn load(q: u32) -> vec4<f32> {
    return textureLoad(src, vec2<u32>(q & 4095u, q >> 12u), 0);
}

fn store(q: u32, v: vec4<f32>) {
    textureStore(xt, vec2<u32>(q & 4095u, q >> 12u), v);
}

// Per-component Welford state: count (the same for all 4 components), means, M2s.
struct Stats {
    count: f32,
    mean: vec4<f32>,
    m2: vec4<f32>,
}

fn welford(st: ptr<function, Stats>, v: vec4<f32>) {
    let c = (*st).count + 1.0;
    let d = v - (*st).mean;
    let m = (*st).mean + d / c;
    (*st).m2 += d * (v - m);
    (*st).mean = m;
    (*st).count = c;
}

// 1 / unbiased std of all 4·count values (Chan's merge of the 4 components).
fn inv_std(st: Stats) -> f32 {
    let mean = dot(st.mean, vec4<f32>(0.25));
    let dm = st.mean - vec4<f32>(mean);
    let m2 = dot(st.m2, vec4<f32>(1.0)) + st.count * dot(dm, dm);
    return 1.0 / sqrt(m2 / (4.0 * st.count - 1.0));
}

fn activate(y: vec4<f32>, inv: f32, bo: f32) -> vec4<f32> {
    let v = y * inv + bo;
    return select(SQRT2 * v, 0.2 * SQRT2 * v, v < vec4<f32>(0.0));
}

fn write_raw(k: u32, y: vec4<f32>) {
    raw[k] = y.x;
    raw[k + 1u] = y.y;
    raw[k + 2u] = y.z;
    raw[k + 3u] = y.w;
}

// Up layers: the sliding state (z[2s-1], z[2s], z[2s+1]) of one (b, o, f) row before coarse frame s = 0.
fn up_start(q0: u32, plane4: u32, replicate: bool) -> vec3<f32> {
    let p0 = load(q0).x;
    let p1 = load(q0 + plane4).x;
    if (replicate) {
        return vec3<f32>(p1, p0 + load(q0 + 2u * plane4).x, p1); // z[-1] = P1[-1], z[0] += P2[-1]
    }
    return vec3<f32>(0.0, p0, p1);
}

// One output pair: y[2s] and y[2s+1] from the state z and z[2s+2], z[2s+3]; advances z by one coarse frame.
fn up_pair(z: ptr<function, vec3<f32>>, z2: f32, z3: f32) -> vec2<f32> {
    let zz = *z;
    let y0 = 0.25 * zz.x + 0.75 * zz.y + 0.75 * zz.z + 0.25 * z2;
    let y1 = 0.25 * zz.y + 0.75 * zz.z + 0.75 * z2 + 0.25 * z3;
    *z = vec3<f32>(zz.z, z2, z3);
    return vec2<f32>(y0, y1);
}

// Up layers: fine frames 8g .. 8g + 7 of the row whose P texels start at q0 (coarse frames 4g .. 4g + 3 of its
// ng groups), advancing the state z: z[2s+2] = P2[s] + P0[s+1], z[2s+3] = P1[s+1], with P[tc] = 0 or, replicating,
// P[tc] = P[tc-1].
fn up_group(z: ptr<function, vec3<f32>>, q0: u32, plane4: u32, g: u32, ng: u32, replicate: bool) -> array<vec4<f32>, 2> {
    let a0 = load(q0 + g);
    let a1 = load(q0 + plane4 + g);
    let a2 = load(q0 + 2u * plane4 + g);
    var n0 = 0.0;
    var n1 = 0.0;
    if (g + 1u < ng) {
        n0 = load(q0 + g + 1u).x;
        n1 = load(q0 + plane4 + g + 1u).x;
    } else if (replicate) {
        n0 = a0.w;
        n1 = a1.w;
    }
    let z2 = a2 + vec4<f32>(a0.y, a0.z, a0.w, n0);
    let z3 = vec4<f32>(a1.y, a1.z, a1.w, n1);
    let y0 = up_pair(z, z2.x, z3.x);
    let y1 = up_pair(z, z2.y, z3.y);
    let y2 = up_pair(z, z2.z, z3.z);
    let y3 = up_pair(z, z2.w, z3.w);
    return array<vec4<f32>, 2>(vec4<f32>(y0, y1), vec4<f32>(y2, y3));
}

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    if (gid.x >= p.batch * p.o) {
        return;
    }
    let b = gid.x / p.o;
    let o = gid.x % p.o;
    let n4 = p.j * p.t / 4u;
    let obase4 = (b * p.o + o) * n4;
    let full = (p.flags & 1u) != 0u;
    if (o >= p.o_real) {
        for (var q = 0u; q < n4; q++) {
            if (full) {
                store(obase4 + q, vec4<f32>(0.0));
            } else {
                write_raw(4u * (obase4 + q), vec4<f32>(0.0));
            }
        }
        return;
    }
    var st = Stats(0.0, vec4<f32>(0.0), vec4<f32>(0.0));
    let bo = bias[o];
    if (p.mode == 0u) {
        if (!full) {
            for (var q = 0u; q < n4; q++) {
                write_raw(4u * (obase4 + q), load(obase4 + q));
            }
            return;
        }
        for (var q = 0u; q < n4; q++) {
            welford(&st, load(obase4 + q));
        }
        let inv = inv_std(st);
        for (var q = 0u; q < n4; q++) {
            store(obase4 + q, activate(load(obase4 + q), inv, bo));
        }
        return;
    }
    // Up: P's row of (b, o, f) in plane u starts at texel ((b·3 + u)·O + o)·J·tc/4 + f·tc/4.
    let tc4 = p.t / 8u;
    let plane4 = p.o * p.j * tc4;
    let replicate = (p.flags & 2u) != 0u;
    for (var f = 0u; f < p.j; f++) {
        let q0 = ((b * 3u) * p.o + o) * p.j * tc4 + f * tc4;
        var z = up_start(q0, plane4, replicate);
        for (var g = 0u; g < tc4; g++) {
            let y = up_group(&z, q0, plane4, g, tc4, replicate);
            if (full) {
                welford(&st, y[0]);
                welford(&st, y[1]);
            } else {
                let k = 4u * (obase4 + f * 2u * tc4 + 2u * g);
                write_raw(k, y[0]);
                write_raw(k + 4u, y[1]);
            }
        }
    }
    if (!full) {
        return;
    }
    let inv = inv_std(st);
    for (var f = 0u; f < p.j; f++) {
        let q0 = ((b * 3u) * p.o + o) * p.j * tc4 + f * tc4;
        var z = up_start(q0, plane4, replicate);
        for (var g = 0u; g < tc4; g++) {
            let y = up_group(&z, q0, plane4, g, tc4, replicate);
            let q = obase4 + f * 2u * tc4 + 2u * g;
            store(q, activate(y[0], inv, bo));
            store(q + 1u, activate(y[1], inv, bo));
        }
    }
}
