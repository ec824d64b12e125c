//! glTF 2.0 export (`.glb` and `.gltf` with an embedded buffer).
//!
//! World frame (see [`crate::pose`]): by default the skeleton is written in its standing rest pose (T-pose facing
//! +Z) with the animation expressed relative to it, and every clip is lifted so that its lowest foot joint touches
//! `y = 0`; [`GltfOptions::rest`] and [`GltfOptions::ground`] turn either off.
//!
//! Layout: one node per joint (TRS only, +Y up, metres, rest TRS = translation `offset`, identity rotation), dummy
//! nodes where needed (see [`BranchMode`]), all under one `Character` node per character (its translation places the
//! character on the crowd grid; identity for a single character). One animation per clip: a LINEAR rotation channel
//! for every joint / dummy node (unit quaternions, sign-continuous over time) and a translation channel for the root
//! node (metres); key times `k / fps`, `k = 0..T-1`.
//!
//! Unless `anim_only`, each character also gets a skinned preview mesh (one capsule per bone of length > 1 mm,
//! rigidly weighted to the node that carries the bone, weights `(1, 0, 0, 0)`), inverse bind matrices from the rest
//! pose, and a root-level mesh node (glTF requires skinned mesh nodes without transform).

use crate::error::{MotionError, Result};
use crate::io::write_atomic;
use crate::motion::Motion;
use crate::pose::{Ground, RestPose};
use crate::rig::{BranchMode, Rig};
use crate::skeleton::Skeleton;
use base64::Engine as _;
use glam::{Quat, Vec3};
use serde_json::{Value, json};
use std::path::Path;

/// Options of the glTF writers.
#[derive(Clone, Debug)]
pub struct GltfOptions {
    /// Prefix put before every node name, e.g. `"mixamorig:"` (default empty).
    pub name_prefix: String,
    /// Write only nodes and animations (no mesh, no skin), for retargeting onto a user rig.
    pub anim_only: bool,
    /// Dummy-node policy at branching joints (default [`BranchMode::Auto`], exact). For retargeting onto a user rig
    /// that cannot hold the extra `Parent_Child` nodes, [`BranchMode::FirstChild`] keeps one node per joint (lossy
    /// where the children of a branching joint rotate differently).
    pub branch_mode: BranchMode,
    /// Distance between neighbouring characters of a crowd grid, metres.
    pub crowd_spacing_m: f32,
    /// Capsule radius in metres; `None` = 12 % of each bone's length clamped to 1.5..5 cm.
    pub capsule_radius_m: Option<f32>,
    /// Rest (bind) pose of the written skeleton (default: standing T-pose, see [`crate::pose`]).
    pub rest: RestPose,
    /// Floor placement of each clip (default: lowest foot joint at y = 0, see [`crate::pose`]).
    pub ground: Ground,
}

impl Default for GltfOptions {
    fn default() -> Self {
        GltfOptions {
            name_prefix: String::new(),
            anim_only: false,
            branch_mode: BranchMode::Auto,
            crowd_spacing_m: 2.0,
            capsule_radius_m: None,
            rest: RestPose::default(),
            ground: Ground::default(),
        }
    }
}

/// Container format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GltfFormat {
    /// Binary `.glb`.
    Glb,
    /// JSON `.gltf` with the buffer embedded as a base64 data URI (one self-contained file).
    Gltf,
}

impl GltfFormat {
    /// `.glb` -> Glb, `.gltf` -> Gltf (case-insensitive); anything else is an error.
    pub fn from_path(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("glb") => Ok(GltfFormat::Glb),
            Some("gltf") => Ok(GltfFormat::Gltf),
            _ => Err(MotionError::Invalid(format!("{}: expected a .glb or .gltf file name", path.display()))),
        }
    }
}

/// A named clip to export.
#[derive(Clone, Copy, Debug)]
pub struct Clip<'a> {
    /// Animation name.
    pub name: &'a str,
    /// The motion, on the exported skeleton.
    pub motion: &'a Motion,
}

/// Encode `clips` (one animation each) on one character into glTF bytes.
pub fn gltf_bytes(skeleton: &Skeleton, clips: &[Clip], opts: &GltfOptions, format: GltfFormat) -> Result<Vec<u8>> {
    if clips.is_empty() {
        return Err(MotionError::Invalid("glTF export needs at least one clip".into()));
    }
    let anims: Vec<(String, Vec<&Motion>)> = clips.iter().map(|c| (c.name.to_string(), vec![c.motion])).collect();
    build(skeleton, 1, &anims, opts, format)
}

/// Write `clips` on one character to `path` (`.glb` or `.gltf`), atomically.
pub fn write_gltf(path: &Path, skeleton: &Skeleton, clips: &[Clip], opts: &GltfOptions) -> Result<()> {
    let bytes = gltf_bytes(skeleton, clips, opts, GltfFormat::from_path(path)?)?;
    write_atomic(path, &bytes)
}

/// Encode a crowd: `motions.len()` characters on a square grid (`crowd_spacing_m` apart, centred on the origin),
/// character `k` playing `motions[k]`, all in one animation called `name`.
pub fn crowd_gltf_bytes(skeleton: &Skeleton, motions: &[Motion], name: &str, opts: &GltfOptions, format: GltfFormat) -> Result<Vec<u8>> {
    if motions.is_empty() {
        return Err(MotionError::Invalid("crowd export needs at least one motion".into()));
    }
    let anims = vec![(name.to_string(), motions.iter().collect::<Vec<_>>())];
    build(skeleton, motions.len(), &anims, opts, format)
}

/// Write a crowd (see [`crowd_gltf_bytes`]) to `path` (`.glb` or `.gltf`), atomically.
pub fn write_crowd_gltf(path: &Path, skeleton: &Skeleton, motions: &[Motion], name: &str, opts: &GltfOptions) -> Result<()> {
    let bytes = crowd_gltf_bytes(skeleton, motions, name, opts, GltfFormat::from_path(path)?)?;
    write_atomic(path, &bytes)
}

/// Grid position of character `k` of `n`, metres (x right, z forward, y = 0).
pub fn crowd_position(k: usize, n: usize, spacing_m: f32) -> Vec3 {
    let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
    let rows = n.div_ceil(cols);
    let (r, c) = (k / cols, k % cols);
    Vec3::new((c as f32 - (cols as f32 - 1.0) * 0.5) * spacing_m, 0.0, (r as f32 - (rows as f32 - 1.0) * 0.5) * spacing_m)
}

/// Binary buffer + bufferView/accessor tables.
pub(crate) struct Buf {
    pub data: Vec<u8>,
    pub views: Vec<Value>,
    pub accessors: Vec<Value>,
}

const FLOAT: u32 = 5126;
const USHORT: u32 = 5123;
const UINT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

impl Buf {
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.data.len().is_multiple_of(4) {
            self.data.push(0);
        }
        let mut v = json!({"buffer": 0, "byteOffset": self.data.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.data.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// Float accessor of `count` elements of `comps` components (`ty` = "SCALAR", "VEC3", ...).
    pub(crate) fn floats(&mut self, vals: &[f32], comps: usize, ty: &str, target: Option<u32>, minmax: bool) -> usize {
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let count = vals.len() / comps;
        let mut a = json!({"bufferView": view, "componentType": FLOAT, "count": count, "type": ty});
        if minmax {
            let mut mn = vec![f32::INFINITY; comps];
            let mut mx = vec![f32::NEG_INFINITY; comps];
            for (i, v) in vals.iter().enumerate() {
                mn[i % comps] = mn[i % comps].min(*v);
                mx[i % comps] = mx[i % comps].max(*v);
            }
            a["min"] = json!(mn);
            a["max"] = json!(mx);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn u16s(&mut self, vals: &[u16], comps: usize, ty: &str, target: Option<u32>) -> usize {
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        self.accessors.push(json!({"bufferView": view, "componentType": USHORT, "count": vals.len() / comps, "type": ty}));
        self.accessors.len() - 1
    }

    fn u32s(&mut self, vals: &[u32]) -> usize {
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
        self.accessors.push(json!({"bufferView": view, "componentType": UINT, "count": vals.len(), "type": "SCALAR"}));
        self.accessors.len() - 1
    }
}

const TINTS: [[f32; 3]; 8] = [
    [0.80, 0.45, 0.20],
    [0.25, 0.55, 0.85],
    [0.35, 0.75, 0.35],
    [0.85, 0.30, 0.45],
    [0.70, 0.60, 0.20],
    [0.55, 0.40, 0.80],
    [0.25, 0.70, 0.70],
    [0.60, 0.60, 0.60],
];

fn build(skeleton: &Skeleton, characters: usize, anims: &[(String, Vec<&Motion>)], opts: &GltfOptions, format: GltfFormat) -> Result<Vec<u8>> {
    skeleton.validate()?;
    for (name, ms) in anims {
        if ms.len() != characters {
            return Err(MotionError::Invalid(format!("animation {name:?}: {} motions for {characters} characters", ms.len())));
        }
        for (k, m) in ms.iter().enumerate() {
            m.validate(skeleton).map_err(|e| MotionError::Invalid(format!("animation {name:?} motion {k}: {e}")))?;
        }
    }
    if !(opts.crowd_spacing_m.is_finite()) {
        return Err(MotionError::Invalid("crowd_spacing_m must be finite".into()));
    }
    // the world frame: standing rest pose, each clip on the floor
    let mut world = Vec::with_capacity(anims.len());
    let mut world_skeleton = skeleton.clone();
    for (name, ms) in anims {
        let (sk, w) = crate::pose::to_world(skeleton, ms, opts.rest, opts.ground)?;
        world_skeleton = sk;
        world.push((name.clone(), w));
    }
    let skeleton = &world_skeleton;
    let anims: Vec<(String, Vec<&Motion>)> = world.iter().map(|(n, ms)| (n.clone(), ms.iter().collect())).collect();
    let anims = anims.as_slice();
    let mut buf = Buf { data: Vec::new(), views: Vec::new(), accessors: Vec::new() };
    let mut nodes: Vec<Value> = Vec::new();
    let mut scene_roots: Vec<usize> = Vec::new();
    let mut meshes: Vec<Value> = Vec::new();
    let mut skins: Vec<Value> = Vec::new();
    let mut materials: Vec<Value> = Vec::new();
    // per character: rig and the glTF index of its first rig node
    let mut rigs: Vec<(Rig, usize)> = Vec::new();
    let mut used_names = std::collections::HashSet::new();
    for k in 0..characters {
        let motions: Vec<&Motion> = anims.iter().map(|(_, ms)| ms[k]).collect();
        let suffix = if k == 0 { String::new() } else { format!(".{k:03}") };
        let prefix = opts.name_prefix.clone();
        let rig = Rig::build(skeleton, &motions, opts.branch_mode, &|j| format!("{prefix}{j}{suffix}"));
        let char_pos = crowd_position(k, characters, opts.crowd_spacing_m);
        let char_name = if characters == 1 { "Character".to_string() } else { format!("Character.{k:03}") };
        let char_node = nodes.len();
        let base = char_node + 1;
        let mut cn = json!({"name": char_name, "children": [base]});
        if char_pos != Vec3::ZERO {
            cn["translation"] = json!([char_pos.x, char_pos.y, char_pos.z]);
        }
        nodes.push(cn);
        scene_roots.push(char_node);
        for n in &rig.nodes {
            if !used_names.insert(n.name.clone()) {
                return Err(MotionError::Invalid(format!("node name {:?} would not be unique", n.name)));
            }
            let mut v = json!({"name": n.name});
            if n.translation != Vec3::ZERO {
                v["translation"] = json!([n.translation.x, n.translation.y, n.translation.z]);
            }
            if !n.children.is_empty() {
                v["children"] = json!(n.children.iter().map(|c| c + base).collect::<Vec<_>>());
            }
            nodes.push(v);
        }
        if !opts.anim_only {
            let rest: Vec<Vec3> = rig.rest_world().into_iter().map(|p| p + char_pos).collect();
            // skin joints: every rig node, in rig order
            let ibm: Vec<f32> =
                rest.iter().flat_map(|p| [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -p.x, -p.y, -p.z, 1.0]).collect();
            let (pos, nrm, joints, idx) = capsules(skeleton, &rig, &rest, opts.capsule_radius_m);
            if idx.is_empty() {
                return Err(MotionError::Invalid("skinned export: the skeleton has no bone longer than 1 mm (use anim_only)".into()));
            }
            let ibm_acc = buf.floats(&ibm, 16, "MAT4", None, false);
            let weights: Vec<f32> = (0..joints.len()).flat_map(|_| [1.0, 0.0, 0.0, 0.0]).collect();
            let joints4: Vec<u16> = joints.iter().flat_map(|&j| [j, 0, 0, 0]).collect();
            let pa = buf.floats(&pos, 3, "VEC3", Some(ARRAY_BUFFER), true);
            let na = buf.floats(&nrm, 3, "VEC3", Some(ARRAY_BUFFER), false);
            let ja = buf.u16s(&joints4, 4, "VEC4", Some(ARRAY_BUFFER));
            let wa = buf.floats(&weights, 4, "VEC4", Some(ARRAY_BUFFER), false);
            let ia = buf.u32s(&idx);
            let tint = TINTS[k % TINTS.len()];
            materials.push(json!({
                "name": format!("{char_name}_material"),
                "pbrMetallicRoughness": {"baseColorFactor": [tint[0], tint[1], tint[2], 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}
            }));
            meshes.push(json!({
                "name": format!("{char_name}_capsules"),
                "primitives": [{
                    "attributes": {"POSITION": pa, "NORMAL": na, "JOINTS_0": ja, "WEIGHTS_0": wa},
                    "indices": ia, "material": materials.len() - 1
                }]
            }));
            skins.push(json!({
                "name": format!("{char_name}_skin"),
                "inverseBindMatrices": ibm_acc,
                "skeleton": char_node,
                "joints": (0..rig.nodes.len()).map(|i| i + base).collect::<Vec<_>>()
            }));
            let mesh_node = nodes.len();
            nodes.push(json!({"name": format!("{char_name}_mesh"), "mesh": meshes.len() - 1, "skin": skins.len() - 1}));
            scene_roots.push(mesh_node);
        }
        rigs.push((rig, base));
    }
    // animations
    let mut animations = Vec::new();
    for (name, ms) in anims {
        let mut samplers = Vec::new();
        let mut channels = Vec::new();
        let mut time_acc: std::collections::HashMap<usize, usize> = Default::default();
        for (k, m) in ms.iter().enumerate() {
            let fps = skeleton.fps;
            let input = *time_acc.entry(m.frames).or_insert_with(|| {
                let times: Vec<f32> = (0..m.frames).map(|t| t as f32 / fps).collect();
                buf.floats(&times, 1, "SCALAR", None, true)
            });
            let (rig, base) = &rigs[k];
            for n in 0..rig.nodes.len() {
                let mut vals = Vec::with_capacity(m.frames * 4);
                let mut prev = Quat::IDENTITY;
                for t in 0..m.frames {
                    let mut q = rig.local_rotation(n, m, t).normalize();
                    if t > 0 && q.dot(prev) < 0.0 {
                        q = -q;
                    }
                    prev = q;
                    vals.extend_from_slice(&[q.x, q.y, q.z, q.w]);
                }
                let out = buf.floats(&vals, 4, "VEC4", None, false);
                samplers.push(json!({"input": input, "output": out, "interpolation": "LINEAR"}));
                channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": n + base, "path": "rotation"}}));
            }
            let tr: Vec<f32> = m.root_positions.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
            let out = buf.floats(&tr, 3, "VEC3", None, false);
            samplers.push(json!({"input": input, "output": out, "interpolation": "LINEAR"}));
            channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": rig.joint_node[0] + base, "path": "translation"}}));
        }
        animations.push(json!({"name": name, "samplers": samplers, "channels": channels}));
    }
    while !buf.data.len().is_multiple_of(4) {
        buf.data.push(0);
    }
    let mut root = json!({
        "asset": {"version": "2.0", "generator": concat!("modi-motion ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"name": "Scene", "nodes": scene_roots}],
        "nodes": nodes,
        "animations": animations,
        "accessors": buf.accessors,
        "bufferViews": buf.views,
    });
    if !meshes.is_empty() {
        root["meshes"] = json!(meshes);
        root["skins"] = json!(skins);
        root["materials"] = json!(materials);
    }
    match format {
        GltfFormat::Glb => {
            root["buffers"] = json!([{"byteLength": buf.data.len()}]);
            let mut js = serde_json::to_vec(&root).map_err(|e| MotionError::Invalid(format!("JSON: {e}")))?;
            while js.len() % 4 != 0 {
                js.push(b' ');
            }
            let total = 12 + 8 + js.len() + 8 + buf.data.len();
            let mut out = Vec::with_capacity(total);
            out.extend_from_slice(&0x4654_6C67u32.to_le_bytes());
            out.extend_from_slice(&2u32.to_le_bytes());
            out.extend_from_slice(&(total as u32).to_le_bytes());
            out.extend_from_slice(&(js.len() as u32).to_le_bytes());
            out.extend_from_slice(&0x4E4F_534Au32.to_le_bytes());
            out.extend_from_slice(&js);
            out.extend_from_slice(&(buf.data.len() as u32).to_le_bytes());
            out.extend_from_slice(&0x004E_4942u32.to_le_bytes());
            out.extend_from_slice(&buf.data);
            Ok(out)
        }
        GltfFormat::Gltf => {
            root["buffers"] = json!([{
                "byteLength": buf.data.len(),
                "uri": format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(&buf.data))
            }]);
            serde_json::to_vec_pretty(&root).map_err(|e| MotionError::Invalid(format!("JSON: {e}")))
        }
    }
}

/// Capsule geometry for every bone: (positions, normals, skin joint per vertex, triangle indices); the
/// [`crate::capsule::unit_capsule`] template (10 segments, 4 rings per hemisphere) placed along each bone.
fn capsules(skeleton: &Skeleton, rig: &Rig, rest: &[Vec3], radius: Option<f32>) -> (Vec<f32>, Vec<f32>, Vec<u16>, Vec<u32>) {
    let (template, tris) = crate::capsule::unit_capsule(10, 4);
    let (mut pos, mut nrm, mut jnt, mut idx) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for c in 1..skeleton.len() {
        let p = skeleton.parents[c] as usize;
        let a = rest[rig.joint_node[p]];
        let b = rest[rig.joint_node[c]];
        let len = (b - a).length();
        if len < 1e-3 {
            continue;
        }
        let r = radius.unwrap_or((0.12 * len).clamp(0.015, 0.05));
        let d = (b - a) / len;
        let u = d.any_orthonormal_vector();
        let v = d.cross(u);
        let joint = rig.bone_node[c] as u16;
        let first = (pos.len() / 3) as u32;
        for &[x, y, z, side] in &template {
            let n = (u * x + v * y + d * z).normalize();
            let q = if side == 0.0 { a } else { b } + n * r;
            pos.extend_from_slice(&[q.x, q.y, q.z]);
            nrm.extend_from_slice(&[n.x, n.y, n.z]);
            jnt.push(joint);
        }
        idx.extend(tris.iter().map(|&i| first + i));
    }
    (pos, nrm, jnt, idx)
}
