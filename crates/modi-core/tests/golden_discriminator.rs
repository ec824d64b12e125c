//! CPU discriminator vs PyTorch goldens (`tests/golden/discriminate_*.safetensors`, written by
//! `python/modi_py/make_goldens.py` from the official-layout reference `reference.OfficialDiscriminator` in float64,
//! converted to our format by `reference.official_discriminator_to_modi`). Every intermediate of the B = 8 call (the
//! trunk's convs, the minibatch-stddev input of the final conv, the final conv, the flattened features, the first
//! final linear) and the logits of the first 8, 4, 3 and 1 motions scored alone (stddev groups 4, 4, 3, 1) are
//! compared; tolerance 1e-4 × max(1, |reference| max), as for the generator goldens. Also the file section's
//! round trip, the version rule and the batch / group checks.

use std::collections::HashMap;

use modi_core::Model;
use modi_core::cpu::CpuGenerator;
use modi_core::latent::{Backend, GenerateError};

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

/// The golden tensors of `file` plus those of the `layers_file` its metadata names (if any).
fn load_with_layers(file: &str) -> HashMap<String, Vec<f32>> {
    let bytes = std::fs::read(golden_dir().join(file)).unwrap();
    let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let golden: serde_json::Value = serde_json::from_str(&md.metadata().as_ref().unwrap()["golden"]).unwrap();
    let mut g = load_values(file);
    if let Some(layers) = golden["layers_file"].as_str() {
        g.extend(load_values(layers));
    }
    g
}

fn run(model_file: &str, golden_file: &str) {
    let model = Model::load(golden_dir().join(model_file)).unwrap();
    assert_eq!(model.meta.version, 3, "a file with a discriminator is version 3");
    assert!(model.encoder.is_none() && model.discriminator.is_some());
    let g = load_with_layers(golden_file);
    let x = &g["input"];
    let per: usize = model.meta.motion_shape().iter().product();
    let batch = x.len() / per;
    assert_eq!(batch, 8);
    let mut cpu = CpuGenerator::new(model);
    let (logits, trace) = cpu.discriminate_trace(x, batch).unwrap();
    let mut worst = 0.0f32;
    let mut compared = 0;
    for (name, got) in &trace {
        let want = g.get(name).unwrap_or_else(|| panic!("golden has no {name}"));
        worst = worst.max(check(name, got, want));
        compared += 1;
    }
    let golden_intermediates = g.keys().filter(|k| k.ends_with(".output") || *k == "flat").count();
    assert_eq!(compared, golden_intermediates, "every golden intermediate compared");
    worst = worst.max(check("logits (B = 8, G = 4)", &logits, &g["logits"]));
    for (n, key) in [(4, "logits_first4"), (3, "logits_first3"), (1, "logits_first1")] {
        worst = worst.max(check(&format!("{key} (G = {})", n.min(4)), &cpu.discriminate(&x[..n * per], n).unwrap(), &g[key]));
    }
    // The stddev channel couples the motions of a call: the first 4 scored alone differ from the same 4 in the call of
    // 8 (different groups), by far more than the tolerance — so the grouping itself is under test.
    let coupled = logits[..4].iter().zip(&g["logits_first4"]).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    println!("logits[..4] of the B = 8 call vs the 4 scored alone: {coupled:.2e}");
    let logit_err = common_err(&logits, &g["logits"]);
    assert!(coupled > 10.0 * logit_err.max(1e-6), "the minibatch-stddev grouping changes the logits ({coupled}) far beyond the error ({logit_err})");
    println!("{golden_file}: worst relative error {worst:.2e} over {compared} intermediates and 4 logit sets");
}

#[test]
fn cpu_discriminator_matches_pytorch_jasper() {
    run("model_small_discriminator.safetensors", "discriminate_small.safetensors");
}

#[test]
fn cpu_discriminator_matches_pytorch_bandai() {
    run("model_bandai_tiny_discriminator.safetensors", "discriminate_bandai_tiny.safetensors");
}

#[test]
fn discriminator_section_round_trips_and_versions_are_checked() {
    let path = golden_dir().join("model_small_discriminator.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let model = Model::from_bytes(&bytes, "golden").unwrap();
    let again = Model::from_bytes(&model.to_bytes(), "round trip").unwrap();
    let (a, b) = (model.discriminator.as_ref().unwrap(), again.discriminator.as_ref().unwrap());
    assert_eq!(a.meta, b.meta);
    assert_eq!(a.convs.len(), b.convs.len());
    for (x, y) in a.convs.iter().zip(&b.convs) {
        assert_eq!((x.spec.name.as_str(), &x.weight, &x.bias), (y.spec.name.as_str(), &y.weight, &y.bias));
    }
    assert_eq!(a.final_linear[0].weight, b.final_linear[0].weight);
    assert_eq!(a.final_linear[1].bias, b.final_linear[1].bias);
    println!("{} discriminator parameters round-tripped bit for bit", a.parameter_count());

    // A version-2 file cannot hold a discriminator section.
    let mut old = model.clone();
    old.meta.version = 2;
    let err = Model::from_bytes(&old.to_bytes(), "v2.safetensors").unwrap_err().to_string();
    println!("{err}");
    assert!(err.contains("version 2 cannot have a discriminator section"), "{err}");

    // A missing tensor and a zero stddev group are named.
    let mut zero_group = model.clone();
    zero_group.meta.discriminator.as_mut().unwrap().stddev_group = 0;
    let err = Model::from_bytes(&zero_group.to_bytes(), "g0.safetensors").unwrap_err().to_string();
    assert!(err.contains("stddev_group 0"), "{err}");
    let mut missing = model.clone();
    missing.discriminator.as_mut().unwrap().convs.pop();
    let err = Model::from_bytes(&missing.to_bytes(), "missing.safetensors").unwrap_err().to_string();
    assert!(err.contains("discriminator.final_conv.weight: missing"), "{err}");
}

#[test]
fn discriminate_refuses_bad_batches() {
    let model = Model::load(golden_dir().join("model_bandai_tiny_discriminator.safetensors")).unwrap();
    let per: usize = model.meta.motion_shape().iter().product();
    let mut cpu = CpuGenerator::new(model);
    let x = vec![0.1f32; 12 * per];
    for ok in [1, 2, 3, 4, 8, 12] {
        assert_eq!(cpu.discriminate(&x[..ok * per], ok).unwrap().len(), ok);
    }
    for bad in [5, 6, 7, 9, 10] {
        match cpu.discriminate(&x[..bad * per], bad) {
            Err(GenerateError::StddevGroup(m)) => assert!(m.contains(&format!("batch {bad}")), "{m}"),
            other => panic!("batch {bad}: expected a stddev-group error, found {other:?}"),
        }
    }
    assert!(matches!(cpu.discriminate(&x[..per - 1], 1), Err(GenerateError::Shape { .. })));
    let no_d = Model::load(golden_dir().join("model_bandai_tiny.safetensors")).unwrap();
    assert!(matches!(CpuGenerator::new(no_d).discriminate(&x[..per], 1), Err(GenerateError::NoDiscriminator)));
}

/// Largest absolute difference.
fn common_err(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}
