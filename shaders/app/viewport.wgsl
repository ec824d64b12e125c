// The app viewport's render shaders (not compute): instanced lit capsules, coloured lines, and the blit of the
// offscreen image into egui's render pass. Positions are metres (y up), colours display RGBA.

struct Uniforms {
    view_proj: mat4x4<f32>,
    eye: vec4<f32>,
    light_dir: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

struct CapsuleOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) normal: vec3<f32>,
    @location(1) world: vec3<f32>,
    @location(2) colour: vec4<f32>,
};

// local.xyz: unit direction in the capsule frame (x, y radial, z along a -> b); local.w: 0 = around a, 1 = around b.
// a_r: (a, radius), b_p: (b, unused), colour: RGBA.
@vertex
fn vs_capsule(@location(0) local: vec4<f32>, @location(1) a_r: vec4<f32>, @location(2) b_p: vec4<f32>,
              @location(3) colour: vec4<f32>) -> CapsuleOut {
    let a = a_r.xyz;
    let b = b_p.xyz;
    let axis = b - a;
    let len = length(axis);
    var d = vec3<f32>(0.0, 1.0, 0.0);
    if (len > 1e-6) {
        d = axis / len;
    }
    var helper = vec3<f32>(1.0, 0.0, 0.0);
    if (abs(d.x) > 0.9) {
        helper = vec3<f32>(0.0, 0.0, 1.0);
    }
    let e1 = normalize(cross(d, helper));
    let e2 = cross(d, e1);
    let n = e1 * local.x + e2 * local.y + d * local.z;
    let world = mix(a, b, local.w) + n * a_r.w;
    var out: CapsuleOut;
    out.clip = u.view_proj * vec4<f32>(world, 1.0);
    out.normal = n;
    out.world = world;
    out.colour = colour;
    return out;
}

@fragment
fn fs_capsule(in: CapsuleOut) -> @location(0) vec4<f32> {
    let n = normalize(in.normal);
    let l = normalize(u.light_dir.xyz);
    let v = normalize(u.eye.xyz - in.world);
    let diffuse = max(dot(n, l), 0.0);
    let hemi = 0.5 + 0.5 * n.y;
    let h = normalize(l + v);
    let spec = pow(max(dot(n, h), 0.0), 32.0) * 0.25;
    let rim = pow(1.0 - max(dot(n, v), 0.0), 3.0) * 0.15;
    let c = in.colour.rgb * (0.22 + 0.23 * hemi + 0.62 * diffuse) + vec3<f32>(spec + rim);
    return vec4<f32>(min(c, vec3<f32>(1.0)), 1.0);
}

struct LineOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) colour: vec4<f32>,
};

@vertex
fn vs_line(@location(0) pos: vec4<f32>, @location(1) colour: vec4<f32>) -> LineOut {
    var out: LineOut;
    out.clip = u.view_proj * vec4<f32>(pos.xyz, 1.0);
    out.colour = colour;
    return out;
}

@fragment
fn fs_line(in: LineOut) -> @location(0) vec4<f32> {
    return in.colour;
}

// Blit: one triangle covering the callback's viewport, sampling the offscreen image.
@group(0) @binding(0) var img: texture_2d<f32>;
@group(0) @binding(1) var img_sampler: sampler;

struct BlitOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

@vertex
fn vs_blit(@builtin(vertex_index) i: u32) -> BlitOut {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    var out: BlitOut;
    out.clip = vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
    out.uv = vec2<f32>(x, y);
    return out;
}

@fragment
fn fs_blit(in: BlitOut) -> @location(0) vec4<f32> {
    return textureSample(img, img_sampler, in.uv);
}
