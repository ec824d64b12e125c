//! End-to-end tests of the motion commands: every glTF the CLI writes passes the Khronos validator (0 errors,
//! 0 warnings), BVH written by `sample` re-imports to the same joint positions as `export --format positions`, and
//! bad input fails with a message and no output.

use std::path::PathBuf;
use std::process::Command;

mod common;
use common::{modi, repo, small_model as model};

/// Runs the Khronos validator; required when `CI` is set, else skipped loudly if node or the package is missing.
fn validate(files: &[PathBuf]) {
    let script = repo().join("tests/gltf-validator/validate.mjs");
    let installed = repo().join("tests/gltf-validator/node_modules/gltf-validator").exists();
    let node = Command::new("node").arg("--version").output().is_ok();
    if !(installed && node) {
        assert!(std::env::var_os("CI").is_none(), "CI is set but node / gltf-validator is missing (scripts/install-deps.sh)");
        eprintln!("SKIPPED glTF validation: node or tests/gltf-validator/node_modules missing (run scripts/install-deps.sh)");
        return;
    }
    let out = Command::new("node").arg(&script).args(files).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    println!("{text}");
    assert!(out.status.success(), "validator reported problems:\n{text}");
    assert_eq!(text.matches("errors=0 warnings=0").count(), files.len(), "{text}");
}

#[test]
fn sample_mix_interpolate_crowd_write_valid_gltf() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let m = model();
    let (ok, out, err) = modi(&["sample", "--model", &m, "--count", "2", "--seed", "3", "--crowd", "4", "--backend", "cpu", "--out-dir", d]);
    assert!(ok, "{err}");
    assert_eq!(out.lines().count(), 3, "{out}");
    let (ok, _, err) = modi(&[
        "sample",
        "--model",
        &m,
        "--count",
        "3",
        "--one-file",
        "--anim-only",
        "--prefix",
        "mixamorig:",
        "--format",
        "gltf",
        "--backend",
        "cpu",
        "--out-dir",
        d,
    ]);
    assert!(ok, "{err}");
    let (ok, _, err) = modi(&["mix", "--model", &m, "--coarse", "1", "--fine", "2", "--inject-index", "5", "--backend", "cpu", "--out-dir", d]);
    assert!(ok, "{err}");
    let (ok, _, err) = modi(&["interpolate", "--model", &m, "--from", "1", "--steps", "3", "--one-file", "--backend", "cpu", "--out-dir", d]);
    assert!(ok, "{err}");
    let mut files: Vec<PathBuf> =
        std::fs::read_dir(d).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|e| e == "glb" || e == "gltf")).collect();
    files.sort();
    assert_eq!(files.len(), 6, "{files:?}");
    // The multi-clip file has one animation per motion.
    let doc = gltf::Gltf::open(dir.path().join("samples.gltf")).unwrap();
    assert_eq!(doc.animations().count(), 3);
    // Every joint node carries the prefix (the wrapper node "Character" is not a joint).
    assert!(doc.nodes().filter(|n| n.name() != Some("Character")).all(|n| n.name().unwrap().starts_with("mixamorig:")));
    assert!(doc.nodes().any(|n| n.name() == Some("mixamorig:LeftFoot")));
    assert_eq!(doc.meshes().count(), 0, "anim-only writes no mesh");
    validate(&files);
}

#[test]
fn sampled_bvh_reimports_to_the_same_positions() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = model();
    let (ok, _, err) =
        modi(&["sample", "--model", &m, "--count", "1", "--seed", "5", "--format", "bvh", "--backend", "cpu", "--out-dir", d.to_str().unwrap()]);
    assert!(ok, "{err}");
    let (ok, _, err) = modi(&["generate", "--model", &m, "--seed", "5", "--backend", "cpu", "--out", d.join("raw.npy").to_str().unwrap()]);
    assert!(ok, "{err}");
    let (ok, _, err) = modi(&[
        "export",
        "--model",
        &m,
        "--input",
        d.join("raw.npy").to_str().unwrap(),
        "--format",
        "positions",
        "--out",
        d.join("p_model.npy").to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (ok, _, err) =
        modi(&["export", "--input", d.join("modi_5.bvh").to_str().unwrap(), "--format", "positions", "--out", d.join("p_bvh.npy").to_str().unwrap()]);
    assert!(ok, "{err}");
    let a = modi::npy::read(&d.join("p_model.npy")).unwrap();
    let b = modi::npy::read(&d.join("p_bvh.npy")).unwrap();
    assert_eq!(a.shape, [1, 64, 20, 3]);
    assert_eq!(a.shape, b.shape);
    let e = a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    println!("sample --format bvh -> BVH import -> FK vs FK of the raw output: max {e:.2e} m");
    assert!(e < 1e-4, "max error {e} m");
}

#[test]
fn motion_commands_reject_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = model();
    // Raw motions of the wrong shape for the model.
    modi::npy::write(&d.join("bad.npy"), &[1, 4, 20, 64], &vec![0.1; 4 * 20 * 64]).unwrap();
    let (ok, _, err) = modi(&[
        "export",
        "--model",
        &m,
        "--input",
        d.join("bad.npy").to_str().unwrap(),
        "--format",
        "glb",
        "--out",
        d.join("x.glb").to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("bad.npy") && err.contains("(B, 4, 23, 64)"), "{err}");
    // A malformed BVH: a motion row with a missing value.
    let bvh = "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n JOINT Leg\n {\n  OFFSET 0 -40 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 -40 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333333\n0 90 0 0 0 0 0 0 0\n0 90 0 0 0 0 0 0\n";
    std::fs::write(d.join("broken.bvh"), bvh).unwrap();
    let (ok, _, err) =
        modi(&["export", "--input", d.join("broken.bvh").to_str().unwrap(), "--format", "glb", "--out", d.join("y.glb").to_str().unwrap()]);
    assert!(!ok && err.contains("broken.bvh:20:") && err.contains("8 values"), "{err}");
    assert!(!d.join("x.glb").exists() && !d.join("y.glb").exists());
}
