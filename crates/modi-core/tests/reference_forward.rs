//! The plain f64 reference (`modi_core::reference`, feature `reference`) as the oracle of the CPU backend.
//!
//! 1. The reference itself against the PyTorch goldens (`tests/golden/forward_*.safetensors`, the independent
//!    re-implementation of the official dense-weight generator in float64; for the replicate-padding model the
//!    trainer's `nets.Generator` in float64): mapping and the full network from W+ with 14 distinct rows, every
//!    level's output.
//! 2. Every kernel instruction set this CPU supports (`Isa::supported()`: AVX-512 / AVX2 / portable, each forced)
//!    against the reference: on the golden models and on an official-size random network (channels 256/128/64/64/32,
//!    Jasper, 64 frames), B = 2, distinct W+ rows; every sub-motion compared.
//!
//! Tolerance: `max|got − want| ≤ 1e-4 · max(1, max|want|)` (f32 against f64; printed errors are typically 1e-6).

use modi_core::Model;
use modi_core::builder::{OFFICIAL_CHANNELS, jasper_skeleton, meta_for, random_model};
use modi_core::cpu::{CpuGenerator, Isa, WeightPrecision};
use modi_core::meta::TimePadding;
use modi_core::reference;

mod common;
use common::{golden_dir, load_values};

/// Relative max error `max|got − want| / max(1, max|want|)`.
fn rel_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len(), "length mismatch");
    let e = got.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    e / want.iter().fold(1.0f32, |m, v| m.max(v.abs()))
}

fn check(what: &str, got: &[f32], want: &[f32]) -> f32 {
    let e = rel_err(got, want);
    println!("{what:<58} max error {e:.2e} (relative to max(1, |want|); tolerance 1e-4)");
    assert!(e <= 1e-4, "{what}: error {e} > 1e-4");
    e
}

#[test]
fn the_reference_matches_the_pytorch_goldens() {
    for (model_file, forward_file) in [
        ("model_small.safetensors", "forward_small.safetensors"),
        ("model_bandai_tiny.safetensors", "forward_bandai_tiny.safetensors"),
        ("model_bandai_tiny_replicate.safetensors", "forward_bandai_tiny_replicate.safetensors"),
    ] {
        let model = Model::load(golden_dir().join(model_file)).unwrap();
        let t = load_values(forward_file);
        let batch = t["z"].len() / model.meta.latent_dim;
        let levels = reference::synthesize(&model, &t["rows.wplus"], batch);
        check(&format!("{model_file}: reference output, distinct W+ rows"), levels.last().unwrap(), &t["rows.output"]);
        for (l, sub) in levels.iter().enumerate() {
            check(&format!("{model_file}: reference level {l}"), sub, &t[&format!("rows.sub.{l}")]);
        }
        let w = reference::mapping(&model, &t["z"], batch);
        // The golden W+ from z without mixing or truncation is w broadcast over the rows.
        let n = model.meta.n_latent;
        let d = model.meta.latent_dim;
        let first_rows: Vec<f32> = (0..batch).flat_map(|b| t["wplus"][b * n * d..b * n * d + d].iter().copied()).collect();
        check(&format!("{model_file}: reference mapping"), &w, &first_rows);
    }
}

fn every_isa_against_the_reference(label: &str, model: &Model, batch: usize, seed: u64) {
    let (n, d) = (model.meta.n_latent, model.meta.latent_dim);
    let wplus = modi_core::rng::z_for_seeds(seed, batch, n * d);
    let want = reference::synthesize(model, &wplus, batch);
    let z = modi_core::rng::z_for_seeds(seed + 1, batch, d);
    let want_w = reference::mapping(model, &z, batch);
    for isa in Isa::supported() {
        let cpu = CpuGenerator::with_isa(model.clone(), isa).unwrap();
        let got = cpu.synthesize(&wplus, batch).unwrap();
        assert_eq!(got.len(), want.len(), "{label}: level count");
        for (l, (g, w)) in got.iter().zip(&want).enumerate() {
            check(&format!("{label}, {} kernels: level {l}", isa.name()), g, w);
        }
        check(&format!("{label}, {} kernels: mapping", isa.name()), &cpu.mapping(&z, batch).unwrap(), &want_w);
    }
}

#[test]
fn every_cpu_kernel_path_matches_the_reference_on_the_golden_models() {
    println!("kernel paths on this CPU: {:?} (detected {:?})", Isa::supported(), Isa::detect());
    for model_file in ["model_small.safetensors", "model_bandai_tiny.safetensors"] {
        let model = Model::load(golden_dir().join(model_file)).unwrap();
        for batch in [1, 3] {
            every_isa_against_the_reference(&format!("{model_file}, B={batch}"), &model, batch, 11 + batch as u64);
        }
    }
}

#[test]
fn every_cpu_kernel_path_matches_the_reference_at_official_size() {
    let model = random_model(meta_for(jasper_skeleton(), &OFFICIAL_CHANNELS, 4, 512).unwrap(), 42);
    every_isa_against_the_reference("official size (256/128/64/64/32), B=2", &model, 2, 5);
}

#[test]
fn every_cpu_kernel_path_matches_the_reference_with_replicate_time_padding() {
    let mut model = random_model(meta_for(jasper_skeleton(), &OFFICIAL_CHANNELS, 4, 512).unwrap(), 43);
    model.meta.set_time_padding(TimePadding::Replicate);
    assert_eq!(model.meta.version, 4, "a replicate-padding generator is a version-4 file");
    every_isa_against_the_reference("official size, replicate time padding, B=2", &model, 2, 6);
    for model_file in ["model_small.safetensors", "model_bandai_tiny.safetensors"] {
        let mut model = Model::load(golden_dir().join(model_file)).unwrap();
        model.meta.set_time_padding(TimePadding::Replicate);
        for batch in [1, 3] {
            every_isa_against_the_reference(&format!("{model_file} as replicate padding, B={batch}"), &model, batch, 21 + batch as u64);
        }
    }
}

#[test]
fn replicate_time_padding_changes_the_output_of_the_same_weights() {
    // The same weights with the two paddings: the padding must matter (an engine that ignored it would pass the
    // parity tests above only if the reference ignored it too, which its own unit tests rule out).
    let zeros = Model::load(golden_dir().join("model_bandai_tiny.safetensors")).unwrap();
    let mut replicate = zeros.clone();
    replicate.meta.set_time_padding(TimePadding::Replicate);
    let (n, d) = (zeros.meta.n_latent, zeros.meta.latent_dim);
    let wplus = modi_core::rng::z_for_seeds(3, 1, n * d);
    let a = CpuGenerator::new(zeros).synthesize(&wplus, 1).unwrap().pop().unwrap();
    let b = CpuGenerator::new(replicate).synthesize(&wplus, 1).unwrap().pop().unwrap();
    let e = rel_err(&a, &b);
    println!("zeros vs replicate padding, same weights: max difference {e:.3} (relative)");
    assert!(e > 1e-2, "the time padding made no difference ({e})");
}

/// The opt-in f16 weight storage (`WeightPrecision::F16`) on every kernel path this CPU can run it with, official
/// size, B = 1 and 3 (the batches whose matrix-vector and small-batch conv weights are read as f16), against the
/// f64 reference: the error is that of rounding the weights to half precision (2⁻¹¹ relative each), bounded here
/// at 5e-3 relative, and must stand well above the f32 path's own (so the f16 weights are really the ones read).
#[test]
fn f16_weight_storage_stays_within_its_stated_error() {
    let model = random_model(meta_for(jasper_skeleton(), &OFFICIAL_CHANNELS, 4, 512).unwrap(), 44);
    let (n, d) = (model.meta.n_latent, model.meta.latent_dim);
    for batch in [1, 3] {
        let wplus = modi_core::rng::z_for_seeds(31 + batch as u64, batch, n * d);
        let want = reference::synthesize(&model, &wplus, batch);
        let z = modi_core::rng::z_for_seeds(41 + batch as u64, batch, d);
        let want_w = reference::mapping(&model, &z, batch);
        for isa in Isa::supported() {
            if !WeightPrecision::F16.is_supported(isa) {
                // The portable kernels refuse f16 (and so does AVX2 without F16C): the constructor must say so.
                let e = CpuGenerator::with_precision(model.clone(), isa, WeightPrecision::F16).err().expect("refused");
                println!("f16 weights with the {} kernels refused as documented: {e}", isa.name());
                continue;
            }
            let exact = CpuGenerator::with_isa(model.clone(), isa).unwrap();
            let half = CpuGenerator::with_precision(model.clone(), isa, WeightPrecision::F16).unwrap();
            assert_eq!(half.precision(), WeightPrecision::F16);
            let worst = |cpu: &CpuGenerator| -> f32 {
                let got = cpu.synthesize(&wplus, batch).unwrap();
                got.iter().zip(&want).map(|(g, w)| rel_err(g, w)).fold(0.0, f32::max)
            };
            let (e16, e32) = (worst(&half), worst(&exact));
            let (m16, m32) = (rel_err(&half.mapping(&z, batch).unwrap(), &want_w), rel_err(&exact.mapping(&z, batch).unwrap(), &want_w));
            println!(
                "f16 weights, {} kernels, B = {batch}: synthesis max error {e16:.2e} (f32 weights {e32:.2e}), mapping {m16:.2e} (f32 {m32:.2e}); tolerance 5e-3",
                isa.name()
            );
            assert!(e16 <= 5e-3 && m16 <= 5e-3, "f16 error {e16} / {m16} > 5e-3");
            assert!(e16 > 10.0 * e32.max(1e-7) && m16 > 10.0 * m32.max(1e-7), "the f16 path reads f32 weights ({e16} vs {e32})");
        }
    }
}
