//! Reading a motion out of a glTF animation (`.glb`), as a [`Bvh`] in the file's own joints, so that every importer
//! of BVH motion (the edge-representation conversion, the mapping onto a model's skeleton of `invert`) takes glTF
//! clips too.
//!
//! What is read ([`read_glb_animation`]):
//! - **Joints**: the nodes of the file's skins (every skin), parents before children; a file without a skin uses the
//!   animated nodes, the nodes between them and the mesh-less nodes below them. The joint with the most joints below
//!   it is the root; joints outside its subtree (a second skeleton, a prop) are dropped and reported.
//! - **One animation** (by name or index; the first by default), sampled at a given frame rate from time 0 (where
//!   players start a clip) to its last key, `round(last · fps) + 1` frames: `LINEAR` (slerp for rotations, lerp
//!   otherwise), `STEP` and `CUBICSPLINE` (Hermite, rotations re-normalised) samplers of translation / rotation /
//!   scale channels; float and normalised-integer rotation outputs (glTF 2.0 §3.11). Morph-target weights and channels without a node are ignored (counted in
//!   [`GlbAnimation::messages`]).
//! - **The result** is exact in world space: with `W_j(t)` / `p_j(t)` the world rotation / position of joint `j` in
//!   scene space (every node above it included, metres, +Y up as glTF defines), and `W_j⁰`, `p_j⁰` the same at rest
//!   (the nodes' own TRS), the BVH has OFFSET `p_j⁰ − p_parent⁰` (rest pose = the file's rest pose with identity
//!   rotations, as BVH expects), world rotation `W_j(t) · (W_j⁰)⁻¹` and, for the root, position channels that put
//!   `p_j(t)` where it is. Rotations are written as ZYX Euler angles in degrees (the BVH channel order
//!   `Zrotation Yrotation Xrotation`), positions in metres. Joints that move away from their parent by more than
//!   [`POSITION_CHANNEL_TOL_M`] (IK targets parented to the root, stretching bones) cannot be expressed by
//!   rotations: they are dropped together with the joints below them, and named in the messages.
//!
//! Bounds: at most [`MAX_GLB_FRAMES`] sampled frames and [`crate::bvh::MAX_BVH_JOINTS`] joints, checked before
//! allocating; every accessor is checked against its buffer view and the BIN chunk before it is read.

use crate::bvh::{Bvh, BvhJoint, Channel, MAX_BVH_JOINTS, POSITION_CHANNEL_TOL_M};
use crate::error::Result;
use crate::retarget::{Glb, RigNodes, bad, parse_glb, read_nodes};
use glam::{DMat4, DQuat, DVec3, EulerRot};
use serde_json::Value;
use std::collections::HashMap;

/// Most frames a glTF animation is sampled to (10 hours at 30 fps).
pub const MAX_GLB_FRAMES: usize = 1_080_000;

/// A glTF animation read as a BVH.
#[derive(Clone, Debug)]
pub struct GlbAnimation {
    /// The motion on the file's joints, sampled at the requested fps (positions in metres, +Y up).
    pub bvh: Bvh,
    /// The glTF node index of each BVH joint (same order).
    pub nodes: Vec<usize>,
    /// Name of the animation read (`animation N` when it has none).
    pub name: String,
    /// Names of every animation of the file, in file order.
    pub animations: Vec<String>,
    /// Time of the first key, seconds (frame 0 is at time 0; the first key's pose is held before it).
    pub first_key_s: f64,
    /// Time of the last key, seconds.
    pub duration_s: f64,
    /// What was read, chosen, dropped or approximated, one line each, naming the file.
    pub messages: Vec<String>,
}

#[derive(Clone, Copy, PartialEq)]
enum Interp {
    Step,
    Linear,
    Cubic,
}

#[derive(Clone, Copy, PartialEq)]
enum Path3 {
    Translation,
    Rotation,
    Scale,
}

/// One channel: key times and values (`width` floats per key; cubic splines hold in-tangent, value, out-tangent).
struct Track {
    node: usize,
    path: Path3,
    interp: Interp,
    times: Vec<f64>,
    values: Vec<f64>,
    width: usize,
}

impl Track {
    /// The value at time `t` (held before the first and after the last key).
    fn sample(&self, t: f64) -> [f64; 4] {
        let w = self.width;
        let n = self.times.len();
        let stride = if self.interp == Interp::Cubic { 3 * w } else { w };
        let value = |k: usize, part: usize| -> &[f64] {
            let o = k * stride + if self.interp == Interp::Cubic { part * w } else { 0 };
            &self.values[o..o + w]
        };
        let mut out = [0.0f64; 4];
        let k1 = self.times.partition_point(|&x| x <= t);
        if k1 == 0 || k1 == n {
            let k = if k1 == 0 { 0 } else { n - 1 };
            out[..w].copy_from_slice(value(k, 1));
            return out;
        }
        let k0 = k1 - 1;
        let (t0, t1) = (self.times[k0], self.times[k1]);
        let td = t1 - t0;
        let s = if td > 0.0 { (t - t0) / td } else { 0.0 };
        match self.interp {
            Interp::Step => out[..w].copy_from_slice(value(k0, 1)),
            Interp::Linear if self.path == Path3::Rotation => {
                let (a, b) = (quat(value(k0, 1)), quat(value(k1, 1)));
                let q = a.slerp(b, s);
                out = [q.x, q.y, q.z, q.w];
            }
            Interp::Linear => {
                let (a, b) = (value(k0, 1), value(k1, 1));
                for i in 0..w {
                    out[i] = a[i] + (b[i] - a[i]) * s;
                }
            }
            Interp::Cubic => {
                let (s2, s3) = (s * s, s * s * s);
                let (h00, h10, h01, h11) = (2.0 * s3 - 3.0 * s2 + 1.0, s3 - 2.0 * s2 + s, -2.0 * s3 + 3.0 * s2, s3 - s2);
                let (v0, b0, a1, v1) = (value(k0, 1), value(k0, 2), value(k1, 0), value(k1, 1));
                for i in 0..w {
                    out[i] = h00 * v0[i] + h10 * td * b0[i] + h01 * v1[i] + h11 * td * a1[i];
                }
                if self.path == Path3::Rotation {
                    let q = quat(&out).normalize();
                    out = [q.x, q.y, q.z, q.w];
                }
            }
        }
        out
    }
}

fn quat(v: &[f64]) -> DQuat {
    DQuat::from_xyzw(v[0], v[1], v[2], v[3])
}

fn index(v: &Value) -> Option<usize> {
    v.as_u64().and_then(|x| usize::try_from(x).ok())
}

/// Reads accessor `idx` as f64s: `(values, components per element)`. Float accessors, and normalised integer
/// ones (the rotation outputs glTF allows); sparse accessors and external buffers are refused.
fn read_accessor(glb: &Glb, idx: usize, file: &str, what: &str) -> Result<(Vec<f64>, usize)> {
    let acc = &glb.json["accessors"][idx];
    if acc.is_null() {
        return Err(bad(file, format!("{what}: accessor {idx} does not exist")));
    }
    let comps = match acc["type"].as_str() {
        Some("SCALAR") => 1,
        Some("VEC3") => 3,
        Some("VEC4") => 4,
        other => return Err(bad(file, format!("{what}: accessor {idx} has type {other:?}, expected SCALAR, VEC3 or VEC4"))),
    };
    let normalized = acc["normalized"].as_bool().unwrap_or(false);
    let ct = acc["componentType"].as_u64().unwrap_or(0);
    let size = match (ct, normalized) {
        (5126, _) => 4,
        (5120 | 5121, true) => 1,
        (5122 | 5123, true) => 2,
        _ => {
            return Err(bad(
                file,
                format!("{what}: accessor {idx} has componentType {ct} (normalized: {normalized}); expected float (5126) or a normalised byte/short"),
            ));
        }
    };
    if !acc["sparse"].is_null() {
        return Err(bad(file, format!("{what}: accessor {idx} is sparse (not read)")));
    }
    let count = index(&acc["count"]).ok_or_else(|| bad(file, format!("{what}: accessor {idx} has no count")))?;
    let view_idx = index(&acc["bufferView"]).ok_or_else(|| bad(file, format!("{what}: accessor {idx} has no bufferView")))?;
    let view = &glb.json["bufferViews"][view_idx];
    if view.is_null() {
        return Err(bad(file, format!("{what}: accessor {idx} refers to bufferView {view_idx}, which does not exist")));
    }
    if index(&view["buffer"]) != Some(0) || !glb.json["buffers"][0]["uri"].is_null() {
        return Err(bad(file, format!("{what}: bufferView {view_idx} is not in the file's BIN chunk (external buffers are not read)")));
    }
    let elem = comps * size;
    let stride = index(&view["byteStride"]).unwrap_or(elem).max(elem);
    let start = index(&view["byteOffset"]).unwrap_or(0).saturating_add(index(&acc["byteOffset"]).unwrap_or(0));
    let view_end = index(&view["byteOffset"]).unwrap_or(0).saturating_add(index(&view["byteLength"]).unwrap_or(0));
    let need = if count == 0 { start } else { start.saturating_add(stride.saturating_mul(count - 1)).saturating_add(elem) };
    if need > view_end || need > glb.bin.len() {
        return Err(bad(
            file,
            format!("{what}: accessor {idx} needs bytes up to {need}, its bufferView ends at {view_end} and the BIN chunk has {}", glb.bin.len()),
        ));
    }
    let mut out = Vec::with_capacity(count * comps);
    for e in 0..count {
        let base = start + e * stride;
        for c in 0..comps {
            let b = &glb.bin[base + c * size..base + (c + 1) * size];
            out.push(match ct {
                5126 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                5120 => (b[0] as i8 as f64 / 127.0).max(-1.0),
                5121 => b[0] as f64 / 255.0,
                5122 => (i16::from_le_bytes([b[0], b[1]]) as f64 / 32767.0).max(-1.0),
                _ => u16::from_le_bytes([b[0], b[1]]) as f64 / 65535.0,
            });
        }
    }
    if let Some(bad_at) = out.iter().position(|v| !v.is_finite()) {
        return Err(bad(file, format!("{what}: accessor {idx} holds a non-finite number at element {}", bad_at / comps)));
    }
    Ok((out, comps))
}

/// Picks the animation `pick` (a name, or an index when no animation has that name; `None` = the first).
fn choose_animation(json: &Value, file: &str, pick: Option<&str>) -> Result<(usize, Vec<String>)> {
    let anims = json["animations"].as_array().map(|a| a.as_slice()).unwrap_or(&[]);
    let names: Vec<String> =
        anims.iter().enumerate().map(|(i, a)| a["name"].as_str().map(str::to_string).unwrap_or_else(|| format!("animation {i}"))).collect();
    if names.is_empty() {
        return Err(bad(file, "the file has no animations: nothing to read as a motion"));
    }
    let listed = || names.iter().enumerate().map(|(i, n)| format!("{i}: {n:?}")).collect::<Vec<_>>().join(", ");
    let i = match pick {
        None => 0,
        Some(p) => match names.iter().position(|n| n == p) {
            Some(i) => i,
            None => match p.parse::<usize>() {
                Ok(i) if i < names.len() => i,
                _ => return Err(bad(file, format!("no animation {p:?} (the file has {}: {})", names.len(), listed()))),
            },
        },
    };
    Ok((i, names))
}

fn read_tracks(glb: &Glb, anim_idx: usize, n_nodes: usize, file: &str, messages: &mut Vec<String>) -> Result<Vec<Track>> {
    let anim = &glb.json["animations"][anim_idx];
    let samplers = anim["samplers"].as_array().map(|a| a.as_slice()).unwrap_or(&[]);
    let mut tracks = Vec::new();
    let (mut weights, mut unbound) = (0usize, 0usize);
    for (ci, ch) in anim["channels"].as_array().into_iter().flatten().enumerate() {
        let what = format!("animation {anim_idx} channel {ci}");
        let Some(node) = index(&ch["target"]["node"]) else {
            unbound += 1;
            continue;
        };
        if node >= n_nodes {
            return Err(bad(file, format!("{what}: target node {node} does not exist (the file has {n_nodes} nodes)")));
        }
        let path = match ch["target"]["path"].as_str() {
            Some("translation") => Path3::Translation,
            Some("rotation") => Path3::Rotation,
            Some("scale") => Path3::Scale,
            Some("weights") => {
                weights += 1;
                continue;
            }
            other => return Err(bad(file, format!("{what}: target path {other:?}, expected translation, rotation, scale or weights"))),
        };
        let si = index(&ch["sampler"]).ok_or_else(|| bad(file, format!("{what}: no sampler")))?;
        let sampler = samplers.get(si).ok_or_else(|| bad(file, format!("{what}: sampler {si} does not exist")))?;
        let interp = match sampler["interpolation"].as_str().unwrap_or("LINEAR") {
            "LINEAR" => Interp::Linear,
            "STEP" => Interp::Step,
            "CUBICSPLINE" => Interp::Cubic,
            other => return Err(bad(file, format!("{what}: interpolation {other:?}, expected LINEAR, STEP or CUBICSPLINE"))),
        };
        let input = index(&sampler["input"]).ok_or_else(|| bad(file, format!("{what}: sampler {si} has no input")))?;
        let output = index(&sampler["output"]).ok_or_else(|| bad(file, format!("{what}: sampler {si} has no output")))?;
        let (times, tc) = read_accessor(glb, input, file, &format!("{what} key times"))?;
        if tc != 1 || times.is_empty() {
            return Err(bad(file, format!("{what}: key times must be a non-empty SCALAR accessor")));
        }
        if times.windows(2).any(|w| w[1] < w[0]) {
            return Err(bad(file, format!("{what}: key times are not increasing")));
        }
        let (values, width) = read_accessor(glb, output, file, &format!("{what} values"))?;
        let expect_width = if path == Path3::Rotation { 4 } else { 3 };
        let per_key = if interp == Interp::Cubic { 3 } else { 1 };
        if width != expect_width || values.len() != times.len() * per_key * width {
            return Err(bad(
                file,
                format!(
                    "{what}: {} values of {width} components for {} keys, expected {} of {expect_width}",
                    values.len() / width.max(1),
                    times.len(),
                    times.len() * per_key
                ),
            ));
        }
        tracks.push(Track { node, path, interp, times, values, width });
    }
    if tracks.is_empty() {
        return Err(bad(file, format!("animation {anim_idx} moves no node (no translation, rotation or scale channels)")));
    }
    if weights > 0 {
        messages.push(format!("{file}: {weights} morph-target weight channel(s) ignored"));
    }
    if unbound > 0 {
        messages.push(format!("{file}: {unbound} channel(s) without a target node ignored"));
    }
    Ok(tracks)
}

/// The joints (node indices, parents before children) and each one's parent joint (index into the list).
fn choose_joints(
    json: &Value,
    nodes: &RigNodes,
    tracks: &[Track],
    file: &str,
    messages: &mut Vec<String>,
) -> Result<(Vec<usize>, Vec<Option<usize>>)> {
    let n = nodes.names.len();
    let mut is_joint = vec![false; n];
    for skin in json["skins"].as_array().into_iter().flatten() {
        for j in skin["joints"].as_array().into_iter().flatten() {
            if let Some(j) = index(j).filter(|&j| j < n) {
                is_joint[j] = true;
            }
        }
    }
    if !is_joint.iter().any(|&x| x) {
        // no skin: the animated nodes, the nodes between them, and the mesh-less nodes below them
        let mut animated = vec![false; n];
        for t in tracks {
            animated[t.node] = true;
        }
        let mut below_animated = vec![false; n];
        for &i in &nodes.order {
            below_animated[i] = animated[i] || nodes.parent[i].is_some_and(|p| below_animated[p]);
        }
        let mut has_animated_below = animated.clone();
        for &i in nodes.order.iter().rev() {
            if has_animated_below[i]
                && let Some(p) = nodes.parent[i]
            {
                has_animated_below[p] = true;
            }
        }
        for i in 0..n {
            let meshless = json["nodes"][i]["mesh"].is_null();
            is_joint[i] = below_animated[i] && (has_animated_below[i] || meshless);
        }
        messages.push(format!("{file}: no skin: the animated nodes and the nodes below them are the joints"));
    }
    let joints: Vec<usize> = nodes.order.iter().copied().filter(|&i| is_joint[i]).collect();
    let slot: HashMap<usize, usize> = joints.iter().enumerate().map(|(k, &i)| (i, k)).collect();
    let parent: Vec<Option<usize>> = joints
        .iter()
        .map(|&i| {
            let mut p = nodes.parent[i];
            while let Some(q) = p {
                if let Some(&k) = slot.get(&q) {
                    return Some(k);
                }
                p = nodes.parent[q];
            }
            None
        })
        .collect();
    // the root: the top joint with the most joints below it
    let mut size = vec![1usize; joints.len()];
    for k in (0..joints.len()).rev() {
        if let Some(p) = parent[k] {
            size[p] += size[k];
        }
    }
    let root = (0..joints.len()).filter(|&k| parent[k].is_none()).max_by_key(|&k| (size[k], std::cmp::Reverse(k)));
    let Some(root) = root else { return Err(bad(file, "the file has no joints")) };
    let mut keep = vec![false; joints.len()];
    for k in 0..joints.len() {
        keep[k] = k == root || parent[k].is_some_and(|p| keep[p]);
    }
    let dropped: Vec<&str> = (0..joints.len()).filter(|&k| !keep[k]).map(|k| nodes.names[joints[k]].as_str()).collect();
    if !dropped.is_empty() {
        messages.push(format!(
            "{file}: {} joint(s) outside the skeleton of {:?} dropped: {}",
            dropped.len(),
            nodes.names[joints[root]],
            dropped.join(", ")
        ));
    }
    let kept: Vec<usize> = (0..joints.len()).filter(|&k| keep[k]).collect();
    let mut new_index: Vec<Option<usize>> = vec![None; joints.len()];
    for (new, &old) in kept.iter().enumerate() {
        new_index[old] = Some(new);
    }
    if kept.len() > MAX_BVH_JOINTS {
        return Err(bad(file, format!("{} joints, at most {MAX_BVH_JOINTS} are read", kept.len())));
    }
    Ok((kept.iter().map(|&k| joints[k]).collect(), kept.iter().map(|&k| parent[k].and_then(|p| new_index[p])).collect()))
}

/// Reads animation `pick` (a name or an index; `None` = the first) of the `.glb` in `bytes` (`file` names it in
/// errors) sampled at `fps` frames per second, as a [`Bvh`] in metres (see the module doc).
pub fn read_glb_animation(bytes: &[u8], file: &str, fps: f64, pick: Option<&str>) -> Result<GlbAnimation> {
    if !(fps.is_finite() && fps > 0.0 && fps <= 10_000.0) {
        return Err(bad(file, format!("sampling rate {fps} fps: expected 0 < fps <= 10000")));
    }
    let glb = parse_glb(bytes, file)?;
    let nodes = read_nodes(&glb.json, file)?;
    let n = nodes.names.len();
    let (anim_idx, animations) = choose_animation(&glb.json, file, pick)?;
    let mut messages = Vec::new();
    if animations.len() > 1 {
        messages.push(format!("{file}: {} animations; read {:?} (choose another by name or index)", animations.len(), animations[anim_idx]));
    }
    let tracks = read_tracks(&glb, anim_idx, n, file, &mut messages)?;
    // players (three.js, Blender) start a clip at time 0, holding the first key before it (key times are >= 0)
    let first = tracks.iter().map(|t| t.times[0]).fold(f64::INFINITY, f64::min);
    if first < 0.0 {
        return Err(bad(file, format!("animation {anim_idx}: a key at {first} s (key times must be >= 0)")));
    }
    if first > 1.0 {
        messages.push(format!("{file}: the animation's first key is at {first:.3} s; the frames before it hold its first pose"));
    }
    let duration = tracks.iter().map(|t| *t.times.last().expect("non-empty")).fold(f64::NEG_INFINITY, f64::max);
    // rounded like three.js's AnimationMixer frame count: key times are f32 (1.3 s is 1.2999999)
    let frames_f = (duration * fps).round() + 1.0;
    if !(frames_f >= 1.0 && frames_f <= MAX_GLB_FRAMES as f64) {
        return Err(bad(file, format!("{duration:.3} s at {fps} fps is {frames_f} frames; at most {MAX_GLB_FRAMES} are read")));
    }
    let frames = frames_f as usize;
    let (joints, parent) = choose_joints(&glb.json, &nodes, &tracks, file, &mut messages)?;
    let nj = joints.len();

    // world transforms (f64) of every node for local TRS
    let world = |t: &[DVec3], r: &[DQuat], s: &[DVec3]| -> Vec<DMat4> {
        let mut w = vec![DMat4::IDENTITY; n];
        for &i in &nodes.order {
            let local = DMat4::from_scale_rotation_translation(s[i], r[i], t[i]);
            w[i] = match nodes.parent[i] {
                Some(p) => w[p] * local,
                None => local,
            };
        }
        w
    };
    let rest_t: Vec<DVec3> = nodes.t.iter().map(|v| v.as_dvec3()).collect();
    let rest_r: Vec<DQuat> = nodes.r.iter().map(|q| q.as_dquat().normalize()).collect();
    let rest_s: Vec<DVec3> = nodes.s.iter().map(|v| v.as_dvec3()).collect();
    let decompose = |m: &DMat4| -> (DVec3, DQuat, DVec3) {
        let (s, r, t) = m.to_scale_rotation_translation();
        (t, r.normalize(), s)
    };
    let rest_w = world(&rest_t, &rest_r, &rest_s);
    let rest: Vec<(DVec3, DQuat)> = joints.iter().map(|&i| decompose(&rest_w[i])).map(|(t, r, _)| (t, r)).collect();
    let offsets: Vec<DVec3> = (0..nj).map(|k| rest[k].0 - parent[k].map_or(DVec3::ZERO, |p| rest[p].0)).collect();

    // per frame: each joint's world position and rotation relative to rest
    let mut pos = Vec::with_capacity(frames * nj);
    let mut rel = Vec::with_capacity(frames * nj);
    let mut worst_skew = 0.0f64;
    let (mut t, mut r, mut s) = (rest_t.clone(), rest_r.clone(), rest_s.clone());
    for f in 0..frames {
        let time = f as f64 / fps;
        for tr in &tracks {
            let v = tr.sample(time);
            match tr.path {
                Path3::Translation => t[tr.node] = DVec3::new(v[0], v[1], v[2]),
                Path3::Rotation => {
                    let q = quat(&v);
                    let len = q.length();
                    r[tr.node] = if len > 1e-12 { q / len } else { DQuat::IDENTITY };
                }
                Path3::Scale => s[tr.node] = DVec3::new(v[0], v[1], v[2]),
            }
        }
        let w = world(&t, &r, &s);
        for (k, &i) in joints.iter().enumerate() {
            let (p, q, sc) = decompose(&w[i]);
            let sc = sc.abs();
            let (lo, hi) = (sc.min_element(), sc.max_element());
            worst_skew = worst_skew.max(if hi > 0.0 { 1.0 - lo / hi } else { 1.0 });
            pos.push(p);
            rel.push((q * rest[k].1.inverse()).normalize());
        }
    }
    if worst_skew > 1e-3 {
        messages.push(format!(
            "{file}: non-uniform scale on the joints (up to {:.1} %): positions are exact, rotations are the nearest rigid ones",
            worst_skew * 100.0
        ));
    }
    // translation of joint k in its parent's (rest-relative) frame; position channels where it moves
    let local_t = |f: usize, k: usize| -> DVec3 {
        match parent[k] {
            None => pos[f * nj + k],
            Some(p) => rel[f * nj + p].inverse() * (pos[f * nj + k] - pos[f * nj + p]),
        }
    };
    // joints that move away from their parent (IK targets, stretchy bones) cannot be expressed with rotations
    // only: they are dropped with everything below them; smaller drifts are within the BVH importer's tolerance
    let drift: Vec<f64> = (0..nj)
        .map(|k| match parent[k] {
            None => 0.0,
            Some(_) => (0..frames).map(|f| (local_t(f, k) - offsets[k]).length()).fold(0.0, f64::max),
        })
        .collect();
    // the root: the skeleton's top joint, or, when that one never moves while a joint below it carries most of the
    // skeleton around (a still armature root bone above the animated hips), that joint
    let moving: Vec<usize> = (0..nj).filter(|&k| drift[k] > POSITION_CHANNEL_TOL_M).collect();
    let mut size = vec![1usize; nj];
    for k in (0..nj).rev() {
        if let Some(p) = parent[k] {
            size[p] += size[k];
        }
    }
    let inside = |k: usize, top: usize| -> bool {
        let mut j = Some(k);
        while let Some(x) = j {
            if x == top {
                return true;
            }
            j = parent[x];
        }
        false
    };
    let top = (0..nj).find(|&k| parent[k].is_none()).expect("one root");
    let static_part = (0..nj).filter(|&k| !moving.iter().any(|&m| inside(k, m))).count();
    let top_still = (0..frames)
        .all(|f| (pos[f * nj + top] - pos[top]).length() <= POSITION_CHANNEL_TOL_M && rel[f * nj + top].dot(rel[top]).abs() >= 1.0 - 1e-12);
    let root = match moving.iter().copied().max_by_key(|&m| (size[m], std::cmp::Reverse(m))) {
        Some(m) if top_still && size[m] > static_part => m,
        _ => top,
    };
    if root != top {
        let above: Vec<&str> = (0..nj).filter(|&k| !inside(k, root)).map(|k| nodes.names[joints[k]].as_str()).collect();
        messages.push(format!(
            "{file}: {:?} carries the skeleton (it moves, {:?} above it stays): it is the root; {} joint(s) outside it are dropped: {}",
            nodes.names[joints[root]],
            nodes.names[joints[top]],
            above.len(),
            above.join(", ")
        ));
    }
    let mut dropped = vec![false; nj];
    for k in 0..nj {
        dropped[k] = !inside(k, root) || (k != root && (drift[k] > POSITION_CHANNEL_TOL_M || parent[k].is_some_and(|p| dropped[p])));
    }
    let tops: Vec<String> = (0..nj)
        .filter(|&k| k != root && inside(k, root) && dropped[k] && !parent[k].is_some_and(|p| dropped[p]))
        .map(|k| format!("{} ({:.1} mm)", nodes.names[joints[k]], drift[k] * 1e3))
        .collect();
    if !tops.is_empty() {
        let below = (0..nj).filter(|&k| inside(k, root) && dropped[k]).count() - tops.len();
        messages.push(format!(
            "{file}: {} joint(s) move away from their parent (IK targets or stretching, not expressible as rotations) and are dropped with the {below} joint(s) below them: {}",
            tops.len(),
            tops.join(", ")
        ));
    }
    let kept: Vec<usize> = (0..nj).filter(|&k| !dropped[k]).collect();
    let mut new_index = vec![usize::MAX; nj];
    for (i, &k) in kept.iter().enumerate() {
        new_index[k] = i;
    }
    // unique joint names
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut bvh_joints = Vec::with_capacity(kept.len());
    let mut first_value = 0;
    for &k in &kept {
        let base = nodes.names[joints[k]].split_whitespace().collect::<Vec<_>>().join("_");
        let base = if base.is_empty() { format!("node{}", joints[k]) } else { base };
        let c = seen.entry(base.clone()).or_insert(0);
        let name = if *c == 0 { base.clone() } else { format!("{base}_{c}") };
        *c += 1;
        if name != base {
            messages.push(format!("{file}: joint name {base:?} repeats; this one is called {name:?}"));
        }
        let mut channels = Vec::new();
        if k == root {
            channels.extend([Channel::Xposition, Channel::Yposition, Channel::Zposition]);
        }
        channels.extend([Channel::Zrotation, Channel::Yrotation, Channel::Xrotation]);
        let nc = channels.len();
        bvh_joints.push(BvhJoint {
            name,
            parent: if k == root { None } else { parent[k].map(|p| new_index[p]) },
            offset: if k == root { rest[k].0 } else { offsets[k] },
            channels,
            first_value,
            end_site: false,
            named: false,
            line: 0,
        });
        first_value += nc;
    }
    let values_per_frame = first_value;
    let mut values = Vec::with_capacity(frames * values_per_frame);
    for f in 0..frames {
        for &k in &kept {
            if k == root {
                values.extend(pos[f * nj + k].to_array());
            }
            let local = match parent[k] {
                Some(p) if k != root => rel[f * nj + p].inverse() * rel[f * nj + k],
                _ => rel[f * nj + k],
            };
            let (z, y, x) = local.normalize().to_euler(EulerRot::ZYX);
            values.extend([z.to_degrees(), y.to_degrees(), x.to_degrees()]);
        }
    }
    messages.push(format!(
        "{file}: animation {:?}: {duration:.3} s sampled at {fps} fps to {frames} frames on {} joints",
        animations[anim_idx],
        kept.len()
    ));
    let bvh = Bvh { joints: bvh_joints, frames, frame_time: 1.0 / fps, values, values_per_frame };
    let nodes_kept = kept.iter().map(|&k| joints[k]).collect();
    Ok(GlbAnimation { bvh, nodes: nodes_kept, name: animations[anim_idx].clone(), animations, first_key_s: first, duration_s: duration, messages })
}
