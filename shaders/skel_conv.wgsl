// Plain (unmodulated) skeletal convolution of the encoder (MODEL_FORMAT.md §6; op `skel_conv`, CPU twin
// crates/modi-core/src/cpu/encoder.rs), over the sparse edge list of the layer, with its epilogue fused:
//   mode 0 (keep / from-motion): y[b,o,j,t] = Σ_{e=(j,i)} Σ_u Σ_c W[e,u,c,o] · x[b,c,i,t+u-⌊U/2⌋]   (zero padding)
//   mode 1 (down, U = 3):        blur z with [1,3,3,1]/8, pad (2,2), then stride 2:  bl[n] = (z[n-2]+3z[n-1]+3z[n]+z[n+1])/8,
//                                y[b,o,j,t'] = Σ W[e,u,c,o] · bl[2t'+u]
//   mode 2 (skip, U = 1):        bl'[n] = (z[n-1]+3z[n]+3z[n+1]+z[n+2])/8, y = Σ W[e,0,c,o] · bl'[2t']
// then, with flags bit 0, y = lrelu_0.2(y + bias[o]) · √2; with flags bit 1, y = (y + res[b,o,j,t]) / √2.
// Layouts: x (B, C, J_in, T_in), y and res (B, O, J_out, T_out), all f32 row-major (the public layout, so the
// stop level's output is already the predictor's flattened input). W (E, U, C, O4) with O4 = O rounded up to 4
// (zero columns), read as vec4 over 4 output channels. table: for output entity j, [2j] = first edge, [2j+1] =
// edge count; then at p.edge_base + e the input entity of edge e. T_out is a multiple of 4.
// One invocation computes 4 output channels × 4 frames of one (b, j); gid.y is the sample.

struct Params {
    c: u32,          // input channels
    o: u32,          // output channels
    o4: u32,         // O rounded up to a multiple of 4
    j_in: u32,
    j_out: u32,
    t_in: u32,
    t_out: u32,
    u: u32,          // kernel width (3, or 1)
    mode: u32,       // 0 keep / from-motion, 1 down, 2 skip
    flags: u32,      // bit 0: bias + leaky ReLU; bit 1: residual (y + res) / √2
    edge_base: u32,  // offset of the per-edge input entities in `table`
    _pad: u32,
}

// Parameters: a read-only storage binding copied once into `p`, not a uniform block (why: modi-gpu buffers::params_buffer).
@group(0) @binding(0) var<storage, read> params: Params;
var<private> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var w: texture_2d<f32>;    // (E', U, C, O4/4) vec4s as a weight texture (modi-gpu buffers::weight_texture)
@group(0) @binding(3) var<storage, read> table: array<u32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(6) var<storage, read_write> y: array<f32>;

const SQRT2: f32 = 1.4142135623730951;

// Invocations per workgroup, set by modi-gpu at pipeline creation (kernels.rs, WORKGROUP): 64, or 16 on CPU adapters.
override WORKGROUP: u32 = 64u;

// Weight vec4 i: texel (i & 4095, i >> 12) (lavapipe fetches texels as vectors, storage loads lane by lane).
fn wload(i: u32) -> vec4<f32> {
    return textureLoad(w, vec2<u32>(i & 4095u, i >> 12u), 0);
}

// z[b, c, i, n] with zero outside 0..t_in.
fn xat(row: u32, n: i32) -> f32 {
    if (n < 0 || n >= i32(p.t_in)) {
        return 0.0;
    }
    return x[row + u32(n)];
}

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    let o_blocks = p.o4 / 4u;
    let t_blocks = p.t_out / 4u;
    let per_sample = p.j_out * o_blocks * t_blocks;
    if (gid.x >= per_sample) {
        return;
    }
    let b = gid.y;
    let tb = gid.x % t_blocks;
    let ob = (gid.x / t_blocks) % o_blocks;
    let j = gid.x / (t_blocks * o_blocks);
    let t0 = i32(tb * 4u);
    var acc0 = vec4<f32>(0.0);  // frame t0 + 0, channels 4·ob .. 4·ob + 3
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    let first = table[2u * j];
    let count = table[2u * j + 1u];
    for (var k = 0u; k < count; k++) {
        let e = first + k;
        let i = table[p.edge_base + e];
        for (var c = 0u; c < p.c; c++) {
            let row = ((b * p.c + c) * p.j_in + i) * p.t_in;
            if (p.mode == 0u) {
                let half = i32(p.u / 2u);
                for (var u = 0u; u < p.u; u++) {
                    let wv = wload(((e * p.u + u) * p.c + c) * o_blocks + ob);
                    let s = t0 + i32(u) - half;
                    acc0 += xat(row, s) * wv;
                    acc1 += xat(row, s + 1) * wv;
                    acc2 += xat(row, s + 2) * wv;
                    acc3 += xat(row, s + 3) * wv;
                }
            } else if (p.mode == 1u) {
                // window z[2t0 - 2 .. 2t0 + 10): blurred bl[2(t0+t)+u] = (z0 + 3 z1 + 3 z2 + z3) / 8 at 2t+u
                let base = 2 * t0 - 2;
                var z: array<f32, 12>;
                for (var m = 0; m < 12; m++) {
                    z[m] = xat(row, base + m);
                }
                var bl: array<f32, 9>;
                for (var m = 0; m < 9; m++) {
                    bl[m] = (z[m] + 3.0 * z[m + 1] + 3.0 * z[m + 2] + z[m + 3]) * 0.125;
                }
                for (var u = 0u; u < 3u; u++) {
                    let wv = wload(((e * 3u + u) * p.c + c) * o_blocks + ob);
                    acc0 += bl[u] * wv;
                    acc1 += bl[2u + u] * wv;
                    acc2 += bl[4u + u] * wv;
                    acc3 += bl[6u + u] * wv;
                }
            } else {
                // window z[2t0 - 1 .. 2t0 + 9): bl'[2(t0+t)] = (z[2t] + 3 z[2t+1] + 3 z[2t+2] + z[2t+3]) / 8
                let base = 2 * t0 - 1;
                var z: array<f32, 10>;
                for (var m = 0; m < 10; m++) {
                    z[m] = xat(row, base + m);
                }
                let wv = wload((e * p.c + c) * o_blocks + ob);
                acc0 += (z[0] + 3.0 * z[1] + 3.0 * z[2] + z[3]) * 0.125 * wv;
                acc1 += (z[2] + 3.0 * z[3] + 3.0 * z[4] + z[5]) * 0.125 * wv;
                acc2 += (z[4] + 3.0 * z[5] + 3.0 * z[6] + z[7]) * 0.125 * wv;
                acc3 += (z[6] + 3.0 * z[7] + 3.0 * z[8] + z[9]) * 0.125 * wv;
            }
        }
    }
    let accs = array<vec4<f32>, 4>(acc0, acc1, acc2, acc3);
    for (var q = 0u; q < 4u; q++) {
        let o = ob * 4u + q;
        if (o >= p.o) {
            break;
        }
        let out_row = ((b * p.o + o) * p.j_out + j) * p.t_out + u32(t0);
        for (var t = 0u; t < 4u; t++) {
            var v = accs[t][q];
            if ((p.flags & 1u) != 0u) {
                v = v + bias[o];
                v = select(v * SQRT2, v * (0.2 * SQRT2), v < 0.0);
            }
            if ((p.flags & 2u) != 0u) {
                v = (v + res[out_row + t]) / SQRT2;
            }
            y[out_row + t] = v;
        }
    }
}
