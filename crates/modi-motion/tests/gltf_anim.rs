//! Reading glTF animations as BVH motion (`modi_motion::gltf_anim`).
//!
//! Oracles: (1) this crate's own exports of known motions, whose joint world positions are the forward kinematics
//! of the motion (`fk_positions`, independent of the reader); (2) a hand-built file with every sampler kind (STEP,
//! LINEAR on a normalised-short rotation, CUBICSPLINE) under a scaled, rotated armature node, against world
//! positions composed here node by node from the keyed values; (3) the real characters of `MODI_DATA_DIR/rigs`
//! (CesiumMan, RobotExpressive: every animation), against what three.js (GLTFLoader + AnimationMixer) plays.
#![allow(clippy::needless_range_loop)]
mod common;

use common::*;
use glam::{DMat4, DQuat, DVec3};
use modi_motion::gltf_anim::read_glb_animation;
use modi_motion::{Clip, GltfFormat, GltfOptions, Ground, RestPose, fk_positions, gltf_bytes, pose::to_world};
use serde_json::{Value, json};

/// A .glb from a JSON document and a BIN chunk.
fn glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(json).unwrap();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + 8 + b.len();
    let mut out = Vec::with_capacity(total);
    out.extend(0x4654_6C67u32.to_le_bytes());
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(0x4E4F_534Au32.to_le_bytes());
    out.extend(j);
    out.extend((b.len() as u32).to_le_bytes());
    out.extend(0x004E_4942u32.to_le_bytes());
    out.extend(b);
    out
}

#[test]
fn our_exports_read_back_to_their_forward_kinematics() {
    let sk = branchy_skeleton();
    let m = random_motion(&sk, 40, 7);
    let mut worst = 0.0f32;
    for (rest, ground, anim_only) in
        [(RestPose::Raw, Ground::Raw, false), (RestPose::Standing, Ground::LowestFoot, false), (RestPose::Standing, Ground::LowestFoot, true)]
    {
        let opts = GltfOptions { rest, ground, anim_only, ..Default::default() };
        let bytes = gltf_bytes(&sk, &[Clip { name: "clip", motion: &m }], &opts, GltfFormat::Glb).unwrap();
        let anim = read_glb_animation(&bytes, "export.glb", sk.fps as f64, None).unwrap();
        assert_eq!(anim.bvh.frames, m.frames, "{rest:?} {ground:?}: frames");
        assert_eq!(anim.name, "clip");
        // the oracle: FK of the motion in the export's world frame
        let (wsk, wm) = to_world(&sk, &[&m], rest, ground).unwrap();
        let want = fk_positions(&wsk, &wm[0]).unwrap();
        let n = sk.len();
        let idx: Vec<usize> = sk.joint_names.iter().map(|j| anim.bvh.joint_index(j).unwrap_or_else(|| panic!("joint {j} read"))).collect();
        for f in 0..m.frames {
            let (p, _) = anim.bvh.world(f);
            for j in 0..n {
                let d = (p[idx[j]].as_vec3() - want[f * n + j]).length();
                worst = worst.max(d);
                assert!(d < 2e-5, "{rest:?} {ground:?} anim_only {anim_only}: frame {f} joint {}: off by {d} m", sk.joint_names[j]);
            }
        }
    }
    println!("exported clips read back: worst joint position error {worst:.2e} m (f32 storage)");
}

/// The hand-built file: an armature node (scale 0.01, +90° about X) over hip -> knee -> foot (centimetres), one
/// animation with a LINEAR hip translation, a STEP hip rotation, a CUBICSPLINE knee rotation and a LINEAR foot
/// rotation stored as normalised shorts, plus a morph-weight channel to ignore.
fn hand_built(anim: bool) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut push_f32 = |bin: &mut Vec<u8>, vals: &[f32], ty: &str, count: usize| -> usize {
        let off = bin.len();
        for v in vals {
            bin.extend(v.to_le_bytes());
        }
        views.push(json!({"buffer": 0, "byteOffset": off, "byteLength": vals.len() * 4}));
        let mut a = json!({"bufferView": views.len() - 1, "componentType": 5126, "count": count, "type": ty});
        if ty == "SCALAR" {
            a["min"] = json!([vals.iter().cloned().fold(f32::INFINITY, f32::min)]);
            a["max"] = json!([vals.iter().cloned().fold(f32::NEG_INFINITY, f32::max)]);
        }
        accessors.push(a);
        accessors.len() - 1
    };
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let t01 = push_f32(&mut bin, &[0.0, 1.0], "SCALAR", 2);
    let t0h = push_f32(&mut bin, &[0.0, 0.5], "SCALAR", 2);
    let hip_t = push_f32(&mut bin, &[0.0, 100.0, 0.0, 10.0, 100.0, 0.0], "VEC3", 2);
    let hip_r = push_f32(&mut bin, &[0.0, 0.0, 0.0, 1.0, 0.0, h, 0.0, h], "VEC4", 2);
    // cubic: (in-tangent, value, out-tangent) per key, zero tangents
    let knee_r = push_f32(
        &mut bin,
        &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, h, 0.0, 0.0, h, 0.0, 0.0, 0.0, 0.0],
        "VEC4",
        6,
    );
    let weights = push_f32(&mut bin, &[0.0, 1.0], "SCALAR", 2);
    // foot rotation as normalised shorts: identity, then +90° about Z
    let off = bin.len();
    let q = |x: f32| (x * 32767.0).round() as i16;
    for v in [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h] {
        bin.extend(q(v).to_le_bytes());
    }
    views.push(json!({"buffer": 0, "byteOffset": off, "byteLength": 16}));
    accessors.push(json!({"bufferView": views.len() - 1, "componentType": 5122, "normalized": true, "count": 2, "type": "VEC4"}));
    let foot_r = accessors.len() - 1;
    let mut doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [
            {"name": "Armature", "scale": [0.01, 0.01, 0.01], "rotation": [h, 0.0, 0.0, h], "children": [1]},
            {"name": "hip", "translation": [0.0, 100.0, 0.0], "children": [2]},
            {"name": "knee", "translation": [0.0, -50.0, 0.0], "children": [3]},
            {"name": "foot", "translation": [0.0, -45.0, 0.0]}
        ],
        "skins": [{"joints": [1, 2, 3]}],
        "buffers": [{"byteLength": bin.len().div_ceil(4) * 4}],
        "bufferViews": views,
        "accessors": accessors,
    });
    if anim {
        doc["animations"] = json!([{
            "name": "test",
            "samplers": [
                {"input": t01, "output": hip_t},
                {"input": t0h, "output": hip_r, "interpolation": "STEP"},
                {"input": t01, "output": knee_r, "interpolation": "CUBICSPLINE"},
                {"input": t01, "output": foot_r},
                {"input": t01, "output": weights}
            ],
            "channels": [
                {"sampler": 0, "target": {"node": 1, "path": "translation"}},
                {"sampler": 1, "target": {"node": 1, "path": "rotation"}},
                {"sampler": 2, "target": {"node": 2, "path": "rotation"}},
                {"sampler": 3, "target": {"node": 3, "path": "rotation"}},
                {"sampler": 4, "target": {"node": 3, "path": "weights"}}
            ]
        }]);
    }
    glb(&doc, &bin)
}

#[test]
fn every_sampler_kind_matches_hand_composed_positions() {
    let bytes = hand_built(true);
    let anim = read_glb_animation(&bytes, "hand.glb", 2.0, None).unwrap();
    assert_eq!(anim.bvh.frames, 3, "1 s at 2 fps");
    assert!(anim.messages.iter().any(|m| m.contains("1 morph-target weight channel(s) ignored")), "{:?}", anim.messages);
    assert_eq!(anim.nodes, vec![1, 2, 3]);
    // the expected pose at t = 0, 0.5, 1, composed node by node
    let deg = |d: f64| d.to_radians();
    let arm = DMat4::from_scale_rotation_translation(DVec3::splat(0.01), DQuat::from_rotation_x(deg(90.0)), DVec3::ZERO);
    let mut worst = 0.0f64;
    for (f, t) in [0.0f64, 0.5, 1.0].into_iter().enumerate() {
        let hip_t = DVec3::new(10.0 * t, 100.0, 0.0);
        let hip_r = if t >= 0.5 { DQuat::from_rotation_y(deg(90.0)) } else { DQuat::IDENTITY };
        // Hermite with zero tangents: h00 · identity + h01 · q90, normalised
        let h01 = -2.0 * t * t * t + 3.0 * t * t;
        let knee_r =
            if t == 0.0 { DQuat::IDENTITY } else { DQuat::from_rotation_x(2.0 * (h01 * deg(45.0).sin()).atan2((1.0 - h01) + h01 * deg(45.0).cos())) };
        let foot_r = DQuat::from_rotation_z(deg(90.0 * t));
        let hip = arm * DMat4::from_rotation_translation(hip_r, hip_t);
        let knee = hip * DMat4::from_rotation_translation(knee_r, DVec3::new(0.0, -50.0, 0.0));
        let foot = knee * DMat4::from_rotation_translation(foot_r, DVec3::new(0.0, -45.0, 0.0));
        let (p, r) = anim.bvh.world(f);
        for (k, m) in [hip, knee, foot].iter().enumerate() {
            let d = (p[k] - m.w_axis.truncate()).length();
            worst = worst.max(d);
            assert!(d < 1e-6, "t = {t}: joint {k} at {:?}, expected {:?}", p[k], m.w_axis.truncate());
        }
        // world rotation relative to rest: foot's is the whole chain's minus the rest chain's
        let rest_foot = DQuat::from_rotation_x(deg(90.0));
        let want = (arm.to_scale_rotation_translation().1 * hip_r * knee_r * foot_r) * rest_foot.inverse();
        let a = (r[2] * want.inverse()).normalize();
        assert!(a.w.abs() > 1.0 - 2e-9, "t = {t}: foot world rotation off by {:.2e} rad (short quantisation)", 2.0 * a.w.abs().acos());
    }
    println!("hand-built file: worst joint position error {worst:.2e} m");
}

#[test]
fn bad_files_are_refused_naming_the_file_and_the_problem() {
    let err = read_glb_animation(&hand_built(false), "still.glb", 30.0, None).unwrap_err().to_string();
    assert!(err.contains("still.glb") && err.contains("no animations"), "{err}");
    let err = read_glb_animation(&hand_built(true), "hand.glb", 30.0, Some("Run")).unwrap_err().to_string();
    assert!(err.contains("hand.glb") && err.contains("no animation \"Run\"") && err.contains("0: \"test\""), "{err}");
    // by index works
    assert_eq!(read_glb_animation(&hand_built(true), "hand.glb", 30.0, Some("0")).unwrap().name, "test");
    // an accessor that runs past its buffer view
    let bytes = hand_built(true);
    let (mut json, bin) = split(&bytes);
    json["accessors"][2]["count"] = json!(1_000_000_000u64);
    let err = read_glb_animation(&glb(&json, &bin), "long.glb", 30.0, None).unwrap_err().to_string();
    assert!(err.contains("long.glb") && err.contains("accessor 2 needs bytes up to"), "{err}");
    // key times that go backwards
    let (mut json, mut bin) = split(&bytes);
    let off = json["bufferViews"][0]["byteOffset"].as_u64().unwrap() as usize;
    bin[off..off + 4].copy_from_slice(&2.0f32.to_le_bytes());
    json["asset"]["generator"] = json!("test");
    let err = read_glb_animation(&glb(&json, &bin), "back.glb", 30.0, None).unwrap_err().to_string();
    assert!(err.contains("back.glb") && err.contains("key times are not increasing"), "{err}");
    // absurd durations are refused before anything is allocated
    let (json, mut bin) = split(&bytes);
    bin[off + 4..off + 8].copy_from_slice(&1.0e9f32.to_le_bytes());
    let err = read_glb_animation(&glb(&json, &bin), "huge.glb", 30.0, None).unwrap_err().to_string();
    assert!(err.contains("huge.glb") && err.contains("at most"), "{err}");
    // not a glb at all
    let err = read_glb_animation(b"{\"asset\":{}}", "text.glb", 30.0, None).unwrap_err().to_string();
    assert!(err.contains("text.glb") && err.contains("magic"), "{err}");
}

fn split(bytes: &[u8]) -> (Value, Vec<u8>) {
    let jl = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json: Value = serde_json::from_slice(&bytes[20..20 + jl]).unwrap();
    let bl = u32::from_le_bytes(bytes[20 + jl..24 + jl].try_into().unwrap()) as usize;
    (json, bytes[28 + jl..28 + jl + bl].to_vec())
}

#[test]
fn real_characters_read_as_three_js_plays_them() {
    let Some(data) = data_dir() else {
        assert!(std::env::var_os("CI").is_none(), "CI needs MODI_DATA_DIR for the real-rig animation test");
        eprintln!("\n!!!!!!!! SKIPPING the real-rig animation test: MODI_DATA_DIR not set !!!!!!!!\n");
        return;
    };
    let fps = 30.0;
    let mut compared = 0usize;
    let mut table = Vec::new();
    for rig in ["CesiumMan.glb", "RobotExpressive.glb"] {
        let path = data.join("rigs").join(rig);
        let bytes = std::fs::read(&path).unwrap();
        let first = read_glb_animation(&bytes, rig, fps, None).unwrap();
        for a in 0..first.animations.len() {
            let anim = read_glb_animation(&bytes, rig, fps, Some(&a.to_string())).unwrap();
            let Some(three) = three_play(&path, a, fps as f32, &anim.nodes) else { return };
            let frames = three[0].len().min(anim.bvh.frames);
            assert!(three[0].len().abs_diff(anim.bvh.frames) <= 1, "{rig} {}: {} vs {} frames", anim.name, three[0].len(), anim.bvh.frames);
            let height = {
                let (p, _) = anim.bvh.world(0);
                let ys: Vec<f64> = p.iter().map(|v| v.y).collect();
                ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - ys.iter().cloned().fold(f64::INFINITY, f64::min)
            };
            let mut worst = 0.0f64;
            for f in 0..frames {
                let (p, _) = anim.bvh.world(f);
                for (k, tp) in three.iter().enumerate() {
                    worst = worst.max((p[k] - tp[f].as_dvec3()).length());
                }
                compared += 1;
            }
            table.push(format!(
                "{rig} {:?}: {} joints, {frames} frames, worst {:.2e} m ({:.1e} of its height)",
                anim.name,
                anim.nodes.len(),
                worst,
                worst / height
            ));
            assert!(worst < 1e-4 * height.max(0.1), "{rig} {}: joints off what three.js plays by {worst} m", anim.name);
        }
    }
    println!("{}", table.join("\n"));
    assert!(compared > 100, "compared {compared} frames");
}

#[test]
fn position_channels_on_the_root_and_moving_joints_dropped() {
    // 3 joints, 1 s at 30 fps: the root has positions + rotations, the rigid knee and foot rotations only
    let anim = read_glb_animation(&hand_built(true), "hand.glb", 30.0, None).unwrap();
    let channels: Vec<usize> = anim.bvh.joints.iter().map(|j| j.channels.len()).collect();
    assert_eq!((channels, anim.bvh.frames, anim.bvh.values.len()), (vec![6, 3, 3], 31, 31 * 12));
    // the knee's translation animated (an IK-style joint): it and the foot below it are dropped, and said so
    let bytes = hand_built(true);
    let (mut json, bin) = split(&bytes);
    json["animations"][0]["channels"][0]["target"]["node"] = json!(2);
    let anim = read_glb_animation(&glb(&json, &bin), "ik.glb", 30.0, None).unwrap();
    assert_eq!(anim.nodes, vec![1]);
    assert!(anim.messages.iter().any(|m| m.contains("dropped with the 1 joint(s) below them: knee")), "{:?}", anim.messages);
    // a still armature bone above a moving hip (RobotExpressive's "Bone" over "Body"): the hip becomes the root
    let (mut json, bin) = split(&bytes);
    json["nodes"][0]["children"] = json!([4]);
    json["nodes"].as_array_mut().unwrap().push(json!({"name": "Bone", "children": [1]}));
    json["skins"][0]["joints"] = json!([4, 1, 2, 3]);
    json["animations"][0]["channels"].as_array_mut().unwrap().retain(|c| c["target"]["node"] != json!(1) || c["target"]["path"] == "translation");
    let anim = read_glb_animation(&glb(&json, &bin), "armature.glb", 30.0, None).unwrap();
    assert_eq!(anim.nodes, vec![1, 2, 3], "{:?}", anim.messages);
    assert!(anim.messages.iter().any(|m| m.contains("\"hip\" carries the skeleton")), "{:?}", anim.messages);
}
