//! Throughput of the GPU backend on a random official-size network (channels 256/128/64/64/32, Jasper, 64 frames):
//! `cargo run --release -p modi-gpu --example bench -- [batches, default 1,16,256] [seconds, default 3] [tiny]`.

use modi_core::builder::{OFFICIAL_CHANNELS, jasper_skeleton, meta_for, random_model};
use modi_core::latent::Backend;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let batches: Vec<usize> = args
        .get(1)
        .map(|s| s.split(',').map(|b| b.parse().expect("batch sizes: comma-separated integers")).collect())
        .unwrap_or_else(|| vec![1, 16, 256]);
    let seconds: f64 = args.get(2).map(|s| s.parse().expect("seconds")).unwrap_or(3.0);
    // A third argument "tiny" measures a 4-channel, 64-latent network instead: the fixed per-call cost
    // (dispatches, upload, readback) with almost no arithmetic.
    let (channels, latent): (&[usize], usize) = match args.get(3).map(String::as_str) {
        Some("tiny") => (&[4, 4, 4, 4, 4], 64),
        _ => (&OFFICIAL_CHANNELS, 512),
    };
    let model = random_model(meta_for(jasper_skeleton(), channels, 4, latent).expect("meta"), 7);
    let t = std::time::Instant::now();
    // MODI_BENCH_CPU=1 measures the CPU backend (modi_core) the same way, for comparison.
    let mut backend: Box<dyn Backend> = if std::env::var("MODI_BENCH_CPU").is_ok_and(|v| v == "1") {
        Box::new(modi_core::cpu::CpuGenerator::new(model.clone()))
    } else {
        match modi_gpu::GpuGenerator::new(&model) {
            Ok(g) => Box::new(g),
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        }
    };
    println!("{} (setup {:.0} ms)", backend.name(), t.elapsed().as_secs_f64() * 1e3);
    let d = model.meta.latent_dim;
    for r in modi_core::bench::bench(backend.as_mut(), d, &batches, seconds, 2).expect("generation") {
        println!(
            "B = {:>5}: {:>9.2} ms/call, {:>8.2} motions/s ({} calls; {:.2} CPU s/call)",
            r.batch,
            r.seconds_per_call * 1e3,
            r.motions_per_second,
            r.calls,
            r.cpu_seconds_per_call
        );
    }
}
