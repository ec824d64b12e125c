// Minibatch stddev of the discriminator (MODEL_FORMAT.md §7; op `minibatch_stddev`, CPU twin
// crates/modi-core/src/cpu/minibatch_stddev.rs; official `Discriminator.forward`):
//   h (B, C, J, T) -> y (B, C + 1, J, T): y[b, c] = h[b, c] for c < C, and channel C of sample b holds
//   s_m, m = b mod M (M = B / G), s_m = mean over k < n = C·J·T of sqrt(var_g h[g·M + m, k] + 1e-8),
//   the biased variance over the G samples g·M + m of member m.
// One workgroup per member m (gid.x); its 64 invocations stride over k, then reduce in workgroup memory in a
// fixed order (deterministic), then copy the G samples of member m and write their stddev channel.

struct Params {
    batch: u32,   // B
    members: u32, // M = B / G
    group: u32,   // G
    n: u32,       // C·J·T floats per sample
    plane: u32,   // J·T floats per channel
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Parameters: a read-only storage binding copied once into `p`, not a uniform block (why: modi-gpu buffers::params_buffer).
@group(0) @binding(0) var<storage, read> params: Params;
var<private> p: Params;
@group(0) @binding(1) var<storage, read> h: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

const EPS: f32 = 1e-8;
var<workgroup> partial: array<f32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    p = params;
    let m = wid.x;
    let inv_g = 1.0 / f32(p.group);
    var acc = 0.0;
    for (var k = lid; k < p.n; k += 64u) {
        var mean = 0.0;
        for (var g = 0u; g < p.group; g++) {
            mean += h[(g * p.members + m) * p.n + k];
        }
        mean *= inv_g;
        var v = 0.0;
        for (var g = 0u; g < p.group; g++) {
            let d = h[(g * p.members + m) * p.n + k] - mean;
            v += d * d;
        }
        acc += sqrt(v * inv_g + EPS);
    }
    partial[lid] = acc;
    workgroupBarrier();
    for (var stride = 32u; stride > 0u; stride >>= 1u) {
        if (lid < stride) {
            partial[lid] += partial[lid + stride];
        }
        workgroupBarrier();
    }
    let s = partial[0] / f32(p.n);
    let out_n = p.n + p.plane;
    for (var g = 0u; g < p.group; g++) {
        let b = g * p.members + m;
        for (var k = lid; k < p.n; k += 64u) {
            y[b * out_n + k] = h[b * p.n + k];
        }
        for (var k = lid; k < p.plane; k += 64u) {
            y[b * out_n + p.n + k] = s;
        }
    }
}
