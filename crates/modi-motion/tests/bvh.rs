//! BVH: export -> import -> FK round trips (<= 1e-4 m), parser variants checked against hand-written rotation
//! matrices, malformed input, and (with MODI_DATA_DIR) the shared fixture files.
#![allow(clippy::needless_range_loop)]
mod common;

use common::*;
use glam::{DMat3, DVec3, Vec3};
use modi_motion::bvh::{
    Bvh, BvhImportOptions, BvhLayout, BvhUnit, BvhUp, BvhWriteOptions, bvh_convert, bvh_string, bvh_to_motion, select_joints, write_bvh,
};
use modi_motion::skeleton::{JASPER_JOINTS, JASPER_OFFSETS_CM};
use modi_motion::{BranchMode, Ground, MotionError, RestPose, Skeleton, fk_positions};

const TOL_M: f32 = 1e-4;

fn reimport(text: &str, skel: &Skeleton, unit: BvhUnit) -> (Skeleton, modi_motion::Motion) {
    let bvh = Bvh::parse(text, "roundtrip.bvh").unwrap();
    // the writer's files are +Y up; random motions may lie in any direction, so the up axis is not guessed
    let opts = BvhImportOptions {
        unit,
        up: BvhUp::Y,
        joints: Some(skel.joint_names.clone()),
        feet: skel.foot_joints.iter().map(|&f| skel.joint_names[f].clone()).collect(),
        fps: None,
    };
    bvh_to_motion(&bvh, &opts).unwrap()
}

/// Writer options that keep the skeleton's own rest pose and the clip where it is, so that what is read back
/// compares with the source directly (the standing rest and the floor placement are tested in gltf_export.rs,
/// retarget.rs and blender_import.rs).
fn as_is() -> BvhWriteOptions {
    BvhWriteOptions { rest: RestPose::Raw, ground: Ground::Raw, ..Default::default() }
}

#[test]
fn official_layout_round_trip() {
    let s = Skeleton::jasper();
    // a generated-like motion whose Spine2 children and under-root edges all differ
    let m = random_motion(&s, 32, 21);
    let text = bvh_string(&s, &m, &as_is()).unwrap();
    // the official hierarchy: 21 JOINTs with the 6 dummies and 5 named End Sites (spec §2.4)
    let bvh = Bvh::parse(&text, "x.bvh").unwrap();
    let joints: Vec<&str> = bvh.joints.iter().filter(|j| !j.end_site).map(|j| j.name.as_str()).collect();
    assert_eq!(
        joints,
        [
            "Hips",
            "Hips_Spine",
            "Spine",
            "Spine1",
            "Spine2",
            "Spine2_Neck",
            "Neck",
            "Spine2_LeftShoulder",
            "LeftShoulder",
            "LeftArm",
            "LeftForeArm",
            "Spine2_RightShoulder",
            "RightShoulder",
            "RightArm",
            "RightForeArm",
            "Hips_LeftUpLeg",
            "LeftUpLeg",
            "LeftLeg",
            "Hips_RightUpLeg",
            "RightUpLeg",
            "RightLeg"
        ]
    );
    let ends: Vec<&str> = bvh.joints.iter().filter(|j| j.end_site).map(|j| j.name.as_str()).collect();
    assert_eq!(ends, ["Head", "LeftHand", "RightHand", "LeftFoot", "RightFoot"]);
    assert!(text.contains("CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"));
    assert!((bvh.frame_time - 1.0 / 30.0).abs() < 1e-9, "frame time = 1 / fps");
    // Spine2 carries identity (rotations moved to the dummies)
    let spine2 = bvh.joint_index("Spine2").unwrap();
    for t in 0..bvh.frames {
        assert!(bvh.local(spine2, t).1.angle_between(glam::DQuat::IDENTITY) < 1e-9);
    }
    let (s2, m2) = reimport(&text, &s, BvhUnit::Centimetres);
    assert_eq!(s2.joint_names, s.joint_names);
    assert_eq!(s2.parents, s.parents);
    let e = max_dist(&fk_positions(&s, &m).unwrap(), &fk_positions(&s2, &m2).unwrap());
    println!("official layout BVH round trip: {e:.2e} m");
    assert!(e <= TOL_M, "{e}");
}

#[test]
fn generic_layout_round_trip_with_dummies_and_units() {
    let s = branchy_skeleton();
    let m = random_motion(&s, 25, 5);
    let dir = tempfile::tempdir().unwrap();
    for (unit_m, unit, mode, name) in [
        (0.01, BvhUnit::Centimetres, BranchMode::Auto, "cm_auto.bvh"),
        (1.0, BvhUnit::Metres, BranchMode::Auto, "m_auto.bvh"),
        (0.01, BvhUnit::Centimetres, BranchMode::Always, "cm_always.bvh"),
    ] {
        let path = dir.path().join(name);
        // the skeleton's own rest and the clip where it is: offsets and FK compare with the source directly
        let opts = BvhWriteOptions { layout: BvhLayout::Generic, unit_m, branch_mode: mode, rest: RestPose::Raw, ground: Ground::Raw };
        write_bvh(&path, &s, &m, &opts).unwrap();
        let bvh = Bvh::read(&path).unwrap();
        // dummies for the branching joint b (children c, d differ) and the root (children a, e differ)
        for d in ["b_c", "b_d", "root_a", "root_e"] {
            assert!(bvh.joint_index(d).is_some(), "{name}: dummy {d} missing");
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let (s2, m2) = reimport(&text, &s, unit);
        let e = max_dist(&fk_positions(&s, &m).unwrap(), &fk_positions(&s2, &m2).unwrap());
        println!("generic layout {name}: {e:.2e} m");
        assert!(e <= TOL_M, "{name}: {e}");
        // offsets in metres whatever the file unit
        for (a, b) in s.offsets_m[1..].iter().zip(&s2.offsets_m[1..]) {
            assert!((*a - *b).length() < 1e-6);
        }
    }
    // FirstChild is lossy when children differ: the round trip must NOT be exact (the test can fail)
    let opts =
        BvhWriteOptions { layout: BvhLayout::Generic, unit_m: 0.01, branch_mode: BranchMode::FirstChild, rest: RestPose::Raw, ground: Ground::Raw };
    let text = bvh_string(&s, &m, &opts).unwrap();
    let (s2, m2) = reimport(&text, &s, BvhUnit::Centimetres);
    let e = max_dist(&fk_positions(&s, &m).unwrap(), &fk_positions(&s2, &m2).unwrap());
    assert!(e > 1e-2, "FirstChild should lose the differing child rotations ({e})");
}

// ---- parser variants, oracle = hand-written axis matrices ----

fn axis_mat(axis: char, deg: f64) -> DMat3 {
    let (s, c) = deg.to_radians().sin_cos();
    match axis {
        'X' => DMat3::from_cols(DVec3::new(1., 0., 0.), DVec3::new(0., c, s), DVec3::new(0., -s, c)),
        'Y' => DMat3::from_cols(DVec3::new(c, 0., -s), DVec3::new(0., 1., 0.), DVec3::new(s, 0., c)),
        'Z' => DMat3::from_cols(DVec3::new(c, s, 0.), DVec3::new(-s, c, 0.), DVec3::new(0., 0., 1.)),
        _ => unreachable!(),
    }
}

struct VJoint {
    name: &'static str,
    parent: Option<usize>,
    offset: DVec3,
    chans: &'static [&'static str],
    end_site: bool,
}

/// Write a BVH with the given joints and random channel values; returns (text, oracle world positions (T, J)).
fn variant(joints: &[VJoint], frames: usize, crlf: bool, indent: &str, seed: u64) -> (String, Vec<Vec<DVec3>>) {
    let mut rng = Rng(seed);
    let nl = if crlf { "\r\n" } else { "\n" };
    let mut s = String::new();
    s.push_str(&format!("# written by the modi-motion variant test{nl}HIERARCHY{nl}"));
    fn emit(i: usize, d: usize, js: &[VJoint], s: &mut String, nl: &str, ind: &str) {
        let pad = ind.repeat(d);
        let j = &js[i];
        let kw = if j.parent.is_none() { "ROOT" } else { "JOINT" };
        s.push_str(&format!("{pad}{kw} {}{nl}{pad}{{ // open{nl}", j.name));
        s.push_str(&format!("{pad}{ind}OFFSET {} {} {}{nl}", j.offset.x, j.offset.y, j.offset.z));
        s.push_str(&format!("{pad}{ind}CHANNELS {} {}{nl}", j.chans.len(), j.chans.join(" ")));
        for (c, cj) in js.iter().enumerate() {
            if cj.parent == Some(i) {
                emit(c, d + 1, js, s, nl, ind);
            }
        }
        if j.end_site {
            s.push_str(&format!("{pad}{ind}End Site{nl}{pad}{ind}{{{nl}{pad}{ind}{ind}OFFSET 0 1.5 0{nl}{pad}{ind}}}{nl}"));
        }
        s.push_str(&format!("{pad}}}{nl}"));
    }
    emit(0, 0, joints, &mut s, nl, indent);
    s.push_str(&format!("MOTION{nl}Frames: {frames}{nl}Frame Time: 0.0333333{nl}{nl}"));
    let mut oracle = Vec::new();
    for t in 0..frames {
        let mut row = Vec::new();
        let mut wr = vec![DMat3::IDENTITY; joints.len()];
        let mut wp = vec![DVec3::ZERO; joints.len()];
        for (i, j) in joints.iter().enumerate() {
            let mut local = DMat3::IDENTITY;
            let mut tr = j.offset;
            for ch in j.chans {
                let axis = ch.chars().next().unwrap();
                if ch.ends_with("position") {
                    let v = if j.parent.is_none() { rng.range(-50.0, 50.0) as f64 } else { j.offset[(axis as u8 - b'X') as usize] };
                    tr[(axis as u8 - b'X') as usize] = v;
                    row.push(v);
                } else {
                    let v = rng.range(-180.0, 180.0) as f64;
                    local *= axis_mat(axis, v);
                    row.push(v);
                }
            }
            match j.parent {
                None => {
                    wr[i] = local;
                    wp[i] = tr;
                }
                Some(p) => {
                    wp[i] = wp[p] + wr[p] * tr;
                    wr[i] = wr[p] * local;
                }
            }
        }
        oracle.push(wp);
        let vals: Vec<String> = row.iter().map(|v| format!("{v:.9}")).collect();
        s.push_str(&vals.join("\t"));
        s.push_str(nl);
        if t == 1 {
            s.push_str(nl); // blank line inside the data
        }
    }
    (s, oracle)
}

fn variant_joints(dummy_chans: &'static [&'static str]) -> Vec<VJoint> {
    let v = |x: f64, y: f64, z: f64| DVec3::new(x, y, z);
    vec![
        VJoint {
            name: "root",
            parent: None,
            offset: v(0., 0., 0.),
            chans: &["Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"],
            end_site: false,
        },
        VJoint {
            name: "a",
            parent: Some(0),
            offset: v(0., 20., 0.),
            chans: &["Zrotation", "Xrotation", "Yrotation", "Xposition", "Yposition", "Zposition"],
            end_site: false,
        },
        VJoint { name: "b", parent: Some(1), offset: v(5., 25., -2.), chans: &["Xrotation", "Yrotation", "Zrotation"], end_site: false },
        VJoint { name: "z", parent: Some(2), offset: v(0., 0., 0.), chans: dummy_chans, end_site: false },
        VJoint { name: "c", parent: Some(3), offset: v(20., 10., 0.), chans: &["Yrotation", "Zrotation", "Xrotation"], end_site: true },
        VJoint { name: "d", parent: Some(2), offset: v(-20., 10., 3.), chans: &["Zrotation", "Yrotation", "Xrotation"], end_site: true },
        VJoint { name: "e", parent: Some(0), offset: v(10., -40., 0.), chans: &["Xrotation", "Zrotation", "Yrotation"], end_site: false },
        VJoint { name: "f", parent: Some(6), offset: v(0., -45., 5.), chans: &["Yrotation", "Xrotation", "Zrotation"], end_site: true },
    ]
}

#[test]
fn parser_variants_match_hand_fk() {
    // (CRLF, tab indent, zero-channel dummy) and (LF, space indent, 3-channel zero-offset dummy dropped on import)
    for (crlf, indent, dummy, drop) in [(true, "\t", &[][..], false), (false, "  ", &["Zrotation", "Xrotation", "Yrotation"][..], true)] {
        let js = variant_joints(dummy);
        let (text, oracle) = variant(&js, 12, crlf, indent, 99);
        let bvh = Bvh::parse(&text, "variant.bvh").unwrap();
        assert_eq!(bvh.frames, 12);
        assert_eq!(bvh.joints.iter().filter(|j| j.end_site).count(), 3);
        let mut err = 0.0f64;
        for t in 0..12 {
            let (p, _) = bvh.world(t);
            let real: Vec<DVec3> = bvh.joints.iter().zip(&p).filter(|(j, _)| !j.end_site).map(|(_, p)| *p).collect();
            for (a, b) in real.iter().zip(&oracle[t]) {
                err = err.max((*a - *b).length());
            }
        }
        assert!(err < 1e-6, "joint-space FK vs hand matrices: {err} cm");
        // conversion to the edge representation (cm -> m), optionally dropping the dummy
        let names: Vec<String> = js.iter().map(|j| j.name.to_string()).filter(|n| !(drop && n == "z")).collect();
        let opts = BvhImportOptions { unit: BvhUnit::Centimetres, up: BvhUp::Y, joints: Some(names.clone()), feet: vec!["f".into()], fps: None };
        let (s, m) = bvh_to_motion(&bvh, &opts).unwrap();
        assert_eq!(s.joint_names, names);
        assert!((s.fps - 30.0).abs() < 1e-3);
        let fk = fk_positions(&s, &m).unwrap();
        let mut e = 0.0f32;
        for t in 0..12 {
            for (i, n) in names.iter().enumerate() {
                let o = oracle[t][js.iter().position(|j| j.name == n).unwrap()];
                e = e.max((fk[t * s.len() + i] - (o * 0.01).as_vec3()).length());
            }
        }
        println!("variant (crlf={crlf}, drop dummy={drop}): edge FK vs hand FK {e:.2e} m");
        assert!(e <= TOL_M, "{e}");
        // edges directly under the root are identity (the root rotation is its own entity)
        for t in 0..12 {
            for (i, &p) in s.parents.iter().enumerate() {
                if p == 0 {
                    assert!(m.rotation(t, i).angle_between(glam::Quat::IDENTITY) < 1e-3);
                }
            }
        }
    }
}

// ---- malformed input: error with file and line ----

fn bvh_err(text: &str) -> (usize, String) {
    match Bvh::parse(text, "bad.bvh") {
        Err(MotionError::Bvh { file, line, msg }) => {
            assert_eq!(file, "bad.bvh");
            let full = MotionError::Bvh { file: file.clone(), line, msg: msg.clone() }.to_string();
            assert!(full.starts_with(&format!("bad.bvh:{line}:")), "{full}");
            (line, msg)
        }
        other => panic!("expected a BVH error, got {other:?}"),
    }
}

const GOOD: &str = "HIERARCHY\nROOT r\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n  JOINT a\n  {\n    OFFSET 0 1 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n    {\n      OFFSET 0 1 0\n    }\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n0 0 0 0 0 0 1 2 3\n0 0 0 0 0 0 4 5 6\n";

#[test]
fn malformed_bvh_errors_name_file_and_line() {
    assert!(Bvh::parse(GOOD, "good.bvh").is_ok());
    // wrong value count in row 2 (line 21)
    let (line, msg) = bvh_err(&GOOD.replace("4 5 6", "4 5"));
    assert_eq!(line, 20, "{msg}");
    assert!(msg.contains("8 values") && msg.contains("9 channels"), "{msg}");
    // missing MOTION
    let (_, msg) = bvh_err(GOOD.split("MOTION").next().unwrap());
    assert!(msg.contains("MOTION"), "{msg}");
    // unknown channel name (line 9)
    let (line, msg) = bvh_err(&GOOD.replace("3 Zrotation Xrotation", "3 Zrotation Wrotation"));
    assert_eq!(line, 9);
    assert!(msg.contains("Wrotation"), "{msg}");
    // non-numeric value (line 19)
    let (line, msg) = bvh_err(&GOOD.replace("1 2 3", "1 two 3"));
    assert_eq!(line, 19);
    assert!(msg.contains("two"), "{msg}");
    // non-numeric offset (line 8)
    let (line, _) = bvh_err(&GOOD.replace("OFFSET 0 1 0\n    CHANNELS", "OFFSET 0 x 0\n    CHANNELS"));
    assert_eq!(line, 8);
    // too few rows
    let (_, msg) = bvh_err(&GOOD.replace("Frames: 2", "Frames: 3"));
    assert!(msg.contains("2 frame rows"), "{msg}");
    // bad frame count, unbalanced braces
    let (line, _) = bvh_err(&GOOD.replace("Frames: 2", "Frames: two"));
    assert_eq!(line, 17);
    let (_, msg) = bvh_err(&GOOD.replace("    }\n  }\n}", "    }\n  }"));
    assert!(msg.contains("not closed"), "{msg}");
    // NaN values
    let (line, _) = bvh_err(&GOOD.replace("1 2 3", "1 nan 3"));
    assert_eq!(line, 19);
    // Bvh::read names the path
    let e = Bvh::read(std::path::Path::new("/no/such/file.bvh")).unwrap_err();
    assert!(e.to_string().contains("/no/such/file.bvh"));
    // selection of an unknown joint / foot
    let bvh = Bvh::parse(GOOD, "good.bvh").unwrap();
    let e = bvh_to_motion(&bvh, &BvhImportOptions { joints: Some(vec!["r".into(), "nope".into()]), ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("nope"));
    let e = bvh_to_motion(&bvh, &BvhImportOptions { feet: vec!["a_end".into()], ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("a_end"));
    // a child listed before its parent, or a joint outside the first one's subtree
    let e = bvh_to_motion(&bvh, &BvhImportOptions { joints: Some(vec!["r".into(), "a_end".into(), "a".into()]), ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("before its ancestor"), "{e}");
    let e = bvh_to_motion(&bvh, &BvhImportOptions { joints: Some(vec!["a".into(), "r".into()]), ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("not below"), "{e}");
    // a huge frame count is checked against the rows present, never allocated up front (it aborted before)
    for frames in ["1000000000", "18446744073709551615"] {
        let (_, msg) = bvh_err(&GOOD.replace("Frames: 2", &format!("Frames: {frames}")));
        assert!(msg.contains(&format!("'Frames: {frames}' but 2 frame rows")), "{msg}");
    }
    // a huge token is quoted cut short, not echoed whole (a 10 MB token used to be printed in full)
    let long = "x".repeat(100_000);
    let (_, msg) = bvh_err(&GOOD.replace("1 2 3", &format!("1 {long} 3")));
    assert!(msg.len() < 200 && msg.contains("(100000 bytes)"), "{} bytes: {}", msg.len(), &msg[..msg.len().min(300)]);
    // a device or a folder is refused before anything is read (`/dev/zero` was read until out of memory)
    #[cfg(unix)]
    for (path, what) in [("/dev/zero", "not a regular file"), ("/tmp", "folder")] {
        let e = Bvh::read(std::path::Path::new(path)).unwrap_err().to_string();
        assert!(e.contains(path) && e.contains(what), "{e}");
    }
    // End Sites can be selected by their generated name
    let (s, _) = bvh_to_motion(
        &bvh,
        &BvhImportOptions {
            joints: Some(vec!["r".into(), "a".into(), "a_end".into()]),
            feet: vec!["a_end".into()],
            unit: BvhUnit::Metres,
            up: BvhUp::Y,
            fps: None,
        },
    )
    .unwrap();
    assert_eq!(s.joint_names, ["r", "a", "a_end"]);
    assert!((s.fps - 2.0).abs() < 1e-6);
}

// ---- shared fixtures (only with MODI_DATA_DIR) ----

#[test]
fn fixtures_parse_convert_and_export() {
    let Some(dir) = data_dir() else {
        eprintln!("MODI_DATA_DIR not set: skipping the fixture BVH tests");
        return;
    };
    let fx = dir.join("fixtures");
    let cases: [(&str, usize, usize); 7] = [
        ("cmu_01_01_jump_30fps_120f.bvh", 120, 31),
        ("cmu_131_01_walk_30fps_120f.bvh", 120, 31),
        ("cmu_salsa_daz_30fps_120f.bvh", 120, 43),
        ("cmu31_rest_pose.bvh", 1, 31),
        ("synthetic_4joint_sinusoidal.bvh", 120, 4),
        ("modi_generated_mixamo_30441.bvh", 64, 21),
        ("NC_bandai2_walk_normal_001_60f.bvh", 60, 22),
    ];
    let out = tempfile::tempdir().unwrap();
    let mut glbs = Vec::new();
    for (name, frames, joints) in cases {
        let path = fx.join(name);
        let bvh = Bvh::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(bvh.frames, frames, "{name}");
        assert_eq!(bvh.joints.iter().filter(|j| !j.end_site).count(), joints, "{name}");
        let conv = bvh_convert(&bvh, &BvhImportOptions { unit: BvhUnit::Centimetres, ..Default::default() }).unwrap();
        let (s, m) = (conv.skeleton, conv.motion);
        assert_eq!(conv.report.up, BvhUp::Y, "{name}: every fixture is Y-up ({:?})", conv.report);
        // edge FK == the file's own FK (every joint kept, except Bandai's ground projection `joint_Root`)
        let fk = fk_positions(&s, &m).unwrap();
        let kept: Vec<usize> = s.joint_names.iter().map(|n| bvh.joint_index(n).unwrap()).collect();
        // Bandai drops its ground projection joint_Root (reported); the official MoDi file keeps its 6 dummies and
        // its 5 named End Sites (Head, hands, feet): no automatic Jasper selection
        let want = match name {
            n if n.starts_with("NC_bandai") => joints - 1,
            n if n.starts_with("modi_") => joints + 5,
            _ => joints,
        };
        assert_eq!(kept.len(), want, "{name}");
        assert!(kept.windows(2).all(|w| w[0] < w[1]), "{name}: file order");
        let gp: Vec<&str> = conv.report.ground_projection_roots.iter().map(String::as_str).collect();
        assert_eq!(gp, if name.starts_with("NC_bandai") { vec!["joint_Root"] } else { vec![] }, "{name}");
        assert_eq!(conv.report.dropped.len(), gp.len(), "{name}: {:?}", conv.report.dropped);
        let mut e = 0.0f32;
        for t in 0..frames {
            let (p, _) = bvh.world(t);
            for (i, &j) in kept.iter().enumerate() {
                e = e.max((fk[t * s.len() + i] - (p[j] * 0.01).as_vec3()).length());
            }
        }
        println!(
            "{name}: {} joints, edge FK vs file FK {e:.2e} m (report {:.2e} m), auto unit {} m",
            kept.len(),
            conv.report.max_position_change_m,
            BvhUnit::AutoHumanoid.metres_per_unit(&bvh)
        );
        // Bandai's non-root position channels equal the OFFSETs up to rounding of the file
        assert!(e <= 1e-5, "{name}: {e}");
        assert!((conv.report.max_position_change_m - e as f64).abs() < 2e-6, "{name}: report {:?} vs {e}", conv.report.max_position_change_m);
        // export as glTF (validated below) and as generic BVH, and read that back
        let glb = out.path().join(name.replace(".bvh", ".glb"));
        modi_motion::write_gltf(&glb, &s, &[modi_motion::Clip { name, motion: &m }], &Default::default()).unwrap();
        glbs.push(glb);
        let text = bvh_string(&s, &m, &as_is()).unwrap();
        let (s2, m2) = reimport(&text, &s, BvhUnit::Centimetres);
        let e2 = max_dist(&fk, &fk_positions(&s2, &m2).unwrap());
        assert!(e2 <= TOL_M, "{name}: re-export round trip {e2}");
    }
    // Bandai: keeping joint_Root as the root is refused (Hips' position channels are animated)
    let bandai = Bvh::read(&fx.join("NC_bandai2_walk_normal_001_60f.bvh")).unwrap();
    assert!((BvhUnit::AutoHumanoid.metres_per_unit(&bandai) - 0.01).abs() < 1e-12, "Bandai is in cm");
    let all: Vec<String> = bandai.joints.iter().filter(|j| !j.end_site).map(|j| j.name.clone()).collect();
    let e = bvh_to_motion(&bandai, &BvhImportOptions { joints: Some(all), ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("\"Hips\" has animated position channels"), "{e}");
    // the official MoDi file: map onto the 20 Jasper joints explicitly (dummies dropped, End Sites Head / hands /
    // feet kept); the report lists the 6 dummies, loses nothing and moves nothing
    let bvh = Bvh::read(&fx.join("modi_generated_mixamo_30441.bvh")).unwrap();
    let opts =
        BvhImportOptions { unit: BvhUnit::Centimetres, feet: vec!["LeftFoot".into(), "RightFoot".into()], fps: Some(30.0), ..Default::default() };
    let jasper: Vec<String> = JASPER_JOINTS.iter().map(|s| s.to_string()).collect();
    let (s, m, rep) = select_joints(&bvh, &jasper, &opts).unwrap();
    assert!(s.is_jasper());
    let dummies: Vec<String> =
        bvh.joints.iter().filter(|j| !j.end_site && !JASPER_JOINTS.contains(&j.name.as_str())).map(|j| j.name.clone()).collect();
    assert_eq!(dummies.len(), 6);
    assert_eq!(rep.dropped, dummies);
    assert!(rep.lost.is_empty() && rep.is_lossless(), "{rep:?}");
    println!("official fixture -> Jasper: dropped {:?}, max position change {:.2e} m", rep.dropped, rep.max_position_change_m);
    for (o, want) in s.offsets_m.iter().zip(JASPER_OFFSETS_CM).skip(1) {
        assert!((*o - Vec3::from_array(want) * 0.01).length() < 1e-7);
    }
    let fk = fk_positions(&s, &m).unwrap();
    let mut e = 0.0f32;
    for t in 0..bvh.frames {
        let (p, _) = bvh.world(t);
        for (i, n) in JASPER_JOINTS.iter().enumerate() {
            e = e.max((fk[t * 20 + i] - (p[bvh.joint_index(n).unwrap()] * 0.01).as_vec3()).length());
        }
    }
    println!("official MoDi fixture -> 20-joint edges: FK error {e:.2e} m");
    assert!(e <= TOL_M);
    // official re-export reproduces the fixture's hierarchy text (names, channels, End Sites) and its motion
    let text = bvh_string(&s, &m, &as_is()).unwrap();
    let again = Bvh::parse(&text, "re.bvh").unwrap();
    let names = |b: &Bvh| b.joints.iter().map(|j| (j.name.clone(), j.channels.clone(), j.end_site)).collect::<Vec<_>>();
    assert_eq!(names(&again), names(&bvh));
    let mut e = 0.0f64;
    for t in 0..bvh.frames {
        let (a, _) = bvh.world(t);
        let (b, _) = again.world(t);
        for (x, y) in a.iter().zip(&b) {
            e = e.max((*x - *y).length());
        }
    }
    println!("official MoDi fixture -> official re-export: {:.2e} m", e * 0.01);
    assert!(e * 0.01 <= TOL_M as f64);
    validate_gltf(&glbs);
}

// ---- cross-check with the project's independent numpy BVH reader (python/modi_py/bvh.py) ----

#[test]
fn written_bvh_matches_the_python_reader() {
    let ci = std::env::var_os("CI").is_some();
    let root = repo_root();
    let probe = std::process::Command::new("python3").args(["-c", "import numpy, modi_py.bvh"]).env("PYTHONPATH", root.join("python")).output();
    if !probe.as_ref().map(|o| o.status.success()).unwrap_or(false) {
        if ci {
            panic!("python3 with numpy and python/modi_py is required in CI: {probe:?}");
        }
        eprintln!("\n!!!!!!!! SKIPPING the python BVH cross-check: python3 / numpy / modi_py unavailable !!!!!!!!\n");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let js = Skeleton::jasper();
    let bs = branchy_skeleton();
    let cases = [
        // (the python reader rejects the official layout's `End Site #name: X` comments, so the generic layout here)
        ("jasper_generic.bvh", js.clone(), random_motion(&js, 20, 31), BvhWriteOptions { layout: BvhLayout::Generic, ..as_is() }),
        ("branchy_generic_m.bvh", bs.clone(), random_motion(&bs, 20, 32), BvhWriteOptions { unit_m: 1.0, ..as_is() }),
    ];
    for (name, skel, motion, opts) in cases {
        let path = dir.path().join(name);
        write_bvh(&path, &skel, &motion, &opts).unwrap();
        let script = format!(
            "import json, modi_py.bvh as b\nx = b.read_bvh({:?})\nR, p = b.world_transforms(x)\nprint(json.dumps({{'names': x.names, 'p': p.tolist(), 'ft': x.frame_time}}))",
            path.to_str().unwrap()
        );
        let out = std::process::Command::new("python3").args(["-c", &script]).env("PYTHONPATH", root.join("python")).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!((v["ft"].as_f64().unwrap() - 1.0 / 30.0).abs() < 1e-9);
        let names: Vec<String> = v["names"].as_array().unwrap().iter().map(|n| n.as_str().unwrap().to_string()).collect();
        let fk = fk_positions(&skel, &motion).unwrap();
        let mut err = 0.0f64;
        let mut compared = 0;
        for (j, n) in skel.joint_names.iter().enumerate() {
            let Some(k) = names.iter().position(|x| x == n) else { continue }; // End Sites are not joints there
            compared += 1;
            for t in 0..motion.frames {
                let p = &v["p"][t][k];
                let got = DVec3::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap(), p[2].as_f64().unwrap()) * opts.unit_m;
                err = err.max((got - fk[t * skel.len() + j].as_dvec3()).length());
            }
        }
        println!("{name}: python reader vs source FK over {compared} joints: {err:.2e} m");
        assert!(compared >= 7 && err <= TOL_M as f64, "{name}: {err} m over {compared} joints");
    }
}

#[test]
fn random_skeletons_round_trip_through_bvh_and_gltf() {
    // 40 random trees (random branching, every edge rotating): generic BVH <= 1e-4 m, glTF <= 1e-5 m
    let (mut worst_bvh, mut worst_gltf) = (0.0f32, 0.0f32);
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for seed in 0..40u64 {
        let s = random_skeleton(2 + (seed as usize * 7) % 30, 1000 + seed);
        let m = random_motion(&s, 3 + (seed as usize % 9), 2000 + seed);
        let fk = fk_positions(&s, &m).unwrap();
        for mode in [BranchMode::Auto, BranchMode::Always] {
            let opts = BvhWriteOptions { layout: BvhLayout::Generic, unit_m: 0.01, branch_mode: mode, ground: Ground::Raw, ..Default::default() };
            let text = bvh_string(&s, &m, &opts).unwrap();
            let (s2, m2) = reimport(&text, &s, BvhUnit::Centimetres);
            assert_eq!(s2.parents, s.parents, "seed {seed}");
            worst_bvh = worst_bvh.max(max_dist(&fk, &fk_positions(&s2, &m2).unwrap()));
        }
        // the clip where it is (no floor placement), on the default standing rest pose: world positions unchanged
        let opts = modi_motion::GltfOptions { anim_only: seed % 2 == 0, ground: modi_motion::Ground::Raw, ..Default::default() };
        let bytes = modi_motion::gltf_bytes(&s, &[modi_motion::Clip { name: "c", motion: &m }], &opts, modi_motion::GltfFormat::Glb).unwrap();
        worst_gltf = worst_gltf.max(gltf_world_error(&bytes, &s, &m, &fk));
        let path = dir.path().join(format!("random_{seed}.glb"));
        modi_motion::io::write_atomic(&path, &bytes).unwrap();
        files.push(path);
    }
    validate_gltf(&files);
    println!("random skeletons: BVH round trip {worst_bvh:.2e} m, glTF round trip {worst_gltf:.2e} m");
    assert!(worst_bvh <= TOL_M, "{worst_bvh}");
    assert!(worst_gltf <= 1e-5, "{worst_gltf}");
}

/// World positions of the joint nodes of a .glb (one character) at every keyframe vs `fk`.
fn gltf_world_error(bytes: &[u8], s: &Skeleton, m: &modi_motion::Motion, fk: &[Vec3]) -> f32 {
    use glam::{Mat4, Quat};
    let g = gltf::Gltf::from_slice(bytes).unwrap();
    let blob = g.blob.clone().unwrap();
    let doc = &g.document;
    let n = doc.nodes().count();
    let mut parent = vec![None; n];
    for node in doc.nodes() {
        for c in node.children() {
            parent[c.index()] = Some(node.index());
        }
    }
    let anim = doc.animations().next().unwrap();
    let mut rot = vec![None; n];
    let mut tr = vec![None; n];
    for ch in anim.channels() {
        let r = ch.reader(|_| Some(&blob[..]));
        let i = ch.target().node().index();
        match r.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Rotations(q) => rot[i] = Some(q.into_f32().map(Quat::from_array).collect::<Vec<_>>()),
            gltf::animation::util::ReadOutputs::Translations(t) => tr[i] = Some(t.map(Vec3::from).collect::<Vec<_>>()),
            _ => unreachable!(),
        }
    }
    let mut err = 0.0f32;
    for t in 0..m.frames {
        let local: Vec<Mat4> = doc
            .nodes()
            .map(|nd| {
                let (tt, rr, ss) = nd.transform().decomposed();
                let i = nd.index();
                let q = rot[i].as_ref().map(|v| v[t]).unwrap_or(Quat::from_array(rr));
                let p = tr[i].as_ref().map(|v| v[t]).unwrap_or(Vec3::from(tt));
                Mat4::from_scale_rotation_translation(Vec3::from(ss), q, p)
            })
            .collect();
        for nd in doc.nodes() {
            let Some(j) = nd.name().and_then(|nm| s.joint_index(nm)) else { continue };
            let (mut w, mut i) = (local[nd.index()], nd.index());
            while let Some(p) = parent[i] {
                w = local[p] * w;
                i = p;
            }
            err = err.max((w.w_axis.truncate() - fk[t * s.len() + j]).length());
        }
    }
    err
}

#[test]
fn bandai_conversion_matches_the_python_dataset() {
    // the trainer's dataset (python/modi_py/dataset.py convert_bvh) and bvh_to_motion give the same edge motion
    let Some(dir) = data_dir() else {
        eprintln!("MODI_DATA_DIR not set: skipping the Bandai dataset cross-check");
        return;
    };
    let root = repo_root();
    let path = dir.join("fixtures/NC_bandai2_walk_normal_001_60f.bvh");
    let script = format!(
        "import json, modi_py.bvh as b, modi_py.dataset as d\nfm = d.convert_bvh(b.read_bvh({:?}), min_frames=1)\n\
         names, parents = d.bandai_skeleton()\n\
         print(json.dumps({{'names': names, 'parents': parents, 'q': fm.quats.tolist(), 'p': fm.root_pos.tolist(), 'c': fm.contacts.tolist()}}))",
        path.to_str().unwrap()
    );
    let out = std::process::Command::new("python3").args(["-c", &script]).env("PYTHONPATH", root.join("python")).output();
    let out = match out {
        Ok(o) if o.status.success() => o,
        other => {
            if std::env::var_os("CI").is_some() {
                panic!("python dataset cross-check could not run: {other:?}");
            }
            eprintln!("\n!!!!!!!! SKIPPING the python dataset cross-check: {other:?} !!!!!!!!\n");
            return;
        }
    };
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<String> = v["names"].as_array().unwrap().iter().map(|x| x.as_str().unwrap().to_string()).collect();
    let bvh = Bvh::read(&path).unwrap();
    let opts = BvhImportOptions {
        unit: BvhUnit::Centimetres,
        up: BvhUp::Y,
        joints: Some(names.clone()),
        feet: vec!["Foot_L".into(), "Foot_R".into()],
        fps: None,
    };
    let (s, m) = bvh_to_motion(&bvh, &opts).unwrap();
    let py_parents: Vec<i32> = v["parents"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap() as i32).collect();
    assert_eq!(s.parents, py_parents);
    let (mut eq, mut ep, mut ec) = (0.0f64, 0.0f64, 0.0f64);
    for t in 0..m.frames {
        for j in 0..s.len() {
            let q = m.rotation(t, j);
            let pq = &v["q"][t][j];
            for (k, c) in [q.w, q.x, q.y, q.z].into_iter().enumerate() {
                eq = eq.max((c as f64 - pq[k].as_f64().unwrap()).abs());
            }
        }
        for k in 0..3 {
            // python keeps centimetres, we convert to metres
            ep = ep.max((m.root_positions[t][k] as f64 - 0.01 * v["p"][t][k].as_f64().unwrap()).abs());
        }
        for f in 0..2 {
            ec = ec.max((m.contacts[t * 2 + f] as f64 - v["c"][t][f].as_f64().unwrap()).abs());
        }
    }
    println!("Bandai vs python dataset: quaternion {eq:.2e}, root {ep:.2e} m, contacts {ec}");
    assert!(eq < 1e-5 && ep < 1e-6 && ec == 0.0, "quat {eq}, root {ep}, contacts {ec}");
}

// ---- conversion without silent loss (issue 11) ----

/// Rest-pose world positions (sum of offsets along the chain) of a skeleton, metres.
fn rest_positions(s: &Skeleton) -> Vec<Vec3> {
    let mut p = vec![Vec3::ZERO; s.len()];
    for i in 1..s.len() {
        p[i] = p[s.parents[i] as usize] + s.offsets_m[i];
    }
    p
}

/// Largest bounding-box extent of points.
fn extent(p: &[Vec3]) -> f32 {
    let lo = p.iter().fold(Vec3::splat(f32::INFINITY), |a, b| a.min(*b));
    let hi = p.iter().fold(Vec3::splat(f32::NEG_INFINITY), |a, b| a.max(*b));
    (hi - lo).max_element()
}

/// The ROOT / JOINT names of a BVH text, read line by line (independent of the parser).
fn joint_lines(text: &str) -> Vec<String> {
    text.lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            match w.next() {
                Some("ROOT") | Some("JOINT") => Some(w.collect::<Vec<_>>().join(" ")),
                _ => None,
            }
        })
        .collect()
}

#[test]
fn bom_cr_only_and_tab_keywords_parse_to_the_same_motion() {
    let js = variant_joints(&[]);
    let (plain, oracle) = variant(&js, 9, false, "\t", 4242);
    let base = Bvh::parse(&plain, "plain.bvh").unwrap();
    let names: Vec<String> = js.iter().map(|j| j.name.to_string()).collect();
    let opts = BvhImportOptions { unit: BvhUnit::Centimetres, up: BvhUp::Y, ..Default::default() };
    let (s0, m0) = bvh_to_motion(&base, &opts).unwrap();
    assert_eq!(s0.joint_names, names, "every joint in file order");
    // the plain file's motion is right (against hand-written matrices), so equal motions below are right too
    let fk = fk_positions(&s0, &m0).unwrap();
    let mut e = 0.0f32;
    for t in 0..9 {
        for i in 0..names.len() {
            e = e.max((fk[t * names.len() + i] - (oracle[t][i] * 0.01).as_vec3()).length());
        }
    }
    assert!(e < 1e-5, "plain file FK vs hand FK {e}");
    let tabbed = plain.replace("Frame Time:", "Frame\tTime:").replace("Frames: ", "Frames:\t");
    let variants = [
        ("BOM", format!("\u{feff}{plain}")),
        ("CR only", plain.replace('\n', "\r")),
        ("CRLF", plain.replace('\n', "\r\n")),
        ("Frame<TAB>Time, Frames:<TAB>", tabbed.clone()),
        ("spaces, tab before the colon, upper case", plain.replace("Frame Time:", "FRAME   TIME\t:")),
        ("all at once", format!("\u{feff}{}", tabbed.replace('\n', "\r"))),
    ];
    for (what, text) in variants {
        assert_ne!(text, plain);
        let b = Bvh::parse(&text, "v.bvh").unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_eq!(b, base, "{what}: same joints, lines, channels and values");
        let (s, m) = bvh_to_motion(&b, &opts).unwrap();
        assert_eq!(s.joint_names, s0.joint_names, "{what}");
        assert_eq!(s.offsets_m, s0.offsets_m, "{what}");
        assert_eq!(m.rotations, m0.rotations, "{what}");
        assert_eq!(m.root_positions, m0.root_positions, "{what}");
        assert!((b.frame_time - 0.0333333).abs() < 1e-12, "{what}");
    }
    // the BOM is only skipped at the start; in the middle it stays an error
    let (_, msg) = bvh_err(&plain.replacen("ROOT", "\u{feff}ROOT", 1));
    assert!(msg.contains("unexpected"), "{msg}");
}

#[test]
fn missing_or_repeated_offset_is_an_error_naming_joint_and_line() {
    // GOOD: line 2 ROOT r, 4 its OFFSET, 6 JOINT a, 8 its OFFSET, 10 End Site, 12 its OFFSET
    let no_a = GOOD.replace("    OFFSET 0 1 0\n    CHANNELS", "    CHANNELS");
    let (line, msg) = bvh_err(&no_a);
    assert_eq!(msg, "joint \"a\" (line 6) has no OFFSET");
    assert_eq!(line, 13, "reported where joint a closes");
    let no_root = GOOD.replace("  OFFSET 0 0 0\n", "");
    let (line, msg) = bvh_err(&no_root);
    assert_eq!((line, msg.as_str()), (14, "joint \"r\" (line 2) has no OFFSET"));
    let no_end = GOOD.replace("      OFFSET 0 1 0\n", "");
    let (_, msg) = bvh_err(&no_end);
    assert_eq!(msg, "End Site \"a_end\" (line 10) has no OFFSET");
    let twice = GOOD.replace("    OFFSET 0 1 0\n    CHANNELS", "    OFFSET 0 1 0\n    OFFSET 0 2 0\n    CHANNELS");
    let (line, msg) = bvh_err(&twice);
    assert_eq!((line, msg.as_str()), (9, "joint \"a\" (line 6) has a second OFFSET"));
    let e = MotionError::Bvh { file: "bad.bvh".into(), line: 13, msg: "joint \"a\" (line 6) has no OFFSET".into() };
    assert_eq!(e.to_string(), "bad.bvh:13: joint \"a\" (line 6) has no OFFSET");
}

#[test]
fn cmu_file_keeps_every_joint_in_file_order_and_its_world_positions() {
    let Some(dir) = data_dir() else {
        eprintln!("MODI_DATA_DIR not set: skipping the CMU every-joint test");
        return;
    };
    let path = dir.join("fixtures/cmu_01_01_jump_30fps_120f.bvh");
    let text = std::fs::read_to_string(&path).unwrap();
    let want = joint_lines(&text);
    assert_eq!(want.len(), 31, "ROOT/JOINT lines of the file");
    let bvh = Bvh::read(&path).unwrap();
    let conv = bvh_convert(&bvh, &BvhImportOptions::default()).unwrap();
    assert_eq!(conv.skeleton.joint_names, want);
    let r = &conv.report;
    assert_eq!((r.unit, r.up), (BvhUnit::Custom(modi_motion::bvh::CMU_UNIT_M), BvhUp::Y), "{r:?}");
    assert!(r.dropped.is_empty() && r.lost.is_empty() && !r.reordered && r.is_lossless(), "{r:?}");
    assert_eq!(r.file_joints, want);
    // FK of the conversion == the file's own world positions
    let fk = fk_positions(&conv.skeleton, &conv.motion).unwrap();
    let n = want.len();
    let mut e = 0.0f64;
    for t in 0..bvh.frames {
        let (p, _) = bvh.world(t);
        for (i, name) in want.iter().enumerate() {
            let w = p[bvh.joint_index(name).unwrap()] * r.metres_per_unit;
            e = e.max((fk[t * n + i].as_dvec3() - w).length());
        }
    }
    println!("CMU 01_01: {n} joints in file order, FK vs Bvh::world {e:.2e} m");
    assert!(e <= 1e-5, "{e}");
    println!("{}", r.messages("cmu.bvh").join("\n"));
    assert!(r.messages("cmu.bvh")[0].starts_with("cmu.bvh: unit auto -> CMU unit (0.056444 m) (rest-pose extent 1.47 m)"), "{:?}", r.messages("x"));

    // mapping onto a subset is an explicit, reported step: LowerBack has a zero OFFSET (dropping it is exact),
    // Spine does not (dropping it straightens the back: the upper body moves)
    let sel: Vec<String> = want.iter().filter(|n| *n != "LowerBack").cloned().collect();
    let (s, m, rep) = select_joints(&bvh, &sel, &BvhImportOptions::default()).unwrap();
    assert_eq!(s.joint_names, sel);
    assert_eq!(rep.dropped, ["LowerBack"]);
    assert!(rep.lost.is_empty() && rep.is_lossless(), "{rep:?}");
    let measured = |s: &Skeleton, m: &modi_motion::Motion| {
        let fk = fk_positions(s, m).unwrap();
        let mut e = 0.0f64;
        for t in 0..bvh.frames {
            let (p, _) = bvh.world(t);
            for (i, name) in s.joint_names.iter().enumerate() {
                e = e.max((fk[t * s.len() + i].as_dvec3() - p[bvh.joint_index(name).unwrap()] * CMU).length());
            }
        }
        e
    };
    const CMU: f64 = modi_motion::bvh::CMU_UNIT_M;
    assert!(measured(&s, &m) <= 1e-5);
    let sel: Vec<String> = want.iter().filter(|n| *n != "Spine").cloned().collect();
    let (s, m, rep) = select_joints(&bvh, &sel, &BvhImportOptions::default()).unwrap();
    let e = measured(&s, &m);
    println!("CMU without Spine: report {:.4} m at {}, measured {e:.4} m", rep.max_position_change_m, rep.worst_joint);
    assert_eq!(rep.dropped, ["Spine"]);
    assert_eq!(rep.lost, ["Spine"]);
    assert!(!rep.is_lossless());
    assert!(e > 1e-3, "dropping a rotating bone moves the joints above it ({e} m)");
    assert!((rep.max_position_change_m - e).abs() < 1e-5, "report {} vs measured {e}", rep.max_position_change_m);
    // the joint that moved most is above the dropped bone (Spine1 or below it); the legs did not move
    let mut j = s.joint_index(&rep.worst_joint).unwrap() as i32;
    while j >= 0 && s.joint_names[j as usize] != "Spine1" {
        j = s.parents[j as usize];
    }
    assert!(j >= 0, "{} is not above Spine", rep.worst_joint);
    // reordering is reported too
    // the spine subtree (LowerBack ..) before the legs (LHipJoint ..), both below Hips
    let lower_back = want.iter().position(|n| n == "LowerBack").unwrap();
    let sel: Vec<String> = [&want[..1], &want[lower_back..], &want[1..lower_back]].concat();
    let (_, _, rep) = select_joints(&bvh, &sel, &BvhImportOptions::default()).unwrap();
    assert!(rep.reordered && rep.dropped.is_empty() && rep.is_lossless(), "{rep:?}");
}

/// Jasper's proportions scaled to `height` m (head to feet), optionally with other names (generic layout).
fn humanoid(height: f32, rename: bool) -> Skeleton {
    let j = Skeleton::jasper();
    let p = rest_positions(&j);
    let (lo, hi) = p.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), q| (a.min(q.y), b.max(q.y)));
    let k = height / (hi - lo);
    let names = if rename { j.joint_names.iter().map(|n| format!("c_{n}")).collect() } else { j.joint_names.clone() };
    Skeleton::new(names, j.parents.clone(), j.offsets_m.iter().map(|o| *o * k).collect(), 30.0, j.foot_joints.clone()).unwrap()
}

/// Largest distance between the rest positions of `a`'s joints and the same-named joints of `b` (root-relative).
fn rest_error(a: &Skeleton, b: &Skeleton) -> (f32, f32) {
    let (pa, pb) = (rest_positions(a), rest_positions(b));
    let mut e = 0.0f32;
    let mut same = Vec::new();
    for (i, n) in a.joint_names.iter().enumerate() {
        let j = b.joint_index(n).unwrap_or_else(|| panic!("{n} missing"));
        e = e.max((pa[i] - pb[j]).length());
        same.push(pb[j]);
    }
    (e, extent(&same) / extent(&pa))
}

#[test]
fn bvh_round_trips_keep_size_and_joint_count() {
    let mut lines = Vec::new();
    for h in [0.5f32, 0.75, 1.0, 1.1, 1.27, 1.5, 1.7, 2.0, 2.5] {
        for rename in [false, true] {
            let s = humanoid(h, rename);
            let m = random_motion(&s, 6, (h * 100.0) as u64);
            // written in centimetres, read back with every option on auto
            let text = bvh_string(&s, &m, &as_is()).unwrap();
            let c1 = bvh_convert(&Bvh::parse(&text, "a.bvh").unwrap(), &BvhImportOptions::default()).unwrap();
            assert_eq!((c1.report.unit, c1.report.up), (BvhUnit::Centimetres, BvhUp::Y), "{h} m: {:?}", c1.report);
            let (e, ratio) = rest_error(&s, &c1.skeleton);
            assert!(e <= 1e-6 * h && (ratio - 1.0).abs() <= 1e-6, "{h} m: rest error {e}, size ratio {ratio}");
            // every joint of the file came back: the 20 + the 6 zero-offset dummies the writer put at the branching
            // Hips and Spine2 (official layout: always, leaves as named End Sites; generic: the children differ)
            assert_eq!(c1.skeleton.joint_names, c1.report.file_joints);
            assert_eq!(c1.skeleton.len(), 26, "{h} m");
            let fk_err = {
                let (fa, fb) = (fk_positions(&s, &m).unwrap(), fk_positions(&c1.skeleton, &c1.motion).unwrap());
                let mut e = 0.0f32;
                for t in 0..m.frames {
                    for (i, n) in s.joint_names.iter().enumerate() {
                        e = e.max((fa[t * s.len() + i] - fb[t * c1.skeleton.len() + c1.skeleton.joint_index(n).unwrap()]).length());
                    }
                }
                e
            };
            assert!(fk_err <= TOL_M, "{h} m: FK {fk_err}");
            // BVH -> motion -> BVH -> motion: the same joints, the same size, the same BVH joints
            let text2 = bvh_string(&c1.skeleton, &c1.motion, &as_is()).unwrap();
            let c2 = bvh_convert(&Bvh::parse(&text2, "b.bvh").unwrap(), &BvhImportOptions::default()).unwrap();
            assert_eq!(c2.skeleton.joint_names, c1.skeleton.joint_names, "{h} m");
            let (e2, ratio2) = rest_error(&c1.skeleton, &c2.skeleton);
            assert!(e2 <= 1e-6 * h && (ratio2 - 1.0).abs() <= 1e-6, "{h} m: second trip {e2}, {ratio2}");
            let text3 = bvh_string(&c2.skeleton, &c2.motion, &as_is()).unwrap();
            assert_eq!(joint_lines(&text3), joint_lines(&text2), "{h} m");
            lines.push(format!(
                "{h:.2} m {}: {} joints, size ratio - 1 = {:.1e} then {:.1e}, rest error {e:.1e} m",
                if rename { "generic " } else { "official" },
                c1.skeleton.len(),
                ratio - 1.0,
                ratio2 - 1.0
            ));
        }
    }
    println!("{}", lines.join("\n"));
    // the issue's case: a 1.1 m skeleton in a metres file, read with --unit m, written (cm) and read with auto
    let s = humanoid(1.1, true);
    let m = random_motion(&s, 4, 11);
    let metres = bvh_string(&s, &m, &BvhWriteOptions { unit_m: 1.0, ..as_is() }).unwrap();
    let bvh = Bvh::parse(&metres, "m.bvh").unwrap();
    assert_eq!(BvhUnit::guess(&bvh), BvhUnit::Metres);
    let c1 = bvh_convert(&bvh, &BvhImportOptions { unit: BvhUnit::Metres, ..Default::default() }).unwrap();
    let cm = bvh_string(&c1.skeleton, &c1.motion, &as_is()).unwrap();
    let c2 = bvh_convert(&Bvh::parse(&cm, "cm.bvh").unwrap(), &BvhImportOptions::default()).unwrap();
    let (e, ratio) = rest_error(&s, &c2.skeleton);
    println!("1.1 m read in m, written in cm, read with auto: unit {:?}, size ratio - 1 = {:.1e}", c2.report.unit, ratio - 1.0);
    assert_eq!(c2.report.unit, BvhUnit::Centimetres);
    assert!(e <= 1.1e-6 && (ratio - 1.0).abs() <= 1e-6, "{e} {ratio}");
    // millimetres are recognised; inches are not guessed (documented): an adult in inches reads as cm
    let mm = bvh_string(&s, &m, &BvhWriteOptions { unit_m: 0.001, ..as_is() }).unwrap();
    assert_eq!(BvhUnit::guess(&Bvh::parse(&mm, "mm.bvh").unwrap()), BvhUnit::Millimetres);
    let inch = bvh_string(&humanoid(1.7, true), &m, &BvhWriteOptions { unit_m: 0.0254, ..as_is() }).unwrap();
    let inch = Bvh::parse(&inch, "in.bvh").unwrap();
    assert_eq!(BvhUnit::guess(&inch), BvhUnit::Centimetres);
    let c = bvh_convert(&inch, &BvhImportOptions { unit: BvhUnit::Inches, ..Default::default() }).unwrap();
    let (e, _) = rest_error(&humanoid(1.7, true), &c.skeleton);
    assert!(e < 2e-6, "--unit in: {e}");
}

#[test]
fn z_up_files_stand_up_exactly() {
    use std::f32::consts::FRAC_PI_2;
    // a Y-up character made Z-up: offsets, rotations (conjugated) and root rotated by +90° about X
    let s = Skeleton::jasper();
    let m = random_motion(&s, 12, 99);
    let a = glam::Quat::from_rotation_x(FRAC_PI_2);
    let sz =
        Skeleton::new(s.joint_names.clone(), s.parents.clone(), s.offsets_m.iter().map(|o| a * *o).collect(), s.fps, s.foot_joints.clone()).unwrap();
    let mz = modi_motion::Motion::new(
        m.rotations.iter().map(|q| (a * *q * a.inverse()).normalize()).collect(),
        m.root_positions.iter().map(|p| a * *p).collect(),
        m.contacts.clone(),
        s.foot_joints.len(),
    )
    .unwrap();
    let text = bvh_string(&sz, &mz, &as_is()).unwrap();
    let bvh = Bvh::parse(&text, "z.bvh").unwrap();
    let conv = bvh_convert(&bvh, &BvhImportOptions::default()).unwrap();
    let r = &conv.report;
    assert_eq!((r.up, r.up_guessed, r.up_from_rest_pose), (BvhUp::Z, true, true), "{r:?}");
    println!("{}", r.messages("z.bvh").join("\n"));
    // oracle: the file's own world positions turned by hand, (x, y, z) -> (x, z, -y): +Z up becomes +Y up and
    // the Z-up front (-Y) becomes +Z
    let fk = fk_positions(&conv.skeleton, &conv.motion).unwrap();
    let n = conv.skeleton.len();
    let mut e = 0.0f64;
    for t in 0..bvh.frames {
        let (p, _) = bvh.world(t);
        for (i, name) in conv.skeleton.joint_names.iter().enumerate() {
            let w = p[bvh.joint_index(name).unwrap()] * 0.01;
            e = e.max((fk[t * n + i].as_dvec3() - DVec3::new(w.x, w.z, -w.y)).length());
        }
    }
    println!("Z-up file -> +Y up: FK vs hand-rotated file FK {e:.2e} m");
    assert!(e <= 1e-5, "{e}");
    // which is the original Y-up motion again
    let f0 = fk_positions(&s, &m).unwrap();
    let mut e0 = 0.0f32;
    for t in 0..m.frames {
        for (i, name) in s.joint_names.iter().enumerate() {
            e0 = e0.max((f0[t * 20 + i] - fk[t * n + conv.skeleton.joint_index(name).unwrap()]).length());
        }
    }
    assert!(e0 <= TOL_M, "{e0}");
    // the character in its rest pose (identity rotations) stands along +Z in the file and along +Y after
    let still = modi_motion::Motion::new(vec![glam::Quat::IDENTITY; 40], vec![Vec3::new(0.0, 0.0, 0.9); 2], vec![1.0; 4], 2).unwrap();
    let sbvh = Bvh::parse(&bvh_string(&sz, &still, &as_is()).unwrap(), "still.bvh").unwrap();
    let (ps, _) = sbvh.world(0);
    let (fh, fp) = (ps[sbvh.joint_index("Head").unwrap()], ps[0]);
    assert!(fh.z - fp.z > 40.0 && (fh.y - fp.y).abs() < 5.0, "the file stands along +Z: head - hips = {:?} cm", fh - fp);
    let st = bvh_convert(&sbvh, &BvhImportOptions::default()).unwrap();
    let fs = fk_positions(&st.skeleton, &st.motion).unwrap();
    let d = fs[st.skeleton.joint_index("Head").unwrap()] - fs[0];
    println!("standing rest pose after the conversion: head - hips = {d:?} m");
    assert!(d.y > 0.4 && d.z.abs() < 0.05, "stands along +Y: {d:?}");
    let head = conv.skeleton.joint_index("Head").unwrap();
    let y = bvh_convert(&bvh, &BvhImportOptions { up: BvhUp::Y, ..Default::default() }).unwrap();
    assert_eq!((y.report.up, y.report.up_guessed), (BvhUp::Y, false));
    let fy = fk_positions(&y.skeleton, &y.motion).unwrap();
    let (p0, _) = bvh.world(0);
    let w = p0[bvh.joint_index("Head").unwrap()] * 0.01;
    assert!((fy[head].as_dvec3() - w).length() < 1e-5, "--up y keeps the file's axes");
    // and an explicit --up z on a Y-up file rotates it the same way (no guessing involved)
    let yfile = Bvh::parse(&bvh_string(&s, &m, &as_is()).unwrap(), "y.bvh").unwrap();
    assert_eq!(BvhUp::guess(&yfile), BvhUp::Y);
    let forced = bvh_convert(&yfile, &BvhImportOptions { up: BvhUp::Z, ..Default::default() }).unwrap();
    let ff = fk_positions(&forced.skeleton, &forced.motion).unwrap();
    let (py, _) = yfile.world(3);
    let w = py[yfile.joint_index("Head").unwrap()] * 0.01;
    let got = ff[3 * forced.skeleton.len() + forced.skeleton.joint_index("Head").unwrap()].as_dvec3();
    assert!((got - DVec3::new(w.x, w.z, -w.y)).length() < 1e-5);
}
