//! The viewport's scene on the CPU: the character as capsules between FK joint positions (the glTF preview mesh:
//! one capsule per bone longer than 1 mm, radius 12 % of the bone clamped to 1.5–5 cm, the same rule as
//! `modi_motion::gltf`), spheres on the feet coloured by the contact labels, a loaded character rig's bones beside
//! it, the ground grid and the root trajectory. Pure data: [`crate::render`] uploads it, [`crate::ui`]'s fallback and thumbnails project it with
//! [`project`]. Positions are metres, y up; colours are display (sRGB) RGBA in `[0, 1]`.

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec3};
use modi_motion::Skeleton;

/// One capsule instance: the segment `a`–`b` (metres) of radius `radius` (a sphere when `a == b`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Capsule {
    pub a: [f32; 3],
    pub radius: f32,
    pub b: [f32; 3],
    pub _pad: f32,
    pub colour: [f32; 4],
}

/// One vertex of a line list.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct LineVertex {
    /// `(x, y, z, 1)`, metres.
    pub pos: [f32; 4],
    pub colour: [f32; 4],
}

/// Colours of the scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Style {
    pub background: [f32; 4],
    pub body: [f32; 4],
    pub foot: [f32; 4],
    pub contact: [f32; 4],
    pub grid: [f32; 4],
    pub grid_axis: [f32; 4],
    pub trajectory: [f32; 4],
    /// Bones of a loaded character rig.
    pub rig: [f32; 4],
}

impl Default for Style {
    fn default() -> Self {
        Style {
            background: [0.13, 0.14, 0.17, 1.0],
            body: [0.93, 0.60, 0.25, 1.0],
            foot: [0.93, 0.60, 0.25, 1.0],
            contact: [0.95, 0.15, 0.15, 1.0],
            grid: [0.30, 0.32, 0.36, 1.0],
            grid_axis: [0.45, 0.47, 0.52, 1.0],
            trajectory: [0.35, 0.80, 0.95, 1.0],
            rig: [0.45, 0.70, 0.95, 1.0],
        }
    }
}

/// Capsule radius of the bone into each joint (`None` for the root and bones shorter than 1 mm), metres.
pub fn bone_radii(skeleton: &Skeleton) -> Vec<Option<f32>> {
    (0..skeleton.len())
        .map(|c| {
            let len = skeleton.offsets_m[c].length();
            (c > 0 && len >= 1e-3).then(|| (0.12 * len).clamp(0.015, 0.05))
        })
        .collect()
}

/// Joint positions at fractional frame `frame_f` (linear between frames) from FK positions `(T, joints)`.
pub fn pose_at(positions: &[Vec3], joints: usize, frame_f: f32) -> Vec<Vec3> {
    let frames = positions.len() / joints.max(1);
    if frames == 0 {
        return Vec::new();
    }
    let f = frame_f.clamp(0.0, (frames - 1) as f32);
    let (k, a) = (f.floor() as usize, f.fract());
    let k1 = (k + 1).min(frames - 1);
    (0..joints).map(|j| positions[k * joints + j].lerp(positions[k1 * joints + j], a)).collect()
}

/// Contact state of every foot at frame `k` from labels `(T, feet)`.
pub fn contacts_at(contacts: &[f32], feet: usize, k: usize) -> Vec<bool> {
    (0..feet).map(|f| contacts.get(k * feet + f).is_some_and(|&c| c > 0.5)).collect()
}

/// The lowest foot height of a clip (the ground the stats use), metres; the lowest joint without feet.
pub fn ground_height(skeleton: &Skeleton, positions: &[Vec3]) -> f32 {
    let n = skeleton.len().max(1);
    let frames = positions.len() / n;
    let mut g = f32::INFINITY;
    for t in 0..frames {
        for &j in &skeleton.foot_joints {
            g = g.min(positions[t * n + j].y);
        }
    }
    if !g.is_finite() {
        g = positions.iter().map(|p| p.y).fold(f32::INFINITY, f32::min);
    }
    if g.is_finite() { g } else { 0.0 }
}

/// The character at one pose: one capsule per bone, one sphere per foot (contact colour when in contact).
pub fn character(skeleton: &Skeleton, pose: &[Vec3], contacts: &[bool], radii: &[Option<f32>], style: &Style) -> Vec<Capsule> {
    let mut out = Vec::with_capacity(skeleton.len() + skeleton.foot_joints.len());
    let foot_of = |j: usize| skeleton.foot_joints.iter().position(|&f| f == j);
    for c in 1..skeleton.len().min(pose.len()) {
        let Some(r) = radii.get(c).copied().flatten() else { continue };
        let p = skeleton.parents[c] as usize;
        let colour = match foot_of(c) {
            Some(f) if contacts.get(f).copied().unwrap_or(false) => style.contact,
            Some(_) => style.foot,
            None => style.body,
        };
        out.push(Capsule { a: pose[p].to_array(), radius: r, b: pose[c].to_array(), _pad: 0.0, colour });
    }
    for (f, &j) in skeleton.foot_joints.iter().enumerate() {
        if let Some(p) = pose.get(j) {
            let on = contacts.get(f).copied().unwrap_or(false);
            let colour = if on { style.contact } else { style.foot };
            let r = if on { 0.055 } else { 0.04 };
            out.push(Capsule { a: p.to_array(), radius: r, b: p.to_array(), _pad: 0.0, colour });
        }
    }
    out
}

/// A character rig's skeleton at one pose (joint world positions `pose`, parents among the joints), moved by
/// `offset`: one capsule per bone of radius `radius` (scene units).
pub fn rig_bones(parents: &[i32], pose: &[Vec3], offset: Vec3, radius: f32, style: &Style) -> Vec<Capsule> {
    (0..parents.len().min(pose.len()))
        .filter(|&c| parents[c] >= 0 && (parents[c] as usize) < pose.len())
        .map(|c| {
            let (a, b) = (pose[parents[c] as usize] + offset, pose[c] + offset);
            Capsule { a: a.to_array(), radius, b: b.to_array(), _pad: 0.0, colour: style.rig }
        })
        .collect()
}

fn line(out: &mut Vec<LineVertex>, a: Vec3, b: Vec3, colour: [f32; 4]) {
    out.push(LineVertex { pos: a.extend(1.0).to_array(), colour });
    out.push(LineVertex { pos: b.extend(1.0).to_array(), colour });
}

/// Ground grid of 0.5 m cells, `half_cells` each side of `centre` (snapped to the grid), at height `ground_y`.
pub fn ground_grid(centre: Vec3, ground_y: f32, half_cells: i32, style: &Style) -> Vec<LineVertex> {
    let cell = 0.5;
    let (cx, cz) = ((centre.x / cell).round() * cell, (centre.z / cell).round() * cell);
    let ext = half_cells as f32 * cell;
    let mut out = Vec::new();
    for i in -half_cells..=half_cells {
        let o = i as f32 * cell;
        let (x, z) = (cx + o, cz + o);
        let cx_col = if x.abs() < 1e-4 { style.grid_axis } else { style.grid };
        let cz_col = if z.abs() < 1e-4 { style.grid_axis } else { style.grid };
        line(&mut out, Vec3::new(x, ground_y, cz - ext), Vec3::new(x, ground_y, cz + ext), cx_col);
        line(&mut out, Vec3::new(cx - ext, ground_y, z), Vec3::new(cx + ext, ground_y, z), cz_col);
    }
    out
}

/// The root trajectory on the ground (`roots` per frame, metres) as line segments, plus a cross at frame `current`.
pub fn trajectory(roots: &[Vec3], ground_y: f32, current: usize, style: &Style) -> Vec<LineVertex> {
    let y = ground_y + 0.003;
    let flat = |p: Vec3| Vec3::new(p.x, y, p.z);
    let mut out = Vec::new();
    for w in roots.windows(2) {
        line(&mut out, flat(w[0]), flat(w[1]), style.trajectory);
    }
    if let Some(&p) = roots.get(current) {
        let p = flat(p);
        line(&mut out, p - Vec3::X * 0.08, p + Vec3::X * 0.08, style.trajectory);
        line(&mut out, p - Vec3::Z * 0.08, p + Vec3::Z * 0.08, style.trajectory);
    }
    out
}

/// Root positions `(T)` of FK positions `(T, joints)`.
pub fn roots(positions: &[Vec3], joints: usize) -> Vec<Vec3> {
    positions.chunks_exact(joints.max(1)).map(|f| f[0]).collect()
}

/// Uniform block of the viewport shaders (std140-compatible layout).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Uniforms {
    pub view_proj: [[f32; 4]; 4],
    /// Eye position, metres (w unused).
    pub eye: [f32; 4],
    /// Direction towards the key light (w unused).
    pub light_dir: [f32; 4],
}

impl Uniforms {
    pub fn new(view_proj: Mat4, eye: Vec3) -> Self {
        let light = Vec3::new(0.4, 1.0, 0.3).normalize();
        Uniforms { view_proj: view_proj.to_cols_array_2d(), eye: eye.extend(1.0).to_array(), light_dir: light.extend(0.0).to_array() }
    }
}

/// Everything the viewport draws in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub uniforms: Uniforms,
    pub capsules: Vec<Capsule>,
    pub lines: Vec<LineVertex>,
    pub background: [f32; 4],
}

/// Projects a world point to a pixel/point position inside a rect at `origin` of `size`; `None` behind the eye.
pub fn project(view_proj: Mat4, origin: [f32; 2], size: [f32; 2], p: Vec3) -> Option<[f32; 2]> {
    let c = view_proj * p.extend(1.0);
    if c.w <= 1e-4 {
        return None;
    }
    let (x, y) = (c.x / c.w, c.y / c.w);
    Some([origin[0] + (x * 0.5 + 0.5) * size[0], origin[1] + (0.5 - y * 0.5) * size[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsules_follow_the_gltf_rule_and_contacts() {
        let sk = Skeleton::jasper();
        let radii = bone_radii(&sk);
        assert_eq!(radii[0], None);
        // Spine: |(0.0051, 8.712, -0.691)| cm = 8.7394 cm -> 12 % = 1.0487 cm -> clamped to 1.5 cm.
        assert!((radii[1].unwrap() - 0.015).abs() < 1e-7);
        // LeftLeg: |(-0.36759, -34.731552, -4.5724)| cm = 35.0331 cm -> 4.204 cm.
        assert!((radii[15].unwrap() - 0.12 * 0.350331).abs() < 1e-5);
        let pose = sk.rest_positions();
        let caps = character(&sk, &pose, &[true, false], &radii, &Style::default());
        assert_eq!(caps.len(), 19 + 2);
        let style = Style::default();
        // bone into LeftFoot (16) is in contact colour, RightFoot's (19) is not
        let left_foot_bone = caps.iter().find(|c| c.b == pose[16].to_array() && c.a != c.b).unwrap();
        assert_eq!(left_foot_bone.colour, style.contact);
        let right_foot_bone = caps.iter().find(|c| c.b == pose[19].to_array() && c.a != c.b).unwrap();
        assert_eq!(right_foot_bone.colour, style.foot);
    }

    #[test]
    fn pose_interpolates_and_ground_is_lowest_foot() {
        let sk = Skeleton::jasper();
        let n = sk.len();
        let rest = sk.rest_positions();
        let mut pos = rest.clone();
        pos.extend(rest.iter().map(|p| *p + Vec3::new(1.0, 0.0, 0.0)));
        let mid = pose_at(&pos, n, 0.5);
        assert!((mid[3].x - (rest[3].x + 0.5)).abs() < 1e-6);
        let g = ground_height(&sk, &pos);
        assert!((g - rest[16].y.min(rest[19].y)).abs() < 1e-6);
        assert_eq!(contacts_at(&[0.9, 0.1, 0.2, 0.7], 2, 1), vec![false, true]);
        assert_eq!(roots(&pos, n), vec![rest[0], rest[0] + Vec3::X]);
        // 2 segments + a cross of 2 segments = 8 vertices for 3 roots
        assert_eq!(trajectory(&[Vec3::ZERO, Vec3::X, Vec3::Z], 0.0, 1, &Style::default()).len(), 8);
        assert_eq!(ground_grid(Vec3::ZERO, 0.0, 2, &Style::default()).len(), 5 * 4);
    }
}
