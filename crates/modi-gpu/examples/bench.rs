//! Throughput of the GPU backend on a random official-size network (channels 256/128/64/64/32, Jasper, 64 frames):
//! `cargo run --release -p modi-gpu --example bench -- [batches, default 1,16,256] [seconds, default 3]`.

use modi_core::builder::{OFFICIAL_CHANNELS, jasper_skeleton, meta_for, random_model};
use modi_core::latent::Backend;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let batches: Vec<usize> = args
        .get(1)
        .map(|s| s.split(',').map(|b| b.parse().expect("batch sizes: comma-separated integers")).collect())
        .unwrap_or_else(|| vec![1, 16, 256]);
    let seconds: f64 = args.get(2).map(|s| s.parse().expect("seconds")).unwrap_or(3.0);
    let model = random_model(meta_for(jasper_skeleton(), &OFFICIAL_CHANNELS, 4, 512).expect("official meta"), 7);
    let t = std::time::Instant::now();
    let mut gpu = match modi_gpu::GpuGenerator::new(&model) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    println!("{} (setup {:.0} ms)", gpu.name(), t.elapsed().as_secs_f64() * 1e3);
    let d = model.meta.latent_dim;
    for r in modi_gpu::bench::bench(&mut gpu, d, &batches, seconds, 2).expect("generation") {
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
