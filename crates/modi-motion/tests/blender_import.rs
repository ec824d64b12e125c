//! Blender imports what modi-motion writes: BVH (official Jasper layout in cm, generic layout in m) through
//! Blender's BVH importer and skinned .glb through its glTF importer; bone head positions at every frame match FK
//! of the source motion. Runs only where the `blender` binary exists (skips loudly otherwise, also in CI).
mod common;

use common::*;
use modi_motion::bvh::{BvhLayout, BvhWriteOptions, write_bvh};
use modi_motion::{Clip, GltfOptions, Motion, Skeleton, fk_positions, write_gltf};
use serde_json::json;
use std::process::Command;

fn expected(skel: &Skeleton, m: &Motion, skip: &[&str]) -> serde_json::Value {
    let fk = fk_positions(skel, m).unwrap();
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

#[test]
fn blender_imports_bvh_and_gltf() {
    if !Command::new("blender").arg("--version").output().map(|o| o.status.success()).unwrap_or(false) {
        eprintln!("\n!!!!!!!! SKIPPING the Blender import check: no `blender` binary !!!!!!!!\n");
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
        {"path": p("jasper_official.bvh"), "kind": "bvh", "scale": 0.01, "fps": 30.0, "positions": expected(&js, &jm, &leaves)},
        {"path": p("branchy_generic_m.bvh"), "kind": "bvh", "scale": 1.0, "fps": 30.0, "positions": expected(&bs, &bm, &[])},
        {"path": p("jasper.glb"), "kind": "gltf", "scale": 1.0, "fps": 30.0, "positions": expected(&js, &jm, &[])},
        {"path": p("branchy.glb"), "kind": "gltf", "scale": 1.0, "fps": 30.0, "positions": expected(&bs, &bm, &[])},
    ]});
    let spec_path = dir.path().join("expected.json");
    std::fs::write(&spec_path, serde_json::to_vec(&spec).unwrap()).unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/blender/check_import.py");
    let out = Command::new("blender")
        .args(["-b", "--factory-startup", "--python"])
        .arg(&script)
        .arg("--")
        .arg(&spec_path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let results: Vec<serde_json::Value> =
        text.lines().filter_map(|l| l.strip_prefix("MODI_RESULT ")).map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(results.len(), 4, "blender output:\n{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for r in &results {
        println!("Blender import {}: max error {:.2e} m over {} joints (missing {})", r["path"], r["max_err_m"].as_f64().unwrap_or(f64::NAN), r["joints"], r["missing"]);
        assert!(r["missing"].as_array().unwrap().is_empty(), "{r}");
        assert!(r["max_err_m"].as_f64().unwrap() <= 1e-4, "{r}");
    }
}
