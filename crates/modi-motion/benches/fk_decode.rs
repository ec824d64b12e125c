//! Timing of decoding + FK for a batch of 256 Jasper motions x 64 frames (the generator's batch), and of glTF
//! encoding. Run: `cargo bench -p modi-motion --bench fk_decode` (plain `std::time`, best of 20 runs).

use modi_motion::{Clip, GltfFormat, GltfOptions, MotionCodec, Skeleton, fk_batch, gltf_bytes};
use std::time::Instant;

fn best<T>(runs: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..runs {
        let t0 = Instant::now();
        std::hint::black_box(f());
        best = best.min(t0.elapsed().as_secs_f64());
    }
    best * 1e3
}

/// CPU time of the calling thread in ms (Linux `/proc/thread-self/schedstat`), if available.
fn thread_cpu_ms() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(s.split_whitespace().next()?.parse::<f64>().ok()? / 1e6)
}

fn main() {
    let s = Skeleton::jasper();
    let codec = MotionCodec::identity(&s, 0.01);
    let (b, t) = (256, 64);
    let mut state = 1u64;
    let x: Vec<f32> = (0..b * 4 * 23 * t)
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect();
    let ms = codec.decode(&x, b, t).unwrap();
    if let Ok(mode) = std::env::var("MODI_BENCH_ONLY") {
        // profiling aid: 200 iterations of one path (`reuse`, `decode` or `fk`), nothing else
        let (mut dm, mut fp) = (Vec::new(), Vec::new());
        for _ in 0..200 {
            match mode.as_str() {
                "reuse" => {
                    codec.decode_into(&x, b, t, &mut dm).unwrap();
                    modi_motion::fk_batch_into(&s, &dm, &mut fp).unwrap();
                }
                "decode" => {
                    std::hint::black_box(codec.decode(&x, b, t).unwrap());
                }
                _ => {
                    std::hint::black_box(fk_batch(&s, &ms).unwrap());
                }
            }
        }
        return;
    }
    let dec = best(20, || codec.decode(&x, b, t).unwrap());
    let fk = best(20, || fk_batch(&s, &ms).unwrap());
    let both = best(20, || fk_batch(&s, &codec.decode(&x, b, t).unwrap()).unwrap());
    let len = 4 * 23 * t;
    let serial = best(20, || {
        (0..b)
            .map(|i| {
                let m = codec.decode(&x[i * len..(i + 1) * len], 1, t).unwrap().pop().unwrap();
                modi_motion::fk_positions(&s, &m).unwrap()
            })
            .collect::<Vec<_>>()
    });
    // on a loaded machine wall time overstates the cost: report this thread's CPU time too
    let cpu = thread_cpu_ms().map(|c0| {
        let runs = 20;
        for _ in 0..runs {
            for i in 0..b {
                let m = codec.decode(&x[i * len..(i + 1) * len], 1, t).unwrap().pop().unwrap();
                std::hint::black_box(modi_motion::fk_positions(&s, &m).unwrap());
            }
        }
        (thread_cpu_ms().unwrap() - c0) / runs as f64
    });
    let part = |f: &dyn Fn()| {
        let c0 = thread_cpu_ms().unwrap_or(0.0);
        for _ in 0..20 {
            f();
        }
        (thread_cpu_ms().unwrap_or(0.0) - c0) / 20.0
    };
    let dec_cpu = part(&|| {
        for i in 0..b {
            std::hint::black_box(codec.decode(&x[i * len..(i + 1) * len], 1, t).unwrap());
        }
    });
    let fk_cpu = part(&|| {
        for m in &ms {
            std::hint::black_box(modi_motion::fk_positions(&s, m).unwrap());
        }
    });
    println!("one thread CPU: decode {dec_cpu:.2} ms, FK {fk_cpu:.2} ms");
    // the reuse path: decode_into / fk_batch_into keep their buffers (no fresh-memory page faults)
    let (mut dm, mut fp) = (Vec::new(), Vec::new());
    let reuse = best(20, || {
        codec.decode_into(&x, b, t, &mut dm).unwrap();
        modi_motion::fk_batch_into(&s, &dm, &mut fp).unwrap();
    });
    println!("decode_into + fk_batch_into (buffers reused): {reuse:.2} ms wall (best of 20)");
    let glb = best(5, || gltf_bytes(&s, &[Clip { name: "a", motion: &ms[0] }], &GltfOptions::default(), GltfFormat::Glb).unwrap());
    println!("256 x 64 frames, Jasper: decode {dec:.2} ms, FK {fk:.2} ms, decode + FK {both:.2} ms");
    println!("same, one thread: decode + FK {serial:.2} ms wall (best of 20), {:.2} ms CPU (mean of 20)", cpu.unwrap_or(f64::NAN));
    println!("one 64-frame skinned .glb: {glb:.2} ms");
}
