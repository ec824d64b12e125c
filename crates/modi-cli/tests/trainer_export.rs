//! The trainer's export (python/modi_py/nets.py `Generator.export_tensors` + `make_meta`) loads in Rust and the CPU
//! backend generates what PyTorch generates for the same latents (project RNG seeds), with and without truncation
//! (the evaluation's `--psi` uses the same mean latent as `modi --truncation`), for both time paddings (the official
//! zeros and `train --time-padding replicate`, a version-4 file). Needs python3 with torch; required when `CI` is set.

use std::path::Path;
use std::process::Command;

#[test]
fn trainer_export_equals_pytorch_in_rust() {
    for padding in ["zeros", "replicate"] {
        trainer_export_equals_pytorch_in_rust_with(padding);
    }
}

fn trainer_export_equals_pytorch_in_rust_with(padding: &str) {
    let ok = Command::new("python3").args(["-c", "import torch, numpy"]).output().map(|o| o.status.success()).unwrap_or(false);
    if !ok {
        assert!(std::env::var_os("CI").is_none(), "CI is set but python3 with torch is missing");
        eprintln!("SKIPPED: python3 with torch is not installed");
        return;
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let script = r#"
import sys, numpy as np, torch
sys.path.insert(0, sys.argv[1])
from modi_py.hierarchy import build_hierarchy, BANDAI_NAMES, BANDAI_PARENTS, BANDAI_FEET
from modi_py.nets import Generator
from modi_py.model_format import make_meta, write_model
from modi_py.rng import z_for_seeds
out, padding = sys.argv[2], sys.argv[3]
torch.manual_seed(0)
levels = build_hierarchy(BANDAI_PARENTS, BANDAI_FEET)
ch, fr = [16, 8, 8, 8, 8], [4, 8, 16, 32, 64]
G = Generator(levels, ch, fr, time_padding=padding).eval()
with torch.no_grad():
    for p in G.parameters():
        p.add_(0.1 * torch.randn_like(p))
J = levels[-1].entities
meta = make_meta(name="trainer-export-test", joint_names=BANDAI_NAMES, parents=BANDAI_PARENTS,
                 offsets=(np.arange(57).reshape(19, 3) % 7 + 1.0).tolist(), offset_unit="cm", fps=30.0,
                 foot_joints=[BANDAI_NAMES[i] for i in BANDAI_FEET], channels=ch, frames=fr,
                 mean=np.zeros((J, 4)).tolist(), std=np.ones((J, 4)).tolist(), provenance={"source": "test"},
                 time_padding=padding)
write_model(out + "/t.safetensors", G.export_tensors(), meta)
with torch.no_grad():
    y = G([torch.from_numpy(z_for_seeds(3, 2, 512))])
np.save(out + "/y.npy", y.numpy().astype(np.float32))
from modi_py.evaluate import generate
from modi_py.model_format import read_model
tensors, meta = read_model(out + "/t.safetensors")
np.save(out + "/y_psi.npy", generate(tensors, meta, 2, 3, psi=0.7).astype(np.float32))
"#;
    let st = Command::new("python3").args(["-c", script, repo.join("python").to_str().unwrap(), d, padding]).status().unwrap();
    assert!(st.success(), "the trainer-export script failed");
    for (extra, golden, what) in [(&[][..], "y.npy", "nets.Generator"), (&["--truncation", "0.7"][..], "y_psi.npy", "evaluate.generate(psi=0.7)")] {
        let got = dir.path().join("got.npy");
        let mut args = vec!["generate", "--model", &format!("{d}/t.safetensors")].into_iter().map(String::from).collect::<Vec<_>>();
        args.extend(["--seed", "3", "--count", "2", "--backend", "cpu", "--out", got.to_str().unwrap()].map(String::from));
        args.extend(extra.iter().map(|s| s.to_string()));
        let out = Command::new(env!("CARGO_BIN_EXE_modi")).args(&args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let a = modi::npy::read(&got).unwrap();
        let b = modi::npy::read(&dir.path().join(golden)).unwrap();
        assert_eq!(a.shape, b.shape);
        let scale = b.data.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        let e = a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        println!("trainer export, {padding} padding -> Rust CPU ({extra:?}) vs PyTorch {what}: max abs {e:.2e} (scale {scale:.2})");
        assert!(e <= 1e-4 * scale, "{what}: max abs error {e}");
    }
}
