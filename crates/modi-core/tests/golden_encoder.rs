//! CPU encoder vs PyTorch goldens (`tests/golden/encode_*.safetensors`, written by `python/modi_py/make_goldens.py`
//! from the official-layout reference encoder `reference.OfficialEncoder` in float64, converted to our format by
//! `reference.official_encoder_to_modi`). Every intermediate (from-motion conv, each block's keep conv, down conv,
//! skip and residual sum, the flattened features, the predictor's hidden layer) and W+ with the masks none,
//! prefix:16 and inbetween:16 are compared; tolerance 1e-4 × max(1, |reference| max), as for the generator goldens.

use modi_core::Model;
use modi_core::cpu::CpuGenerator;
use modi_core::encoder::FrameMask;
use modi_core::latent::Backend;

mod common;
use common::{golden_dir, load_values};

const TOL: f32 = 1e-4;

fn check(what: &str, got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let e = got.iter().zip(want).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    println!("{what:<40} max abs err {e:.3e} (scale {scale:.2}, relative {:.2e})", e / scale);
    assert!(e <= TOL * scale, "{what}: max abs error {e} > {TOL} x scale {scale}");
    e / scale
}

fn run(model_file: &str, golden_file: &str) {
    let model = Model::load(golden_dir().join(model_file)).unwrap();
    assert_eq!(model.meta.version, 2);
    let g = load_values(golden_file);
    let x = &g["input"];
    let [c, j, t] = model.meta.motion_shape();
    let batch = x.len() / (c * j * t);
    let mut cpu = CpuGenerator::new(model);
    let (wp, trace) = cpu.encode_trace(x, batch, FrameMask::None).unwrap();
    let mut worst = 0.0f32;
    let mut compared = 0;
    for (name, got) in &trace {
        let want = g.get(name).unwrap_or_else(|| panic!("golden has no {name}"));
        worst = worst.max(check(name, got, want));
        compared += 1;
    }
    assert_eq!(compared, g.keys().filter(|k| k.ends_with(".output") || *k == "flat").count(), "every golden intermediate compared");
    worst = worst.max(check("wplus", &wp, &g["wplus"]));
    for (mask, key) in [(FrameMask::Prefix(16), "wplus_prefix16"), (FrameMask::Inbetween(16), "wplus_inbetween16")] {
        worst = worst.max(check(key, &cpu.encode(x, batch, mask).unwrap(), &g[key]));
    }
    println!("{golden_file}: worst relative error {worst:.2e} over {compared} intermediates and 3 W+");
}

#[test]
fn cpu_encoder_matches_pytorch_jasper() {
    run("model_small_encoder.safetensors", "encode_small.safetensors");
}

#[test]
fn cpu_encoder_matches_pytorch_bandai() {
    run("model_bandai_tiny_encoder.safetensors", "encode_bandai_tiny.safetensors");
}
