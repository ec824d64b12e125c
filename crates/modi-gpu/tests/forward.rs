//! GPU vs CPU (`modi_core::cpu::CpuGenerator`, the oracle) for whole generations of the official-size architecture
//! (channels 256/128/64/64/32, Jasper: 23 finest entities, 64 frames) with random weights: B = 1 and B = 3, z / w / W+
//! inputs, style mixing, truncation, sub-motions, the mapping network alone, a batch split into chunks, and both
//! workgroup sizes of the kernels with a `WORKGROUP` override (16 on CPU adapters, 64 on GPUs).
//!
//! Tolerance: max abs ≤ 1e-4 on the normalised motion and sub-motions where they stay within ±10 (1e-5 relative to
//! the largest magnitude beyond, as random weights can give outputs near 40); W+ and w ≤ 1e-4 relative to their largest
//! magnitude.

mod common;

use modi_core::Model;
use modi_core::builder::{OFFICIAL_CHANNELS, jasper_skeleton, meta_for, random_model};
use modi_core::cpu::CpuGenerator;
use modi_core::latent::{Backend, Latents, Mix, Request, Truncation};

fn official() -> Model {
    random_model(meta_for(jasper_skeleton(), &OFFICIAL_CHANNELS, 4, 512).unwrap(), 42)
}

fn compare(label: &str, cpu: &mut CpuGenerator, gpu: &mut modi_gpu::GpuGenerator, req: &Request) -> f32 {
    let want = cpu.generate(req).unwrap();
    let got = gpu.generate(req).unwrap();
    let em = common::max_abs(&got.motion, &want.motion);
    let ew = common::max_rel(&got.wplus, &want.wplus);
    assert_eq!(got.sub_motions.len(), want.sub_motions.len(), "{label}: sub-motion count");
    let mut es = 0.0f32;
    for (g, w) in got.sub_motions.iter().zip(&want.sub_motions) {
        es = es.max(common::max_abs(g, w));
    }
    let scale = want.motion.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let tol = 1e-5 * scale.max(10.0);
    println!(
        "{label}: motion max abs error {em:.2e} (max |motion| {scale:.2}), sub-motions {es:.2e}, W+ rel {ew:.2e} \
         (tolerance {tol:.1e} abs, 1e-4 rel for W+)"
    );
    // 1e-4 absolute for motions within ±10, 1e-5 relative beyond (random weights can give larger outputs).
    assert!(em <= tol, "{label}: motion error {em} > {tol}");
    assert!(es <= tol, "{label}: sub-motion error {es} > {tol}");
    assert!(ew <= 1e-4, "{label}: W+ error {ew}");
    em
}

#[test]
fn both_workgroup_sizes_match_the_cpu() {
    let model = official();
    let Some(mut gpu) = common::generator(&model) else { return };
    let mut cpu = CpuGenerator::new(model.clone());
    let d = model.meta.latent_dim;
    let chosen = gpu.workgroup_size();
    println!("backend: {}, workgroup size chosen for it: {chosen}", gpu.name());
    assert!(modi_gpu::shaders::WORKGROUP_SIZES.contains(&chosen));
    for wg in modi_gpu::shaders::WORKGROUP_SIZES {
        gpu.set_workgroup_size(wg).unwrap();
        assert_eq!(gpu.workgroup_size(), wg);
        // B = 1 without mixing takes the one-row linear kernel, B = 5 with mixing the 4-row blocks (10 rows: a partial
        // block).
        for (b, mixed) in [(1usize, false), (5, true)] {
            let z = modi_core::rng::z_for_seeds(40, b, d);
            let mix = mixed.then(|| Mix { other: modi_core::rng::z_for_seeds(50, b, d), inject_index: 3 });
            let req = Request { latents: Latents::Z { z, mix }, batch: b, truncation: None, sub_motions: true };
            compare(&format!("workgroup {wg}, B={b}, mixing {mixed}"), &mut cpu, &mut gpu, &req);
        }
    }
    for bad in [0, 100_000] {
        let e = gpu.set_workgroup_size(bad).unwrap_err().to_string();
        assert!(e.contains(&format!("workgroup size {bad}")), "{e}");
    }
}

#[test]
fn official_size_generation_matches_the_cpu() {
    let model = official();
    let Some(mut gpu) = common::generator(&model) else { return };
    println!("backend: {}", gpu.name());
    let mut cpu = CpuGenerator::new(model.clone());
    let d = model.meta.latent_dim;
    let n = model.meta.n_latent;
    for b in [1usize, 3] {
        let z = modi_core::rng::z_for_seeds(10, b, d);
        let req = Request { latents: Latents::Z { z: z.clone(), mix: None }, batch: b, truncation: None, sub_motions: true };
        compare(&format!("z, B={b}"), &mut cpu, &mut gpu, &req);
    }
    let b = 3;
    let z = modi_core::rng::z_for_seeds(20, b, d);
    let z2 = modi_core::rng::z_for_seeds(30, b, d);
    let mean = cpu.mean_latent(256, 7);
    let trunc = Truncation { psi: 0.7, mean };
    let req = Request {
        latents: Latents::Z { z: z.clone(), mix: Some(Mix { other: z2.clone(), inject_index: 5 }) },
        batch: b,
        truncation: Some(trunc.clone()),
        sub_motions: false,
    };
    compare("z + mixing at 5 + truncation 0.7, B=3", &mut cpu, &mut gpu, &req);
    let w = cpu.mapping(&z, b).unwrap();
    let w2 = cpu.mapping(&z2, b).unwrap();
    let req = Request {
        latents: Latents::W { w: w.clone(), mix: Some(Mix { other: w2, inject_index: 13 }) },
        batch: b,
        truncation: None,
        sub_motions: false,
    };
    compare("w + mixing at 13, B=3", &mut cpu, &mut gpu, &req);
    let wp = common::normals(5, b * n * d);
    let req = Request { latents: Latents::WPlus(wp), batch: b, truncation: Some(trunc), sub_motions: true };
    compare("W+ + truncation, B=3", &mut cpu, &mut gpu, &req);
    // The mapping network alone.
    let got = gpu.map(&z, b).unwrap();
    let e = common::max_rel(&got, &w);
    println!("mapping: w rel error {e:.2e}");
    assert!(e <= 1e-4, "mapping error {e}");
}

#[test]
fn chunked_batches_match_the_cpu() {
    // A small model so that B = 300 (chunks of 256 + 44, in one submission) stays quick on lavapipe.
    let model = random_model(meta_for(jasper_skeleton(), &[16, 8, 8, 8, 4], 4, 64).unwrap(), 9);
    let Some(mut gpu) = common::generator(&model) else { return };
    let mut cpu = CpuGenerator::new(model.clone());
    let b = 300;
    let z = modi_core::rng::z_for_seeds(1, b, 64);
    let z2 = modi_core::rng::z_for_seeds(1000, b, 64);
    let req = Request { latents: Latents::Z { z, mix: Some(Mix { other: z2, inject_index: 2 }) }, batch: b, truncation: None, sub_motions: true };
    compare("small model, B=300 (2 chunks) + mixing", &mut cpu, &mut gpu, &req);
}

#[test]
fn bad_requests_are_errors_not_panics() {
    let model = random_model(meta_for(jasper_skeleton(), &[16, 8, 8, 8, 4], 4, 64).unwrap(), 9);
    let Some(mut gpu) = common::generator(&model) else { return };
    let req = Request { latents: Latents::Z { z: vec![0.0; 10], mix: None }, batch: 1, truncation: None, sub_motions: false };
    assert!(gpu.generate(&req).unwrap_err().to_string().contains("expected 64"));
    let req = Request { latents: Latents::Z { z: vec![0.0; 64], mix: None }, batch: 0, truncation: None, sub_motions: false };
    assert!(gpu.generate(&req).is_err());
    assert!(gpu.map(&[f32::NAN; 64], 1).is_err());
}

#[test]
fn a_callers_device_gives_the_same_result() {
    common::setup_env();
    let model = random_model(meta_for(jasper_skeleton(), &[16, 8, 8, 8, 4], 4, 64).unwrap(), 9);
    let Some(mut own) = common::generator(&model) else { return };
    // The caller's own device (as eframe would create it), shared with the generator.
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&Default::default())).expect("adapter");
    let (device, queue) = pollster::block_on(adapter.request_device(&Default::default())).expect("device");
    let mut shared = modi_gpu::GpuGenerator::with_device(&model, device.clone(), queue.clone()).unwrap();
    assert_eq!(shared.adapter_info().name, adapter.get_info().name);
    let z = modi_core::rng::z_for_seeds(3, 2, 64);
    let req = Request { latents: Latents::Z { z, mix: None }, batch: 2, truncation: None, sub_motions: false };
    let a = own.generate(&req).unwrap();
    let b = shared.generate(&req).unwrap();
    assert_eq!(a.motion, b.motion, "same kernels on the same adapter give identical results");
}

#[test]
fn results_larger_than_one_buffer_are_split_and_still_match() {
    common::setup_env();
    let model = random_model(meta_for(jasper_skeleton(), &[16, 8, 8, 8, 4], 4, 64).unwrap(), 9);
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let Ok(adapter) = pollster::block_on(instance.request_adapter(&Default::default())) else {
        // common::generator decides between skipping and failing (CI).
        let _ = common::generator(&model);
        return;
    };
    // A device with 1 MiB buffers: chunks of a few dozen motions and results split over several readbacks.
    let limits = wgpu::Limits { max_buffer_size: 1 << 20, max_storage_buffer_binding_size: 1 << 20, ..Default::default() };
    let desc = wgpu::DeviceDescriptor { required_limits: limits, ..Default::default() };
    let (device, queue) = pollster::block_on(adapter.request_device(&desc)).expect("device with small limits");
    let mut gpu = modi_gpu::GpuGenerator::with_device(&model, device, queue).unwrap();
    assert!(gpu.chunk_size() < 64, "chunk {}", gpu.chunk_size());
    let mut cpu = CpuGenerator::new(model.clone());
    let b = 100;
    let z = modi_core::rng::z_for_seeds(50, b, 64);
    let z2 = modi_core::rng::z_for_seeds(500, b, 64);
    let req = Request { latents: Latents::Z { z, mix: Some(Mix { other: z2, inject_index: 3 }) }, batch: b, truncation: None, sub_motions: true };
    compare(&format!("B=100 on 1 MiB buffers (chunk {})", gpu.chunk_size()), &mut cpu, &mut gpu, &req);
}

#[test]
fn weights_too_large_for_a_texture_are_a_clear_error() {
    common::setup_env();
    // Weight textures are 4096 texels wide; a device limited to 16 texels per dimension cannot hold the first one.
    let model = official();
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let Ok(adapter) = pollster::block_on(instance.request_adapter(&Default::default())) else {
        let _ = common::generator(&model);
        return;
    };
    let limits = wgpu::Limits { max_texture_dimension_2d: 16, ..Default::default() };
    let desc = wgpu::DeviceDescriptor { required_limits: limits, ..Default::default() };
    let (device, queue) = pollster::block_on(adapter.request_device(&desc)).expect("device with small texture limits");
    let e = match modi_gpu::GpuGenerator::with_device(&model, device, queue) {
        Ok(_) => panic!("a model whose weights exceed the texture limit was accepted"),
        Err(e) => e.to_string(),
    };
    println!("{e}");
    assert!(e.contains("mapping.weight") && e.contains("weight textures are 4096 texels wide, above the device limit 16"), "{e}");
}
