//! Shared helpers of the GPU tests: opening the generator (skip loudly without an adapter, fail when `CI` is set),
//! `XDG_RUNTIME_DIR` setup, and error measures.
#![allow(dead_code)]

use modi_core::Model;
use modi_gpu::{GpuError, GpuGenerator};

/// Sets `XDG_RUNTIME_DIR` to a private 0700 temporary folder when unset (silences lavapipe warnings).
pub fn setup_env() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
            let dir = std::env::temp_dir().join(format!("modi-gpu-xdg-{}", std::process::id()));
            std::fs::create_dir_all(&dir).expect("create XDG_RUNTIME_DIR");
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).expect("chmod 0700");
            }
            // SAFETY: called once, before any thread of this test binary reads the environment through wgpu.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
        }
    });
}

/// The GPU generator for `model`, or `None` (after a loud message) when no adapter exists and `CI` is unset.
/// With `CI` set, a missing adapter fails the test.
pub fn generator(model: &Model) -> Option<GpuGenerator> {
    setup_env();
    match GpuGenerator::new(model) {
        Ok(g) => Some(g),
        Err(e @ GpuError::NoAdapter { .. }) => {
            if std::env::var_os("CI").is_some() {
                panic!("CI is set but no GPU adapter was found (CI installs lavapipe): {e}");
            }
            eprintln!("\n!!!!!!!! SKIPPING GPU TEST: {e}\n");
            None
        }
        Err(e) => panic!("creating the GPU generator failed: {e}"),
    }
}

/// Largest absolute difference.
pub fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Largest absolute difference relative to the reference's largest magnitude (for un-normalised tensors).
pub fn max_rel(got: &[f32], want: &[f32]) -> f32 {
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    max_abs(got, want) / scale
}

/// Deterministic pseudo-random normal values.
pub fn normals(seed: u64, n: usize) -> Vec<f32> {
    modi_core::rng::normal_z(seed, n)
}
