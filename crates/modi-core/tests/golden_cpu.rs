//! CPU backend vs PyTorch goldens (`tests/golden/*.safetensors`, written by `python/modi_py/make_goldens.py` from
//! the independent re-implementation of the official dense-weight generator, computed in float64; the
//! replicate-time-padding golden from the trainer's `nets.Generator`, also float64).
//!
//! Every op is checked on the golden's own inputs (style, conv pre-demod and output, to-motion with skip), then
//! the full network from z, with truncation and with style mixing. Tolerance: 1e-4 max abs, relative to the
//! tensor's scale where it exceeds 1 (these random-weight goldens reach |x| ≈ 17, trained models O(1)): the check is
//! `max|got − want| ≤ 1e-4 · max(1, max|want|)`. The errors reached are printed (typically 1e-6 relative).

use modi_core::Model;
use modi_core::cpu::{CpuGenerator, Isa, ops};
use modi_core::latent::{Backend, Latents, Mix, Request, Truncation};
use modi_core::meta::LayerKind;

mod common;
use common::{golden_dir, load_golden};

const TOL: f32 = 1e-4;

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn check(what: &str, got: &[f32], want: &[f32], worst: &mut f32) {
    let e = max_abs(got, want);
    let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    println!("{what:<40} max abs err {e:.3e} (scale {scale:.2}, relative {:.2e})", e / scale);
    assert!(e <= TOL * scale, "{what}: max abs error {e} > {TOL} x scale {scale}");
    *worst = worst.max(e / scale);
}

/// Every kernel instruction set this CPU supports (AVX-512, AVX2, portable) against the same goldens, so each path
/// is tested on whichever machine runs the suite (an AVX2-only machine runs two of the three; the test prints them).
fn run_golden(model_file: &str, forward_file: &str) {
    let isas = Isa::supported();
    println!("{model_file}: kernel paths {:?} (detected {:?})", isas, Isa::detect());
    for isa in isas {
        run_golden_with(model_file, forward_file, isa);
    }
}

fn run_golden_with(model_file: &str, forward_file: &str, isa: Isa) {
    let model = Model::load(golden_dir().join(model_file)).unwrap();
    let mut g_t = load_golden(forward_file);
    g_t.extend(load_golden(&forward_file.replace(".safetensors", "_layers.safetensors")));
    let t = |n: &str| &g_t.get(n).unwrap_or_else(|| panic!("{forward_file}: tensor {n} missing")).1;
    let shape = |n: &str| &g_t[n].0;
    let batch = shape("z")[0];
    let mut g = CpuGenerator::with_isa(model.clone(), isa).unwrap();
    assert_eq!(g.isa(), isa);
    let mut worst = 0.0f32;
    check("mapping w", &g.mapping(t("z"), batch).unwrap(), t("w"), &mut worst);
    for layer in &model.layers {
        let n = &layer.spec.name;
        check(&format!("{n} style"), &ops::style(&g, n, t("wplus"), batch).unwrap(), t(&format!("{n}.style")), &mut worst);
        let input = t(&format!("{n}.input"));
        let style = t(&format!("{n}.style"));
        match layer.spec.kind {
            LayerKind::Keep | LayerKind::Up => {
                let (pre, out) = ops::conv(&g, n, input, style, batch).unwrap();
                check(&format!("{n} pre-demod"), &pre, t(&format!("{n}.pre_demod")), &mut worst);
                check(&format!("{n} output"), &out, t(&format!("{n}.output")), &mut worst);
            }
            LayerKind::ToMotion => {
                let l = layer.spec.level;
                let skip = (l > 0).then(|| t(&format!("skip_in.{l}")).as_slice());
                let out = ops::to_motion(&g, n, input, style, skip, batch).unwrap();
                check(&format!("{n} output"), &out, t(&format!("{n}.output")), &mut worst);
            }
        }
    }
    let run = |g: &mut CpuGenerator, latents, truncation| g.generate(&Request { latents, batch, truncation, sub_motions: true }).unwrap();
    let full = run(&mut g, Latents::Z { z: t("z").clone(), mix: None }, None);
    check("full network from z", &full.motion, t("output"), &mut worst);
    check("W+ used", &full.wplus, t("wplus"), &mut worst);
    assert_eq!(full.sub_motions.len(), model.meta.levels.len());
    for (l, sub) in full.sub_motions.iter().enumerate() {
        check(&format!("sub-motion {l}"), sub, t(&format!("to_motion.{l}.output")), &mut worst);
    }
    // a W+ whose 14 rows all differ: a layer reading the wrong row cannot pass
    let rows = run(&mut g, Latents::WPlus(t("rows.wplus").clone()), None);
    check("distinct W+ rows: output", &rows.motion, t("rows.output"), &mut worst);
    for (l, sub) in rows.sub_motions.iter().enumerate() {
        check(&format!("distinct W+ rows: sub-motion {l}"), sub, t(&format!("rows.sub.{l}")), &mut worst);
    }
    assert!(max_abs(t("rows.output"), t("output")) > 0.1, "the distinct-rows case differs from the broadcast one");
    let from_wplus = run(&mut g, Latents::WPlus(t("wplus").clone()), None);
    check("full network from W+", &from_wplus.motion, t("output"), &mut worst);
    let trunc = Truncation { psi: t("trunc.psi")[0], mean: t("trunc.mean_latent").clone() };
    let out = run(&mut g, Latents::Z { z: t("z").clone(), mix: None }, Some(trunc));
    check("truncation", &out.motion, t("trunc.output"), &mut worst);
    let mix = Mix { other: t("mix.z2").clone(), inject_index: t("mix.inject_index")[0] as usize };
    let out = run(&mut g, Latents::Z { z: t("z").clone(), mix: Some(mix) }, None);
    check("style mixing", &out.motion, t("mix.output"), &mut worst);
    println!("{model_file} [{}]: worst scaled max abs error {worst:.3e} (tolerance {TOL:.0e})", isa.name());
}

#[test]
fn cpu_equals_pytorch_on_jasper_small() {
    run_golden("model_small.safetensors", "forward_small.safetensors");
}

/// The replicate-padding generator (format version 4): the golden comes from the trainer's own `nets.Generator`
/// (F.pad replicate + conv_transpose1d, float64), not from the official code, which pads with zeros only.
#[test]
fn cpu_equals_pytorch_on_bandai_tiny_with_replicate_time_padding() {
    let model = Model::load(golden_dir().join("model_bandai_tiny_replicate.safetensors")).unwrap();
    assert_eq!(model.meta.time_padding(), modi_core::meta::TimePadding::Replicate);
    run_golden("model_bandai_tiny_replicate.safetensors", "forward_bandai_tiny_replicate.safetensors");
}

#[test]
fn cpu_equals_pytorch_on_bandai_tiny() {
    run_golden("model_bandai_tiny.safetensors", "forward_bandai_tiny.safetensors");
}

#[test]
fn public_entry_points_refuse_wrong_shapes() {
    let model = Model::load(golden_dir().join("model_small.safetensors")).unwrap();
    let d = model.meta.latent_dim;
    let n_latent = model.meta.n_latent;
    let g = CpuGenerator::new(model);
    // z shorter than (B, d): an error, never an out-of-bounds read in the gemm
    let e = g.mapping(&vec![0.1; d], 3).unwrap_err().to_string();
    assert!(e.contains(&format!("expected {} values, found {d}", 3 * d)), "{e}");
    assert!(g.mapping(&vec![0.1; 2 * d], 2).is_ok());
    let e = g.synthesize(&vec![0.1; n_latent * d - 1], 1).unwrap_err().to_string();
    assert!(e.contains("W+"), "{e}");
    // a batch whose size overflows is an error too
    assert!(g.mapping(&[0.1; 4], usize::MAX).is_err());
    let e = std::panic::catch_unwind(|| modi_core::cpu::gemm(2, 2, 2, &[1.0; 3], &[1.0; 4], 2, &mut [0.0; 4], 0.0));
    assert!(e.is_err(), "gemm must refuse an `a` shorter than m x k");
}

/// At official size every supported kernel path gives the same motions as the portable one (itself checked against
/// PyTorch above) for batches that use the small-batch kernel (1), the direct kernel (5) and several chunks (40);
/// kernel paths this CPU lacks are refused by name.
#[test]
fn every_kernel_path_agrees_at_official_size() {
    use modi_core::builder::{OFFICIAL_CHANNELS, jasper_skeleton, meta_for, random_model};
    let model = random_model(meta_for(jasper_skeleton(), &OFFICIAL_CHANNELS, 4, 512).unwrap(), 11);
    let d = model.meta.latent_dim;
    let mut reference = CpuGenerator::with_isa(model.clone(), Isa::Portable).unwrap();
    for isa in Isa::ALL {
        if !isa.is_supported() {
            let e = CpuGenerator::with_isa(model.clone(), isa).err().expect("unsupported ISA refused").to_string();
            assert!(e.contains(isa.name()) && e.contains("portable"), "{e}");
            println!("{}: not supported here, refused: {e}", isa.name());
            continue;
        }
        let mut g = CpuGenerator::with_isa(model.clone(), isa).unwrap();
        for batch in [1usize, 5, 40] {
            let z = modi_core::rng::z_for_seeds(3, batch, d);
            let req = Request { latents: Latents::Z { z, mix: None }, batch, truncation: None, sub_motions: true };
            let (a, b) = (g.generate(&req).unwrap(), reference.generate(&req).unwrap());
            let mut worst = 0.0f32;
            for (x, y) in a.sub_motions.iter().chain([&a.motion]).zip(b.sub_motions.iter().chain([&b.motion])) {
                let scale = y.iter().fold(1.0f32, |m, v| m.max(v.abs()));
                worst = worst.max(max_abs(x, y) / scale);
            }
            println!("{} vs portable, B = {batch}: worst relative error {worst:.2e}", isa.name());
            assert!(worst <= 1e-5, "{}: B = {batch}: {worst}", isa.name());
        }
    }
}

/// The FLOP count `modi bench` divides by equals an independent count from the official dense layout: PyTorch's
/// `OfficialGenerator` masks (non-zeros × frames, up convs at the coarse frames) + modulation + mapping weights, x2
/// (computed once with python/modi_py/reference.py at official size, Jasper skeleton: 217 620 480).
#[test]
fn flops_per_motion_matches_the_official_mask_count() {
    use modi_core::builder::{OFFICIAL_CHANNELS, jasper_skeleton, meta_for, random_model};
    let model = random_model(meta_for(jasper_skeleton(), &OFFICIAL_CHANNELS, 4, 512).unwrap(), 1);
    assert_eq!(model.flops_per_motion(), 217_620_480);
}
