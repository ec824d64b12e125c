//! BVH conversion in the CLI without silent loss (issue 11): `export --format positions` writes OUT.joints.json
//! naming the joint axis, every joint of a BVH is kept in file order, BVH -> BVH round trips keep the joints and
//! the size, `--unit` / `--up` and their printed auto choices, exact mapping of a MoDi BVH back onto its skeleton,
//! `stats` contact "n/a" without feet, and the parser's accepted and refused variants, end to end.

use std::path::{Path, PathBuf};

mod common;
use common::{modi, repo, small_model};

fn ok(args: &[&str]) -> (String, String) {
    let (ok, out, err) = modi(args);
    assert!(ok, "modi {}: {err}", args.join(" "));
    (out, err)
}

/// A shared fixture, or None (skipped loudly) without MODI_DATA_DIR.
fn fixture(name: &str) -> Option<PathBuf> {
    let Some(d) = std::env::var_os("MODI_DATA_DIR") else {
        eprintln!("MODI_DATA_DIR not set: skipping the {name} part");
        return None;
    };
    let p = PathBuf::from(d);
    let p = if p.is_absolute() { p } else { repo().join(p) };
    Some(p.join("fixtures").join(name))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The ROOT / JOINT names of a BVH file, read line by line (independent of the parser).
fn joint_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            match w.next() {
                Some("ROOT") | Some("JOINT") => Some(w.collect::<Vec<_>>().join(" ")),
                _ => None,
            }
        })
        .collect()
}

/// Positions export of `input` (extra args appended): (joint names from OUT.joints.json, the json, (B, T, J, 3)
/// positions as [t][j], stderr).
fn positions(input: &Path, out: &Path, extra: &[&str]) -> (Vec<String>, serde_json::Value, Vec<Vec<[f32; 3]>>, String) {
    let mut args = vec!["export", "--input", s(input), "--format", "positions", "--out", s(out)];
    args.extend_from_slice(extra);
    let (stdout, err) = ok(&args);
    let json_path = out.with_extension("joints.json");
    assert!(stdout.contains(s(out)) && stdout.contains(s(&json_path)), "both files reported: {stdout}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    let names: Vec<String> = v["joints"].as_array().unwrap().iter().map(|n| n.as_str().unwrap().to_string()).collect();
    let a = modi::npy::read(out).unwrap();
    let [b, t, j, c] = a.shape[..] else { panic!("shape {:?}", a.shape) };
    assert_eq!((b, j, c), (1, names.len(), 3), "the joint axis is the json's list");
    let shape: Vec<usize> = v["shape"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect();
    assert_eq!(shape, a.shape);
    let p = (0..t).map(|tt| (0..j).map(|jj| std::array::from_fn(|k| a.data[(tt * j + jj) * 3 + k])).collect()).collect();
    (names, v, p, err)
}

/// Largest difference of the root-relative positions (joint 0 subtracted per frame) of two clips, matched by name.
fn shape_error(na: &[String], a: &[Vec<[f32; 3]>], nb: &[String], b: &[Vec<[f32; 3]>]) -> f32 {
    assert_eq!(a.len(), b.len());
    let rel = |p: &Vec<[f32; 3]>, j: usize| [p[j][0] - p[0][0], p[j][1] - p[0][1], p[j][2] - p[0][2]];
    let mut e = 0.0f32;
    for (t, (pa, pb)) in a.iter().zip(b).enumerate() {
        for (i, n) in na.iter().enumerate() {
            let k = nb.iter().position(|x| x == n).unwrap_or_else(|| panic!("{n} missing at frame {t}"));
            let (x, y) = (rel(pa, i), rel(pb, k));
            e = e.max(((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt());
        }
    }
    e
}

#[test]
fn positions_export_names_every_joint_of_a_cmu_file_in_file_order() {
    let Some(cmu) = fixture("cmu_01_01_jump_30fps_120f.bvh") else { return };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let want = joint_lines(&cmu);
    assert_eq!(want.len(), 31);
    let (names, v, p, err) = positions(&cmu, &d.join("p.npy"), &[]);
    println!("{err}");
    assert_eq!(names, want, "every ROOT/JOINT, file order");
    assert_eq!(p.len(), 120);
    assert!(err.contains("unit auto -> CMU unit (0.056444 m)") && err.contains("up auto -> Y"), "{err}");
    assert!(err.contains("kept all 31 joints in file order"), "{err}");
    let parents: Vec<i64> = v["parents"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
    let idx = |n: &str| want.iter().position(|x| x == n).unwrap() as i64;
    assert_eq!(parents[0], -1);
    assert_eq!(parents[idx("LeftUpLeg") as usize], idx("LHipJoint"));
    assert_eq!(parents[idx("Head") as usize], idx("Neck1"));
    assert!((v["fps"].as_f64().unwrap() - 30.0).abs() < 1e-3 && v["unit"] == "m" && v["up"] == "+Y", "{v}");
    // positions against the parser's own joint-space FK of the file (root-relative: the floor placement may lift)
    let bvh = modi::motion::bvh::Bvh::read(&cmu).unwrap();
    let mut e = 0.0f64;
    for (t, frame) in p.iter().enumerate() {
        let (w, _) = bvh.world(t);
        let r = w[0] * modi::motion::bvh::CMU_UNIT_M;
        for (i, n) in names.iter().enumerate() {
            let q = w[bvh.joint_index(n).unwrap()] * modi::motion::bvh::CMU_UNIT_M - r;
            let got = glam::DVec3::new((frame[i][0] - frame[0][0]) as f64, (frame[i][1] - frame[0][1]) as f64, (frame[i][2] - frame[0][2]) as f64);
            e = e.max((got - q).length());
        }
    }
    println!("CMU positions export vs Bvh::world: {e:.2e} m");
    assert!(e < 1e-5, "{e}");
    // both files or neither: a folder where the json goes fails the command and leaves no .npy
    std::fs::create_dir(d.join("q.joints.json")).unwrap();
    let (ok, _, err) = modi(&["export", "--input", s(&cmu), "--format", "positions", "--out", s(&d.join("q.npy"))]);
    assert!(!ok && err.contains("q.joints.json"), "{err}");
    assert!(!d.join("q.npy").exists(), "no .npy without its joints.json");
}

#[test]
fn bvh_to_bvh_round_trips_keep_joints_and_size() {
    for (name, joints, note) in [
        ("cmu_01_01_jump_30fps_120f.bvh", 31, "kept all 31 joints"),
        ("NC_bandai2_walk_normal_001_60f.bvh", 21, "dropped the ground-projection root \"joint_Root\""),
        ("modi_generated_mixamo_30441.bvh", 20, "mapped onto the official MoDi skeleton (20 joints, feet LeftFoot, RightFoot)"),
    ] {
        let Some(src) = fixture(name) else { return };
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let (n0, _, p0, err) = positions(&src, &d.join("p0.npy"), &[]);
        assert!(err.contains(note), "{name}: {err}");
        assert_eq!(n0.len(), joints, "{name}: {n0:?}");
        // BVH -> BVH -> BVH
        ok(&["export", "--input", s(&src), "--format", "bvh", "--out", s(&d.join("a.bvh"))]);
        ok(&["export", "--input", s(&d.join("a.bvh")), "--format", "bvh", "--out", s(&d.join("b.bvh"))]);
        let (na, _, pa, err_a) = positions(&d.join("a.bvh"), &d.join("pa.npy"), &[]);
        let (nb, _, pb, _) = positions(&d.join("b.bvh"), &d.join("pb.npy"), &[]);
        assert!(err_a.contains("unit auto -> cm"), "{name}: what we write reads back as cm: {err_a}");
        assert_eq!(na, n0, "{name}: same joints after one trip");
        assert_eq!(nb, n0, "{name}: and after two");
        assert_eq!(joint_lines(&d.join("b.bvh")), joint_lines(&d.join("a.bvh")), "{name}: the written hierarchies agree");
        let (e1, e2) = (shape_error(&n0, &p0, &na, &pa), shape_error(&n0, &p0, &nb, &pb));
        // size: the largest root-relative extent of the clip, before and after
        let ext = |p: &[Vec<[f32; 3]>]| {
            p.iter()
                .flat_map(|f| f.iter().map(move |q| ((q[0] - f[0][0]).powi(2) + (q[1] - f[0][1]).powi(2) + (q[2] - f[0][2]).powi(2)).sqrt()))
                .fold(0.0f32, f32::max)
        };
        let ratio = ext(&pb) / ext(&p0);
        println!("{name}: {} joints, BVH->BVH->BVH shape error {e1:.2e} / {e2:.2e} m, size ratio {ratio:.7}", n0.len());
        assert!(e1 < 1e-4 && e2 < 1e-4, "{name}: {e1} {e2}");
        assert!((ratio - 1.0).abs() < 1e-5, "{name}: {ratio}");
    }
}

#[test]
fn sampled_bvh_maps_back_exactly_onto_the_model_skeleton() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = small_model();
    ok(&["sample", "--model", &m, "--count", "1", "--seed", "2", "--format", "bvh", "--backend", "cpu", "--out-dir", s(d)]);
    let bvh = d.join("modi_2.bvh");
    // the official layout adds 6 zero-offset dummies; they are dropped without loss (and said so)
    assert_eq!(joint_lines(&bvh).len(), 21);
    let (names, _, _, err) = positions(&bvh, &d.join("p.npy"), &[]);
    assert_eq!(names, modi::motion::skeleton::JASPER_JOINTS);
    assert!(err.contains("mapped onto the official MoDi skeleton (20 joints, feet LeftFoot, RightFoot): dropped 6 zero-offset joint(s)"), "{err}");
    // with --model the model's skeleton is the target
    let (names, _, _, err) = positions(&bvh, &d.join("q.npy"), &["--model", &m]);
    assert_eq!(names.len(), 20);
    assert!(err.contains("mapped onto the skeleton of model") && err.contains("(20 joints, feet LeftFoot, RightFoot)"), "{err}");
}

/// A 1.1 m tall stick figure (head top 0.5 m above the hips, feet 0.6 m below), Y-up, in `scale` units per metre
/// (1 = metres); `z_up` stands it along +Z instead ((x, y, z) -> (x, -z, y)). Three frames, the knee bending.
fn figure(scale: f64, z_up: bool) -> String {
    let v = |x: f64, y: f64, z: f64| {
        let (x, y, z) = (x * scale, y * scale, z * scale);
        if z_up { format!("{x:.6} {:.6} {y:.6}", -z) } else { format!("{x:.6} {y:.6} {z:.6}") }
    };
    let root_pos = |t: f64| v(0.1 * t, 0.0, 0.02 * t);
    let mut s = String::from("HIERARCHY\nROOT Hips\n{\n");
    s += &format!("  OFFSET {}\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n", v(0.0, 0.0, 0.0));
    s += &format!("  JOINT Spine\n  {{\n    OFFSET {}\n    CHANNELS 3 Zrotation Yrotation Xrotation\n", v(0.0, 0.25, 0.0));
    s += &format!("    JOINT Head\n    {{\n      OFFSET {}\n      CHANNELS 3 Zrotation Yrotation Xrotation\n", v(0.0, 0.15, 0.0));
    s += &format!("      End Site\n      {{\n        OFFSET {}\n      }}\n    }}\n  }}\n", v(0.0, 0.1, 0.0));
    for (side, x) in [("Left", 0.1), ("Right", -0.1)] {
        s += &format!("  JOINT {side}Leg\n  {{\n    OFFSET {}\n    CHANNELS 3 Zrotation Yrotation Xrotation\n", v(x, -0.05, 0.0));
        s += &format!("    JOINT {side}Knee\n    {{\n      OFFSET {}\n      CHANNELS 3 Zrotation Yrotation Xrotation\n", v(0.0, -0.3, 0.0));
        s += &format!("      JOINT {side}Foot\n      {{\n        OFFSET {}\n        CHANNELS 3 Zrotation Yrotation Xrotation\n", v(0.0, -0.25, 0.0));
        s += &format!("        End Site\n        {{\n          OFFSET {}\n        }}\n      }}\n    }}\n  }}\n", v(0.0, 0.0, 0.1));
    }
    s += "}\nMOTION\nFrames: 3\nFrame Time: 0.0333333\n";
    for t in 0..3 {
        let knee = format!("0 0 {}", 20 * t); // Zrotation Yrotation Xrotation: a bend about the lateral X axis in both layouts
        // root rotation, Spine, Head, LeftLeg, LeftKnee, LeftFoot, RightLeg, RightKnee, RightFoot
        let rot = ["0 0 0", "0 0 0", "0 0 0", "0 0 0", &knee, "0 0 0", "0 0 0", &knee, "0 0 0"];
        s += &format!("{} {}\n", root_pos(t as f64), rot.join(" "));
    }
    s
}

#[test]
fn unit_and_up_options_with_printed_auto_choices() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let height = |n: &[String], p: &[Vec<[f32; 3]>]| {
        let y = |j: &str| p[0][n.iter().position(|x| x == j).unwrap()][1];
        y("Head") - y("LeftFoot")
    };
    std::fs::write(d.join("m.bvh"), figure(1.0, false)).unwrap();
    // the issue's case: read in metres, written (cm), read back with auto: the same size
    let (_, err) = ok(&["export", "--input", s(&d.join("m.bvh")), "--unit", "m", "--format", "bvh", "--out", s(&d.join("cm.bvh"))]);
    assert!(!err.contains("unit auto"), "an explicit unit is not guessed: {err}");
    let (n_m, _, p_m, err) = positions(&d.join("m.bvh"), &d.join("pm.npy"), &[]);
    assert!(err.contains("m.bvh: unit auto -> m (rest-pose extent 1.10 m)"), "{err}");
    let (n_cm, _, p_cm, err) = positions(&d.join("cm.bvh"), &d.join("pcm.npy"), &[]);
    assert!(err.contains("cm.bvh: unit auto -> cm"), "{err}");
    let (hm, hcm) = (height(&n_m, &p_m), height(&n_cm, &p_cm));
    println!("1.1 m figure: head - foot {hm:.6} m (file in m), {hcm:.6} m (after m -> cm BVH, read with auto)");
    assert!((hm - 1.0).abs() < 1e-6, "Head joint 0.4 m above the hips, foot joint 0.6 m below, knees straight at frame 0: {hm}");
    assert!((hcm / hm - 1.0).abs() < 1e-6, "{hcm} vs {hm}");
    assert!(shape_error(&n_m, &p_m, &n_cm, &p_cm) < 1e-6);
    // explicit units scale as they say
    let (n_in, _, p_in, _) = positions(&d.join("m.bvh"), &d.join("pin.npy"), &["--unit", "in"]);
    assert!((height(&n_in, &p_in) / hm - 0.0254).abs() < 1e-6);
    let (n_mm, _, p_mm, _) = positions(&d.join("m.bvh"), &d.join("pmm.npy"), &["--unit", "mm"]);
    assert!((height(&n_mm, &p_mm) / hm - 0.001).abs() < 1e-7);
    std::fs::write(d.join("mm.bvh"), figure(1000.0, false)).unwrap();
    let (_, _, _, err) = positions(&d.join("mm.bvh"), &d.join("pmm2.npy"), &[]);
    assert!(err.contains("unit auto -> mm"), "{err}");
    // Z up: stood up by -90° about X, printed; the same figure as the Y-up file
    std::fs::write(d.join("z.bvh"), figure(100.0, true)).unwrap();
    let (n_z, _, p_z, err) = positions(&d.join("z.bvh"), &d.join("pz.npy"), &[]);
    println!("{err}");
    assert!(err.contains("z.bvh: up auto -> Z") && err.contains("rotated -90° about X to +Y up"), "{err}");
    let e = shape_error(&n_m, &p_m, &n_z, &p_z);
    println!("Z-up figure vs Y-up figure after --up auto: {e:.2e} m");
    assert!(e < 1e-6, "{e}");
    // --up y leaves it lying: the head is then along +Z of the hips
    let (n_y, _, p_y, err) = positions(&d.join("z.bvh"), &d.join("py.npy"), &["--up", "y"]);
    assert!(!err.contains("up auto"), "{err}");
    let head = n_y.iter().position(|x| x == "Head").unwrap();
    assert!((p_y[0][head][2] - p_y[0][0][2] - 0.4).abs() < 1e-6 && (p_y[0][head][1] - p_y[0][0][1]).abs() < 1e-6, "{:?}", p_y[0][head]);
    // --up z on the Y-up file turns it the other way: the head ends up along -Z... of the hips
    let (n_f, _, p_f, _) = positions(&d.join("m.bvh"), &d.join("pf.npy"), &["--up", "z"]);
    let hf = n_f.iter().position(|x| x == "Head").unwrap();
    assert!((p_f[0][hf][2] - p_f[0][0][2] + 0.4).abs() < 1e-6, "(x, y, z) -> (x, z, -y): {:?}", p_f[0][hf]);
    // stats and render take the same options
    ok(&["stats", s(&d.join("z.bvh")), "--unit", "cm", "--up", "z"]);
    ok(&["render", "--input", s(&d.join("z.bvh")), "--unit", "cm", "--up", "z", "--panels", "2", "--columns", "2", "--out", s(&d.join("z.png"))]);
    let (ok_, _, err) = modi(&["stats", s(&d.join("z.bvh")), "--unit", "yards"]);
    assert!(!ok_ && err.contains("yards"), "{err}");
}

#[test]
fn stats_contact_is_na_without_feet() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("f.bvh"), figure(100.0, false)).unwrap();
    let (out, _) = ok(&["stats", s(&d.join("f.bvh"))]);
    println!("{out}");
    let row = out.lines().find(|l| l.trim_start().starts_with("0 ")).unwrap();
    assert_eq!(row.split_whitespace().nth(2), Some("n/a"), "contact column: {row}");
    assert!(out.contains("contact agreement n/a"), "the mean does not count n/a as 0: {out}");
    let (out, _) = ok(&["stats", s(&d.join("f.bvh")), "--feet", "LeftFoot,RightFoot"]);
    let row = out.lines().find(|l| l.trim_start().starts_with("0 ")).unwrap();
    let ca: f32 = row.split_whitespace().nth(2).unwrap().parse().unwrap_or_else(|_| panic!("a number with feet: {row}"));
    assert!((0.0..=1.0).contains(&ca));
    assert!(out.contains(&format!("contact agreement {ca:.3}")), "{out}");
}

#[test]
fn parser_variants_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let plain = figure(100.0, false);
    std::fs::write(d.join("plain.bvh"), &plain).unwrap();
    std::fs::write(d.join("odd.bvh"), format!("\u{feff}{}", plain.replace("Frame Time:", "Frame\tTime:").replace('\n', "\r"))).unwrap();
    let (na, _, pa, _) = positions(&d.join("plain.bvh"), &d.join("a.npy"), &[]);
    let (nb, _, pb, _) = positions(&d.join("odd.bvh"), &d.join("b.npy"), &[]);
    assert_eq!(na, nb);
    assert_eq!(pa, pb, "BOM + CR-only + Frame<TAB>Time: the same positions, bit for bit");
    // a joint without OFFSET is an error naming the file, the line, the joint and its line
    let broken = plain.replacen("      OFFSET 0.000000 15.000000 0.000000\n", "", 1);
    assert_ne!(broken, plain);
    let head_line = broken.lines().position(|l| l.trim() == "JOINT Head").unwrap() + 1;
    std::fs::write(d.join("broken.bvh"), broken).unwrap();
    let (ok_, _, err) = modi(&["export", "--input", s(&d.join("broken.bvh")), "--format", "positions", "--out", s(&d.join("c.npy"))]);
    let want = format!("joint \"Head\" (line {head_line}) has no OFFSET");
    assert!(!ok_ && err.contains("broken.bvh:") && err.contains(&want), "{err}");
    assert!(!d.join("c.npy").exists() && !d.join("c.joints.json").exists());
}
