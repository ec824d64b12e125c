//! GPU vs the PyTorch goldens of `tests/golden/` (python/modi_py/make_goldens.py: the official dense-weight
//! layout computed in float64): mapping, styles, every layer op (pre-demod and output), whole generations with
//! sub-motions, truncation and style mixing, for the `small` (Jasper) and `bandai_tiny` (channel 2 at the finest
//! level, exercising the GPU's channel padding) models.
//!
//! Tolerance: normalised outputs max abs ≤ 1e-4 where the golden stays within ±10, else 1e-5 relative to its largest
//! magnitude; w, styles and pre-demod tensors ≤ 1e-4 relative to their largest magnitude.

mod common;

use std::collections::HashMap;
use std::path::PathBuf;

use modi_core::Model;
use modi_core::latent::{Backend, Latents, Mix, Request, Truncation};
use modi_core::meta::LayerKind;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden")
}

fn load(path: &PathBuf) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            assert_eq!(view.dtype(), safetensors::Dtype::F32, "{name}");
            let v = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            (name, (view.shape().to_vec(), v))
        })
        .collect()
}

fn out_tol(want: &[f32]) -> f32 {
    1e-5 * want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(10.0)
}

fn check_tag(tag: &str) {
    let dir = golden_dir();
    let model_path = dir.join(format!("model_{tag}.safetensors"));
    if !model_path.exists() {
        if std::env::var_os("CI").is_some() {
            panic!("golden {} missing", model_path.display());
        }
        eprintln!("\n!!!!!!!! SKIPPING golden test: {} not found\n", model_path.display());
        return;
    }
    let model = Model::load(&model_path).expect("golden model loads");
    let Some(mut gpu) = common::generator(&model) else { return };
    let f = load(&dir.join(format!("forward_{tag}.safetensors")));
    let lay = load(&dir.join(format!("forward_{tag}_layers.safetensors")));
    let get = |m: &HashMap<String, (Vec<usize>, Vec<f32>)>, k: &str| m.get(k).unwrap_or_else(|| panic!("golden {k} missing")).1.clone();
    let z = get(&f, "z");
    let d = model.meta.latent_dim;
    let b = z.len() / d;
    let mut worst_out = 0.0f32;
    let mut worst_rel = 0.0f32;
    let mut out_check = |what: &str, got: &[f32], want: &[f32]| {
        let e = common::max_abs(got, want);
        let tol = out_tol(want);
        assert!(e <= tol, "{tag} {what}: max abs error {e} > {tol}");
        worst_out = worst_out.max(e);
    };
    // Mapping.
    let w = gpu.map(&z, b).unwrap();
    let e = common::max_rel(&w, &get(&f, "w"));
    assert!(e <= 1e-4, "{tag} w: rel error {e}");
    worst_rel = worst_rel.max(e);
    // Whole generation with sub-motions.
    let req = Request { latents: Latents::Z { z: z.clone(), mix: None }, batch: b, truncation: None, sub_motions: true };
    let syn = gpu.generate(&req).unwrap();
    out_check("output", &syn.motion, &get(&f, "output"));
    for (l, sub) in syn.sub_motions.iter().enumerate() {
        out_check(&format!("sub-motion {l}"), sub, &get(&f, &format!("to_motion.{l}.output")));
    }
    let e = common::max_rel(&syn.wplus, &get(&f, "wplus"));
    assert!(e <= 1e-4, "{tag} wplus: rel error {e}");
    // A W+ whose rows all differ: a layer reading the wrong row cannot pass.
    let req = Request { latents: Latents::WPlus(get(&f, "rows.wplus")), batch: b, truncation: None, sub_motions: true };
    let rows = gpu.generate(&req).unwrap();
    out_check("rows.output", &rows.motion, &get(&f, "rows.output"));
    for (l, sub) in rows.sub_motions.iter().enumerate() {
        out_check(&format!("rows.sub.{l}"), sub, &get(&f, &format!("rows.sub.{l}")));
    }
    // Truncation and mixing.
    let trunc = Truncation { psi: get(&f, "trunc.psi")[0], mean: get(&f, "trunc.mean_latent") };
    let req = Request { latents: Latents::Z { z: z.clone(), mix: None }, batch: b, truncation: Some(trunc), sub_motions: false };
    out_check("trunc.output", &gpu.generate(&req).unwrap().motion, &get(&f, "trunc.output"));
    let inject = get(&f, "mix.inject_index")[0] as usize;
    let req = Request {
        latents: Latents::Z { z: z.clone(), mix: Some(Mix { other: get(&f, "mix.z2"), inject_index: inject }) },
        batch: b,
        truncation: None,
        sub_motions: false,
    };
    out_check("mix.output", &gpu.generate(&req).unwrap().motion, &get(&f, "mix.output"));
    // Every op on the golden inputs.
    let wplus = get(&f, "wplus");
    for layer in &model.layers {
        let name = &layer.spec.name;
        let want_s = get(&f, &format!("{name}.style"));
        let s = gpu.op_style(name, &wplus, b).unwrap();
        let e = common::max_rel(&s, &want_s);
        assert!(e <= 1e-4, "{tag} {name}.style: rel error {e}");
        worst_rel = worst_rel.max(e);
        let input = get(&lay, &format!("{name}.input"));
        let want_out = get(&f, &format!("{name}.output"));
        match layer.spec.kind {
            LayerKind::Keep | LayerKind::Up => {
                let (pre, out) = gpu.op_conv(name, &input, &want_s, b).unwrap();
                let e = common::max_rel(&pre, &get(&lay, &format!("{name}.pre_demod")));
                assert!(e <= 1e-4, "{tag} {name}.pre_demod: rel error {e}");
                worst_rel = worst_rel.max(e);
                out_check(&format!("{name}.output"), &out, &want_out);
            }
            LayerKind::ToMotion => {
                let l = layer.spec.level;
                let skip = if l > 0 { Some(get(&f, &format!("skip_in.{l}"))) } else { None };
                let out = gpu.op_to_motion(name, &input, &want_s, skip.as_deref(), b).unwrap();
                out_check(&format!("{name}.output"), &out, &want_out);
            }
        }
    }
    println!("golden {tag}: max abs error on outputs {worst_out:.2e}, max rel error on w/styles/pre-demod {worst_rel:.2e}");
}

#[test]
fn gpu_matches_pytorch_goldens_small() {
    check_tag("small");
}

#[test]
fn gpu_matches_pytorch_goldens_bandai_tiny() {
    check_tag("bandai_tiny");
}

/// Replicate time padding (format version 4), golden from the trainer's `nets.Generator` in float64.
#[test]
fn gpu_matches_pytorch_goldens_bandai_tiny_replicate() {
    check_tag("bandai_tiny_replicate");
}
