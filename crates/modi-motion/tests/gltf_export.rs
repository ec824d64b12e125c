//! glTF export: every file the suite writes is checked by the Khronos glTF-Validator (0 errors, 0 warnings) and read
//! back with the `gltf` crate; world positions sampled at every frame match FK of the source within 1e-5 m.
#![allow(clippy::needless_range_loop)]
mod common;

use common::*;
use glam::{Mat4, Vec3};
use modi_motion::gltf::crowd_position;
use modi_motion::{BranchMode, Clip, GltfOptions, Motion, MotionCodec, Skeleton, fk_positions, write_crowd_gltf, write_gltf};
use std::path::PathBuf;

const TOL_M: f32 = 1e-5;

/// Max distance between the glTF's sampled joints (character `k`, name suffix) and FK of `m`, plus crowd offset.
fn round_trip_error(l: &Loaded, anim: usize, skel: &Skeleton, m: &Motion, prefix: &str, k: usize, crowd: usize) -> f32 {
    let w = sample_world(l, anim, skel.fps);
    let fk = fk_positions(skel, m).unwrap();
    // the writer puts each clip on the floor: its lowest foot joint at y = 0
    let lift = Vec3::Y * -modi_motion::pose::ground_offset(skel, m).unwrap();
    let off = crowd_position(k, crowd, GltfOptions::default().crowd_spacing_m) + lift;
    let suffix = if k == 0 { String::new() } else { format!(".{k:03}") };
    let n = skel.len();
    let mut err = 0.0f32;
    for (j, name) in skel.joint_names.iter().enumerate() {
        let got = w.get(&format!("{prefix}{name}{suffix}")).unwrap_or_else(|| panic!("node {prefix}{name}{suffix} missing"));
        assert_eq!(got.len(), m.frames);
        for t in 0..m.frames {
            err = err.max((got[t] - (fk[t * n + j] + off)).length());
        }
    }
    err
}

/// Inverse bind matrices are the inverses of the rest-pose world transforms; weights sum to 1.
fn check_skins(l: &Loaded) {
    let doc = &l.doc;
    let rest = rest_world_matrices(doc);
    let world = |i: usize| rest[i];
    let mut skins = 0;
    for skin in doc.skins() {
        skins += 1;
        let ibm: Vec<Mat4> = skin.reader(|_| Some(&l.buf[..])).read_inverse_bind_matrices().unwrap().map(|m| Mat4::from_cols_array_2d(&m)).collect();
        for (j, joint) in skin.joints().enumerate() {
            let d = (ibm[j] * world(joint.index()) - Mat4::IDENTITY).to_cols_array().iter().fold(0.0f32, |a, b| a.max(b.abs()));
            assert!(d < 1e-5, "IBM of joint {j} is not the inverse rest transform ({d})");
        }
    }
    for mesh in doc.meshes() {
        for prim in mesh.primitives() {
            let r = prim.reader(|_| Some(&l.buf[..]));
            for w in r.read_weights(0).unwrap().into_f32() {
                assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            }
            assert!(r.read_positions().unwrap().count() > 0);
        }
    }
    assert_eq!(skins, doc.meshes().count());
}

fn jasper_generated(b: usize, frames: usize, seed: u64) -> Vec<Motion> {
    // "generator-like" output: a random normalised tensor decoded with a Jasper-like normalisation
    // (under-root edges constant identity with std 1e-9 as in the official data)
    let s = Skeleton::jasper();
    let mut rng = Rng(seed);
    let mut mean = vec![[0.0f32; 4]; 23];
    let mut std = vec![[0.3f32; 4]; 23];
    for j in 0..20 {
        mean[j] = [0.9, 0.0, 0.0, 0.0];
    }
    for j in [1, 14, 17] {
        mean[j] = [1.0, 0.0, 0.0, 0.0];
        std[j] = [1e-9; 4];
    }
    std[20] = [0.8, 0.1, 0.8, 0.0];
    mean[21] = [0.0; 4];
    mean[22] = [0.0; 4];
    std[21] = [1.0; 4];
    std[22] = [1.0; 4];
    let codec = MotionCodec::new(&s, mean, std, 0.01).unwrap();
    let x: Vec<f32> = (0..b * 4 * 23 * frames).map(|_| rng.range(-1.0, 1.0)).collect();
    codec.decode(&x, b, frames).unwrap()
}

#[test]
fn gltf_files_validate_and_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    let mut files: Vec<PathBuf> = Vec::new();
    let mut report = Vec::new();

    // 1. skinned, branchy skeleton whose branching children (and under-root edges) differ -> dummies
    let bs = branchy_skeleton();
    let bm = random_motion(&bs, 40, 11);
    for (name, mode) in [("branchy_auto.glb", BranchMode::Auto), ("branchy_always.gltf", BranchMode::Always)] {
        let opts = GltfOptions { branch_mode: mode, ..Default::default() };
        write_gltf(&p(name), &bs, &[Clip { name: "walk", motion: &bm }], &opts).unwrap();
        let l = load(&p(name));
        check_skins(&l);
        let e = round_trip_error(&l, 0, &bs, &bm, "", 0, 1);
        report.push(format!("{name}: {e:.2e} m"));
        assert!(e <= TOL_M, "{name}: round trip error {e} m");
        files.push(p(name));
    }
    // the dummies really are there: b_c and b_d, root_a and root_e
    let l = load(&p("branchy_auto.glb"));
    let names: Vec<String> = l.doc.nodes().filter_map(|n| n.name().map(String::from)).collect();
    for d in ["b_c", "b_d", "root_a", "root_e"] {
        assert!(names.iter().any(|n| n == d), "dummy {d} missing: {names:?}");
    }

    // 2. skinned Jasper from decoded "generated" tensors, .glb and .gltf
    let gm = jasper_generated(6, 64, 5);
    let js = Skeleton::jasper();
    for name in ["jasper_skinned.glb", "jasper_skinned.gltf"] {
        write_gltf(&p(name), &js, &[Clip { name: "gen0", motion: &gm[0] }], &GltfOptions::default()).unwrap();
        let l = load(&p(name));
        check_skins(&l);
        let e = round_trip_error(&l, 0, &js, &gm[0], "", 0, 1);
        report.push(format!("{name}: {e:.2e} m"));
        assert!(e <= TOL_M, "{name}: round trip error {e} m");
        files.push(p(name));
    }

    // 3. anim-only with the mixamorig: prefix
    let opts = GltfOptions { anim_only: true, name_prefix: "mixamorig:".into(), ..Default::default() };
    write_gltf(&p("jasper_anim_only.glb"), &js, &[Clip { name: "gen1", motion: &gm[1] }], &opts).unwrap();
    let l = load(&p("jasper_anim_only.glb"));
    assert_eq!(l.doc.meshes().count(), 0);
    assert_eq!(l.doc.skins().count(), 0);
    let e = round_trip_error(&l, 0, &js, &gm[1], "mixamorig:", 0, 1);
    report.push(format!("jasper_anim_only.glb: {e:.2e} m"));
    assert!(e <= TOL_M);
    files.push(p("jasper_anim_only.glb"));

    // 4. several clips (different lengths) as separate animations
    let short = gm[3].slice(0, 17).unwrap();
    let clips = [Clip { name: "a", motion: &gm[2] }, Clip { name: "b", motion: &short }, Clip { name: "c", motion: &gm[4] }];
    write_gltf(&p("jasper_multiclip.glb"), &js, &clips, &GltfOptions::default()).unwrap();
    let l = load(&p("jasper_multiclip.glb"));
    assert_eq!(l.doc.animations().count(), 3);
    for (i, c) in clips.iter().enumerate() {
        assert_eq!(l.doc.animations().nth(i).unwrap().name(), Some(c.name));
        let e = round_trip_error(&l, i, &js, c.motion, "", 0, 1);
        report.push(format!("jasper_multiclip.glb clip {}: {e:.2e} m", c.name));
        assert!(e <= TOL_M);
    }
    files.push(p("jasper_multiclip.glb"));

    // 5. crowd of 5 different characters on a grid, one animation
    write_crowd_gltf(&p("jasper_crowd.glb"), &js, &gm[..5], "crowd", &GltfOptions::default()).unwrap();
    let l = load(&p("jasper_crowd.glb"));
    check_skins(&l);
    assert_eq!(l.doc.skins().count(), 5);
    for k in 0..5 {
        let e = round_trip_error(&l, 0, &js, &gm[k], "", k, 5);
        report.push(format!("jasper_crowd.glb character {k}: {e:.2e} m"));
        assert!(e <= TOL_M);
    }
    files.push(p("jasper_crowd.glb"));
    // anim-only crowd as .gltf
    let opts = GltfOptions { anim_only: true, ..Default::default() };
    write_crowd_gltf(&p("branchy_crowd_anim_only.gltf"), &bs, &[bm.clone(), random_motion(&bs, 40, 12)], "crowd", &opts).unwrap();
    files.push(p("branchy_crowd_anim_only.gltf"));

    println!("round-trip errors (max over joints and frames):\n  {}", report.join("\n  "));
    // no temporary files left behind
    for e in std::fs::read_dir(dir.path()).unwrap() {
        let n = e.unwrap().file_name().to_string_lossy().to_string();
        assert!(!n.contains(".tmp-"), "temporary file {n} left");
    }
    validate_gltf(&files);
}

#[test]
fn gltf_bad_input_errors() {
    let dir = tempfile::tempdir().unwrap();
    let s = branchy_skeleton();
    let m = random_motion(&s, 5, 1);
    // wrong extension
    assert!(write_gltf(&dir.path().join("x.fbx"), &s, &[Clip { name: "a", motion: &m }], &GltfOptions::default()).is_err());
    // motion on another skeleton
    let js = Skeleton::jasper();
    assert!(write_gltf(&dir.path().join("x.glb"), &js, &[Clip { name: "a", motion: &m }], &GltfOptions::default()).is_err());
    // NaN sneaked into a motion
    let mut bad = m.clone();
    bad.root_positions[2].y = f32::NAN;
    let e = write_gltf(&dir.path().join("x.glb"), &s, &[Clip { name: "a", motion: &bad }], &GltfOptions::default()).unwrap_err();
    assert!(e.to_string().contains("non-finite"), "{e}");
    assert!(!dir.path().join("x.glb").exists());
    // missing directory: error, nothing written
    assert!(write_gltf(&dir.path().join("no/such/x.glb"), &s, &[Clip { name: "a", motion: &m }], &GltfOptions::default()).is_err());
}
