//! End-to-end tests of the `modi` engine commands: generate against the PyTorch goldens, the official-checkpoint
//! importer round trip (needs python3 with torch; required when `CI` is set), and bad-input handling (exit code,
//! message naming the file, no output written).

use std::path::Path;
use std::process::Command;

mod common;
use common::repo;

fn modi(args: &[&str]) -> (bool, i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_modi")).args(args).output().unwrap();
    (out.status.success(), out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn golden_tensor(file: &str, name: &str) -> Vec<f32> {
    let bytes = std::fs::read(repo().join("tests/golden").join(file)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensor(name).unwrap().data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

fn max_scaled_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    got.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max) / scale
}

#[test]
fn info_describes_the_architecture() {
    let m = repo().join("tests/golden/model_small.safetensors");
    let (ok, _, out, err) = modi(&["info", m.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("output: (4, 23, 64)"), "{out}");
    assert!(out.contains("convs.9"), "{out}");
    assert!(out.contains("LeftFoot"), "{out}");
}

#[test]
fn generate_from_seeds_equals_pytorch_and_writes_latents() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.npy");
    let m = repo().join("tests/golden/model_small.safetensors");
    // The golden's z is z_for_seeds(7, 3): seeds 7, 8, 9 of the project RNG.
    let (ok, _, _, err) = modi(&[
        "generate",
        "--model",
        m.to_str().unwrap(),
        "--seed",
        "7",
        "--count",
        "3",
        "--backend",
        "cpu",
        "--sub-motions",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(err.contains("backend: cpu"), "{err}");
    let got = modi::npy::read(&out).unwrap();
    assert_eq!(got.shape, [3, 4, 23, 64]);
    let e = max_scaled_err(&got.data, &golden_tensor("forward_small.safetensors", "output"));
    println!("generate --seed 7 --count 3 vs PyTorch: scaled max abs error {e:.2e}");
    assert!(e < 1e-4);
    let w = modi::npy::read(&dir.path().join("m.w.npy")).unwrap();
    assert_eq!(w.shape, [3, 14, 128]);
    assert!(max_scaled_err(&w.data, &golden_tensor("forward_small.safetensors", "wplus")) < 1e-5);
    assert_eq!(modi::npy::read(&dir.path().join("m.sub0.npy")).unwrap().shape, [3, 4, 4, 4]);
    // Feeding the written W+ back reproduces the motion exactly.
    let out2 = dir.path().join("again.npy");
    let (ok, _, _, err) = modi(&[
        "generate",
        "--model",
        m.to_str().unwrap(),
        "--wplus",
        dir.path().join("m.w.npy").to_str().unwrap(),
        "--backend",
        "cpu",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert_eq!(modi::npy::read(&out2).unwrap().data, got.data);
    // Style mixing and truncation match the goldens' cases.
    let (ok, _, _, err) = modi(&[
        "generate",
        "--model",
        m.to_str().unwrap(),
        "--seed",
        "7",
        "--count",
        "3",
        "--mix-seed",
        "100",
        "--inject-index",
        "5",
        "--backend",
        "cpu",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let e = max_scaled_err(&modi::npy::read(&out2).unwrap().data, &golden_tensor("forward_small.safetensors", "mix.output"));
    assert!(e < 1e-4, "mixing error {e}");
}

/// `--backend cpu-f16` (the opt-in f16 weight storage) against PyTorch's float64 goldens: within its stated error
/// (5e-3 of the output's scale) and measurably not the f32 path; refused with a clear error where the CPU's kernels
/// cannot read f16.
#[test]
fn generate_with_f16_weights_stays_within_its_stated_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.npy");
    let m = repo().join("tests/golden/model_small.safetensors");
    let (ok, code, _, err) =
        modi(&["generate", "--model", m.to_str().unwrap(), "--seed", "7", "--count", "3", "--backend", "cpu-f16", "--out", out.to_str().unwrap()]);
    if !modi::core::cpu::WeightPrecision::F16.is_supported(modi::core::cpu::Isa::detect()) {
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("f16 weights need") && !out.exists(), "{err}");
        println!("SKIPPED: this CPU's kernels cannot read f16 (refused as documented: {err})");
        return;
    }
    assert!(ok, "{err}");
    assert!(err.contains("f16 weights"), "{err}");
    let e = max_scaled_err(&modi::npy::read(&out).unwrap().data, &golden_tensor("forward_small.safetensors", "output"));
    println!("generate --backend cpu-f16 vs PyTorch: scaled max abs error {e:.2e} (tolerance 5e-3)");
    assert!(e < 5e-3 && e > 1e-5, "f16 error {e}");
}

#[test]
fn bad_inputs_fail_cleanly_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let m = repo().join("tests/golden/model_small.safetensors");
    let m = m.to_str().unwrap();
    let out = dir.path().join("o.npy");
    let o = out.to_str().unwrap();
    // A z of the wrong width.
    let bad_z = dir.path().join("z.npy");
    modi::npy::write(&bad_z, &[2, 5], &[0.5; 10]).unwrap();
    let (ok, code, _, err) = modi(&["generate", "--model", m, "--z", bad_z.to_str().unwrap(), "--out", o]);
    assert!(!ok && code == 2, "{err}");
    assert!(err.contains("z.npy") && err.contains("(B, 128)") && err.contains("[2, 5]"), "{err}");
    // NaN in a latent.
    modi::npy::write(&bad_z, &[1, 128], &[f32::NAN; 128]).unwrap();
    let (ok, _, _, err) = modi(&["generate", "--model", m, "--z", bad_z.to_str().unwrap(), "--out", o]);
    assert!(!ok && err.contains("NaN"), "{err}");
    // A truncated model file.
    let bytes = std::fs::read(m).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let (ok, _, _, err) = modi(&["generate", "--model", cut.to_str().unwrap(), "--seed", "1", "--out", o]);
    assert!(!ok && err.contains("cut.safetensors") && err.contains("truncated or corrupt"), "{err}");
    // An output folder that does not exist.
    let (ok, _, _, err) = modi(&["generate", "--model", m, "--seed", "1", "--backend", "cpu", "--out", "/nonexistent-dir/x.npy"]);
    assert!(!ok && err.contains("/nonexistent-dir"), "{err}");
    assert!(!out.exists());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(leftovers.len(), 2, "only the two inputs remain: {leftovers:?}");
}

fn python_with_torch() -> Option<String> {
    let ok = Command::new("python3").args(["-c", "import torch, numpy"]).output().map(|o| o.status.success()).unwrap_or(false);
    if ok {
        Some("python3".into())
    } else if std::env::var_os("CI").is_some() {
        panic!("CI is set but python3 with torch and numpy is missing: the importer test cannot run");
    } else {
        eprintln!("SKIPPED import-official round trip: python3 with torch is not installed");
        None
    }
}

#[test]
fn import_official_round_trip_zip_and_legacy() {
    let Some(py) = python_with_torch() else { return };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let script = r#"
import sys, numpy as np, torch
sys.path.insert(0, sys.argv[1])
from modi_py.official_ckpt import write_official_checkpoint, write_edge_rot_data
from modi_py.rng import z_for_seeds
out = sys.argv[2]
for legacy in (False, True):
    _, g = write_official_checkpoint(out + ('/legacy.pt' if legacy else '/zip.pt'), legacy=legacy, channels=[16, 8, 8, 8, 4], seed=3)
write_edge_rot_data(out + '/edge_rot_data.npy', quaternion_objects=True, mixamo_prefix=True)
g = g.double().eval()
with torch.no_grad():
    y, _ = g([torch.from_numpy(z_for_seeds(5, 2, 512)).double()])
np.save(out + '/expected.npy', y.numpy().astype(np.float32))
"#;
    let st = Command::new(&py).args(["-c", script, repo().join("python").to_str().unwrap(), d]).status().unwrap();
    assert!(st.success(), "writing official-format checkpoints failed");
    let expected = modi::npy::read(&dir.path().join("expected.npy")).unwrap();
    for kind in ["zip", "legacy"] {
        let model = format!("{d}/{kind}.safetensors");
        let (ok, _, _, err) =
            modi(&["import-official", "--ckpt", &format!("{d}/{kind}.pt"), "--data", &format!("{d}/edge_rot_data.npy"), "--out", &model]);
        assert!(ok, "{kind}: {err}");
        let loaded = modi::Model::load(&model).unwrap();
        assert_eq!(loaded.meta.skeleton.joint_names[16], "LeftFoot", "mixamorig: prefix stripped");
        let got = format!("{d}/{kind}.npy");
        let (ok, _, _, err) = modi(&["generate", "--model", &model, "--seed", "5", "--count", "2", "--backend", "cpu", "--out", &got]);
        assert!(ok, "{err}");
        let e = max_scaled_err(&modi::npy::read(Path::new(&got)).unwrap().data, &expected.data);
        println!("import-official ({kind}) then generate vs official-layout PyTorch forward: scaled max abs error {e:.2e}");
        assert!(e < 1e-4);
    }
    // A checkpoint that is not one.
    std::fs::write(dir.path().join("junk.pt"), b"not a checkpoint").unwrap();
    let (ok, code, _, err) = modi(&[
        "import-official",
        "--ckpt",
        &format!("{d}/junk.pt"),
        "--data",
        &format!("{d}/edge_rot_data.npy"),
        "--out",
        &format!("{d}/junk.safetensors"),
    ]);
    assert!(!ok && code == 2 && err.contains("junk.pt"), "{err}");
    assert!(!dir.path().join("junk.safetensors").exists());
}

/// Writes `python3 -m modi_py.official_ckpt SUBCOMMAND` files into `root/kind` (`--legacy`: the legacy torch
/// serialisation) and returns that folder.
fn official_case(py: &str, root: &Path, subcommand: &str, kind: &str, legacy: bool) -> std::path::PathBuf {
    let case = root.join(kind);
    let mut cmd = Command::new(py);
    cmd.env("PYTHONPATH", repo().join("python")).args(["-m", "modi_py.official_ckpt", subcommand, case.to_str().unwrap()]);
    if legacy {
        cmd.arg("--legacy");
    }
    assert!(cmd.status().unwrap().success(), "{kind}: official_ckpt {subcommand} failed");
    case
}

/// `import-official --encoder` on official-format checkpoints (`train.py` G + `train_encoder.py` E, zip and legacy
/// serialisation, written by `modi_py.official_ckpt encoder-case` from the official-layout reference), then
/// `modi encode` with no mask, `--prefix 16` and `--inbetween 16` on the CPU and on the GPU (lavapipe), against the
/// official encoder's W+ computed in float64. Tolerance 1e-4 × max(1, |W+| max).
#[test]
fn import_official_encoder_then_encode_matches_the_official_encoder() {
    let Some(py) = python_with_torch() else { return };
    let dir = tempfile::tempdir().unwrap();
    for (kind, legacy) in [("zip", false), ("legacy", true)] {
        let case = official_case(&py, dir.path(), "encoder-case", kind, legacy);
        let p = |f: &str| case.join(f).to_str().unwrap().to_string();
        let model = p("M.safetensors");
        let (ok, _, _, err) =
            modi(&["import-official", "--ckpt", &p("G.pt"), "--encoder", &p("E.pt"), "--data", &p("edge_rot_data.npy"), "--out", &model]);
        assert!(ok, "{kind}: {err}");
        assert!(err.contains("with the encoder of"), "{err}");
        assert!(modi::Model::load(&model).unwrap().encoder.is_some());
        for backend in ["cpu", "gpu"] {
            for (flags, want) in
                [(vec![], "wplus.npy"), (vec!["--prefix", "16"], "wplus_prefix16.npy"), (vec!["--inbetween", "16"], "wplus_inbetween16.npy")]
            {
                let out = p(&format!("got_{backend}_{want}"));
                let x = p("x.npy");
                let mut args = vec!["encode", "--model", &model, "--input", &x, "--backend", backend, "--out", &out];
                args.extend(flags.iter());
                let (ok, _, _, err) = modi(&args);
                if !ok && backend == "gpu" && err.contains("no GPU adapter") && std::env::var_os("CI").is_none() {
                    eprintln!("SKIPPED the GPU half of the encoder import test: {err}");
                    break;
                }
                assert!(ok, "{kind} {backend} {flags:?}: {err}");
                let got = modi::npy::read(Path::new(&out)).unwrap();
                let expect = modi::npy::read(&case.join(want)).unwrap();
                assert_eq!(got.shape, expect.shape);
                let e = max_scaled_err(&got.data, &expect.data);
                println!("import-official --encoder ({kind}) + encode --backend {backend} {flags:?} vs the official encoder (f64): {e:.2e} relative");
                assert!(e <= 1e-4, "{kind} {backend} {flags:?}: {e}");
            }
        }
    }
}

/// `import-official --discriminator` on an official `train.py` checkpoint (its `d` with random weights and biases,
/// zip and legacy serialisation, written by `modi_py.official_ckpt discriminator-case`), then `modi discriminate` of
/// B = 8 motions in one call (two stddev groups of 4) on the CPU and on the GPU (lavapipe), against the official
/// discriminator's logits in float64. Without the flag no discriminator is stored. Tolerance 1e-4 × max(1, |logit|).
#[test]
fn import_official_discriminator_then_discriminate_matches_the_official_discriminator() {
    let Some(py) = python_with_torch() else { return };
    let dir = tempfile::tempdir().unwrap();
    for (kind, legacy) in [("zip", false), ("legacy", true)] {
        let case = official_case(&py, dir.path(), "discriminator-case", kind, legacy);
        let p = |f: &str| case.join(f).to_str().unwrap().to_string();
        let (plain, model) = (p("G_only.safetensors"), p("GD.safetensors"));
        let (ok, _, _, err) = modi(&["import-official", "--ckpt", &p("G.pt"), "--data", &p("edge_rot_data.npy"), "--out", &plain]);
        assert!(ok, "{kind}: {err}");
        assert!(modi::Model::load(&plain).unwrap().discriminator.is_none(), "{kind}: a discriminator without --discriminator");
        let (ok, _, _, err) = modi(&["import-official", "--ckpt", &p("G.pt"), "--discriminator", "--data", &p("edge_rot_data.npy"), "--out", &model]);
        assert!(ok, "{kind}: {err}");
        assert!(err.contains("with the checkpoint's discriminator"), "{err}");
        let loaded = modi::Model::load(&model).unwrap();
        assert_eq!(loaded.meta.version, 3, "{kind}: a generator + discriminator file is version 3");
        let expect = modi::npy::read(&case.join("logits.npy")).unwrap();
        for backend in ["cpu", "gpu"] {
            let out = p(&format!("logits_{backend}.npy"));
            let (ok, _, _, err) =
                modi(&["discriminate", "--model", &model, "--input", &p("x.npy"), "--batch", "8", "--backend", backend, "--out", &out]);
            if !ok && backend == "gpu" && err.contains("no GPU adapter") && std::env::var_os("CI").is_none() {
                eprintln!("SKIPPED the GPU half of the discriminator import test: {err}");
                break;
            }
            assert!(ok, "{kind} {backend}: {err}");
            let got = modi::npy::read(Path::new(&out)).unwrap();
            assert_eq!(got.data.len(), expect.data.len());
            let e = max_scaled_err(&got.data, &expect.data);
            println!("import-official --discriminator ({kind}) + discriminate --backend {backend} vs the official D (f64): {e:.2e} relative");
            assert!(e <= 1e-4, "{kind} {backend}: {e}");
        }
    }
}

#[test]
fn encode_refuses_bad_input_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let d = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
    let plain = repo().join("tests/golden/model_small.safetensors");
    let enc = repo().join("tests/golden/model_small_encoder.safetensors");
    modi::npy::write(Path::new(&d("x.npy")), &[2, 4, 23, 64], &vec![0.1; 2 * 4 * 23 * 64]).unwrap();
    modi::npy::write(Path::new(&d("bad.npy")), &[2, 4, 22, 64], &vec![0.1; 2 * 4 * 22 * 64]).unwrap();
    let cases: [(Vec<String>, &str); 4] = [
        (vec!["--model".into(), plain.to_str().unwrap().into(), "--input".into(), d("x.npy")], "has no encoder"),
        (vec!["--model".into(), enc.to_str().unwrap().into(), "--input".into(), d("bad.npy")], "must have shape (B, 4, 23, 64)"),
        (
            vec!["--model".into(), enc.to_str().unwrap().into(), "--input".into(), d("x.npy"), "--inbetween".into(), "40".into()],
            "does not fit a 64-frame motion",
        ),
        (vec!["--model".into(), enc.to_str().unwrap().into(), "--input".into(), d("missing.npy")], "missing.npy"),
    ];
    for (args, want) in cases {
        let mut a: Vec<&str> = vec!["encode", "--backend", "cpu", "--out"];
        let out = d("wp.npy");
        a.push(&out);
        a.extend(args.iter().map(String::as_str));
        let (ok, code, _, err) = modi(&a);
        assert!(!ok && code == 2, "{args:?}: exit {code}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!dir.path().join("wp.npy").exists(), "{args:?} left an output");
    }
    // --prefix and --inbetween exclude each other.
    let (ok, code, _, _) = modi(&["encode", "--input", &d("x.npy"), "--prefix", "8", "--inbetween", "8", "--out", &d("wp.npy")]);
    assert!(!ok && code == 2);
}

/// `modi discriminate` on the discriminator golden model (official-layout reference in float64,
/// `tests/golden/discriminate_small.safetensors`): the B = 8 golden input scored in one call (`--batch 8`) and in calls
/// of the default stddev group (4), on the CPU and on the GPU, against the reference's logits. Tolerance 1e-4 ×
/// max(1, |logit| max). Then the refusals: a batch that does not split into groups, a model without a
/// discriminator, a wrong shape; none leaves an output.
#[test]
fn discriminate_matches_the_official_discriminator_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let d = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
    let golden = repo().join("tests/golden");
    let model = golden.join("model_small_discriminator.safetensors").to_str().unwrap().to_string();
    let bytes = std::fs::read(golden.join("discriminate_small.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let get = |n: &str| -> Vec<f32> { st.tensor(n).unwrap().data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect() };
    let x = get("input");
    modi::npy::write(Path::new(&d("x.npy")), &[8, 4, 23, 64], &x).unwrap();
    let (all8, first4, second4) = (get("logits"), get("logits_first4"), &x[4 * 4 * 23 * 64..]);
    // The second group of 4 scored alone: the reference's logits_first4 only covers the first; the CPU backend on the
    // golden file (checked against the goldens in modi-core) gives the second.
    let mut cpu = modi_core::cpu::CpuGenerator::new(modi::Model::load(&model).unwrap());
    let second = modi_core::latent::Backend::discriminate(&mut cpu, second4, 4).unwrap();
    for backend in ["cpu", "gpu"] {
        for (batch, want) in [("8", all8.clone()), ("4", [first4.clone(), second.clone()].concat())] {
            let out = d(&format!("logits_{backend}_{batch}.npy"));
            let (ok, _, stdout, err) =
                modi(&["discriminate", "--model", &model, "--input", &d("x.npy"), "--batch", batch, "--backend", backend, "--out", &out]);
            assert!(ok, "{backend} --batch {batch}: {err}");
            assert!(stdout.contains("logits of 8 motions"), "{stdout}");
            let got = modi::npy::read(Path::new(&out)).unwrap();
            assert_eq!(got.shape, vec![8]);
            let e = max_scaled_err(&got.data, &want);
            println!("discriminate --backend {backend} --batch {batch} vs the official discriminator (f64): {e:.2e} relative");
            assert!(e <= 1e-4, "{backend} --batch {batch}: {e}");
        }
    }
    modi::npy::write(Path::new(&d("bad.npy")), &[2, 4, 22, 64], &vec![0.1; 2 * 4 * 22 * 64]).unwrap();
    let plain = golden.join("model_small.safetensors").to_str().unwrap().to_string();
    for (args, want) in [
        (
            vec!["--model", &model, "--input", &d("x.npy"), "--batch", "6"],
            "--batch 6: the discriminator scores motions in minibatch-stddev groups of 4",
        ),
        (vec!["--model", &model, "--input", &d("x.npy"), "--batch", "5"], "groups of 4"),
        (vec!["--model", &plain, "--input", &d("x.npy")], "has no discriminator"),
        (vec!["--model", &model, "--input", &d("bad.npy")], "must have shape (B, 4, 23, 64)"),
    ] {
        let out = d("refused.npy");
        let mut a = vec!["discriminate", "--backend", "cpu", "--out", &out];
        a.extend(args.iter().copied());
        let (ok, code, _, err) = modi(&a);
        assert!(!ok && code == 2, "{args:?}: exit {code}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!dir.path().join("refused.npy").exists(), "{args:?} left an output");
    }
}
