// W+ composition (spec §3.5): style mixing at an inject index and truncation w' = mean + psi (w - mean).
// mode 0: src holds w rows (2B, d): rows [0, B) the first latent, [B, 2B) the mixing latent; W+ row r of motion b
//         takes w1[b] for r < inject and w2[b] otherwise (inject = n_latent when there is no mixing).
// mode 1: src is a full W+ (B, n_latent, d), truncated row-wise.
// One invocation per 4 consecutive latent values of the output (d is a multiple of 4).

struct Params {
    batch: u32,
    n_latent: u32,
    d4: u32,
    mode: u32,
    inject: u32,
    truncate: u32,
    psi: f32,
    _pad: u32,
}

// Parameters: a read-only storage binding copied once into `p`, not a uniform block (why: modi-gpu buffers::params_buffer).
@group(0) @binding(0) var<storage, read> params: Params;
var<private> p: Params;
@group(0) @binding(1) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> mean: array<vec4<f32>>;    // (d/4)
@group(0) @binding(3) var<storage, read_write> wplus: array<vec4<f32>>; // (B, n_latent, d/4)

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    p = params;
    let k = gid.x;
    let row = gid.y;        // b * n_latent + r
    if (k >= p.d4 || row >= p.batch * p.n_latent) {
        return;
    }
    let b = row / p.n_latent;
    let r = row % p.n_latent;
    var v: vec4<f32>;
    if (p.mode == 0u) {
        let srow = select(b, p.batch + b, r >= p.inject);
        v = src[srow * p.d4 + k];
    } else {
        v = src[row * p.d4 + k];
    }
    if (p.truncate != 0u) {
        let m = mean[k];
        v = m + p.psi * (v - m);
    }
    wplus[row * p.d4 + k] = v;
}
