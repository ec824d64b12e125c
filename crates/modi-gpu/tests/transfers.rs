//! Counts the GPU backend's command submissions and readbacks (`GpuGenerator::transfers`): every `generate` is one
//! submission and one readback, whatever the request (z, w with mixing and truncation, W+, sub-motions, a batch of
//! several chunks), as are the mapping alone and each op-level call. A regression that splits a generation into
//! per-chunk or per-layer submissions fails here.

mod common;

use modi_core::builder::{jasper_skeleton, meta_for, random_model};
use modi_core::latent::{Backend, Latents, Mix, Request, Truncation};

#[test]
fn every_generate_is_one_submission_and_one_readback() {
    // Small channels so a multi-chunk batch stays quick on lavapipe; the structure (levels, layers) is the official one.
    let model = random_model(meta_for(jasper_skeleton(), &[16, 16, 8, 8, 8], 4, 64).unwrap(), 5);
    let Some(mut gpu) = common::generator(&model) else { return };
    let d = model.meta.latent_dim;
    let n = model.meta.n_latent;
    let chunk = gpu.chunk_size();
    let big = chunk + 44;
    let mean = vec![0.01f32; d];
    let requests: Vec<(String, Request)> = vec![
        (
            "z, B = 1".into(),
            Request { latents: Latents::Z { z: modi_core::rng::z_for_seeds(1, 1, d), mix: None }, batch: 1, truncation: None, sub_motions: false },
        ),
        (
            format!("z, B = {big} ({} chunks), sub-motions", big.div_ceil(chunk)),
            Request { latents: Latents::Z { z: modi_core::rng::z_for_seeds(2, big, d), mix: None }, batch: big, truncation: None, sub_motions: true },
        ),
        (
            "w, mixing + truncation, B = 5".into(),
            Request {
                latents: Latents::W {
                    w: modi_core::rng::z_for_seeds(3, 5, d),
                    mix: Some(Mix { other: modi_core::rng::z_for_seeds(4, 5, d), inject_index: 3 }),
                },
                batch: 5,
                truncation: Some(Truncation { psi: 0.7, mean }),
                sub_motions: false,
            },
        ),
        (
            "W+, B = 2".into(),
            Request { latents: Latents::WPlus(modi_core::rng::z_for_seeds(5, 2, n * d)), batch: 2, truncation: None, sub_motions: true },
        ),
    ];
    for (label, req) in &requests {
        let before = gpu.transfers();
        let out = gpu.generate(req).expect("generate");
        let after = gpu.transfers();
        let (subs, reads) = (after.submissions - before.submissions, after.readbacks - before.readbacks);
        println!("{label}: {subs} submission(s), {reads} readback(s), {} motion values", out.motion.len());
        assert_eq!((subs, reads), (1, 1), "{label}: submissions and readbacks per generate");
    }
    let before = gpu.transfers();
    gpu.map(&modi_core::rng::z_for_seeds(6, 3, d), 3).expect("map");
    let after = gpu.transfers();
    assert_eq!((after.submissions - before.submissions, after.readbacks - before.readbacks), (1, 1), "mapping alone");
    let layer = model.layers[1].spec.name.clone();
    let before = gpu.transfers();
    gpu.op_style(&layer, &modi_core::rng::z_for_seeds(7, 1, n * d), 1).expect("op_style");
    let after = gpu.transfers();
    assert_eq!((after.submissions - before.submissions, after.readbacks - before.readbacks), (1, 1), "op-level style");
}

/// `pass_times` (timestamp queries, one compute pass per dispatch) covers exactly the forward's dispatches, in
/// order, with a positive GPU time each, in one submission and one readback; on an adapter without timestamp
/// queries it says so (`None`) instead of returning numbers (a failure under CI, whose lavapipe has them).
#[test]
fn timestamp_pass_times_cover_every_dispatch_of_a_forward() {
    let model = random_model(meta_for(jasper_skeleton(), &[16, 16, 8, 8, 8], 4, 64).unwrap(), 6);
    let Some(mut gpu) = common::generator(&model) else { return };
    let count = gpu.dispatch_count(2).unwrap();
    // 8 mapping layers, the W+ composition, all styles at once, then per layer its kernels (18 layers).
    assert_eq!(count, 41, "dispatches of one forward");
    let before = gpu.transfers();
    let Some(times) = gpu.pass_times(2).unwrap() else {
        // lavapipe (what CI runs on) has timestamp queries: under CI their absence is a failure, not a skip.
        assert!(std::env::var_os("CI").is_none(), "CI is set but the adapter ({}) offers no timestamp queries", gpu.adapter_info().name);
        println!("SKIPPED: the adapter ({}) has no timestamp queries", gpu.adapter_info().name);
        return;
    };
    let after = gpu.transfers();
    // pass_times runs one forward (filling the plan's buffers), then its own timed submission.
    assert_eq!((after.submissions - before.submissions, after.readbacks - before.readbacks), (2, 2));
    assert_eq!(times.len(), count);
    assert_eq!(times[0].0, "mapping.0");
    assert!(times.iter().all(|(_, t)| *t > 0.0 && t.is_finite()), "{times:?}");
    let total: f64 = times.iter().map(|t| t.1).sum();
    println!("{count} dispatches, {:.3} ms of GPU time in all", total * 1e3);
}
