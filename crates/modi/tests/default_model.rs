//! The embedded default model (assets/default.modi.safetensors) loads, carries its licence, and generates valid
//! motion: finite output, unit-norm-able quaternions, constant bone lengths after FK.

use modi::{BackendChoice, Generator};

#[test]
fn embedded_default_model_loads_and_generates() {
    assert!(std::hint::black_box(modi::HAS_DEFAULT_MODEL), "assets/default.modi.safetensors was missing at build time");
    let model = modi::default_model().unwrap();
    let provenance = serde_json::to_string(&model.meta.provenance).unwrap();
    assert!(provenance.contains("CC BY-NC"), "the model card metadata must carry the data licence: {provenance}");
    assert!(provenance.contains("Bandai"), "{provenance}");
    let meta = model.meta.clone();
    let mut g = Generator::new(model, BackendChoice::Cpu).unwrap();
    let out = g.sample_seeds(0, 8, Some(0.7)).unwrap();
    assert!(out.motion.iter().all(|v| v.is_finite()));
    let (skeleton, motions) = modi::motion::decode(&meta, &out.motion, 8).unwrap();
    for m in &motions {
        let s = modi::motion::stats::motion_stats(&skeleton, m, &Default::default()).unwrap();
        assert!(s.bone_length_drift_m < 1e-4, "bone drift {}", s.bone_length_drift_m);
    }
}

/// The embedded model ships a trained encoder: E inverts the model's own samples, G(E(G(z))) ≈ G(z). Measured as the
/// normalised RMS over 32 samples (the held-out real clips give 0.63 in `modi_py.train_encoder --eval`; an untrained
/// encoder gives ≈ 1 or more).
#[test]
fn default_model_encoder_inverts_its_own_samples() {
    let model = modi::default_model().unwrap();
    let enc = model.encoder.as_ref().expect("the default model has an encoder");
    assert_eq!(enc.meta.hidden, 1024);
    let mut g = modi::Generator::new(model, modi::BackendChoice::Cpu).unwrap();
    let n = 32;
    let x = g.sample_seeds(100, n, None).unwrap().motion;
    let wp = g.encode(&x, n, modi::FrameMask::None).unwrap();
    let r = g.generate(&modi::Request { latents: modi::Latents::WPlus(wp), batch: n, truncation: None, sub_motions: false }).unwrap().motion;
    let rms = (x.iter().zip(&r).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>() / x.len() as f64).sqrt();
    println!("default model: G(E(G(z))) vs G(z), normalised RMS over {n} samples: {rms:.3}");
    assert!(rms < 0.8, "the shipped encoder reconstructs its own samples with RMS {rms}");
}
