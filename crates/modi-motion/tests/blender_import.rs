//! Blender imports what modi-motion writes: BVH (official Jasper layout in cm, generic layout in m) through
//! Blender's BVH importer and skinned .glb through its glTF importer; bone head positions at every frame match FK
//! of the source motion (lifted onto the floor, as the writers place it), and the standing bind pose survives the
//! import (rest bone heads = the writer's rest pose). Needs the `blender` binary (installed by
//! `scripts/install-deps.sh`): skips loudly without it, fails in CI.
mod common;

use common::*;
use modi_motion::bvh::{BvhLayout, BvhWriteOptions, write_bvh};
use modi_motion::{Clip, GltfOptions, Motion, Skeleton, fk_positions, write_gltf};
use serde_json::json;
use std::process::Command;

/// Joint trajectories as the writers place them: FK of the motion lifted onto the floor (lowest foot at y = 0).
fn expected(skel: &Skeleton, m: &Motion, skip: &[&str]) -> serde_json::Value {
    let lift = glam::Vec3::Y * -modi_motion::pose::ground_offset(skel, m).unwrap();
    let fk: Vec<glam::Vec3> = fk_positions(skel, m).unwrap().into_iter().map(|p| p + lift).collect();
    let n = skel.len();
    let mut map = serde_json::Map::new();
    for (j, name) in skel.joint_names.iter().enumerate() {
        if skip.contains(&name.as_str()) {
            continue;
        }
        let traj: Vec<[f32; 3]> = (0..m.frames).map(|t| fk[t * n + j].to_array()).collect();
        map.insert(name.clone(), json!(traj));
    }
    serde_json::Value::Object(map)
}

/// The bind pose the writers give a skeleton: its standing rest pose on the floor.
fn expected_rest(skel: &Skeleton, skip: &[&str]) -> serde_json::Value {
    let rest = modi_motion::pose::rebind_skeleton(skel, &modi_motion::pose::standing_rest(skel)).rest_positions();
    let mut map = serde_json::Map::new();
    for (j, name) in skel.joint_names.iter().enumerate() {
        if !skip.contains(&name.as_str()) {
            map.insert(name.clone(), json!(rest[j].to_array()));
        }
    }
    serde_json::Value::Object(map)
}

#[test]
fn blender_imports_bvh_and_gltf() {
    if !Command::new("blender").arg("--version").output().map(|o| o.status.success()).unwrap_or(false) {
        assert!(std::env::var_os("CI").is_none(), "CI needs the `blender` binary (bash scripts/install-deps.sh)");
        eprintln!("\n!!!!!!!! SKIPPING the Blender import check: no `blender` binary (set CI=1 to make this a failure) !!!!!!!!\n");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let js = Skeleton::jasper();
    let jm = random_motion(&js, 24, 41);
    let bs = branchy_skeleton();
    let bm = random_motion(&bs, 24, 42);
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    write_bvh(dir.path().join("jasper_official.bvh").as_path(), &js, &jm, &BvhWriteOptions::default()).unwrap();
    let generic = BvhWriteOptions { layout: BvhLayout::Generic, unit_m: 1.0, ..Default::default() };
    write_bvh(dir.path().join("branchy_generic_m.bvh").as_path(), &bs, &bm, &generic).unwrap();
    write_gltf(dir.path().join("jasper.glb").as_path(), &js, &[Clip { name: "a", motion: &jm }], &GltfOptions::default()).unwrap();
    write_gltf(dir.path().join("branchy.glb").as_path(), &bs, &[Clip { name: "a", motion: &bm }], &GltfOptions::default()).unwrap();
    // the official layout's leaves are End Sites (bone tails in Blender, not bones)
    let leaves = ["Head", "LeftHand", "RightHand", "LeftFoot", "RightFoot"];
    let spec = json!({"files": [
        {"path": p("jasper_official.bvh"), "kind": "bvh", "scale": 0.01, "fps": 30.0, "positions": expected(&js, &jm, &leaves),
         "rest": expected_rest(&js, &leaves)},
        {"path": p("branchy_generic_m.bvh"), "kind": "bvh", "scale": 1.0, "fps": 30.0, "positions": expected(&bs, &bm, &[])},
        {"path": p("jasper.glb"), "kind": "gltf", "scale": 1.0, "fps": 30.0, "positions": expected(&js, &jm, &[]),
         "rest": expected_rest(&js, &[])},
        {"path": p("branchy.glb"), "kind": "gltf", "scale": 1.0, "fps": 30.0, "positions": expected(&bs, &bm, &[])},
    ]});
    // a real character with the motion retargeted onto it (only the new animation, so Blender's active action is it)
    let mut spec = spec;
    if let Some(data) = data_dir() {
        let rig = std::fs::read(data.join("rigs/CesiumMan.glb")).unwrap();
        let opts = modi_motion::retarget::RetargetOptions { drop_existing_animations: true, ..Default::default() };
        let r = modi_motion::retarget::Retargeter::new(&rig, "CesiumMan.glb", &js, &opts).unwrap();
        let clip = r.animate(&jm).unwrap();
        let (bytes, _) = r.write_glb(&[Clip { name: "walk", motion: &jm }]).unwrap();
        std::fs::write(dir.path().join("cesium_retargeted.glb"), bytes).unwrap();
        let k = r.joint_names().len();
        let mut map = serde_json::Map::new();
        for (j, name) in r.joint_names().iter().enumerate() {
            let traj: Vec<[f32; 3]> = (0..clip.frames).map(|t| clip.joint_positions[t * k + j].to_array()).collect();
            map.insert(name.clone(), json!(traj));
        }
        spec["files"]
            .as_array_mut()
            .unwrap()
            .push(json!({"path": p("cesium_retargeted.glb"), "kind": "gltf", "scale": 1.0, "fps": 30.0, "positions": map}));
    } else {
        assert!(std::env::var_os("CI").is_none(), "CI needs MODI_DATA_DIR for the retargeted-rig Blender check");
        eprintln!("\n!!!!!!!! SKIPPING the retargeted CesiumMan in Blender: MODI_DATA_DIR not set !!!!!!!!\n");
    }
    let spec_path = dir.path().join("expected.json");
    std::fs::write(&spec_path, serde_json::to_vec(&spec).unwrap()).unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/blender/check_import.py");
    let out = Command::new("blender").args(["-b", "--factory-startup", "--python"]).arg(&script).arg("--").arg(&spec_path).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let results: Vec<serde_json::Value> =
        text.lines().filter_map(|l| l.strip_prefix("MODI_RESULT ")).map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(results.len(), spec["files"].as_array().unwrap().len(), "blender output:\n{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for r in &results {
        println!(
            "Blender import {}: max error {:.2e} m over {} joints (missing {})",
            r["path"],
            r["max_err_m"].as_f64().unwrap_or(f64::NAN),
            r["joints"],
            r["missing"]
        );
        assert!(r["missing"].as_array().unwrap().is_empty(), "{r}");
        assert!(r["max_err_m"].as_f64().unwrap() <= 1e-4, "{r}");
        if r["rest_joints"].as_u64().unwrap_or(0) > 0 {
            println!("  rest pose in Blender: max error {:.2e} m over {} bones", r["rest_err_m"].as_f64().unwrap(), r["rest_joints"]);
            assert!(r["rest_err_m"].as_f64().unwrap() <= 1e-4, "the standing bind pose did not survive the import: {r}");
        }
    }
}
