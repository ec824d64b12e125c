//! Timing of any [`Backend`], the one benchmark loop of the project: [`time_calls`] (one untimed warm-up call, then
//! calls until a time budget and a call count are both reached; wall and process CPU time) is what `modi bench` and
//! the `bench` examples measure with; [`bench`] applies it to full generations from seeded z (project RNG).

use std::time::Instant;

use crate::latent::{Backend, GenerateError, Latents, Request};

/// CPU seconds used so far by this process, all threads (Linux `/proc/self/stat`, 10 ms resolution); 0 elsewhere.
/// On a software adapter (lavapipe) on a busy machine, work / CPU time is a steadier speed measure than wall time.
pub fn process_cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return 0.0 };
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let Some(rest) = stat.rsplit_once(')').map(|r| r.1) else { return 0.0 };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// Timing of one batch size.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchResult {
    /// Motions per call.
    pub batch: usize,
    /// Timed calls (after the warm-up).
    pub calls: usize,
    /// Mean wall time of one call, seconds (upload, all kernels, readback).
    pub seconds_per_call: f64,
    /// `batch / seconds_per_call`.
    pub motions_per_second: f64,
    /// Mean process CPU seconds of one call (all threads, including a software adapter's workers; 0 if unknown).
    pub cpu_seconds_per_call: f64,
}

/// Wall and CPU time of repeated calls of one closure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CallTiming {
    /// Timed calls (after the warm-up).
    pub calls: usize,
    /// Mean wall seconds per call.
    pub seconds_per_call: f64,
    /// Mean process CPU seconds per call (all threads; 0 where the OS does not report it).
    pub cpu_seconds_per_call: f64,
}

/// Calls `run` once untimed (pipeline compilation, allocation), then repeatedly until at least `min_seconds` have
/// passed and at least `min_calls` (≥ 1) calls were made; stops at the first error.
pub fn time_calls<E>(min_seconds: f64, min_calls: usize, mut run: impl FnMut() -> Result<(), E>) -> Result<CallTiming, E> {
    run()?;
    let start = Instant::now();
    let cpu0 = process_cpu_seconds();
    let mut calls = 0usize;
    while calls < min_calls.max(1) || start.elapsed().as_secs_f64() < min_seconds {
        run()?;
        calls += 1;
    }
    Ok(CallTiming {
        calls,
        seconds_per_call: start.elapsed().as_secs_f64() / calls as f64,
        cpu_seconds_per_call: (process_cpu_seconds() - cpu0) / calls as f64,
    })
}

/// Times `backend.generate` on z batches of each size in `batches`, for at least `min_seconds` (and at least
/// `min_calls` calls) per size, after one untimed warm-up call (pipeline compilation, buffer allocation).
pub fn bench(
    backend: &mut dyn Backend,
    latent_dim: usize,
    batches: &[usize],
    min_seconds: f64,
    min_calls: usize,
) -> Result<Vec<BenchResult>, GenerateError> {
    let mut out = Vec::new();
    for &batch in batches {
        let req = Request {
            latents: Latents::Z { z: crate::rng::z_for_seeds(1, batch, latent_dim), mix: None },
            batch,
            truncation: None,
            sub_motions: false,
        };
        let t = time_calls(min_seconds, min_calls, || backend.generate(&req).map(drop))?;
        out.push(BenchResult {
            batch,
            calls: t.calls,
            seconds_per_call: t.seconds_per_call,
            motions_per_second: batch as f64 / t.seconds_per_call,
            cpu_seconds_per_call: t.cpu_seconds_per_call,
        });
    }
    Ok(out)
}
