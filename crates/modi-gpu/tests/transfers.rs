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
