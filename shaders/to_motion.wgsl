// To-motion layer (MODEL_FORMAT.md §4, spec §3.4):
// out[b,k,j,t] = Σ_c W[j,c,k] · s[b,c] · x[b,c,j,t] + bias[k] + Σ_{(c, m) ∈ unpool(j)} m · up(skip)[b,k,c,t],
// up: u[2t] = .25 x[t-1] + .75 x[t], u[2t+1] = .75 x[t] + .25 x[t+1] (outside: zero, or the edge frame when
// p.replicate != 0, the model's time_padding); no demod, no activation.
// Each invocation computes the 4 motion channels × 4 frames of one (b, j); b = workgroup_id.y.

struct Params {
    c: u32,          // input channels
    j: u32,          // entities
    t: u32,          // frames
    t4: u32,
    s_stride: u32,
    s_offset: u32,
    has_skip: u32,
    jc: u32,         // coarse entities of the skip
    tc: u32,         // coarse frames of the skip (= t / 2)
    replicate: u32,  // 1: the skip reads its edge frames outside the clip
    _p1: u32,
    _p2: u32,
}

// Parameters: a read-only storage binding copied once into `p`, not a uniform block (why: modi-gpu buffers::params_buffer).
@group(0) @binding(0) var<storage, read> params: Params;
var<private> p: Params;
@group(0) @binding(1) var x: texture_2d<f32>;                    // (B, C, J, T) as an activation texture
@group(0) @binding(2) var<storage, read> s: array<f32>;          // (B, s_stride)
@group(0) @binding(3) var w: texture_2d<f32>;                    // [j][c] over the 4 motion channels, a weight texture
@group(0) @binding(4) var<storage, read> bias: array<vec4<f32>>; // (1): the 4 biases
@group(0) @binding(5) var<storage, read> unpool: array<u32>;     // [j + 1] starts, then (coarse entity, weight bits)
@group(0) @binding(6) var<storage, read> skip: array<f32>;       // (B, 4, Jc, Tc)
@group(0) @binding(7) var<storage, read_write> out: array<vec4<f32>>; // (B, 4, J, T/4)

// Texel q of an activation or weight texture (modi-gpu buffers): (q & 4095, q >> 12). lavapipe fetches texels as
// vectors; its storage loads inside loops go lane by lane.
fn texel(t: texture_2d<f32>, q: u32) -> vec4<f32> {
    return textureLoad(t, vec2<u32>(q & 4095u, q >> 12u), 0);
}

fn skip_at(base: u32, t: i32) -> f32 {
    if (t < 0 || t >= i32(p.tc)) {
        if (p.replicate == 0u) {
            return 0.0;
        }
        return skip[base + u32(clamp(t, 0, i32(p.tc) - 1))];
    }
    return skip[base + u32(t)];
}

// Upsampled skip at fine frame n for skip row base.
fn up_at(base: u32, n: u32) -> f32 {
    let h = i32(n / 2u);
    if ((n & 1u) == 0u) {
        return 0.25 * skip_at(base, h - 1) + 0.75 * skip_at(base, h);
    }
    return 0.75 * skip_at(base, h) + 0.25 * skip_at(base, h + 1);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    p = params;
    let b = wg.y;
    let idx = wg.x * 64u + li;
    let tb = idx % p.t4;
    let j = idx / p.t4;
    if (j >= p.j) {
        return;
    }
    let t0 = tb * 4u;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    let cstride4 = p.j * p.t4;
    var xq = b * p.c * cstride4 + j * p.t4 + tb;
    let sb = b * p.s_stride + p.s_offset;
    for (var c = 0u; c < p.c; c++) {
        let sv = s[sb + c];
        let v = texel(x, xq) * sv;
        let wv = texel(w, j * p.c + c);
        a0 += wv.x * v;
        a1 += wv.y * v;
        a2 += wv.z * v;
        a3 += wv.w * v;
        xq += cstride4;
    }
    let bv = bias[0];
    a0 += bv.x;
    a1 += bv.y;
    a2 += bv.z;
    a3 += bv.w;
    if (p.has_skip != 0u) {
        let k0 = unpool[j];
        let k1 = unpool[j + 1u];
        let kplane = p.jc * p.tc;
        for (var q = k0; q < k1; q++) {
            let cc = unpool[p.j + 1u + 2u * q];
            let m = bitcast<f32>(unpool[p.j + 2u + 2u * q]);
            let sbase = (b * 4u * p.jc + cc) * p.tc;
            a0 += m * vec4<f32>(up_at(sbase, t0), up_at(sbase, t0 + 1u), up_at(sbase, t0 + 2u), up_at(sbase, t0 + 3u));
            let s1 = sbase + kplane;
            a1 += m * vec4<f32>(up_at(s1, t0), up_at(s1, t0 + 1u), up_at(s1, t0 + 2u), up_at(s1, t0 + 3u));
            let s2 = s1 + kplane;
            a2 += m * vec4<f32>(up_at(s2, t0), up_at(s2, t0 + 1u), up_at(s2, t0 + 2u), up_at(s2, t0 + 3u));
            let s3 = s2 + kplane;
            a3 += m * vec4<f32>(up_at(s3, t0), up_at(s3, t0 + 1u), up_at(s3, t0 + 2u), up_at(s3, t0 + 3u));
        }
    }
    let ostride = p.j * p.t4;
    let base = (b * 4u * p.j + j) * p.t4 + tb;
    out[base] = a0;
    out[base + ostride] = a1;
    out[base + 2u * ostride] = a2;
    out[base + 3u * ostride] = a3;
}
