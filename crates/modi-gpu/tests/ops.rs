//! Every op of the generator on three implementations: the GPU (`GpuGenerator::op_*`), the CPU backend
//! (`modi_core::cpu::ops`, same contracts and op boundaries) and the plain f64 reference (`modi_core::reference`), on
//! random small models: proptest over the batch size, the channel counts and the skeleton (the Jasper topology and a
//! small custom one). Ops: styles, keep conv (pre-demod and after demod), up conv (its tap products alone, then
//! after overlap-add + blur and after demod), to-motion with skip. A whole GPU forward is also checked against the
//! reference.
//!
//! Tolerances: normalised outputs (after demod / to-motion) max abs ≤ 1e-4; pre-demod tensors (unnormalised) and
//! styles max abs ≤ 1e-4 relative to the reference's largest magnitude.

mod common;

use modi_core::Model;
use modi_core::builder::{jasper_skeleton, meta_for, random_model};
use modi_core::cpu::{CpuGenerator, ops};
use modi_core::meta::{LayerKind, MOTION_CHANNELS, SkeletonMeta, TimePadding};
use modi_core::reference;
use proptest::prelude::*;

/// A 9-joint skeleton: a spine with two legs of two bones and one arm.
fn custom_skeleton() -> SkeletonMeta {
    let mut s = jasper_skeleton();
    s.joint_names = ["Root", "Spine", "Chest", "Arm", "Hand", "LUp", "LFoot", "RUp", "RFoot"].iter().map(|n| n.to_string()).collect();
    s.parents = vec![-1, 0, 1, 2, 3, 0, 5, 0, 7];
    s.offsets = vec![
        [0.0, 0.0, 0.0],
        [0.0, 10.0, 0.0],
        [0.0, 10.0, 0.0],
        [10.0, 0.0, 0.0],
        [10.0, 0.0, 0.0],
        [5.0, -5.0, 0.0],
        [0.0, -30.0, 0.0],
        [-5.0, -5.0, 0.0],
        [0.0, -30.0, 0.0],
    ];
    s.foot_joints = vec!["LFoot".into(), "RFoot".into()];
    s
}

fn model_for(skeleton: SkeletonMeta, base: usize, latent: usize, seed: u64) -> Model {
    let parents = skeleton.parents.clone();
    let feet: Vec<usize> = skeleton.foot_joints.iter().map(|f| skeleton.joint_names.iter().position(|n| n == f).unwrap()).collect();
    let levels = modi_core::build_hierarchy(&parents, &feet).unwrap().len();
    // Channels shrink towards the fine levels (any count: the GPU pads to multiples of 4).
    let channels: Vec<usize> = (0..levels).map(|l| (base >> (l / 2)).max(2)).collect();
    random_model(meta_for(skeleton, &channels, 4, latent).unwrap(), seed)
}

struct Worst {
    out: f32,
    pre: f32,
    style: f32,
    taps: f32,
    /// The CPU backend against the reference (relative to max(1, |want|)).
    cpu_ref: f32,
}

/// `max|got − want| / max(1, max|want|)`.
fn rel1(got: &[f32], want: &[f32]) -> f32 {
    common::max_abs(got, want) / want.iter().fold(1.0f32, |m, v| m.max(v.abs()))
}

fn check_model(model: &Model, batch: usize, seed: u64, worst: &mut Worst) {
    let Some(mut gpu) = common::generator(model) else { return };
    let cpu = CpuGenerator::new(model.clone());
    let meta = &model.meta;
    let (d, n) = (meta.latent_dim, meta.n_latent);
    let wplus = common::normals(seed, batch * n * d);
    for (li, layer) in model.layers.iter().enumerate() {
        let spec = &layer.spec;
        let name = &spec.name;
        let want_s = ops::style(&cpu, name, &wplus, batch).unwrap();
        let got_s = gpu.op_style(name, &wplus, batch).unwrap();
        let es = common::max_rel(&got_s, &want_s);
        assert!(es <= 1e-4, "{name}: style rel error {es}");
        let ref_s = reference::style(model, layer, &wplus, batch);
        let er = rel1(&want_s, &ref_s).max(rel1(&got_s, &ref_s));
        assert!(er <= 1e-4, "{name}: style vs the reference {er}");
        worst.cpu_ref = worst.cpu_ref.max(er);
        worst.style = worst.style.max(es);
        // Styles near 1 with spread, as in trained models.
        let style: Vec<f32> = common::normals(seed + 1 + li as u64, batch * spec.in_channels).iter().map(|v| 1.0 + 0.5 * v).collect();
        let in_level = if spec.kind == LayerKind::Up { spec.level - 1 } else { spec.level };
        let lv = &meta.levels[in_level];
        let input = common::normals(seed + 100 + li as u64, batch * spec.in_channels * lv.topology.entities * lv.frames);
        match spec.kind {
            LayerKind::Keep | LayerKind::Up => {
                let (want_pre, want_out) = ops::conv(&cpu, name, &input, &style, batch).unwrap();
                let (got_pre, got_out) = gpu.op_conv(name, &input, &style, batch).unwrap();
                let ep = common::max_rel(&got_pre, &want_pre);
                let eo = common::max_abs(&got_out, &want_out);
                let (ref_pre, ref_out) = reference::conv(model, layer, &input, false, &style, batch);
                let er = [rel1(&want_pre, &ref_pre), rel1(&got_pre, &ref_pre), rel1(&want_out, &ref_out), rel1(&got_out, &ref_out)]
                    .into_iter()
                    .fold(0.0f32, f32::max);
                assert!(er <= 1e-4, "{name} (B={batch}): CPU or GPU vs the reference {er}");
                worst.cpu_ref = worst.cpu_ref.max(er);
                if spec.kind == LayerKind::Up {
                    let want_t = ops::up_taps(&cpu, name, &input, &style, batch).unwrap();
                    let got_t = gpu.op_up_taps(name, &input, &style, batch).unwrap();
                    let ref_t = reference::up_taps(model, layer, &input, &style, batch);
                    let et = common::max_rel(&got_t, &want_t).max(rel1(&want_t, &ref_t)).max(rel1(&got_t, &ref_t));
                    assert!(et <= 1e-4, "{name} (B={batch}): up taps error {et} (GPU vs CPU vs reference)");
                    worst.taps = worst.taps.max(et);
                }
                assert!(ep <= 1e-4, "{name} (B={batch}): pre-demod rel error {ep}");
                assert!(eo <= 1e-4, "{name} (B={batch}): output abs error {eo}");
                worst.pre = worst.pre.max(ep);
                worst.out = worst.out.max(eo);
            }
            LayerKind::ToMotion => {
                let skip = if spec.level > 0 {
                    let c = &meta.levels[spec.level - 1];
                    Some(common::normals(seed + 200 + li as u64, batch * MOTION_CHANNELS * c.topology.entities * c.frames))
                } else {
                    None
                };
                let want = ops::to_motion(&cpu, name, &input, &style, skip.as_deref(), batch).unwrap();
                let got = gpu.op_to_motion(name, &input, &style, skip.as_deref(), batch).unwrap();
                let e = common::max_abs(&got, &want);
                let want_ref = reference::to_motion(model, layer, &input, &style, skip.as_deref(), batch);
                let er = rel1(&want, &want_ref).max(rel1(&got, &want_ref));
                assert!(er <= 1e-4, "{name} (B={batch}): to-motion vs the reference {er}");
                worst.cpu_ref = worst.cpu_ref.max(er);
                assert!(e <= 1e-4, "{name} (B={batch}): to-motion abs error {e}");
                worst.out = worst.out.max(e);
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn every_op_matches_the_cpu(batch in 1usize..=5, base in prop::sample::select(vec![3usize, 4, 6, 8, 12, 16, 24]),
                                seed in 0u64..1000) {
        for (label, skeleton) in [("jasper", jasper_skeleton()), ("custom 9-joint", custom_skeleton())] {
            for padding in [TimePadding::Zeros, TimePadding::Replicate] {
                let mut model = model_for(skeleton.clone(), base, 32, seed);
                model.meta.set_time_padding(padding);
                let mut worst = Worst { out: 0.0, pre: 0.0, style: 0.0, taps: 0.0, cpu_ref: 0.0 };
                check_model(&model, batch, seed, &mut worst);
                println!("B={batch} base channels {base} {label} skeleton ({} levels), {} padding: GPU vs CPU max abs output \
                          error {:.2e}, max rel pre-demod {:.2e}, max rel style {:.2e}, up taps {:.2e}; CPU and GPU vs the f64 \
                          reference {:.2e} (tolerance 1e-4)",
                         model.meta.levels.len(), padding.name(), worst.out, worst.pre, worst.style, worst.taps, worst.cpu_ref);
            }
        }
    }
}

#[test]
fn bad_op_inputs_are_clear_errors() {
    let model = model_for(custom_skeleton(), 8, 32, 3);
    let Some(mut gpu) = common::generator(&model) else { return };
    let e = gpu.op_conv("nope", &[], &[], 1).unwrap_err();
    assert!(e.to_string().contains("nope"), "{e}");
    let e = gpu.op_conv("conv1", &[0.0; 3], &[0.0; 8], 1).unwrap_err();
    assert!(e.to_string().contains("expected"), "{e}");
    // Frame counts that are not multiples of 4 are rejected with the offending level named.
    let odd = random_model(meta_for(custom_skeleton(), &[8, 8, 8, 8], 2, 32).unwrap(), 3);
    let e = modi_gpu::GpuGenerator::new(&odd).err().expect("unsupported model");
    assert!(e.to_string().contains("levels[0].frames is 2"), "{e}");
}

#[test]
fn every_conv_kernel_variant_matches_the_cpu() {
    for padding in [TimePadding::Zeros, TimePadding::Replicate] {
        every_conv_kernel_variant_matches_the_cpu_with(padding);
    }
}

fn every_conv_kernel_variant_matches_the_cpu_with(padding: TimePadding) {
    // Channels 32 everywhere so that every frames × channels variant fits some layer.
    let mut model = random_model(meta_for(jasper_skeleton(), &[32, 32, 32, 32, 32], 4, 32).unwrap(), 77);
    model.meta.set_time_padding(padding);
    let Some(mut gpu) = common::generator(&model) else { return };
    let cpu = CpuGenerator::new(model.clone());
    let meta = &model.meta;
    let batch = 2;
    let mut used = vec![false; modi_gpu::shaders::CONV.len()];
    let mut worst = 0.0f32;
    for (li, layer) in model.layers.iter().enumerate() {
        let spec = &layer.spec;
        if spec.kind == LayerKind::ToMotion {
            continue;
        }
        let in_level = if spec.kind == LayerKind::Up { spec.level - 1 } else { spec.level };
        let lv = &meta.levels[in_level];
        let input = common::normals(li as u64, batch * spec.in_channels * lv.topology.entities * lv.frames);
        let style: Vec<f32> = common::normals(50 + li as u64, batch * spec.in_channels).iter().map(|v| 1.0 + 0.5 * v).collect();
        let (want_pre, want_out) = ops::conv(&cpu, &spec.name, &input, &style, batch).unwrap();
        for (v, used_v) in used.iter_mut().enumerate() {
            let Ok((pre, out)) = gpu.op_conv_variant(&spec.name, &input, &style, batch, Some(v)) else { continue };
            let (ep, eo) = (common::max_rel(&pre, &want_pre), common::max_abs(&out, &want_out));
            let file = modi_gpu::shaders::CONV[v].shader.file;
            assert!(ep <= 1e-4 && eo <= 1e-4, "{} with {file}: pre rel {ep}, out abs {eo}", spec.name);
            worst = worst.max(eo);
            *used_v = true;
        }
    }
    for (v, u) in used.iter().enumerate() {
        assert!(u, "variant {} was not exercised", modi_gpu::shaders::CONV[v].shader.file);
    }
    println!("all {} conv variants, {} padding: max abs output error {worst:.2e} (tolerance 1e-4)", used.len(), padding.name());
}

#[test]
fn a_whole_gpu_forward_matches_the_reference() {
    for padding in [TimePadding::Zeros, TimePadding::Replicate] {
        a_whole_gpu_forward_matches_the_reference_with(padding);
    }
}

fn a_whole_gpu_forward_matches_the_reference_with(padding: TimePadding) {
    let mut model = random_model(meta_for(jasper_skeleton(), &[16, 16, 8, 8, 8], 4, 32).unwrap(), 9);
    model.meta.set_time_padding(padding);
    let Some(mut gpu) = common::generator(&model) else { return };
    let (n, d) = (model.meta.n_latent, model.meta.latent_dim);
    let batch = 2;
    // 14 distinct W+ rows, so a layer reading the wrong row cannot pass.
    let wplus = common::normals(3, batch * n * d);
    let want = reference::synthesize(&model, &wplus, batch);
    let req = modi_core::latent::Request { latents: modi_core::latent::Latents::WPlus(wplus), batch, truncation: None, sub_motions: true };
    let got = modi_core::latent::Backend::generate(&mut gpu, &req).unwrap();
    let mut worst = rel1(&got.motion, want.last().unwrap());
    for (g, w) in got.sub_motions.iter().zip(&want) {
        worst = worst.max(rel1(g, w));
    }
    println!("GPU forward vs the f64 reference ({} padding, B={batch}, distinct W+ rows, every level): {worst:.2e} (tolerance 1e-4)", padding.name());
    assert!(worst <= 1e-4, "GPU forward vs the reference: {worst}");
}
