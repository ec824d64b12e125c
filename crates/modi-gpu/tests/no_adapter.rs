//! Without a usable adapter (here: `WGPU_BACKEND` naming only a backend this platform lacks) the GPU backend
//! reports a clear `GpuError::NoAdapter` naming what was tried, and the CPU backend keeps working.
//! Runs in its own test binary because it changes the process environment.

use modi_core::builder::{jasper_skeleton, meta_for, random_model};
use modi_core::cpu::CpuGenerator;
use modi_core::latent::{Backend, Latents, Request};
use modi_gpu::{GpuError, GpuGenerator};

#[test]
#[cfg(not(windows))]
fn missing_adapter_is_a_clear_error_and_cpu_still_works() {
    // SAFETY: the only test of this binary, run before any thread reads the environment.
    unsafe { std::env::set_var("WGPU_BACKEND", "dx12") };
    let model = random_model(meta_for(jasper_skeleton(), &[8, 8, 8, 8, 4], 4, 32).unwrap(), 1);
    match GpuGenerator::new(&model) {
        Err(e @ GpuError::NoAdapter { .. }) => {
            let msg = e.to_string();
            println!("{msg}");
            assert!(msg.contains("DX12") && msg.contains("WGPU_BACKEND") && msg.contains("CPU backend"), "{msg}");
            // through the backend-neutral error the kind is still there: callers can tell "no adapter" apart
            let ge: modi_core::latent::GenerateError = e.into();
            let back = ge.gpu_error().and_then(|g| g.downcast_ref::<GpuError>());
            assert!(matches!(back, Some(GpuError::NoAdapter { .. })), "{ge}");
            assert!(ge.to_string().starts_with("GPU backend: no GPU adapter found"), "{ge}");
        }
        Err(e) => panic!("expected NoAdapter, got {e}"),
        Ok(g) => panic!("expected no adapter for WGPU_BACKEND=dx12, got {:?}", g.adapter_info()),
    }
    let mut cpu = CpuGenerator::new(model);
    let z = modi_core::rng::z_for_seeds(0, 1, 32);
    let out = cpu.generate(&Request { latents: Latents::Z { z, mix: None }, batch: 1, truncation: None, sub_motions: false });
    assert!(out.unwrap().motion.iter().all(|v| v.is_finite()));
}
