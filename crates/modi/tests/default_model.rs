//! The embedded default model (assets/default.modi.safetensors) loads, carries its licence, and generates valid
//! motion: finite output, unit-norm-able quaternions, constant bone lengths after FK.

use modi::{BackendChoice, Generator};

#[test]
fn embedded_default_model_loads_and_generates() {
    assert!(modi::HAS_DEFAULT_MODEL, "assets/default.modi.safetensors was missing at build time");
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
