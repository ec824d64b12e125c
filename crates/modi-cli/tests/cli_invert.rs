//! `modi invert` end to end (issue 12, part 4), on `tests/golden/model_small_encoder.safetensors` (Jasper
//! skeleton, random encoder, fps 30, T = 64): the files and their shapes, target.npy against the BVH's own FK,
//! recon.npy against `generate --wplus`, the JSON report recomputed here, windowing / stitching of long and short
//! clips, a CMU BVH retargeted (bone directions exact), glTF animations (our own export read back to the motion's
//! FK; a real character's clip chosen by name), and bad inputs (exit 2, file named, nothing written).
//!
//! BVH fixtures come from `$MODI_DATA_DIR/fixtures` (skipped loudly without it; a failure under CI).

use modi::motion::{self as mm, Motion};
use modi::{Model, npy};
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::repo;

fn modi(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_modi")).args(args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn ok(args: &[&str]) -> (String, String) {
    let (code, out, err) = modi(args);
    assert_eq!(code, 0, "modi {}: {err}", args.join(" "));
    (out, err)
}

fn model_path() -> String {
    repo().join("tests/golden/model_small_encoder.safetensors").to_str().unwrap().to_string()
}

fn model() -> Model {
    Model::load(Path::new(&model_path())).unwrap()
}

/// A shared fixture; `None` (skipped loudly) without MODI_DATA_DIR, a panic under CI.
fn fixture(name: &str) -> Option<PathBuf> {
    let Some(d) = std::env::var_os("MODI_DATA_DIR") else {
        assert!(std::env::var_os("CI").is_none(), "CI is set but MODI_DATA_DIR is not: the {name} test needs the shared data");
        eprintln!("MODI_DATA_DIR not set: SKIPPING the {name} part");
        return None;
    };
    let p = PathBuf::from(d);
    let p = if p.is_absolute() { p } else { repo().join(p) };
    let p = p.join("fixtures").join(name);
    assert!(p.is_file(), "{} is missing", p.display());
    Some(p)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn report(dir: &Path, stem: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{stem}.invert.json"))).unwrap()).unwrap()
}

/// The report's numbers recomputed from target.npy and recon.npy, independently of the library's code paths
/// (per-window RMS; per-joint mean / max FK distance over the non-padding frames).
fn check_report_numbers(dir: &Path, stem: &str) {
    let m = model();
    let [k, j, t] = m.meta.motion_shape();
    let target = npy::read(&dir.join(format!("{stem}.target.npy"))).unwrap();
    let recon = npy::read(&dir.join(format!("{stem}.recon.npy"))).unwrap();
    let r = report(dir, stem);
    let windows = r["windows"].as_array().unwrap();
    assert_eq!(target.shape[0], windows.len());
    let per = k * j * t;
    for (w, win) in windows.iter().enumerate() {
        let rms = ((0..per).map(|i| (recon.data[w * per + i] as f64 - target.data[w * per + i] as f64).powi(2)).sum::<f64>() / per as f64).sqrt();
        let got = win["normalised_l2"].as_f64().unwrap();
        assert!((rms - got).abs() <= 1e-9 * rms.max(1.0), "window {w}: L2 {got} vs recomputed {rms}");
    }
    let (skeleton, mt) = mm::decode(&m.meta, &target.data, windows.len()).unwrap();
    let (_, mr) = mm::decode(&m.meta, &recon.data, windows.len()).unwrap();
    let n = skeleton.len();
    let mut sum = vec![0.0f64; n];
    let mut max = vec![0.0f64; n];
    let mut count = 0;
    for (w, win) in windows.iter().enumerate() {
        let valid = win["valid_frames"].as_u64().unwrap() as usize;
        let pt = mm::fk_positions(&skeleton, &mt[w]).unwrap();
        let pr = mm::fk_positions(&skeleton, &mr[w]).unwrap();
        for f in 0..valid {
            for i in 0..n {
                let d = (pt[f * n + i] - pr[f * n + i]).length() as f64 * 1e3;
                sum[i] += d;
                max[i] = max[i].max(d);
            }
        }
        count += valid;
    }
    let joints = r["joints"].as_array().unwrap();
    assert_eq!(joints.len(), n);
    for (i, jr) in joints.iter().enumerate() {
        assert_eq!(jr["name"], skeleton.joint_names[i]);
        let (mean, mx) = (sum[i] / count as f64, max[i]);
        assert!((jr["mean_mm"].as_f64().unwrap() - mean).abs() <= 1e-6 * mean.max(1.0), "joint {i} mean");
        assert!((jr["max_mm"].as_f64().unwrap() - mx).abs() <= 1e-6 * mx.max(1.0), "joint {i} max");
    }
}

/// recon.npy equals `modi generate --wplus STEM.wplus.npy` on the same model (same backend: cpu).
fn check_recon_is_generate(dir: &Path, stem: &str) {
    let g = dir.join("gen.npy");
    ok(&["generate", "--model", &model_path(), "--wplus", s(&dir.join(format!("{stem}.wplus.npy"))), "--backend", "cpu", "--out", s(&g)]);
    let a = npy::read(&g).unwrap();
    let b = npy::read(&dir.join(format!("{stem}.recon.npy"))).unwrap();
    assert_eq!(a.shape, b.shape);
    let worst = a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "recon.npy vs generate --wplus: max abs {worst}");
}

/// The stitching of the module doc, written out again here: window by window, linear cross-fade over the overlap
/// with the previous window.
fn stitch_here(win: &[f32], starts: &[usize], rows: usize, t: usize, frames: usize) -> Vec<f32> {
    let total = starts.last().unwrap() + t;
    let mut out = vec![0.0f32; rows * total.max(frames)];
    let total = total.max(frames);
    for (w, &st) in starts.iter().enumerate() {
        let prev_end = if w == 0 { st } else { starts[w - 1] + t };
        for f in 0..t {
            let a = if st + f < prev_end { f as f32 / (prev_end - st) as f32 } else { 1.0 };
            for r in 0..rows {
                let o = &mut out[r * total + st + f];
                *o = (1.0 - a) * *o + a * win[(w * rows + r) * t + f];
            }
        }
    }
    (0..rows).flat_map(|r| out[r * total..r * total + frames].to_vec()).collect()
}

/// A procedural motion on the model's skeleton (`frames` frames: swinging joints, walking root), normalised.
fn procedural_input(frames: usize) -> Vec<f32> {
    let m = model();
    let skeleton = mm::skeleton_of(&m.meta).unwrap();
    let codec = mm::codec_of(&m.meta, &skeleton).unwrap();
    codec.encode(&[procedural_motion(&skeleton, frames, false)]).unwrap()
}

/// A smooth procedural motion on `skeleton`; with `identity_under_root` the bones under the root keep identity
/// rotations (the data's convention, as the training data and real mocap).
fn procedural_motion(skeleton: &mm::Skeleton, frames: usize, identity_under_root: bool) -> Motion {
    let n = skeleton.len();
    let mut rot = Vec::new();
    let mut root = Vec::new();
    for t in 0..frames {
        let ph = t as f32 * 0.15;
        for i in 0..n {
            let a = 0.3 * (ph + i as f32).sin();
            let keep = identity_under_root && skeleton.parents[i] == 0;
            rot.push(if keep { glam::Quat::IDENTITY } else { glam::Quat::from_euler(glam::EulerRot::XYZ, a, 0.5 * a, 0.2 * a) });
        }
        root.push(glam::Vec3::new(0.1 * ph.sin(), 0.9 + 0.02 * ph.cos(), 0.03 * t as f32));
    }
    Motion::new(rot, root, Vec::new(), skeleton.foot_joints.len()).unwrap()
}

#[test]
fn jasper_bvh_files_target_recon_and_report() {
    let Some(bvh) = fixture("modi_generated_mixamo_30441.bvh") else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // the official BVHs are 30 fps data that claim 24: --fps 30 keeps the 64 frames as they are
    let (stdout, stderr) =
        ok(&["invert", "--model", &model_path(), "--input", s(&bvh), "--out-dir", s(&out), "--format", "bvh", "--fps", "30", "--backend", "cpu"]);
    eprintln!("{stderr}");
    let stem = "modi_generated_mixamo_30441";
    for ext in ["wplus.npy", "target.npy", "recon.npy", "recon.bvh", "invert.json"] {
        let p = out.join(format!("{stem}.{ext}"));
        assert!(p.is_file(), "{} missing", p.display());
        assert!(stdout.contains(s(&p)), "stdout names {}", p.display());
    }
    assert!(stderr.contains("mapped onto the model's 20 joints by names"), "{stderr}");
    let m = model();
    let [k, j, t] = m.meta.motion_shape();
    let w = npy::read(&out.join(format!("{stem}.wplus.npy"))).unwrap();
    assert_eq!(w.shape, vec![1, m.meta.n_latent, m.meta.latent_dim]);
    let target = npy::read(&out.join(format!("{stem}.target.npy"))).unwrap();
    assert_eq!(target.shape, vec![1, k, j, t]);
    assert_eq!(npy::read(&out.join(format!("{stem}.recon.npy"))).unwrap().shape, vec![1, k, j, t]);
    let r = report(&out, stem);
    assert_eq!(r["mapping"]["method"], "names");
    assert_eq!(r["frames"], 64);
    assert!(r["padded_from"].is_null());
    // target.npy decoded = the BVH's own FK (file units x guessed unit, +Y up), relative to frame 0's root (a
    // window's root velocity starts at 0, so its decoded root starts at the origin)
    let parsed = mm::bvh::Bvh::read(&bvh).unwrap();
    let unit = mm::bvh::BvhUnit::AutoHumanoid.metres_per_unit(&parsed);
    assert_eq!(mm::bvh::BvhUp::guess(&parsed), mm::bvh::BvhUp::Y);
    let (skeleton, motions) = mm::decode(&m.meta, &target.data, 1).unwrap();
    let pos = mm::fk_positions(&skeleton, &motions[0]).unwrap();
    let n = skeleton.len();
    let (p0, _) = parsed.world(0);
    let root0 = p0[parsed.joint_index("Hips").unwrap()];
    let mut worst = 0.0f64;
    for f in 0..t {
        let (p, _) = parsed.world(f);
        for (i, name) in skeleton.joint_names.iter().enumerate() {
            let want = (p[parsed.joint_index(name).unwrap()] - root0) * unit;
            worst = worst.max((pos[f * n + i].as_dvec3() - want).length());
        }
    }
    // the golden model's right arm offsets are mirrored copies of the left's (27.459 vs the file's 27.504 cm):
    // that bone-length difference is the whole error, and the report states it as the mapping error
    let mapping_mm = r["mapping"]["max_mapping_error_mm"].as_f64().unwrap();
    eprintln!("target.npy vs BVH FK: worst {:.3} mm (reported mapping error {mapping_mm:.3} mm)", worst * 1e3);
    assert!(worst < 2e-3, "target.npy decodes to the BVH's joint positions within 2 mm, worst {:.3} mm", worst * 1e3);
    assert!(worst * 1e3 <= mapping_mm + 0.05, "beyond the mapping's bone lengths, normalising adds < 0.05 mm");
    check_recon_is_generate(&out, stem);
    check_report_numbers(&out, stem);
    // the recon BVH reads back with the clip's 64 frames
    let back = mm::bvh::Bvh::read(&out.join(format!("{stem}.recon.bvh"))).unwrap();
    assert_eq!(back.frames, 64);
}

#[test]
fn jasper_bvh_at_its_claimed_24_fps_is_resampled() {
    let Some(bvh) = fixture("modi_generated_mixamo_30441.bvh") else { return };
    let dir = tempfile::tempdir().unwrap();
    let (_, stderr) =
        ok(&["invert", "--model", &model_path(), "--input", s(&bvh), "--out-dir", s(dir.path()), "--format", "npy", "--backend", "cpu"]);
    // 64 frames at 24 fps span 63/24 s: floor(63 * 30 / 24) + 1 = 79 frames at 30 fps
    assert!(stderr.contains("resampled 64 frames"), "{stderr}");
    let r = report(dir.path(), "modi_generated_mixamo_30441");
    assert_eq!(r["frames"], 79);
    let starts: Vec<u64> = r["windows"].as_array().unwrap().iter().map(|w| w["start"].as_u64().unwrap()).collect();
    assert_eq!(starts, vec![0, 15]);
    let st = npy::read(&dir.path().join("modi_generated_mixamo_30441.recon_stitched.npy")).unwrap();
    assert_eq!(st.shape[3], 79);
    check_report_numbers(dir.path(), "modi_generated_mixamo_30441");
}

#[test]
fn long_clip_windows_and_stitching() {
    let m = model();
    let [k, j, t] = m.meta.motion_shape();
    let frames = 150;
    let input = procedural_input(frames);
    let dir = tempfile::tempdir().unwrap();
    let inp = dir.path().join("long.npy");
    npy::write(&inp, &[1, k, j, frames], &input).unwrap();
    let out = dir.path().join("o");
    ok(&["invert", "--model", &model_path(), "--input", s(&inp), "--out-dir", s(&out), "--format", "npy", "--backend", "cpu"]);
    let r = report(&out, "long");
    let starts: Vec<usize> = r["windows"].as_array().unwrap().iter().map(|w| w["start"].as_u64().unwrap() as usize).collect();
    assert_eq!(starts, vec![0, 32, 64, 86], "hop T/2, the last window ending at frame 150");
    assert_eq!(r["hop"], 32);
    let target = npy::read(&out.join("long.target.npy")).unwrap();
    assert_eq!(target.shape, vec![4, k, j, t]);
    // target windows = the input's frames, except a window's first root velocity (0 before normalising)
    let g = m.meta.finest().topology.global_position_entity;
    let norm = &m.meta.normalisation;
    let mut worst = 0.0f32;
    for (w, &st) in starts.iter().enumerate() {
        for kk in 0..k {
            for jj in 0..j {
                for f in 0..t {
                    let got = target.data[((w * k + kk) * j + jj) * t + f];
                    let want = if jj == g && f == 0 { (0.0 - norm.mean[g][kk]) / norm.std[g][kk] } else { input[(kk * j + jj) * frames + st + f] };
                    worst = worst.max((got - want).abs());
                }
            }
        }
    }
    assert!(worst < 1e-4, "target windows vs input: {worst}");
    // the stitched reconstruction is the documented cross-fade of recon.npy
    let recon = npy::read(&out.join("long.recon.npy")).unwrap();
    let stitched = npy::read(&out.join("long.recon_stitched.npy")).unwrap();
    assert_eq!(stitched.shape, vec![1, k, j, frames]);
    let want = stitch_here(&recon.data, &starts, k * j, t, frames);
    let d = want.iter().zip(&stitched.data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(d < 1e-6, "stitched vs recomputed: {d}");
    // stitching the target windows gives the input back (the velocity spikes get weight 0)
    let back = stitch_here(&target.data, &starts, k * j, t, frames);
    let d = back.iter().zip(&input).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(d < 1e-4, "stitched targets vs input: {d}");
    check_recon_is_generate(&out, "long");
    check_report_numbers(&out, "long");
}

#[test]
fn short_clip_is_padded() {
    let m = model();
    let [k, j, t] = m.meta.motion_shape();
    let frames = 40;
    let input = procedural_input(frames);
    let dir = tempfile::tempdir().unwrap();
    let inp = dir.path().join("short.npy");
    npy::write(&inp, &[k, j, frames], &input).unwrap();
    let (_, stderr) =
        ok(&["invert", "--model", &model_path(), "--input", s(&inp), "--out-dir", s(dir.path()), "--format", "glb", "--backend", "cpu"]);
    assert!(stderr.contains("padded to 64"), "{stderr}");
    let r = report(dir.path(), "short");
    assert_eq!(r["padded_from"], 40);
    assert_eq!(r["windows"].as_array().unwrap().len(), 1);
    assert_eq!(r["windows"][0]["valid_frames"], 40);
    let target = npy::read(&dir.path().join("short.target.npy")).unwrap();
    assert_eq!(target.shape, vec![1, k, j, t]);
    // padding repeats the last frame (root velocity 0 there)
    let g = m.meta.finest().topology.global_position_entity;
    let norm = &m.meta.normalisation;
    for kk in 0..k {
        for jj in 0..j {
            for f in frames..t {
                let got = target.data[(kk * j + jj) * t + f];
                let want = if jj == g { (0.0 - norm.mean[g][kk]) / norm.std[g][kk] } else { target.data[(kk * j + jj) * t + frames - 1] };
                assert!((got - want).abs() < 1e-5, "pad frame {f} k {kk} j {jj}: {got} vs {want}");
            }
        }
    }
    let glb = std::fs::read(dir.path().join("short.recon.glb")).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    check_report_numbers(dir.path(), "short");
}

#[test]
fn cmu_bvh_is_retargeted() {
    let Some(bvh) = fixture("cmu_01_01_jump_30fps_120f.bvh") else { return };
    let dir = tempfile::tempdir().unwrap();
    let (_, stderr) =
        ok(&["invert", "--model", &model_path(), "--input", s(&bvh), "--out-dir", s(dir.path()), "--format", "bvh", "--backend", "cpu"]);
    eprintln!("{stderr}");
    let stem = "cmu_01_01_jump_30fps_120f";
    let r = report(dir.path(), stem);
    let mp = &r["mapping"];
    assert_eq!(mp["method"], "retarget");
    let pairs = mp["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 20);
    let paired = pairs.iter().filter(|p| !p["source"].is_null()).count();
    assert!(paired >= 16, "most Jasper joints find a CMU partner: {pairs:?}");
    // limbs pair by role
    for (mj, src) in [("LeftUpLeg", "LeftUpLeg"), ("RightFoot", "RightFoot"), ("LeftForeArm", "LeftForeArm")] {
        let p = pairs.iter().find(|p| p["model"] == mj).unwrap();
        assert_eq!(p["source"], src, "{mj}: {p}");
    }
    assert!(!mp["unused_source_joints"].as_array().unwrap().is_empty(), "CMU has fingers / thumbs the model lacks");
    assert!(stderr.contains("not used"), "{stderr}");
    let starts: Vec<u64> = r["windows"].as_array().unwrap().iter().map(|w| w["start"].as_u64().unwrap()).collect();
    assert_eq!(starts, vec![0, 32, 56]);
    check_report_numbers(dir.path(), stem);
    check_recon_is_generate(dir.path(), stem);
    assert_eq!(mm::bvh::Bvh::read(&dir.path().join(format!("{stem}.recon.bvh"))).unwrap().frames, 120);
}

#[test]
fn explicit_map_overrides_the_pairing() {
    let Some(bvh) = fixture("cmu_01_01_jump_30fps_120f.bvh") else { return };
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.json");
    std::fs::write(&map, r#"{"Spine2": "Neck"}"#).unwrap();
    let out = dir.path().join("o");
    ok(&["invert", "--model", &model_path(), "--input", s(&bvh), "--map", s(&map), "--out-dir", s(&out), "--format", "npy", "--backend", "cpu"]);
    let r = report(&out, "cmu_01_01_jump_30fps_120f");
    let p = r["mapping"]["pairs"].as_array().unwrap().iter().find(|p| p["model"] == "Spine2").unwrap().clone();
    assert_eq!(p["source"], "Neck");
    assert_eq!(p["by"], "map");
    // a map naming a joint the file lacks: exit 2, the file named
    std::fs::write(&map, r#"{"Spine2": "NoSuchJoint"}"#).unwrap();
    let out2 = dir.path().join("o2");
    let (code, _, err) = modi(&["invert", "--model", &model_path(), "--input", s(&bvh), "--map", s(&map), "--out-dir", s(&out2), "--backend", "cpu"]);
    assert_eq!(code, 2);
    assert!(err.contains("NoSuchJoint") && err.contains("cmu_01_01_jump"), "{err}");
    assert!(!out2.exists());
}

#[test]
fn bad_inputs_exit_2_name_the_file_and_write_nothing() {
    let m = model();
    let [k, j, t] = m.meta.motion_shape();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let run = |input: &Path, model: &str, what: &str| {
        let (code, _, err) = modi(&["invert", "--model", model, "--input", s(input), "--out-dir", s(&out), "--backend", "cpu"]);
        assert_eq!(code, 2, "{what}: {err}");
        err
    };
    // missing file
    let missing = dir.path().join("missing.bvh");
    let err = run(&missing, &model_path(), "missing");
    assert!(err.contains("missing.bvh"), "{err}");
    // unsupported extension
    let txt = dir.path().join("motion.txt");
    std::fs::write(&txt, "hello").unwrap();
    let err = run(&txt, &model_path(), "txt");
    assert!(err.contains("motion.txt") && err.contains("unsupported"), "{err}");
    // a truncated .glb, and a .gltf (JSON with separate buffers, not read)
    let glb = dir.path().join("char.glb");
    std::fs::write(&glb, b"glTF").unwrap();
    let err = run(&glb, &model_path(), "glb");
    assert!(err.contains("char.glb") && err.contains("version"), "{err}");
    let gltf = dir.path().join("char.gltf");
    std::fs::write(&gltf, b"{}").unwrap();
    let err = run(&gltf, &model_path(), "gltf");
    assert!(err.contains("char.gltf") && err.contains("binary glTF (.glb)"), "{err}");
    // wrong npy shape (J = 5)
    let bad = dir.path().join("bad.npy");
    npy::write(&bad, &[1, k, 5, t], &vec![0.0; k * 5 * t]).unwrap();
    let err = run(&bad, &model_path(), "shape");
    assert!(err.contains("bad.npy") && err.contains("shape"), "{err}");
    // a batch of two motions is refused too
    npy::write(&bad, &[2, k, j, t], &vec![0.0; 2 * k * j * t]).unwrap();
    let err = run(&bad, &model_path(), "batch");
    assert!(err.contains("bad.npy"), "{err}");
    // a model without an encoder
    let good = dir.path().join("good.npy");
    npy::write(&good, &[1, k, j, t], &procedural_input(t)).unwrap();
    let plain = repo().join("tests/golden/model_small.safetensors");
    let err = run(&good, s(&plain), "no encoder");
    assert!(err.contains("model_small.safetensors") && err.contains("no encoder"), "{err}");
    // a malformed BVH
    let broken = dir.path().join("broken.bvh");
    std::fs::write(&broken, "HIERARCHY\nROOT Hips\n{\n").unwrap();
    let err = run(&broken, &model_path(), "broken bvh");
    assert!(err.contains("broken.bvh"), "{err}");
    assert!(!out.exists(), "nothing written for bad inputs");
}

#[test]
fn retarget_keeps_the_file_bone_directions() {
    // library level: the CMU jump retargeted onto Jasper; every model bone below the root's children whose two
    // ends are paired and whose parent joint has one child bone points exactly along the file's bone (FK of the
    // file, Bvh::world), at every frame; the bones leaving the chest share one rotation (as in the data) and are
    // reported
    let Some(bvh) = fixture("cmu_01_01_jump_30fps_120f.bvh") else { return };
    let m = model();
    let parsed = mm::bvh::Bvh::read(&bvh).unwrap();
    let (motion, mapping) = modi::invert::motion_from_bvh(&m.meta, &parsed, "cmu", &Default::default()).unwrap();
    assert_eq!(mapping.method, "retarget");
    assert_eq!(motion.frames, 120);
    let skeleton = mm::skeleton_of(&m.meta).unwrap();
    let pos = mm::fk_positions(&skeleton, &motion).unwrap();
    let n = skeleton.len();
    let src: Vec<Option<usize>> = mapping.pairs.iter().map(|p| p.source_joint.as_ref().map(|s| parsed.joint_index(s).unwrap())).collect();
    let children = skeleton.children();
    let (mut worst, mut worst_branching) = (0.0f64, 0.0f64);
    let mut checked = 0;
    for f in 0..motion.frames {
        let (p, _) = parsed.world(f);
        for i in 1..n {
            let par = skeleton.parents[i] as usize;
            if par == 0 {
                continue;
            }
            let (Some(a), Some(b)) = (src[par], src[i]) else { continue };
            let want = (p[b] - p[a]).normalize();
            let got = (pos[f * n + i] - pos[f * n + par]).as_dvec3().normalize();
            let angle = want.dot(got).clamp(-1.0, 1.0).acos().to_degrees();
            if children[par].len() == 1 {
                worst = worst.max(angle);
                checked += 1;
            } else {
                worst_branching = worst_branching.max(angle);
            }
        }
    }
    eprintln!("retarget bone directions: worst {worst:.4}° over {checked} bones x frames of non-branching joints; chest bones {worst_branching:.1}°");
    assert!(checked >= 120 * 10, "{checked}");
    assert!(worst < 0.05, "bone directions within 0.05°, worst {worst}°");
}

#[test]
fn glb_animations_are_read_and_inverted() {
    let m = model();
    let [_, _, t] = m.meta.motion_shape();
    let dir = tempfile::tempdir().unwrap();
    // a generated motion exported as a skinned glb, read back by `invert`: with the data's rest pose (--rest raw)
    // the rotations are read by name, exactly; with the default standing T-pose the rest poses differ, so the
    // clip is retargeted joint by joint: every bone of a non-branching joint is exact, the bones leaving the chest
    // (one rotation for the neck and both shoulders, as in the data) are off by the standing pose's change of the
    // chest's rest geometry (measured 24.6 mm at the head, 16 mm along the right arm)
    // a smooth motion in the data's convention (identity under the root; the retargeting keeps that convention)
    let skeleton = mm::skeleton_of(&m.meta).unwrap();
    let codec = mm::codec_of(&m.meta, &skeleton).unwrap();
    let motion = procedural_motion(&skeleton, t, true);
    let g = dir.path().join("gen.npy");
    let [k, j, _] = m.meta.motion_shape();
    npy::write(&g, &[1, k, j, t], &codec.encode(&[motion]).unwrap()).unwrap();
    let src = npy::read(&g).unwrap();
    let (skeleton, ms) = mm::decode(&m.meta, &src.data, 1).unwrap();
    let n = skeleton.len();
    for (rest, method, tol_mm) in [("raw", "names", 1.0f32), ("standing", "retarget", 30.0)] {
        // the oracle: FK of the generated motion in the export's world frame (exporter's own `to_world`)
        let pose = if rest == "raw" { mm::RestPose::Raw } else { mm::RestPose::Standing };
        let (wsk, wm) = mm::pose::to_world(&skeleton, &[&ms[0]], pose, mm::Ground::LowestFoot).unwrap();
        let ps = mm::fk_positions(&wsk, &wm[0]).unwrap();
        let glb = dir.path().join(format!("gen_{rest}.glb"));
        ok(&["export", "--model", &model_path(), "--input", s(&g), "--format", "glb", "--rest", rest, "--out", s(&glb)]);
        let out = dir.path().join(format!("out_{rest}"));
        let (_, stderr) = ok(&["invert", "--model", &model_path(), "--input", s(&glb), "--out-dir", s(&out), "--format", "npy", "--backend", "cpu"]);
        eprintln!("{stderr}");
        assert!(stderr.contains("sampled at 30 fps to 64 frames"), "{stderr}");
        let stem = format!("gen_{rest}");
        let r = report(&out, &stem);
        assert_eq!(r["mapping"]["method"], method, "--rest {rest}");
        assert_eq!(r["frames"], 64);
        // relative to the first root position (a window's decoded root starts at the origin)
        let target = npy::read(&out.join(format!("{stem}.target.npy"))).unwrap();
        let (_, mt) = mm::decode(&m.meta, &target.data, 1).unwrap();
        let pt = mm::fk_positions(&skeleton, &mt[0]).unwrap();
        let mut worst = 0.0f32;
        for f in 0..t {
            for i in 0..n {
                worst = worst.max(((ps[f * n + i] - ps[0]) - (pt[f * n + i] - pt[0])).length());
            }
        }
        eprintln!("--rest {rest}: glb read back ({method}) vs the generated motion's FK: worst {:.3} mm", worst * 1e3);
        assert!(worst * 1e3 < tol_mm, "--rest {rest}: the glb reads back to the generated motion within {tol_mm} mm, worst {:.3} mm", worst * 1e3);
        check_report_numbers(&out, &stem);
        check_recon_is_generate(&out, &stem);
    }

    // a real character's clip, chosen by name; wrong choices exit 2 naming the file
    let Some(rigs) = fixture("../rigs/RobotExpressive.glb") else { return };
    let out = dir.path().join("robot");
    let (_, stderr) = ok(&[
        "invert",
        "--model",
        &model_path(),
        "--input",
        s(&rigs),
        "--animation",
        "Walking",
        "--out-dir",
        s(&out),
        "--format",
        "bvh",
        "--backend",
        "cpu",
    ]);
    eprintln!("{stderr}");
    assert!(stderr.contains("read \"Walking\""), "{stderr}");
    let r = report(&out, "RobotExpressive");
    assert_eq!(r["mapping"]["method"], "retarget");
    let paired = r["mapping"]["pairs"].as_array().unwrap().iter().filter(|p| !p["source"].is_null()).count();
    assert!(paired >= 14, "most joints of the model find a robot partner: {}", r["mapping"]["pairs"]);
    check_report_numbers(&out, "RobotExpressive");
    let bad_out = dir.path().join("bad");
    let (code, _, err) = modi(&["invert", "--model", &model_path(), "--input", s(&rigs), "--animation", "Moonwalk", "--out-dir", s(&bad_out)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("RobotExpressive.glb") && err.contains("no animation \"Moonwalk\"") && err.contains("\"Walking\""), "{err}");
    let (code, _, err) = modi(&["invert", "--model", &model_path(), "--input", s(&rigs), "--fps", "24", "--out-dir", s(&bad_out)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--fps"), "{err}");
    let (code, _, err) = modi(&["invert", "--model", &model_path(), "--input", s(&g), "--animation", "Walking", "--out-dir", s(&bad_out)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--animation applies to .glb"), "{err}");
    assert!(!bad_out.exists(), "nothing written for bad choices");
}

/// CMU clips (another skeleton, another joint-axis convention) inverted through the embedded default model: the
/// retargeted input must lie within the training data's spread, which the twist convention decides (a joint's twist
/// about its bone moves no joint but changes its rotation, and several Bandai joints have spreads of 0.001–0.01).
/// Measured per entity on the normalised target (RMS over channels and frames, in units of the data's std): before
/// the joint-by-joint retarget the worst entities sat at 22–30 std (spine, right hip, shoulders) and the windows'
/// reconstruction error at 9.5–11.8; bounds here: every entity ≤ 12 std, every window's normalised L2 ≤ 5.
#[test]
fn cmu_clips_retarget_into_the_data_spread_of_the_default_model() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["cmu_01_01_jump_30fps_120f.bvh", "cmu_131_01_walk_30fps_120f.bvh", "cmu_salsa_daz_30fps_120f.bvh"] {
        let Some(bvh) = fixture(name) else { return };
        let out = dir.path().join(name);
        ok(&["invert", "--input", s(&bvh), "--out-dir", s(&out), "--format", "npy", "--backend", "cpu"]);
        let stem = name.trim_end_matches(".bvh");
        let target = npy::read(&out.join(format!("{stem}.target.npy"))).unwrap();
        let [w, k, j, t] = target.shape[..] else { panic!("target shape {:?}", target.shape) };
        let mut worst = (0.0f64, 0usize);
        for e in 0..j {
            let mut ss = 0.0f64;
            for wi in 0..w {
                for c in 0..k {
                    for f in 0..t {
                        ss += (target.data[((wi * k + c) * j + e) * t + f] as f64).powi(2);
                    }
                }
            }
            let rms = (ss / (w * k * t) as f64).sqrt();
            if rms > worst.0 {
                worst = (rms, e);
            }
        }
        let r = report(&out, stem);
        let l2: Vec<f64> = r["windows"].as_array().unwrap().iter().map(|w| w["normalised_l2"].as_f64().unwrap()).collect();
        let joint_mm = r["mean_joint_error_mm"].as_f64().unwrap();
        eprintln!("{name}: worst entity {} at {:.2} std, window L2 {l2:.3?}, mean joint error {joint_mm:.0} mm", worst.1, worst.0);
        assert!(worst.0 <= 12.0, "{name}: entity {} at {:.1} std of the data", worst.1, worst.0);
        assert!(l2.iter().all(|&v| v <= 5.0), "{name}: window L2 {l2:?}");
    }
}
