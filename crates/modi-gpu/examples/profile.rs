//! Per-kernel wall times of the GPU backend on a random official-size network:
//! `cargo run --release -p modi-gpu --example profile -- [batch, default 16] [reps, default 3] [tiny]`.

use modi_core::builder::{OFFICIAL_CHANNELS, jasper_skeleton, meta_for, random_model};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let batch: usize = args.get(1).map(|s| s.parse().expect("batch")).unwrap_or(16);
    let reps: usize = args.get(2).map(|s| s.parse().expect("reps")).unwrap_or(3);
    // A third argument "tiny": a 4-channel, 64-latent network (fixed costs only); "trained": channels 64/32/32/16/16.
    let (channels, latent): (&[usize], usize) = match args.get(3).map(String::as_str) {
        Some("tiny") => (&[4, 4, 4, 4, 4], 64),
        Some("trained") => (&[64, 32, 32, 16, 16], 512),
        _ => (&OFFICIAL_CHANNELS, 512),
    };
    let model = random_model(meta_for(jasper_skeleton(), channels, 4, latent).expect("meta"), 7);
    let mut gpu = modi_gpu::GpuGenerator::new(&model).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(1)
    });
    let prof = gpu.profile(batch, reps).expect("profile");
    let total: f64 = prof.iter().map(|p| p.1).sum();
    let total_cpu: f64 = prof.iter().map(|p| p.2).sum();
    println!("{:<24} {:>10} {:>7} {:>10}", "dispatch", "wall ms", "%", "cpu ms");
    for (label, t, c) in &prof {
        println!("{label:<24} {:>10.3} {:>6.1}% {:>10.1}", t * 1e3, 100.0 * t / total, c * 1e3);
    }
    println!("{:<24} {:>10.3} ms wall, {:.1} ms CPU for B = {batch}", "total", total * 1e3, total_cpu * 1e3);
}
