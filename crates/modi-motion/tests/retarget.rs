//! The world frame of exports (standing bind pose, characters on the floor) and retargeting onto glTF characters.
//! Files are read back with the `gltf` crate (independent of the writers) and checked by the Khronos glTF-Validator.
//!
//! Oracles: a Mixamo-style character built here from the Jasper skeleton (centimetres under a 0.01-scaled armature,
//! `mixamorig:` names, arms lowered into an A-pose) has the source's proportions, so retargeting onto it must
//! reproduce the source's world joint positions; the real rigs of `MODI_DATA_DIR/rigs` get the per-rig table of
//! pairs, hand/foot error, foot sliding and validator result. three.js (GLTFLoader + AnimationMixer in node) plays
//! every written file to the same positions.
#![allow(clippy::needless_range_loop)]
mod common;

use common::*;
use glam::{Quat, Vec3};
use modi_motion::humanoid::{HumanBone, classify};
use modi_motion::pose::{ground_offset, to_world};
use modi_motion::retarget::{RetargetOptions, retarget_glb};
use modi_motion::{Clip, GltfFormat, GltfOptions, Ground, Motion, RestPose, Skeleton, fk_positions, gltf_bytes};
use serde_json::{Value, json};

fn split_glb(bytes: &[u8]) -> (Value, Vec<u8>) {
    let u = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
    let jl = u(12);
    let json: Value = serde_json::from_slice(&bytes[20..20 + jl]).unwrap();
    let bl = u(20 + jl);
    (json, bytes[28 + jl..28 + jl + bl].to_vec())
}

fn join_glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut js = serde_json::to_vec(json).unwrap();
    while !js.len().is_multiple_of(4) {
        js.push(b' ');
    }
    let total = 28 + js.len() + bin.len();
    let mut out = Vec::new();
    for v in [0x4654_6C67u32, 2, total as u32, js.len() as u32, 0x4E4F_534A] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&js);
    for v in [bin.len() as u32, 0x004E_4942] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(bin);
    out
}

/// Rest-pose world positions of every named node of a glTF (node TRS, no animation); the first node of a name.
fn rest_world(l: &Loaded) -> std::collections::HashMap<String, Vec3> {
    let p = rest_world_nodes(l);
    let mut out = std::collections::HashMap::new();
    for nd in l.doc.nodes() {
        out.entry(nd.name().unwrap_or("").to_string()).or_insert(p[nd.index()]);
    }
    out
}

/// Rest-pose world position of every node, by index.
fn rest_world_nodes(l: &Loaded) -> Vec<Vec3> {
    rest_world_matrices(&l.doc).iter().map(|m| m.w_axis.truncate()).collect()
}

/// A smooth Jasper motion: every joint swings sinusoidally around a walking-like pose, the root moves forward.
fn jasper_motion(frames: usize, seed: u64) -> Motion {
    let sk = Skeleton::jasper();
    let mut rng = Rng(seed);
    let n = sk.len();
    let axes: Vec<Vec3> = (0..n).map(|_| Vec3::new(rng.range(-1., 1.), rng.range(-1., 1.), rng.range(-1., 1.)).normalize()).collect();
    let amp: Vec<f32> = (0..n).map(|j| if j == 0 { 0.2 } else { rng.range(0.1, 0.6) }).collect();
    let mut rot = Vec::new();
    let mut root = Vec::new();
    for t in 0..frames {
        let ph = t as f32 / 30.0 * 6.0;
        for j in 0..n {
            // edge j carries the rotation of joint parent(j): siblings share it, bones under the root carry none
            let q = match sk.parent(j) {
                None => Quat::from_axis_angle(axes[0], amp[0] * ph.sin()),
                Some(0) => Quat::IDENTITY,
                Some(p) => Quat::from_axis_angle(axes[p], amp[p] * (ph + p as f32).sin()),
            };
            rot.push(q);
        }
        root.push(Vec3::new(0.02 * (ph).sin(), 0.03 * ph.cos(), 0.04 * t as f32));
    }
    let contacts: Vec<f32> = (0..frames * 2).map(|i| if (i / 2 / 8 + i % 2) % 2 == 0 { 1.0 } else { 0.0 }).collect();
    Motion::new(rot, root, contacts, 2).unwrap()
}

/// The Mixamo-style test character: Jasper in centimetres under a 0.01-scaled `Armature`, `mixamorig:` names,
/// standing on the floor, upper arms lowered by `a_pose_deg` (A-pose); skin and inverse bind matrices consistent.
fn mixamo_cm_rig(a_pose_deg: f32) -> Vec<u8> {
    let sk = Skeleton::jasper();
    let still = Motion::new(vec![Quat::IDENTITY; sk.len()], vec![Vec3::ZERO], vec![], 2).unwrap();
    let opts = GltfOptions { name_prefix: "mixamorig:".into(), ground: Ground::Raw, ..Default::default() };
    let bytes = gltf_bytes(&sk, &[Clip { name: "bind", motion: &still }], &opts, GltfFormat::Glb).unwrap();
    let (mut json, mut bin) = split_glb(&bytes);
    let nodes = json["nodes"].as_array_mut().unwrap();
    for node in nodes.iter_mut() {
        let name = node["name"].as_str().unwrap_or("").to_string();
        if name == "Character" {
            node["name"] = json!("Armature");
            node["scale"] = json!([0.01, 0.01, 0.01]);
        }
        // the writer's bind pose already stands on the floor; centimetres under the 0.01 armature
        if name.starts_with("mixamorig:")
            && let Some(t) = node.get("translation").cloned()
        {
            let v: Vec<f32> = t.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32 * 100.0).collect();
            node["translation"] = json!(v);
        }
        let angle = a_pose_deg.to_radians();
        let r = match name.as_str() {
            "mixamorig:LeftArm" => Some(Quat::from_rotation_z(-angle)),
            "mixamorig:RightArm" => Some(Quat::from_rotation_z(angle)),
            _ => None,
        };
        if let Some(r) = r {
            node["rotation"] = json!([r.x, r.y, r.z, r.w]);
        }
    }
    json.as_object_mut().unwrap().remove("animations");
    // the bind matrices of the new rest pose
    let l = Loaded { doc: gltf::Gltf::from_slice(&join_glb(&json, &bin)).unwrap().document, buf: bin.clone() };
    let rest = rest_world_matrices(&l.doc);
    let world = |i: usize| rest[i];
    let skin = &json["skins"][0];
    let acc = &json["accessors"][skin["inverseBindMatrices"].as_u64().unwrap() as usize];
    let view = &json["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
    let base = view["byteOffset"].as_u64().unwrap() as usize;
    // inverse bind matrices of the new rest (the capsule mesh stays where it was built; the skin is consistent)
    for (k, j) in skin["joints"].as_array().unwrap().iter().enumerate() {
        let ibm = world(j.as_u64().unwrap() as usize).inverse();
        for (c, v) in ibm.to_cols_array().iter().enumerate() {
            bin[base + (k * 16 + c) * 4..base + (k * 16 + c) * 4 + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
    join_glb(&json, &bin)
}

#[test]
fn bind_pose_stands_and_clips_touch_the_floor() {
    let dir = tempfile::tempdir().unwrap();
    let bandai_offsets_cm: [[f32; 3]; 19] = [
        [0.0, 0.0, 0.0],
        [15.7357, 0.0, 0.0],
        [8.98455, -0.406207, 0.0],
        [16.3773, 0.0, 0.0],
        [6.45672, 0.0, 0.0],
        [12.9942, -0.242716, 4.98039],
        [5.34809, 0.0, 0.0],
        [24.3286, 0.0, 0.0],
        [22.2916, 0.0, 0.0],
        [12.9945, -0.242716, -4.98039],
        [-5.34813, 0.0, 0.0],
        [-24.3289, 0.0, 0.0],
        [-22.2915, 0.0, 0.0],
        [-2.19248, -6.46944, 0.0],
        [39.0811, 0.0, 0.0],
        [40.9854, 0.0, 0.0],
        [-2.19251, 6.46944, 0.0],
        [-39.0811, 0.0, -0.0401928],
        [-40.9854, 0.0, 0.0],
    ];
    let bandai = Skeleton::new(
        [
            "Hips",
            "Spine",
            "Chest",
            "Neck",
            "Head",
            "Shoulder_L",
            "UpperArm_L",
            "LowerArm_L",
            "Hand_L",
            "Shoulder_R",
            "UpperArm_R",
            "LowerArm_R",
            "Hand_R",
            "UpperLeg_L",
            "LowerLeg_L",
            "Foot_L",
            "UpperLeg_R",
            "LowerLeg_R",
            "Foot_R",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        vec![-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 0, 16, 17],
        bandai_offsets_cm.iter().map(|o| Vec3::from_array(*o) * 0.01).collect(),
        30.0,
        vec![15, 18],
    )
    .unwrap();
    let mut files = Vec::new();
    for (label, sk) in [("bandai", bandai), ("jasper", Skeleton::jasper())] {
        let m = random_motion(&sk, 48, 7);
        let path = dir.path().join(format!("{label}.glb"));
        modi_motion::write_gltf(&path, &sk, &[Clip { name: "clip", motion: &m }], &GltfOptions::default()).unwrap();
        let l = load(&path);
        let rest = rest_world(&l);
        let roles = classify(&sk.joint_names, &sk.parents);
        let at = |r: HumanBone| rest[&sk.joint_names[roles.iter().position(|x| *x == Some(r)).unwrap()]];
        let (hips, head) = (at(HumanBone::Hips), at(HumanBone::Head));
        let (lf, rf) = (at(HumanBone::LeftFoot), at(HumanBone::RightFoot));
        let (lh, rh) = (at(HumanBone::LeftHand), at(HumanBone::RightHand));
        let shoulders = (at(HumanBone::LeftUpperArm) - at(HumanBone::RightUpperArm)).length();
        println!(
            "{label}: bind pose head {:.3} hips {:.3} feet {:.3}/{:.3} m; hands {:.3} m apart = {:.2}x shoulder width; left hand x {:+.3}",
            head.y,
            hips.y,
            lf.y,
            rf.y,
            (lh - rh).length(),
            (lh - rh).length() / shoulders,
            lh.x
        );
        assert!(head.y > hips.y + 0.3 && hips.y > lf.y + 0.5 && hips.y > rf.y + 0.5, "{label}: not standing");
        assert!((lh - rh).length() >= 1.2 * shoulders, "{label}: hands not out");
        assert!(lf.y.min(rf.y).abs() < 0.02, "{label}: the bind pose stands on y = 0 (feet at {} / {})", lf.y, rf.y);
        assert!(lh.x > 0.5 && rh.x < -0.5, "{label}: left hand must be at +X (facing +Z)");
        // the clip touches the floor: the lowest foot over all frames, sampled from the file
        let w = sample_world(&l, 0, sk.fps);
        let low = sk.foot_joints.iter().flat_map(|&f| w[&sk.joint_names[f]].iter().map(|p| p.y)).fold(f32::INFINITY, f32::min);
        println!("{label}: lowest foot of the clip at y = {low:+.2e} m");
        assert!(low.abs() < 0.02, "{label}: lowest foot at {low} m");
        // and the animation is still the motion: FK + the floor lift
        let lift = -ground_offset(&sk, &m).unwrap();
        let fk = fk_positions(&sk, &m).unwrap();
        let mut err = 0.0f32;
        for (j, name) in sk.joint_names.iter().enumerate() {
            for t in 0..m.frames {
                err = err.max((w[name][t] - (fk[t * sk.len() + j] + Vec3::Y * lift)).length());
            }
        }
        println!("{label}: animation vs FK + lift: {err:.2e} m");
        assert!(err < 2e-5, "{label}: {err}");
        let idx: Vec<usize> = sk.joint_names.iter().map(|name| l.doc.nodes().find(|nd| nd.name() == Some(name.as_str())).unwrap().index()).collect();
        if let Some(three) = three_play(&path, 0, sk.fps, &idx) {
            let mut e3 = 0.0f32;
            for (j, traj) in three.iter().enumerate() {
                for t in 0..m.frames {
                    e3 = e3.max((traj[t] - (fk[t * sk.len() + j] + Vec3::Y * lift)).length());
                }
            }
            println!("{label}: three.js playback vs FK + lift: {e3:.2e} m");
            assert!(e3 < 2e-5, "{label}: three.js {e3}");
        }
        files.push(path);
    }
    validate_gltf(&files);
}

#[test]
fn retarget_onto_a_mixamo_centimetre_a_pose_rig_reproduces_the_motion() {
    let dir = tempfile::tempdir().unwrap();
    let sk = Skeleton::jasper();
    let m = jasper_motion(60, 3);
    let mut files = Vec::new();
    for a_pose in [0.0f32, 35.0] {
        let rig = mixamo_cm_rig(a_pose);
        let rig_path = dir.path().join(format!("mixamo_rig_{a_pose}.glb"));
        std::fs::write(&rig_path, &rig).unwrap();
        let (out, report) = retarget_glb(&rig, "mixamo_rig.glb", &sk, &[Clip { name: "walk", motion: &m }], &RetargetOptions::default()).unwrap();
        for line in report.lines() {
            println!("{line}");
        }
        assert_eq!(report.pairs.len(), 20, "every Jasper joint pairs with its mixamorig: twin");
        // centimetre nodes under a 0.01 armature are metres in the scene: the same size as the motion
        assert!((report.scale - 1.0).abs() < 1e-4, "scale {}", report.scale);
        let path = dir.path().join(format!("retargeted_{a_pose}.glb"));
        std::fs::write(&path, &out).unwrap();
        let l = load(&path);
        // the rig's meshes, skins and materials are untouched
        let (orig, _) = split_glb(&rig);
        let (new, _) = split_glb(&out);
        for k in ["meshes", "skins", "materials"] {
            assert_eq!(orig[k], new[k], "{k} changed");
        }
        assert_eq!(l.doc.animations().count(), 1);
        let w = sample_world(&l, 0, sk.fps);
        let (wsk, wm) = to_world(&sk, &[&m], RestPose::Standing, Ground::LowestFoot).unwrap();
        let fk = fk_positions(&wsk, &wm[0]).unwrap();
        let mut err = 0.0f32;
        for (j, name) in sk.joint_names.iter().enumerate() {
            let got = &w[&format!("mixamorig:{name}")];
            for t in 0..m.frames {
                err = err.max((got[t] - fk[t * sk.len() + j]).length());
            }
        }
        println!("A-pose {a_pose} deg: retargeted joints vs the source's world positions: max {err:.2e} m");
        assert!(err < 2e-4, "A-pose {a_pose}: {err} m");
        // three.js plays the same
        let idx: Vec<usize> =
            sk.joint_names.iter().map(|name| l.doc.nodes().find(|nd| nd.name() == Some(&format!("mixamorig:{name}"))).unwrap().index()).collect();
        if let Some(three) = three_play(&path, 0, sk.fps, &idx) {
            let mut e3 = 0.0f32;
            for (j, traj) in three.iter().enumerate() {
                assert_eq!(traj.len(), m.frames);
                for t in 0..m.frames {
                    e3 = e3.max((traj[t] - fk[t * sk.len() + j]).length());
                }
            }
            println!("A-pose {a_pose} deg: three.js playback vs the source: max {e3:.2e} m");
            assert!(e3 < 2e-4, "three.js: {e3} m");
        }
        files.push(rig_path);
        files.push(path);
    }
    validate_gltf(&files);
}

#[test]
fn retarget_onto_real_rigs() {
    let Some(data) = data_dir() else {
        assert!(std::env::var_os("CI").is_none(), "CI needs MODI_DATA_DIR for the real-rig retarget test");
        eprintln!("\n!!!!!!!! SKIPPING the real-rig retarget test: MODI_DATA_DIR not set !!!!!!!!\n");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let bvh = modi_motion::bvh::Bvh::read(&data.join("fixtures/cmu_131_01_walk_30fps_120f.bvh")).unwrap();
    let opts = modi_motion::bvh::BvhImportOptions { feet: vec!["LeftAnkle".into(), "RightAnkle".into()], ..Default::default() };
    let (sk, m) = modi_motion::bvh::bvh_to_motion(&bvh, &opts).unwrap();
    let mut issue_counts = Vec::new();
    let mut three_ok = Vec::new();
    let mut table = vec![
        "| rig | joints paired / rig joints | hand+foot error mean / max (% height) | foot sliding in contact: motion -> rig (m/s) |".to_string(),
        "|---|---|---|---|".to_string(),
    ];
    // (rig, least pairs, largest mean hand/foot error): the robot's big head, long arms and short legs keep it far
    // from the leg-scaled motion; a wrong pairing, a mirrored or a lying character gives 30 % and more
    for (rig_name, min_pairs, max_mean) in [("CesiumMan.glb", 15usize, 0.10f32), ("RobotExpressive.glb", 13, 0.25)] {
        let rig = std::fs::read(data.join("rigs").join(rig_name)).unwrap();
        let (out, report) = retarget_glb(&rig, rig_name, &sk, &[Clip { name: "cmu_walk", motion: &m }], &RetargetOptions::default()).unwrap();
        for line in report.lines() {
            println!("{rig_name}: {line}");
        }
        let path = dir.path().join(format!("retargeted_{rig_name}"));
        std::fs::write(&path, &out).unwrap();
        let l = load(&path);
        let rig_joints =
            l.doc.skins().flat_map(|s| s.joints().map(|j| j.index()).collect::<Vec<_>>()).collect::<std::collections::HashSet<_>>().len();
        assert!(report.pairs.len() >= min_pairs, "{rig_name}: {} pairs", report.pairs.len());
        let (orig, _) = split_glb(&rig);
        let (new, _) = split_glb(&out);
        for k in ["meshes", "skins", "materials", "textures", "images"] {
            assert_eq!(orig[k], new[k], "{rig_name}: {k} changed");
        }
        let before = orig["animations"].as_array().map(|a| a.len()).unwrap_or(0);
        assert_eq!(l.doc.animations().count(), before + 1, "{rig_name}: the rig's animations are kept");
        // sampled from the file: the character stands (head over hips over feet) and its feet stay near its floor
        let w = sample_world_nodes(&l, before, sk.fps);
        let rest = rest_world_nodes(&l);
        let pair = |r: HumanBone| report.pairs.iter().find(|p| p.role == Some(r)).map(|p| p.rig_node);
        let (hips, head) = (pair(HumanBone::Hips).unwrap(), pair(HumanBone::Head).unwrap());
        let feet: Vec<usize> = [HumanBone::LeftFoot, HumanBone::RightFoot].iter().filter_map(|r| pair(*r)).collect();
        assert_eq!(feet.len(), 2, "{rig_name}: both feet paired");
        // the floor: where the rig's feet and toes are in its rest pose
        let soles: Vec<usize> = report.pairs.iter().filter(|p| p.role.is_some_and(|r| r.is_foot())).map(|p| p.rig_node).collect();
        let floor = soles.iter().map(|&f| rest[f].y).fold(f32::INFINITY, f32::min);
        let low = soles.iter().flat_map(|&f| w[f].iter().map(|p| p.y)).fold(f32::INFINITY, f32::min);
        for t in 0..m.frames {
            let foot = feet.iter().map(|&f| w[f][t].y).fold(f32::INFINITY, f32::min);
            assert!(w[head][t].y > w[hips][t].y && w[hips][t].y > foot, "{rig_name}: frame {t} not upright");
        }
        println!("{rig_name}: lowest foot over the clip {:+.4} vs the rig's rest floor {:+.4} (scene units)", low, floor);
        // three.js plays what was written (its GLTFLoader + AnimationMixer vs the gltf crate's reading)
        let idx: Vec<usize> = report.pairs.iter().map(|p| p.rig_node).collect();
        if let Some(three) = three_play(&path, before, sk.fps, &idx) {
            let e3 = idx.iter().zip(&three).flat_map(|(&i, traj)| traj.iter().zip(&w[i]).map(|(a, b)| (*a - *b).length())).fold(0.0f32, f32::max);
            println!("{rig_name}: three.js playback vs the file's animation: max {:.2e} of the rig height", e3 / report.rig_height);
            assert!(e3 < 1e-4 * report.rig_height, "{rig_name}: three.js differs by {e3}");
            three_ok.push(format!("{rig_name}: three.js plays it (max {:.1e} of the height off)", e3 / report.rig_height));
        }
        assert!((low - floor).abs() < 0.02 * report.rig_height, "{rig_name}: feet leave the floor");
        let (mean, max) = report.end_effector_error.unwrap();
        let (s0, s1) = report.foot_slide.unwrap();
        table.push(format!("| {rig_name} | {} / {rig_joints} | {:.1} / {:.1} | {s0:.3} -> {s1:.3} |", report.pairs.len(), mean * 100.0, max * 100.0));
        assert!(mean < max_mean, "{rig_name}: hands and feet {:.1} % of the height away from the motion's", mean * 100.0);
        // the validator finds nothing new: the rig's own issues (RobotExpressive's weights do not sum to 1, both
        // put skinned meshes below a transformed node) stay, since its meshes and skins are not touched
        let orig_path = data.join("rigs").join(rig_name);
        if let Some(issues) = validator_issues(&[orig_path, path.clone()]) {
            let ((e0, w0, k0), (e1, w1, k1)) = (&issues[0], &issues[1]);
            let added: Vec<&String> = k1.difference(k0).take(5).collect();
            let line = format!("{rig_name}: validator errors/warnings: rig {e0}/{w0} -> retargeted {e1}/{w1}, new kinds: {added:?}");
            println!("{line}");
            assert!(added.is_empty() && (e0, w0) == (e1, w1), "the retarget changed the validator's findings: {line}");
            issue_counts.push(line);
        }
    }
    println!("{}", table.join("\n"));
    println!("{}", issue_counts.join("\n"));
    println!("{}", three_ok.join("\n"));
}

/// Damaged rig files never panic: 3000 random byte edits, truncations and JSON edits of a valid rig each give a
/// clean result or an error naming the file.
#[test]
fn damaged_rigs_give_errors_not_panics() {
    let rig = mixamo_cm_rig(20.0);
    let sk = Skeleton::jasper();
    let m = jasper_motion(8, 1);
    let mut rng = Rng(77);
    let (mut ok, mut errs) = (0, 0);
    let (json, bin) = split_glb(&rig);
    for case in 0..3000 {
        let bytes = match case % 3 {
            0 => {
                let mut b = rig.clone();
                for _ in 0..1 + rng.next_u64() % 8 {
                    let i = (rng.next_u64() as usize) % b.len();
                    b[i] = rng.next_u64() as u8;
                }
                b
            }
            1 => rig[..(rng.next_u64() as usize) % rig.len()].to_vec(),
            _ => {
                // structural JSON edits: a random node field replaced by a random value
                let mut j = json.clone();
                let n = j["nodes"].as_array().unwrap().len();
                let node = &mut j["nodes"][(rng.next_u64() as usize) % n];
                let field = ["translation", "rotation", "scale", "matrix", "children", "name"][(rng.next_u64() % 6) as usize];
                node[field] = match rng.next_u64() % 6 {
                    0 => json!([0.0, 0.0, 0.0]),
                    1 => json!([1e38, -1e38, 1e38, 1e38]),
                    2 => json!([(rng.next_u64() % 40) as usize]),
                    3 => json!("x"),
                    4 => json!([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
                    _ => Value::Null,
                };
                join_glb(&j, &bin)
            }
        };
        let r = std::panic::catch_unwind(|| retarget_glb(&bytes, "damaged.glb", &sk, &[Clip { name: "c", motion: &m }], &RetargetOptions::default()));
        match r {
            Ok(Ok((out, _))) => {
                // a rig the gltf crate reads gives a file the gltf crate reads
                if gltf::Gltf::from_slice(&bytes).is_ok() {
                    assert!(gltf::Gltf::from_slice(&out).is_ok(), "case {case}: output does not parse");
                }
                ok += 1
            }
            Ok(Err(e)) => {
                assert!(e.to_string().contains("damaged.glb"), "case {case}: the message does not name the file: {e}");
                errs += 1
            }
            Err(_) => panic!("case {case} panicked"),
        }
    }
    println!("damaged rigs: {ok} retargeted, {errs} refused with a message, 0 panics of 3000");
}

/// A VRM humanoid map (VRM 1.0 and 0.x) pairs a rig whose joint names say nothing (`bone_0`..): the result equals
/// the retarget of the same rig with Mixamo names.
#[test]
fn vrm_humanoid_map_pairs_unnamed_joints() {
    let sk = Skeleton::jasper();
    let m = jasper_motion(20, 9);
    let rig = mixamo_cm_rig(10.0);
    let (reference, _) = retarget_glb(&rig, "mixamo.glb", &sk, &[Clip { name: "c", motion: &m }], &RetargetOptions::default()).unwrap();
    let (json, bin) = split_glb(&rig);
    for version in ["1.0", "0.x"] {
        let mut j = json.clone();
        let roles = classify(&sk.joint_names, &sk.parents);
        let mut bones_1 = serde_json::Map::new();
        let mut bones_0 = Vec::new();
        for node in j["nodes"].as_array_mut().unwrap().iter_mut() {
            let name = node["name"].as_str().unwrap_or("").to_string();
            if let Some(joint) = name.strip_prefix("mixamorig:") {
                let idx = sk.joint_index(joint).unwrap();
                node["name"] = json!(format!("bone_{idx}"));
            }
        }
        for (i, node) in json["nodes"].as_array().unwrap().iter().enumerate() {
            if let Some(joint) = node["name"].as_str().and_then(|n| n.strip_prefix("mixamorig:")) {
                let role = roles[sk.joint_index(joint).unwrap()].unwrap().name();
                bones_1.insert(role.to_string(), json!({"node": i}));
                bones_0.push(json!({"bone": role, "node": i}));
            }
        }
        j["extensions"] = if version == "1.0" {
            json!({"VRMC_vrm": {"specVersion": "1.0", "humanoid": {"humanBones": bones_1}}})
        } else {
            json!({"VRM": {"humanoid": {"humanBones": bones_0}}})
        };
        let vrm = join_glb(&j, &bin);
        // without the map the same rig pairs nothing
        let mut plain = j.clone();
        plain.as_object_mut().unwrap().remove("extensions");
        let r = retarget_glb(&join_glb(&plain, &bin), "plain.glb", &sk, &[Clip { name: "c", motion: &m }], &RetargetOptions::default());
        assert!(r.is_err_and(|e| e.to_string().contains("no rig joint could be paired")), "without the map nothing pairs");
        let (out, report) = retarget_glb(&vrm, "rig.vrm", &sk, &[Clip { name: "c", motion: &m }], &RetargetOptions::default()).unwrap();
        assert_eq!(report.pairs.len(), 20, "VRM {version}");
        let (a, b) = (split_glb(&out).1, split_glb(&reference).1);
        assert_eq!(a, b, "VRM {version}: the same animation data as with Mixamo names");
        println!("VRM {version}: 20 pairs from the humanoid map, animation identical to the Mixamo-named rig's");
    }
}
