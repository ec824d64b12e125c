//! Retargeting: a motion on a MoDi skeleton put onto the user's own glTF character, which is written back with its
//! meshes, materials, skins, textures and animations untouched and the motion added as new animations.
//!
//! How (all in the rig's scene space, +Y up, whatever its nodes' units and up-axis transforms):
//! 1. **Joints.** The rig's joints are the nodes of its skins. Both skeletons get humanoid roles
//!    ([`crate::humanoid::classify`]; a VRM file's own humanoid bone map, VRM 0.x or 1.0, takes precedence); rig
//!    joints and motion joints with the same role are paired. An explicit map
//!    (`rig joint name -> motion joint name | role name | null`) overrides or adds pairs. Torso chains of different
//!    lengths (spine, chest, upper chest) are matched end to end, so the rig's top torso joint follows the motion's.
//! 2. **Rest poses.** The motion is put into its standing T-pose frame ([`crate::pose`]); for the rig,
//!    [`crate::pose::t_pose_corrections`] gives per joint the rotation `C_k` from its rest pose (its nodes' default
//!    TRS, whether an A-pose or a T-pose) to the same standing T-pose. With `D_s(t)` the motion joint's world
//!    rotation relative to its T-pose, a paired rig joint gets the world rotation `D_s(t) · C_k · B_k` (`B_k` its
//!    rest world rotation); unpaired joints keep their rest local rotation (they follow their parent).
//! 3. **Root.** The hips translation is the motion's (grounded) hips position times the leg-length ratio
//!    `scale = rig leg / motion leg`; then the clip is lifted so that the rig's lowest foot over the clip sits at
//!    the height its feet have in the rest pose. Paired joints that are not below their partner's parent in the rig
//!    (IK targets such as a foot parented to the root) also get a translation channel that puts them where the
//!    scaled motion has them.
//!
//! [`retarget_glb`] does it and returns a [`RetargetReport`]: the pairs used, what stayed unmapped, the scale, and
//! two checks measured on the written animation: hand and foot trajectory error against the scaled motion's
//! (relative to the hips, as a fraction of the rig's height) and the foot sliding added during the motion's
//! contacts.

use crate::error::{MotionError, Result};
use crate::humanoid::{HumanBone, classify};
use crate::motion::Motion;
use crate::pose::{Ground, RestPose, t_pose_corrections, to_world};
use crate::skeleton::Skeleton;
use glam::{Mat4, Quat, Vec3};
use serde_json::{Value, json};
use std::collections::HashMap;

/// Largest rig file read (1 GiB): a bound on the allocation, far above real characters.
pub const MAX_RIG_FILE_BYTES: u64 = 1 << 30;

/// Options of [`retarget_glb`].
#[derive(Clone, Debug, Default)]
pub struct RetargetOptions {
    /// Explicit pairs, rig joint name -> motion joint name or humanoid role name ([`HumanBone::name`]); `None`
    /// unmaps the rig joint.
    pub map: HashMap<String, Option<String>>,
    /// Remove the rig's own animations (default: keep them beside the new ones).
    pub drop_existing_animations: bool,
}

/// One pair of a retarget.
#[derive(Clone, Debug, PartialEq)]
pub struct RetargetPair {
    /// Rig joint (node name).
    pub rig_joint: String,
    /// Its node index in the file.
    pub rig_node: usize,
    /// Motion joint.
    pub motion_joint: String,
    /// The shared role, if the pair came from roles (`None` for explicit name pairs).
    pub role: Option<HumanBone>,
    /// The rig joint also gets a translation channel (hips, or a joint not parented below its partner's parent).
    pub translated: bool,
}

/// What [`retarget_glb`] did and measured.
#[derive(Clone, Debug)]
pub struct RetargetReport {
    /// The pairs used, in rig order.
    pub pairs: Vec<RetargetPair>,
    /// Rig joints that stay at rest relative to their parent.
    pub unmapped_rig_joints: Vec<String>,
    /// Motion joints no rig joint follows.
    pub unused_motion_joints: Vec<String>,
    /// Rig leg length / motion leg length (scene units per metre).
    pub scale: f32,
    /// Rig height in its rest pose (scene units; highest minus lowest joint).
    pub rig_height: f32,
    /// Mean and maximum distance between the rig's hands and feet and the motion's, both relative to the hips, the
    /// motion scaled by `scale`, divided by `rig_height` (over all frames and clips; `None` without paired hands /
    /// feet): 0 for equal proportions, otherwise it includes the proportion difference.
    pub end_effector_error: Option<(f32, f32)>,
    /// Mean horizontal foot speed during the motion's contact frames (scene units per second): the scaled motion's
    /// and the rig's (`None` without paired feet or contacts).
    pub foot_slide: Option<(f32, f32)>,
    /// Animations written.
    pub animations: Vec<String>,
}

impl RetargetReport {
    /// Human-readable lines (the CLI prints them).
    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![format!("retarget: {} joint pair(s), scale {:.4} rig units per metre", self.pairs.len(), self.scale)];
        for p in &self.pairs {
            let role = p.role.map(|r| r.name()).unwrap_or("explicit");
            let tr = if p.translated { " (+translation)" } else { "" };
            out.push(format!("  {:<28} <- {:<16} [{role}]{tr}", p.rig_joint, p.motion_joint));
        }
        if !self.unmapped_rig_joints.is_empty() {
            out.push(format!("  rig joints at rest: {}", self.unmapped_rig_joints.join(", ")));
        }
        if !self.unused_motion_joints.is_empty() {
            out.push(format!("  motion joints not used: {}", self.unused_motion_joints.join(", ")));
        }
        if let Some((mean, max)) = self.end_effector_error {
            out.push(format!("  hand/foot error relative to the hips: mean {:.2} %, max {:.2} % of the height", mean * 100.0, max * 100.0));
        }
        if let Some((src, dst)) = self.foot_slide {
            out.push(format!("  foot sliding in contact: motion {src:.4}, rig {dst:.4} units/s (added {:.4})", dst - src));
        }
        out
    }
}

/// A parsed binary glTF: its JSON and BIN chunk.
pub(crate) struct Glb {
    pub(crate) json: Value,
    pub(crate) bin: Vec<u8>,
}

pub(crate) fn bad(file: &str, msg: impl std::fmt::Display) -> MotionError {
    MotionError::Invalid(format!("{file}: {msg}"))
}

pub(crate) fn parse_glb(bytes: &[u8], file: &str) -> Result<Glb> {
    let u32_at = |o: usize| -> Option<u32> { bytes.get(o..o + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])) };
    if u32_at(0) != Some(0x4654_6C67) {
        return Err(bad(file, "not a binary glTF (.glb): the file does not start with the magic \"glTF\""));
    }
    if u32_at(4) != Some(2) {
        return Err(bad(file, format!("glTF container version {:?}, expected 2", u32_at(4))));
    }
    let total = u32_at(8).unwrap_or(0) as usize;
    if total != bytes.len() {
        return Err(bad(file, format!("header says {total} bytes, the file has {}", bytes.len())));
    }
    let (mut json, mut bin) = (None, None);
    let mut o = 12;
    while o + 8 <= bytes.len() {
        let (len, kind) = (u32_at(o).unwrap_or(0) as usize, u32_at(o + 4).unwrap_or(0));
        let body = bytes.get(o + 8..o + 8 + len).ok_or_else(|| bad(file, format!("chunk at byte {o} of {len} bytes runs past the end")))?;
        match kind {
            0x4E4F_534A if json.is_none() => json = Some(serde_json::from_slice::<Value>(body).map_err(|e| bad(file, format!("JSON chunk: {e}")))?),
            0x004E_4942 if bin.is_none() => bin = Some(body.to_vec()),
            _ => {}
        }
        o += 8 + len;
    }
    let json = json.ok_or_else(|| bad(file, "no JSON chunk"))?;
    Ok(Glb { json, bin: bin.unwrap_or_default() })
}

/// The rig's node tree at rest.
pub(crate) struct RigNodes {
    pub(crate) names: Vec<String>,
    pub(crate) parent: Vec<Option<usize>>,
    /// Rest local TRS.
    pub(crate) t: Vec<Vec3>,
    pub(crate) r: Vec<Quat>,
    pub(crate) s: Vec<Vec3>,
    /// Nodes in parents-before-children order.
    pub(crate) order: Vec<usize>,
}

pub(crate) fn read_nodes(json: &Value, file: &str) -> Result<RigNodes> {
    let nodes = json["nodes"].as_array().ok_or_else(|| bad(file, "no nodes"))?;
    let n = nodes.len();
    let mut parent = vec![None; n];
    let (mut t, mut r, mut s) = (vec![Vec3::ZERO; n], vec![Quat::IDENTITY; n], vec![Vec3::ONE; n]);
    let mut names = Vec::with_capacity(n);
    let num = |v: &Value| v.as_f64().map(|x| x as f32);
    for (i, node) in nodes.iter().enumerate() {
        names.push(node["name"].as_str().map(|s| s.to_string()).unwrap_or_else(|| format!("node{i}")));
        for c in node["children"].as_array().into_iter().flatten() {
            let c = c.as_u64().filter(|&c| (c as usize) < n).ok_or_else(|| bad(file, format!("node {i} has a bad child {c}")))?;
            if parent[c as usize].is_some() {
                return Err(bad(file, format!("node {c} has two parents")));
            }
            parent[c as usize] = Some(i);
        }
        let arr = |k: &str, len: usize| -> Result<Option<Vec<f32>>> {
            match node.get(k) {
                None => Ok(None),
                Some(v) => {
                    let a: Option<Vec<f32>> = v.as_array().map(|a| a.iter().filter_map(num).collect());
                    match a {
                        Some(a) if a.len() == len && a.iter().all(|x| x.is_finite()) => Ok(Some(a)),
                        _ => Err(bad(file, format!("node {i} ({}): {k} must be {len} finite numbers", names[i]))),
                    }
                }
            }
        };
        if let Some(m) = arr("matrix", 16)? {
            let (sc, rot, tr) = Mat4::from_cols_slice(&m).to_scale_rotation_translation();
            (t[i], r[i], s[i]) = (tr, rot.normalize(), sc);
        }
        if let Some(v) = arr("translation", 3)? {
            t[i] = Vec3::from_slice(&v);
        }
        if let Some(v) = arr("rotation", 4)? {
            r[i] = Quat::from_xyzw(v[0], v[1], v[2], v[3]).normalize();
        }
        if let Some(v) = arr("scale", 3)? {
            s[i] = Vec3::from_slice(&v);
        }
    }
    let mut order = Vec::with_capacity(n);
    let mut stack: Vec<usize> = (0..n).filter(|&i| parent[i].is_none()).rev().collect();
    while let Some(i) = stack.pop() {
        order.push(i);
        for c in nodes[i]["children"].as_array().into_iter().flatten().rev() {
            stack.push(c.as_u64().unwrap_or(0) as usize);
        }
    }
    if order.len() != n {
        return Err(bad(file, "the node hierarchy has a cycle"));
    }
    Ok(RigNodes { names, parent, t, r, s, order })
}

impl RigNodes {
    /// World matrices for local rotations / translations `rot`, `tr` (rest scales).
    fn world(&self, rot: &[Quat], tr: &[Vec3]) -> Vec<Mat4> {
        let mut w = vec![Mat4::IDENTITY; self.names.len()];
        for &i in &self.order {
            let local = Mat4::from_scale_rotation_translation(self.s[i], rot[i], tr[i]);
            w[i] = match self.parent[i] {
                Some(p) => w[p] * local,
                None => local,
            };
        }
        w
    }
}

fn world_rotation(m: &Mat4) -> Quat {
    m.to_scale_rotation_translation().1.normalize()
}

/// The humanoid bone map of a VRM file (`.vrm` is a `.glb`): VRM 1.0 `extensions.VRMC_vrm.humanoid.humanBones`
/// (`{"hips": {"node": 3}, ...}`) or VRM 0.x `extensions.VRM.humanoid.humanBones` (`[{"bone": "hips", "node": 3}]`);
/// bones outside [`HumanBone`] (fingers, eyes, jaw) are left out.
fn vrm_bones(json: &Value) -> Vec<(usize, HumanBone)> {
    let ext = &json["extensions"];
    let mut out = Vec::new();
    if let Some(map) = ext["VRMC_vrm"]["humanoid"]["humanBones"].as_object() {
        for (name, v) in map {
            if let (Some(b), Some(n)) = (HumanBone::from_name(name), v["node"].as_u64()) {
                out.push((n as usize, b));
            }
        }
    } else if let Some(list) = ext["VRM"]["humanoid"]["humanBones"].as_array() {
        for v in list {
            if let (Some(b), Some(n)) = (v["bone"].as_str().and_then(HumanBone::from_name), v["node"].as_u64()) {
                out.push((n as usize, b));
            }
        }
    }
    out
}

/// Leg length (upper leg -> lower leg -> foot) of a skeleton given joint positions and roles; the left side, else
/// the right.
fn leg_length(roles: &[Option<HumanBone>], pos: &dyn Fn(usize) -> Vec3) -> Option<f32> {
    let find = |r: HumanBone| roles.iter().position(|x| *x == Some(r));
    for [a, b, c] in [
        [HumanBone::LeftUpperLeg, HumanBone::LeftLowerLeg, HumanBone::LeftFoot],
        [HumanBone::RightUpperLeg, HumanBone::RightLowerLeg, HumanBone::RightFoot],
    ] {
        if let (Some(a), Some(b), Some(c)) = (find(a), find(b), find(c)) {
            let l = (pos(b) - pos(a)).length() + (pos(c) - pos(b)).length();
            if l > 1e-6 {
                return Some(l);
            }
        }
    }
    None
}

/// A rig prepared for retargeting one skeleton's motions onto it: the parsed file, the pairs, the rest frames and
/// the scale (see the module doc). [`Retargeter::animate`] gives a clip's rig animation, [`Retargeter::write_glb`]
/// the character with the clips added.
pub struct Retargeter {
    json: Value,
    bin: Vec<u8>,
    file: String,
    nodes: RigNodes,
    /// Skin joints (node indices) in hierarchy order, their names, parents among themselves and roles.
    joints: Vec<usize>,
    slot: HashMap<usize, usize>,
    joint_names: Vec<String>,
    joint_parent: Vec<i32>,
    t_frame: Vec<Quat>,
    /// The motion skeleton as given, and in its standing world frame.
    skeleton: Skeleton,
    src: Skeleton,
    src_children: Vec<Vec<usize>>,
    partner: Vec<Option<(usize, Option<HumanBone>)>>,
    translated: Vec<bool>,
    hips_k: usize,
    hips_s: usize,
    scale: f32,
    rig_height: f32,
    ground_k: Vec<usize>,
    rest_floor: f32,
    ee_k: Vec<usize>,
    drop_existing_animations: bool,
}

/// One motion on the rig: local rotations / translations of every node per frame and the joints' world positions.
#[derive(Clone, Debug)]
pub struct RigClip {
    /// Number of frames `T`.
    pub frames: usize,
    /// World position of every rig joint (the order of [`Retargeter::joint_names`]) per frame, scene units, `(T, K)`.
    pub joint_positions: Vec<Vec3>,
    rot: Vec<Vec<Quat>>,
    trs: Vec<Vec<Vec3>>,
    ee: (f64, f32, usize),
    slide: (f64, f64, usize),
}

impl Retargeter {
    /// Parse the rig in `rig_bytes` (a `.glb`; `file` names it in errors) and pair its joints with `skeleton`'s.
    pub fn new(rig_bytes: &[u8], file: &str, skeleton: &Skeleton, opts: &RetargetOptions) -> Result<Self> {
        skeleton.validate()?;
        let Glb { json, bin } = parse_glb(rig_bytes, file)?;
        let nodes = read_nodes(&json, file)?;
        let n = nodes.names.len();
        // the rig's joints: every node of every skin
        let mut is_joint = vec![false; n];
        for skin in json["skins"].as_array().into_iter().flatten() {
            for j in skin["joints"].as_array().into_iter().flatten() {
                if let Some(j) = j.as_u64().filter(|&j| (j as usize) < n) {
                    is_joint[j as usize] = true;
                }
            }
        }
        let joints: Vec<usize> = nodes.order.iter().copied().filter(|&i| is_joint[i]).collect();
        if joints.is_empty() {
            return Err(bad(file, "the file has no skin: nothing to put the motion on"));
        }
        let slot: HashMap<usize, usize> = joints.iter().enumerate().map(|(k, &i)| (i, k)).collect();
        let joint_parent: Vec<i32> = joints
            .iter()
            .map(|&i| {
                let mut p = nodes.parent[i];
                while let Some(q) = p {
                    if let Some(&k) = slot.get(&q) {
                        return k as i32;
                    }
                    p = nodes.parent[q];
                }
                -1
            })
            .collect();
        let joint_names: Vec<String> = joints.iter().map(|&i| nodes.names[i].clone()).collect();
        let mut rig_roles = classify(&joint_names, &joint_parent);
        // a VRM file names its humanoid bones itself: that map wins over the names
        let vrm = vrm_bones(&json);
        if !vrm.is_empty() {
            for r in rig_roles.iter_mut() {
                if r.is_some_and(|r| vrm.iter().any(|(_, b)| *b == r)) {
                    *r = None;
                }
            }
            for (node, bone) in vrm {
                if let Some(&k) = slot.get(&node) {
                    rig_roles[k] = Some(bone);
                }
            }
        }
        let rest_world = nodes.world(&nodes.r, &nodes.t);
        let rest_pos: Vec<Vec3> = joints.iter().map(|&i| rest_world[i].w_axis.truncate()).collect();
        let bones: Vec<Vec3> =
            (0..joints.len()).map(|k| if joint_parent[k] >= 0 { rest_pos[k] - rest_pos[joint_parent[k] as usize] } else { Vec3::ZERO }).collect();
        let corr = t_pose_corrections(&joint_parent, &rig_roles, &bones);
        // T-pose world frame of each rig joint
        let t_frame: Vec<Quat> = joints.iter().enumerate().map(|(k, &i)| (corr[k] * world_rotation(&rest_world[i])).normalize()).collect();

        // the motion's skeleton in its standing world frame
        let (src, _) = to_world(skeleton, &[], RestPose::Standing, Ground::LowestFoot)?;
        let src_roles = classify(&src.joint_names, &src.parents);

        // pairs: roles, then the explicit map
        let mut partner: Vec<Option<(usize, Option<HumanBone>)>> = vec![None; joints.len()];
        for k in 0..joints.len() {
            if let Some(r) = rig_roles[k]
                && let Some(s) = src_roles.iter().position(|x| *x == Some(r))
            {
                partner[k] = Some((s, Some(r)));
            }
        }
        // torso chains of different lengths are matched by their ends: the rig's top torso joint (which carries the
        // neck and arms) follows the motion's top one, the rest by proportional position
        let torso = |roles: &[Option<HumanBone>]| -> Vec<usize> {
            [HumanBone::Spine, HumanBone::Chest, HumanBone::UpperChest].iter().filter_map(|r| roles.iter().position(|x| x == &Some(*r))).collect()
        };
        let (rt, st) = (torso(&rig_roles), torso(&src_roles));
        if !rt.is_empty() && !st.is_empty() && rt.len() != st.len() {
            for (i, &k) in rt.iter().enumerate() {
                let at = if rt.len() == 1 { st.len() - 1 } else { (i * (st.len() - 1) + (rt.len() - 1) / 2) / (rt.len() - 1) };
                partner[k] = Some((st[at], rig_roles[k]));
            }
        }
        let mut keys: Vec<&String> = opts.map.keys().collect();
        keys.sort();
        for rig_name in keys {
            let k = joint_names
                .iter()
                .position(|x| x == rig_name)
                .ok_or_else(|| bad(file, format!("map: rig joint {rig_name:?} is not a joint of this rig (joints: {})", joint_names.join(", "))))?;
            partner[k] = match &opts.map[rig_name] {
                None => None,
                Some(v) => {
                    if let Some(s) = src.joint_index(v) {
                        Some((s, None))
                    } else if let Some(r) = HumanBone::from_name(v) {
                        let s = src_roles
                            .iter()
                            .position(|x| *x == Some(r))
                            .ok_or_else(|| MotionError::Invalid(format!("map: {rig_name:?} -> role {v:?}, but no motion joint has that role")))?;
                        Some((s, Some(r)))
                    } else {
                        return Err(MotionError::Invalid(format!(
                            "map: {rig_name:?} -> {v:?} is neither a motion joint ({}) nor a role name ({})",
                            src.joint_names.join(", "),
                            HumanBone::ALL.map(|b| b.name()).join(", ")
                        )));
                    }
                }
            };
        }
        if partner.iter().all(|p| p.is_none()) {
            return Err(bad(
                file,
                format!(
                    "no rig joint could be paired with the motion's joints (rig joints: {}); pass a map (--map MAP.json)",
                    joint_names.join(", ")
                ),
            ));
        }
        // the root joint: the paired hips, else the highest paired joint
        let hips_k = (0..joints.len())
            .find(|&k| partner[k].is_some_and(|(s, _)| src_roles[s] == Some(HumanBone::Hips)))
            .or_else(|| (0..joints.len()).find(|&k| partner[k].is_some()))
            .expect("some joint is paired");
        let hips_s = partner[hips_k].expect("paired").0;
        // translated: the root, and joints whose nearest paired rig ancestor is not paired with an ancestor of theirs
        let src_is_ancestor = |a: usize, mut j: usize| {
            while src.parents[j] >= 0 {
                j = src.parents[j] as usize;
                if j == a {
                    return true;
                }
            }
            false
        };
        let translated: Vec<bool> = (0..joints.len())
            .map(|k| {
                let Some((s, _)) = partner[k] else { return false };
                if k == hips_k {
                    return true;
                }
                let mut p = joint_parent[k];
                while p >= 0 {
                    if let Some((ps, _)) = partner[p as usize] {
                        return !src_is_ancestor(ps, s);
                    }
                    p = joint_parent[p as usize];
                }
                true
            })
            .collect();
        // scale by leg length
        let src_rest = src.rest_positions();
        let src_leg = leg_length(&src_roles, &|j| src_rest[j]);
        let rig_leg = leg_length(&rig_roles, &|k| rest_pos[k]);
        let (lo, hi) = rest_pos.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), p| (l.min(p.y), h.max(p.y)));
        let rig_height = (hi - lo).max(1e-6);
        let src_height = src_rest.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), p| (l.min(p.y), h.max(p.y)));
        let src_h = (src_height.1 - src_height.0).max(1e-6);
        let scale = match (rig_leg, src_leg) {
            (Some(a), Some(b)) => a / b,
            _ => rig_height / src_h,
        };
        let feet_k: Vec<usize> = (0..joints.len()).filter(|&k| rig_roles[k].is_some_and(|r| r.is_foot()) && partner[k].is_some()).collect();
        let ground_k: Vec<usize> = if feet_k.is_empty() { (0..joints.len()).collect() } else { feet_k.clone() };
        let rest_floor = ground_k.iter().map(|&k| rest_pos[k].y).fold(f32::INFINITY, f32::min);

        let ee_k: Vec<usize> = (0..joints.len())
            .filter(|&k| {
                matches!(rig_roles[k], Some(HumanBone::LeftHand | HumanBone::RightHand | HumanBone::LeftFoot | HumanBone::RightFoot))
                    && partner[k].is_some()
            })
            .collect();
        // a paired joint below a singular transform (e.g. a zero scale) cannot be posed: refuse the rig now
        for k in (0..joints.len()).filter(|&k| partner[k].is_some()) {
            let above = nodes.parent[joints[k]].map(|p| rest_world[p]).unwrap_or(Mat4::IDENTITY);
            let det = above.determinant();
            if !(det.is_finite() && det.abs() > 1e-30) {
                return Err(bad(
                    file,
                    format!("joint {:?} sits below a node with a zero or non-finite scale (determinant {det}): it cannot be posed", joint_names[k]),
                ));
            }
        }
        let src_children = src.children();
        Ok(Retargeter {
            json,
            bin,
            file: file.to_string(),
            nodes,
            joints,
            slot,
            joint_names,
            joint_parent,
            t_frame,
            skeleton: skeleton.clone(),
            src,
            src_children,
            partner,
            translated,
            hips_k,
            hips_s,
            scale,
            rig_height,
            ground_k,
            rest_floor,
            ee_k,
            drop_existing_animations: opts.drop_existing_animations,
        })
    }

    /// Names of the rig's joints (skin joints in hierarchy order).
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// Parent of each rig joint among the joints (`-1` for roots).
    pub fn joint_parents(&self) -> &[i32] {
        &self.joint_parent
    }

    /// Rig height in its rest pose, scene units.
    pub fn rig_height(&self) -> f32 {
        self.rig_height
    }

    /// The pairs used, in rig order.
    pub fn pairs(&self) -> Vec<RetargetPair> {
        (0..self.joints.len())
            .filter_map(|k| {
                self.partner[k].map(|(s, role)| RetargetPair {
                    rig_joint: self.joint_names[k].clone(),
                    rig_node: self.joints[k],
                    motion_joint: self.src.joint_names[s].clone(),
                    role,
                    translated: self.translated[k],
                })
            })
            .collect()
    }

    /// `motion` (on the skeleton given to [`Retargeter::new`]) as an animation of the rig.
    pub fn animate(&self, motion: &Motion) -> Result<RigClip> {
        let (src, m) = (&self.src, to_world(&self.skeleton, &[motion], RestPose::Standing, Ground::LowestFoot)?.1.remove(0));
        let (nodes, joints, partner, slot) = (&self.nodes, &self.joints, &self.partner, &self.slot);
        let (hips_s, hips_k, scale) = (self.hips_s, self.hips_k, self.scale);
        let n = nodes.names.len();
        let (spos, swfe) = crate::fk::fk_positions_rotations(src, &m)?;
        let e = src.len();
        // world rotation of motion joint s at t relative to its T-pose: the frame of its bones
        let d = |t: usize, s: usize| -> Quat {
            match self.src_children[s].first() {
                Some(&c) => swfe[t * e + c],
                None => swfe[t * e + s],
            }
        };
        let frames = m.frames;
        let mut rot = vec![Vec::with_capacity(frames); n];
        let mut trs = vec![Vec::with_capacity(frames); n];
        let mut rig_pos: Vec<Vec<Vec3>> = vec![Vec::new(); frames];
        let (mut ee_sum, mut ee_max, mut ee_count) = (0.0f64, 0.0f32, 0usize);
        for pass in 0..2 {
            let lift = if pass == 0 {
                0.0
            } else {
                let low =
                    (0..frames).flat_map(|t| self.ground_k.iter().map(move |&k| (t, k))).map(|(t, k)| rig_pos[t][k].y).fold(f32::INFINITY, f32::min);
                self.rest_floor - low
            };
            rot.iter_mut().for_each(Vec::clear);
            trs.iter_mut().for_each(Vec::clear);
            for t in 0..frames {
                let (mut lr, mut lt) = (nodes.r.clone(), nodes.t.clone());
                let mut w = vec![Mat4::IDENTITY; n];
                let hips_world = spos[t * e + hips_s] * scale + Vec3::Y * lift;
                for &i in &nodes.order {
                    let pw = nodes.parent[i].map(|p| w[p]).unwrap_or(Mat4::IDENTITY);
                    if let Some(&k) = slot.get(&i)
                        && let Some((s, _)) = partner[k]
                    {
                        let g = (d(t, s) * self.t_frame[k]).normalize();
                        lr[i] = (world_rotation(&pw).inverse() * g).normalize();
                        if self.translated[k] {
                            let target = hips_world + (spos[t * e + s] - spos[t * e + hips_s]) * scale;
                            lt[i] = pw.inverse().transform_point3(target);
                        }
                    }
                    w[i] = pw * Mat4::from_scale_rotation_translation(nodes.s[i], lr[i], lt[i]);
                }
                rig_pos[t] = joints.iter().map(|&i| w[i].w_axis.truncate()).collect();
                for i in 0..n {
                    rot[i].push(lr[i]);
                    trs[i].push(lt[i]);
                }
                if pass == 1 {
                    // hands and feet relative to the hips, the motion scaled like the root (by leg length)
                    let rig_hips = rig_pos[t][hips_k];
                    for &k in &self.ee_k {
                        let s = partner[k].expect("paired").0;
                        let src_rel = (spos[t * e + s] - spos[t * e + hips_s]) * scale;
                        let err = ((rig_pos[t][k] - rig_hips) - src_rel).length() / self.rig_height;
                        ee_sum += err as f64;
                        ee_max = ee_max.max(err);
                        ee_count += 1;
                    }
                }
            }
        }
        // foot sliding during the motion's contact frames
        let (mut slide_src, mut slide_dst, mut slide_count) = (0.0f64, 0.0f64, 0usize);
        let nf = src.foot_joints.len();
        for (f, &sj) in src.foot_joints.iter().enumerate() {
            let Some(k) = (0..joints.len()).find(|&k| partner[k].is_some_and(|(s, _)| s == sj)) else { continue };
            for t in 1..frames {
                if m.contacts[t * nf + f] > 0.5 && m.contacts[(t - 1) * nf + f] > 0.5 {
                    let hs = |p: Vec3| Vec3::new(p.x, 0.0, p.z);
                    slide_src += (hs(spos[t * e + sj] - spos[(t - 1) * e + sj]) * scale).length() as f64 * src.fps as f64;
                    slide_dst += hs(rig_pos[t][k] - rig_pos[t - 1][k]).length() as f64 * src.fps as f64;
                    slide_count += 1;
                }
            }
        }
        Ok(RigClip {
            frames,
            joint_positions: rig_pos.into_iter().flatten().collect(),
            rot,
            trs,
            ee: (ee_sum, ee_max, ee_count),
            slide: (slide_src, slide_dst, slide_count),
        })
    }

    /// The rig file with `clips` (named motions on the skeleton of [`Retargeter::new`]) added as animations, and the
    /// report. Errors (instead of writing NaN) when a pose comes out non-finite.
    pub fn write_glb(&self, clips: &[crate::gltf::Clip]) -> Result<(Vec<u8>, RetargetReport)> {
        if clips.is_empty() {
            return Err(MotionError::Invalid("retarget needs at least one clip".into()));
        }
        let (mut json, mut bin) = (self.json.clone(), self.bin.clone());
        let (joints, partner, file) = (&self.joints, &self.partner, self.file.as_str());
        let fps = self.src.fps;
        // new data goes to the end of the file's own buffer, after its views and accessors
        let mut buf = crate::gltf::Buf {
            data: std::mem::take(&mut bin),
            views: json["bufferViews"].as_array().cloned().unwrap_or_default(),
            accessors: json["accessors"].as_array().cloned().unwrap_or_default(),
        };
        let mut animations = if self.drop_existing_animations { Vec::new() } else { json["animations"].as_array().cloned().unwrap_or_default() };
        let (mut ee_sum, mut ee_max, mut ee_count) = (0.0f64, 0.0f32, 0usize);
        let (mut slide_src, mut slide_dst, mut slide_count) = (0.0f64, 0.0f64, 0usize);
        let mut names_written = Vec::new();
        for clip in clips {
            let rc = self.animate(clip.motion)?;
            let (rot, trs, frames) = (&rc.rot, &rc.trs, rc.frames);
            if let Some(i) = (0..rot.len()).find(|&i| !rot[i].iter().all(|q| q.is_finite()) || !trs[i].iter().all(|v| v.is_finite())) {
                return Err(bad(file, format!("node {i} ({:?}) gets a non-finite pose: check its transforms", self.nodes.names[i])));
            }
            ee_sum += rc.ee.0;
            ee_max = ee_max.max(rc.ee.1);
            ee_count += rc.ee.2;
            slide_src += rc.slide.0;
            slide_dst += rc.slide.1;
            slide_count += rc.slide.2;
            // channels: rotations of paired joints, translations of translated ones
            let times: Vec<f32> = (0..frames).map(|t| t as f32 / fps).collect();
            let input = buf.floats(&times, 1, "SCALAR", None, true);
            let (mut samplers, mut channels) = (Vec::new(), Vec::new());
            for (k, &i) in joints.iter().enumerate() {
                if partner[k].is_none() {
                    continue;
                }
                let mut vals = Vec::with_capacity(frames * 4);
                let mut prev = Quat::IDENTITY;
                for (t, q) in rot[i].iter().enumerate() {
                    let q = if t > 0 && q.dot(prev) < 0.0 { -*q } else { *q };
                    prev = q;
                    vals.extend_from_slice(&[q.x, q.y, q.z, q.w]);
                }
                let out = buf.floats(&vals, 4, "VEC4", None, false);
                samplers.push(json!({"input": input, "output": out, "interpolation": "LINEAR"}));
                channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": i, "path": "rotation"}}));
                if self.translated[k] {
                    let vals: Vec<f32> = trs[i].iter().flat_map(|p| p.to_array()).collect();
                    let out = buf.floats(&vals, 3, "VEC3", None, false);
                    samplers.push(json!({"input": input, "output": out, "interpolation": "LINEAR"}));
                    channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": i, "path": "translation"}}));
                }
            }
            animations.push(json!({"name": clip.name, "samplers": samplers, "channels": channels}));
            names_written.push(clip.name.to_string());
        }
        // animated nodes must use TRS, not a matrix
        for (k, &i) in joints.iter().enumerate() {
            if partner[k].is_some() {
                let node = &mut json["nodes"][i];
                if node.get("matrix").is_some() {
                    node.as_object_mut().expect("node object").remove("matrix");
                    let nodes = &self.nodes;
                    node["translation"] = json!(nodes.t[i].to_array());
                    node["rotation"] = json!([nodes.r[i].x, nodes.r[i].y, nodes.r[i].z, nodes.r[i].w]);
                    node["scale"] = json!(nodes.s[i].to_array());
                }
            }
        }
        let crate::gltf::Buf { data: mut bin, views, accessors } = buf;
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        json["accessors"] = json!(accessors);
        json["bufferViews"] = json!(views);
        json["animations"] = json!(animations);
        match json["buffers"].as_array_mut() {
            Some(b) if !b.is_empty() => {
                if b[0].get("uri").is_some() {
                    return Err(bad(file, "buffer 0 is an external file; only .glb files with an embedded buffer can be retargeted"));
                }
                b[0]["byteLength"] = json!(bin.len());
            }
            _ => json["buffers"] = json!([{"byteLength": bin.len()}]),
        }
        let mut js = serde_json::to_vec(&json).map_err(|e| MotionError::Invalid(format!("JSON: {e}")))?;
        while js.len() % 4 != 0 {
            js.push(b' ');
        }
        let total = 12 + 8 + js.len() + 8 + bin.len();
        let mut out = Vec::with_capacity(total);
        for v in [0x4654_6C67u32, 2, total as u32, js.len() as u32, 0x4E4F_534A] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&js);
        for v in [bin.len() as u32, 0x004E_4942] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&bin);

        let used: std::collections::HashSet<usize> = partner.iter().flatten().map(|(s, _)| *s).collect();
        let report = RetargetReport {
            pairs: self.pairs(),
            unmapped_rig_joints: (0..joints.len()).filter(|&k| partner[k].is_none()).map(|k| self.joint_names[k].clone()).collect(),
            unused_motion_joints: (0..self.src.len()).filter(|s| !used.contains(s)).map(|s| self.src.joint_names[s].clone()).collect(),
            scale: self.scale,
            rig_height: self.rig_height,
            end_effector_error: (ee_count > 0).then(|| ((ee_sum / ee_count as f64) as f32, ee_max)),
            foot_slide: (slide_count > 0).then(|| ((slide_src / slide_count as f64) as f32, (slide_dst / slide_count as f64) as f32)),
            animations: names_written,
        };
        Ok((out, report))
    }
}

/// Retarget `clips` (named motions on `skeleton`) onto the character in `rig_bytes` (a `.glb`; `file` names it in
/// errors): [`Retargeter::new`] then [`Retargeter::write_glb`]. Returns the new `.glb` bytes and the report.
pub fn retarget_glb(
    rig_bytes: &[u8],
    file: &str,
    skeleton: &Skeleton,
    clips: &[crate::gltf::Clip],
    opts: &RetargetOptions,
) -> Result<(Vec<u8>, RetargetReport)> {
    if clips.is_empty() {
        return Err(MotionError::Invalid("retarget needs at least one clip".into()));
    }
    Retargeter::new(rig_bytes, file, skeleton, opts)?.write_glb(clips)
}

/// Parse a retarget map file's JSON: an object `{"rig joint": "motion joint or role" | null, ...}`.
pub fn parse_map(text: &str, file: &str) -> Result<HashMap<String, Option<String>>> {
    let v: Value = serde_json::from_str(text).map_err(|e| bad(file, format!("not JSON: {e}")))?;
    let obj = v.as_object().ok_or_else(|| bad(file, "expected a JSON object {\"rig joint\": \"motion joint or role\" | null}"))?;
    obj.iter()
        .map(|(k, v)| match v {
            Value::Null => Ok((k.clone(), None)),
            Value::String(s) => Ok((k.clone(), Some(s.clone()))),
            other => Err(bad(file, format!("{k:?}: expected a joint or role name or null, found {other}"))),
        })
        .collect()
}
