//! `modi export --rig`: generated motion put onto real characters from `MODI_DATA_DIR/rigs`; the output keeps the
//! character (meshes, skins, materials, its animations) and adds the motion, the command prints the pairing, bad
//! maps fail with a message naming the file and no output, and `--format positions` stands on the floor.

use std::path::{Path, PathBuf};

mod common;
use common::{modi, repo, small_model as model};

fn rigs() -> Option<PathBuf> {
    let d = std::env::var_os("MODI_DATA_DIR").map(PathBuf::from);
    match d {
        Some(d) => Some(if d.is_absolute() { d } else { repo().join(d) }.join("rigs")),
        None => {
            assert!(std::env::var_os("CI").is_none(), "CI needs MODI_DATA_DIR for the --rig tests");
            eprintln!("\n!!!!!!!! SKIPPING the --rig CLI tests: MODI_DATA_DIR not set !!!!!!!!\n");
            None
        }
    }
}

#[test]
fn export_onto_real_rigs() {
    let Some(rigs) = rigs() else { return };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = model();
    let (ok, _, err) =
        modi(&["sample", "--model", &m, "--count", "2", "--seed", "11", "--format", "npy", "--backend", "cpu", "--out-dir", d.to_str().unwrap()]);
    assert!(ok, "{err}");
    for rig in ["CesiumMan.glb", "RobotExpressive.glb"] {
        let out = d.join(format!("on_{rig}"));
        let (ok, stdout, err) = modi(&[
            "export",
            "--model",
            &m,
            "--input",
            d.join("samples.npy").to_str().unwrap(),
            "--rig",
            rigs.join(rig).to_str().unwrap(),
            "--format",
            "glb",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(ok, "{rig}: {err}");
        println!("{rig}:\n{err}");
        assert!(err.contains("joint pair(s)") && err.contains("<- Hips") && err.contains("[leftUpperLeg]"), "{rig}: pairing not printed:\n{err}");
        assert_eq!(stdout.trim(), out.to_str().unwrap());
        let before = gltf::Gltf::open(rigs.join(rig)).unwrap();
        let after = gltf::Gltf::open(&out).unwrap();
        assert_eq!(after.animations().count(), before.animations().count() + 2, "{rig}: one new animation per motion");
        assert_eq!(after.meshes().count(), before.meshes().count());
        assert_eq!(after.skins().count(), before.skins().count());
        let names: Vec<&str> = after.animations().filter_map(|a| a.name()).collect();
        let stem = rig.trim_end_matches(".glb");
        for k in 0..2 {
            assert!(names.contains(&format!("on_{stem}_{k}").as_str()), "{rig}: animation on_{stem}_{k} missing in {names:?}");
        }
    }
    // --drop-animations keeps only the new clips; a map can leave a joint at rest
    let map = d.join("map.json");
    std::fs::write(&map, r#"{"Skeleton_neck_joint_2": null, "Skeleton_arm_joint_L__2_": "leftHand"}"#).unwrap();
    let out = d.join("cesium_mapped.glb");
    let (ok, _, err) = modi(&[
        "export",
        "--model",
        &m,
        "--input",
        d.join("samples.npy").to_str().unwrap(),
        "--rig",
        rigs.join("CesiumMan.glb").to_str().unwrap(),
        "--map",
        map.to_str().unwrap(),
        "--drop-animations",
        "--format",
        "glb",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(err.contains("rig joints at rest: Skeleton_neck_joint_2"), "{err}");
    assert_eq!(gltf::Gltf::open(&out).unwrap().animations().count(), 2);
    // bad maps and formats: a message naming the problem, no output
    std::fs::write(&map, r#"{"no_such_joint": "leftHand"}"#).unwrap();
    let bad = d.join("bad.glb");
    let (ok, _, err) = modi(&[
        "export",
        "--model",
        &m,
        "--input",
        d.join("samples.npy").to_str().unwrap(),
        "--rig",
        rigs.join("CesiumMan.glb").to_str().unwrap(),
        "--map",
        map.to_str().unwrap(),
        "--format",
        "glb",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("no_such_joint") && err.contains("not a joint of this rig"), "{err}");
    std::fs::write(&map, r#"{"Skeleton_neck_joint_2": "tail"}"#).unwrap();
    let (ok, _, err) = modi(&[
        "export",
        "--model",
        &m,
        "--input",
        d.join("samples.npy").to_str().unwrap(),
        "--rig",
        rigs.join("CesiumMan.glb").to_str().unwrap(),
        "--map",
        map.to_str().unwrap(),
        "--format",
        "glb",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("\"tail\" is neither a motion joint"), "{err}");
    let (ok, _, err) = modi(&[
        "export",
        "--model",
        &m,
        "--input",
        d.join("samples.npy").to_str().unwrap(),
        "--rig",
        rigs.join("CesiumMan.glb").to_str().unwrap(),
        "--format",
        "bvh",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("--format glb"), "{err}");
    let not_glb = d.join("not_a_rig.glb");
    std::fs::write(&not_glb, b"{\"asset\": {}}").unwrap();
    let (ok, _, err) = modi(&[
        "export",
        "--model",
        &m,
        "--input",
        d.join("samples.npy").to_str().unwrap(),
        "--rig",
        not_glb.to_str().unwrap(),
        "--format",
        "glb",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("not_a_rig.glb") && err.contains("not a binary glTF"), "{err}");
    assert!(!bad.exists(), "no output on failure");
}

#[test]
fn exported_positions_stand_on_the_floor() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = model();
    let (ok, _, err) =
        modi(&["sample", "--model", &m, "--count", "3", "--seed", "2", "--format", "npy", "--backend", "cpu", "--out-dir", d.to_str().unwrap()]);
    assert!(ok, "{err}");
    let read = |ground: &str| {
        let p = d.join(format!("pos_{ground}.npy"));
        let (ok, _, err) = modi(&[
            "export",
            "--model",
            &m,
            "--input",
            d.join("samples.npy").to_str().unwrap(),
            "--format",
            "positions",
            "--ground",
            ground,
            "--out",
            p.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
        modi::npy::read(&p).unwrap()
    };
    let (floor, raw) = (read("lowest-foot"), read("raw"));
    let [b, t, j, _] = floor.shape[..] else { panic!("{:?}", floor.shape) };
    assert_eq!(floor.shape, raw.shape);
    let model = modi::Model::load(Path::new(&m)).unwrap();
    let sk = modi::motion::skeleton_of(&model.meta).unwrap();
    for k in 0..b {
        let lowest = |a: &[f32]| {
            (0..t).flat_map(|f| sk.foot_joints.iter().map(move |&fj| ((k * t + f) * j + fj) * 3 + 1)).map(|i| a[i]).fold(f32::INFINITY, f32::min)
        };
        let (low, low_raw) = (lowest(&floor.data), lowest(&raw.data));
        println!("motion {k}: lowest foot at y = {low:+.2e} m (raw decoded root: {low_raw:+.4} m)");
        assert!(low.abs() < 0.02, "lowest foot at {low} m");
        // the same motion, lifted as a whole
        let range = k * t * j * 3..(k + 1) * t * j * 3;
        for (i, (a, r)) in floor.data[range.clone()].iter().zip(&raw.data[range]).enumerate() {
            let want = if i % 3 == 1 { r - low_raw } else { *r };
            assert!((a - want).abs() < 1e-5, "motion {k} value {i}: {a} vs raw {r} lifted by {}", -low_raw);
        }
    }
}
