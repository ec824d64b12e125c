//! The discriminator (docs/MODEL_FORMAT.md §7) on the GPU (`skel_conv.wgsl`, `minibatch_stddev.wgsl`,
//! `linear.wgsl`) against the PyTorch goldens of the official-layout reference (float64) and against the CPU backend
//! (whose intermediates match the goldens, `modi-core/tests/golden_discriminator.rs`): the goldens' B = 8 / 4 / 3 / 1
//! calls, random official-shaped discriminators on two skeletons at batches 1 … 64, and the chunked path (trunk chunk
//! by chunk, head once) against the one-pass path. Also the submission count of one call.
//!
//! Tolerance: max abs error ≤ 1e-4 relative to max(1, |reference| max), as everywhere.

mod common;

use modi_core::Model;
use modi_core::builder::{add_random_discriminator, jasper_skeleton, meta_for, random_model};
use modi_core::cpu::CpuGenerator;
use modi_core::latent::Backend;

const TOL: f32 = 1e-4;

fn rel(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    common::max_abs(got, want) / scale
}

#[test]
fn gpu_discriminator_matches_pytorch_goldens() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden");
    for (model_file, golden_file) in [
        ("model_small_discriminator.safetensors", "discriminate_small.safetensors"),
        ("model_bandai_tiny_discriminator.safetensors", "discriminate_bandai_tiny.safetensors"),
    ] {
        let m = Model::load(dir.join(model_file)).unwrap();
        let Some(mut gpu) = common::generator(&m) else { return };
        let bytes = std::fs::read(dir.join(golden_file)).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let get = |n: &str| -> Vec<f32> { st.tensor(n).unwrap().data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect() };
        let x = get("input");
        let per: usize = m.meta.motion_shape().iter().product();
        for (n, key) in [(8, "logits"), (4, "logits_first4"), (3, "logits_first3"), (1, "logits_first1")] {
            let want = get(key);
            let before = gpu.transfers();
            let got = gpu.discriminate(&x[..n * per], n).unwrap();
            let after = gpu.transfers();
            let e = rel(&got, &want);
            println!("{golden_file} {key}: GPU vs PyTorch max abs {e:.2e} (relative), logits {got:?}");
            assert!(e <= TOL, "{golden_file} {key}: {e}");
            assert_eq!(after.submissions - before.submissions, 1, "one submission per call that fits a chunk");
            assert_eq!(after.readbacks - before.readbacks, 1, "one readback per call that fits a chunk");
        }
    }
}

#[test]
fn gpu_discriminator_equals_cpu_on_random_models_and_chunked() {
    let mut jasper = random_model(meta_for(jasper_skeleton(), &[16, 8, 8, 8, 4], 4, 32).unwrap(), 5);
    add_random_discriminator(&mut jasper, vec![20, 12, 8, 8, 6], 2, 4, 6);
    let mut three_keeps = random_model(meta_for(jasper_skeleton(), &[8, 8, 8, 8, 8], 4, 16).unwrap(), 7);
    add_random_discriminator(&mut three_keeps, vec![9, 7, 5, 6, 3], 3, 2, 8);
    for (name, m) in [("jasper 2 keep convs, G = 4", &jasper), ("jasper 3 keep convs, G = 2", &three_keeps)] {
        let mut cpu = CpuGenerator::new(m.clone());
        let Some(mut gpu) = common::generator(m) else { return };
        let per: usize = m.meta.motion_shape().iter().product();
        let group = m.meta.discriminator.as_ref().unwrap().stddev_group;
        for batch in [1, 2, group, 4 * group, 64] {
            let x = common::normals(batch as u64 + 17, batch * per);
            let want = cpu.discriminate(&x, batch).unwrap();
            let got = gpu.discriminate(&x, batch).unwrap();
            let e = rel(&got, &want);
            println!("{name} B = {batch}: GPU vs CPU max abs {e:.2e} (relative), logit range {:.3} .. {:.3}", min(&want), max(&want));
            assert!(e <= TOL, "{name} B = {batch}: {e}");
        }
        // The trunk in chunks of 3 (then the head once on all 24 motions' features) equals the one-pass plan.
        let x = common::normals(99, 24 * per);
        let whole = gpu.discriminate(&x, 24).unwrap();
        gpu.set_discriminator_chunk(3).unwrap();
        let before = gpu.transfers();
        let chunked = gpu.discriminate(&x, 24).unwrap();
        let after = gpu.transfers();
        let e = common::max_abs(&whole, &chunked);
        println!("{name}: trunk in 8 chunks of 3 + head vs one pass: max abs {e:.2e}, {} submissions", after.submissions - before.submissions);
        assert!(e <= 1e-6, "{name}: chunked differs by {e}");
        assert_eq!(after.submissions - before.submissions, 9, "8 trunk chunks + 1 head");
    }
}

#[test]
fn gpu_discriminate_refuses_bad_batches() {
    let mut m = random_model(meta_for(jasper_skeleton(), &[8, 8, 8, 8, 4], 4, 16).unwrap(), 9);
    add_random_discriminator(&mut m, vec![8, 8, 8, 8, 4], 2, 4, 10);
    let Some(mut gpu) = common::generator(&m) else { return };
    let per: usize = m.meta.motion_shape().iter().product();
    let x = vec![0.5f32; 6 * per];
    let e = gpu.discriminate(&x, 6).unwrap_err().to_string();
    println!("{e}");
    assert!(e.contains("batch 6 is not a multiple of 4"), "{e}");
    let mut plain = random_model(meta_for(jasper_skeleton(), &[8, 8, 8, 8, 4], 4, 16).unwrap(), 9);
    plain.meta.version = 1;
    let Some(mut gpu) = common::generator(&plain) else { return };
    let e = gpu.discriminate(&x[..per], 1).unwrap_err().to_string();
    assert!(e.contains("no discriminator"), "{e}");
}

fn min(v: &[f32]) -> f32 {
    v.iter().copied().fold(f32::INFINITY, f32::min)
}

fn max(v: &[f32]) -> f32 {
    v.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}
