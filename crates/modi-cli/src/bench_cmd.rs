//! `modi bench`: motions/s and latency of every backend on one network, beside the official code's two PyTorch
//! paths (`--conv3fast`, its fastest, and `--conv3`), in interleaved rounds (medians reported), with the machine
//! (CPU model, ISA, threads) printed with every table; `--machine` adds this machine's memory bandwidth and FMA peak
//! and the floors they put under the numbers.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use modi::core::cpu::{CpuGenerator, Isa, WeightPrecision};
use modi::{BackendChoice, FrameMask, Generator, Latents, Model, Request};

use crate::engine_cmds::load_model;

#[derive(Args)]
pub struct BenchArgs {
    /// Batch sizes to measure (each 1..=65536).
    #[arg(long, value_delimiter = ',', default_value = "1,16,256", value_parser = crate::motions_in(1, 65_536))]
    pub batches: Vec<usize>,
    /// Minimum measuring time per (backend, batch) and round, seconds.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// Interleaved rounds over all backends; the table reports the median of the rounds (1..=15).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=15))]
    pub rounds: u32,
    /// Backends to measure: cpu (this crate, the fastest kernel ISA of this CPU), gpu (wgpu), torch-fast (the
    /// official `--conv3fast` path in PyTorch: the official code's fastest), torch (the official `--conv3` path),
    /// torch-gathered (PyTorch over the neighbour edges, the trainer's network).
    #[arg(long, value_delimiter = ',', default_value = "cpu,gpu,torch-fast,torch,torch-gathered")]
    pub backends: Vec<String>,
    /// CPU kernel instruction sets to time as extra `cpu` rows: `all` (every one this CPU supports) or a list of
    /// avx512, avx2, portable. Without it only the detected (fastest) one runs.
    #[arg(long, value_delimiter = ',')]
    pub cpu_isa: Vec<String>,
    /// Benchmark this model file instead of a random official-size network (channels 256/128/64/64/32, Jasper).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Largest batch the PyTorch rows run (the official path holds one modulated weight copy per sample: about
    /// 10 GB at B = 256 for the official size).
    #[arg(long, default_value_t = 256)]
    pub torch_max_batch: usize,
    /// Python interpreter for the PyTorch rows.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Also time every `cpu` row with the opt-in f16 weight storage (`WeightPrecision::F16`: batches of up to 4
    /// stream half the weight bytes; f32 accumulation), as extra `cpu (ISA, f16 weights, …)` rows.
    #[arg(long)]
    pub cpu_f16: bool,
    /// Also time the encoder (motion → W+): the model's own, or for the random network (or a model without one) a
    /// random official-size encoder (channels 256/128/64/64/32, predictor 7168 wide, 107 M parameters).
    #[arg(long)]
    pub encode: bool,
    /// Also measure this machine's memory bandwidth (read and copy of 512 MiB) and the FMA peak of every kernel
    /// instruction set this CPU runs (all threads), before and after the timed rounds, and print the B = 1 floor
    /// (weights / read bandwidth) and every row's fraction of its instruction set's peak.
    #[arg(long)]
    pub machine: bool,
    /// Also time every layer of the CPU backend (each `--cpu-isa`) at each batch size up to 32 and print
    /// milliseconds and GFLOP/s per level (and the fraction of the FMA peak with `--machine`).
    #[arg(long)]
    pub profile: bool,
}

/// Times `run(batch)` until `seconds` have passed (after one warm-up call, `modi::core::bench::time_calls`); returns
/// ms per call.
fn time_it(batch: usize, seconds: f64, mut run: impl FnMut(usize) -> Result<()>) -> Result<f64> {
    Ok(modi::core::bench::time_calls(seconds, 1, || run(batch))?.seconds_per_call * 1e3)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// The CPU model name, the kernel ISA this CPU runs, and the thread count.
pub fn machine_line() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let isas: Vec<&str> = Isa::supported().iter().map(|i| i.name()).collect();
    format!(
        "machine: {cpu}; kernel ISA {} (supported: {}); {} threads",
        Isa::detect().name(),
        isas.join(", "),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    )
}

/// One row source of the table.
enum Source {
    /// `isa`: the CPU kernels' instruction set (None for the GPU backend), whose FMA peak the row is compared to.
    Engine {
        label: String,
        generator: Box<Generator>,
        encode: bool,
        isa: Option<Isa>,
    },
    Torch {
        label: String,
        implementation: &'static str,
    },
}

pub fn bench(a: BenchArgs) -> Result<()> {
    let mut model = match &a.model {
        Some(p) => load_model(Some(p))?,
        None => modi::builder::random_model(
            modi::builder::meta_for(modi::builder::jasper_skeleton(), &modi::builder::OFFICIAL_CHANNELS, 4, 512).map_err(anyhow::Error::msg)?,
            7,
        ),
    };
    outln!("{}", machine_line());
    if a.encode && model.encoder.is_none() {
        let hidden = model.meta.n_latent * model.meta.latent_dim;
        modi::builder::add_random_encoder(&mut model, modi::builder::OFFICIAL_CHANNELS.to_vec(), 1, hidden, 8);
    }
    let flops = model.flops_per_motion();
    outln!(
        "network: {} parameters ({:.1} MB of f32 weights), {:.1} MFLOP per motion, output {:?}",
        model.parameter_count(),
        model.parameter_count() as f64 * 4e-6,
        flops as f64 * 1e-6,
        model.meta.motion_shape()
    );
    if let Some(e) = model.encoder.as_ref().filter(|_| a.encode) {
        outln!("encoder: {} parameters, channels {:?}, predictor hidden {}", e.parameter_count(), e.meta.channels, e.meta.hidden);
    }
    let sources = build_sources(&a, &model)?;
    let d = model.meta.latent_dim;
    let [c, j, t] = model.meta.motion_shape();
    // samples[(source index, batch index)] = ms per call, one per round
    let mut samples = vec![vec![Vec::new(); a.batches.len()]; sources.len()];
    let mut unavailable: Vec<Option<String>> = vec![None; sources.len()];
    let mut sources = sources;
    // The machine is measured before and after the timed rounds: a shared host can change speed within minutes,
    // and the two measurements show whether it did.
    let roof_before = a.machine.then(measure_machine);
    for round in 0..a.rounds {
        eprintln!("round {}/{}", round + 1, a.rounds);
        for (si, source) in sources.iter_mut().enumerate() {
            if unavailable[si].is_some() {
                continue;
            }
            match source {
                Source::Engine { generator, encode, .. } => {
                    for (bi, &b) in a.batches.iter().enumerate() {
                        let ms = if *encode {
                            let x = modi::rng::z_for_seeds(3, b, c * j * t);
                            time_it(b, a.seconds, |b| {
                                generator.encode(&x, b, FrameMask::None)?;
                                Ok(())
                            })?
                        } else {
                            let z = modi::rng::z_for_seeds(1, b, d);
                            time_it(b, a.seconds, |b| {
                                let latents = Latents::Z { z: z.clone(), mix: None };
                                generator.generate(&Request { latents, batch: b, truncation: None, sub_motions: false })?;
                                Ok(())
                            })?
                        };
                        samples[si][bi].push(ms);
                    }
                }
                Source::Torch { implementation, .. } => match torch_bench(&a, &model, implementation) {
                    Ok(lines) => {
                        for (b, ms) in lines {
                            if let Some(bi) = a.batches.iter().position(|&x| x == b) {
                                samples[si][bi].push(ms);
                            }
                        }
                    }
                    Err(e) => unavailable[si] = Some(format!("{e:#}")),
                },
            }
        }
    }
    outln!("{:<40} {:>6} {:>12} {:>12}   (median of {} rounds)", "backend", "batch", "ms/call", "motions/s", a.rounds);
    let mut medians = vec![vec![None; a.batches.len()]; sources.len()];
    for (si, source) in sources.iter().enumerate() {
        let label = match source {
            Source::Engine { label, .. } | Source::Torch { label, .. } => label,
        };
        if let Some(why) = &unavailable[si] {
            outln!("{label:<40} unavailable: {why}");
            continue;
        }
        for (bi, &b) in a.batches.iter().enumerate() {
            if samples[si][bi].is_empty() {
                continue;
            }
            let ms = median(&mut samples[si][bi]);
            medians[si][bi] = Some(ms);
            outln!("{label:<40} {b:>6} {ms:>12.2} {:>12.1}", b as f64 * 1e3 / ms);
        }
    }
    // Ratios against the fastest official path at each batch size.
    let official: Vec<usize> = sources
        .iter()
        .enumerate()
        .filter(|(_, s)| matches!(s, Source::Torch { implementation, .. } if implementation.starts_with("official")))
        .map(|(i, _)| i)
        .collect();
    if !official.is_empty() {
        for (si, source) in sources.iter().enumerate() {
            let Source::Engine { label, encode: false, .. } = source else { continue };
            let mut parts = Vec::new();
            for (bi, &b) in a.batches.iter().enumerate() {
                let best = official.iter().filter_map(|&oi| medians[oi][bi].map(|ms| (ms, oi))).min_by(|x, y| x.0.total_cmp(&y.0));
                if let (Some(ms), Some((best_ms, oi))) = (medians[si][bi], best) {
                    let Source::Torch { implementation, .. } = &sources[oi] else { unreachable!() };
                    let path = if *implementation == "official-fast" { "--conv3fast" } else { "--conv3" };
                    parts.push(format!("B = {b}: {:.1}x (vs {path})", best_ms / ms));
                }
            }
            if !parts.is_empty() {
                outln!("{label} vs the fastest official path: {}", parts.join(", "));
            }
        }
    }
    let roof_after = a.machine.then(measure_machine);
    if let (Some(before), Some(after)) = (&roof_before, &roof_after) {
        for (when, r) in [("before", before), ("after", after)] {
            outln!("machine {when} the timed rounds: {}", r.describe());
        }
    }
    // The better of the two measurements of each quantity (so the floor and peak fractions are not flattered).
    let roof = roof_before.zip(roof_after).map(|(b, a)| b.best_with(&a));
    if let Some(roof) = &roof {
        outln!(
            "memory bandwidth: {} (the better of the two; each CPU row is compared to its own instruction set's peak, the GPU rows to the widest)",
            roof.describe()
        );
        let weights = model.parameter_count() as f64 * 4.0;
        outln!("B = 1 floor: {:.1} MB of weights / {:.1} GB/s = {:.2} ms per motion", weights * 1e-6, roof.read_gbs, weights / roof.read_gbs * 1e-6);
        for (si, source) in sources.iter().enumerate() {
            let Source::Engine { label, encode: false, isa, .. } = source else { continue };
            let peak = roof.peak(*isa);
            for (bi, &b) in a.batches.iter().enumerate() {
                if let Some(ms) = medians[si][bi] {
                    let gflops = flops as f64 * b as f64 / ms * 1e-6;
                    let floor = if b == 1 { format!(", {:.2}x the bandwidth floor", ms / (weights / roof.read_gbs * 1e-6)) } else { String::new() };
                    outln!("{label} B = {b}: {gflops:.1} GFLOP/s = {:.0} % of the FMA peak{floor}", 100.0 * gflops / peak);
                }
            }
        }
    }
    if a.profile && a.backends.iter().any(|b| b == "cpu") {
        profile(&a, &model, roof.as_ref())?;
    }
    #[cfg(feature = "gpu")]
    if a.profile && a.backends.iter().any(|b| b == "gpu") {
        gpu_profile(&a, &model)?;
    }
    Ok(())
}

/// Dispatch count and per-dispatch GPU times (timestamp queries) of the GPU backend at each batch up to 32.
#[cfg(feature = "gpu")]
fn gpu_profile(a: &BenchArgs, model: &Model) -> Result<()> {
    let mut gpu = match modi::gpu::GpuGenerator::new(model) {
        Ok(g) => g,
        Err(e) => {
            outln!("profile gpu: unavailable: {e}");
            return Ok(());
        }
    };
    let adapter = format!("{} ({:?})", gpu.adapter_info().name, gpu.adapter_info().backend);
    for &b in a.batches.iter().filter(|&&b| b <= 32) {
        let count = gpu.dispatch_count(b)?;
        let Some(mut best) = gpu.pass_times(b)? else {
            outln!("profile gpu {adapter} B = {b}: {count} dispatches in one compute pass; the adapter has no timestamp queries");
            continue;
        };
        for _ in 0..4 {
            for (best, (_, t)) in best.iter_mut().zip(gpu.pass_times(b)?.unwrap_or_default()) {
                best.1 = best.1.min(t);
            }
        }
        let total: f64 = best.iter().map(|x| x.1).sum();
        outln!(
            "profile gpu {adapter} B = {b}: {count} dispatches per forward (one compute pass); GPU time from timestamp queries, each dispatch in a pass of its own, best of 5: {:.2} ms in all",
            total * 1e3
        );
        let mut line = String::new();
        for (label, t) in &best {
            line.push_str(&format!(" {label} {:.0}", t * 1e6));
        }
        outln!("  per dispatch (µs):{line}");
    }
    Ok(())
}

/// Per-level time and GFLOP/s of the CPU backend: each layer's best of 5 syntheses, summed by output level.
fn profile(a: &BenchArgs, model: &Model, roof: Option<&Roofline>) -> Result<()> {
    let meta = &model.meta;
    for isa in cpu_isas(a)? {
        let peak_gflops = roof.map(|r| r.peak(Some(isa)));
        let cpu = CpuGenerator::with_isa(model.clone(), isa)?;
        for &b in a.batches.iter().filter(|&&b| b <= modi::core::cpu::MAX_CHUNK) {
            let d = meta.latent_dim;
            let w = cpu.mapping(&modi::rng::z_for_seeds(1, b, d), b)?;
            let wplus: Vec<f32> = w.chunks(d).flat_map(|row| row.repeat(meta.n_latent)).collect();
            let mut best = vec![f64::MAX; model.layers.len()];
            let mut whole = Vec::new();
            for _ in 0..5 {
                let started = std::time::Instant::now();
                let times = cpu.profile_layers(&wplus, b)?;
                whole.push(started.elapsed().as_secs_f64());
                for (best, t) in best.iter_mut().zip(times) {
                    *best = best.min(t.as_secs_f64());
                }
            }
            let total: f64 = best.iter().sum();
            outln!(
                "profile cpu ({}) B = {b}: {:.2} ms over {} layers (each layer's best of 5 runs; a whole run's median {:.2} ms; level 0's first conv is precomputed as a linear map of its style, so its nominal GFLOP/s can exceed the peak)",
                isa.name(),
                total * 1e3,
                best.len(),
                median(&mut whole) * 1e3
            );
            for level in 0..meta.levels.len() {
                let idx: Vec<usize> = (0..model.layers.len()).filter(|&i| model.layers[i].spec.level == level).collect();
                let secs: f64 = idx.iter().map(|&i| best[i]).sum();
                let flops: u64 = idx.iter().map(|&i| model.layer_flops(i)).sum();
                let gflops = flops as f64 * b as f64 / secs * 1e-9;
                let of_peak = peak_gflops.map(|p| format!(" = {:.0} % of peak", 100.0 * gflops / p)).unwrap_or_default();
                let lv = &meta.levels[level];
                outln!(
                    "  level {level} ({} entities x {} frames, {} channels, {} layers): {:>8.3} ms {:>5.1} % {:>7.1} GFLOP/s{of_peak}",
                    lv.topology.entities,
                    lv.frames,
                    lv.channels,
                    idx.len(),
                    secs * 1e3,
                    100.0 * secs / total,
                    gflops
                );
                for &i in &idx {
                    let l = &model.layers[i];
                    let (secs, bytes) = (best[i], 4.0 * l.parameter_count() as f64);
                    outln!(
                        "    {:<12} {:>4} -> {:<4} {:>6.2} MB {:>8.3} ms {:>7.1} GFLOP/s {:>6.1} GB/s of weights",
                        l.spec.name,
                        l.spec.in_channels,
                        l.spec.out_channels,
                        bytes * 1e-6,
                        secs * 1e3,
                        model.layer_flops(i) as f64 * b as f64 / secs * 1e-9,
                        bytes / secs * 1e-9
                    );
                }
            }
        }
    }
    Ok(())
}

/// Which engine a `cpu`/`gpu` row runs.
#[derive(Clone, Copy)]
enum EngineKind {
    Cpu(Isa, WeightPrecision),
    Gpu,
}

fn engine(model: &Model, kind: EngineKind) -> Result<Generator> {
    Ok(match kind {
        EngineKind::Cpu(isa, precision) => {
            Generator::with_backend(model.meta.clone(), Box::new(CpuGenerator::with_precision(model.clone(), isa, precision)?))
        }
        EngineKind::Gpu => Generator::new(model.clone(), BackendChoice::Gpu)?,
    })
}

/// The `--cpu-isa` list (the detected one when empty), each checked against this CPU.
fn cpu_isas(a: &BenchArgs) -> Result<Vec<Isa>> {
    let mut cpu_isas: Vec<Isa> = Vec::new();
    for name in &a.cpu_isa {
        if name == "all" {
            cpu_isas.extend(Isa::supported());
        } else {
            let isa = Isa::from_name(name).with_context(|| format!("--cpu-isa: unknown {name:?} (expected all, avx512, avx2, portable)"))?;
            if !isa.is_supported() {
                bail!(
                    "--cpu-isa {name}: this CPU cannot run it (supported: {})",
                    Isa::supported().iter().map(|i| i.name()).collect::<Vec<_>>().join(", ")
                );
            }
            cpu_isas.push(isa);
        }
    }
    if cpu_isas.is_empty() {
        cpu_isas.push(Isa::detect());
    }
    Ok(cpu_isas)
}

fn build_sources(a: &BenchArgs, model: &Model) -> Result<Vec<Source>> {
    let cpu_isas = cpu_isas(a)?;
    let mut sources = Vec::new();
    let mut engines = Vec::new();
    for backend in &a.backends {
        match backend.as_str() {
            "cpu" => {
                engines.extend(cpu_isas.iter().map(|&i| EngineKind::Cpu(i, WeightPrecision::F32)));
                if a.cpu_f16 {
                    engines.extend(cpu_isas.iter().map(|&i| EngineKind::Cpu(i, WeightPrecision::F16)));
                }
            }
            "gpu" => engines.push(EngineKind::Gpu),
            "torch-fast" | "torch" | "torch-gathered" => {}
            other => bail!("unknown backend {other:?} (expected cpu, gpu, torch-fast, torch, torch-gathered)"),
        }
    }
    for encode in [false, true] {
        if encode && !a.encode {
            break;
        }
        for &kind in &engines {
            match engine(model, kind) {
                Ok(generator) => {
                    let name = generator.backend_name();
                    let label = if encode { format!("{name} encode") } else { name };
                    let isa = match kind {
                        EngineKind::Cpu(i, _) => Some(i),
                        EngineKind::Gpu => None,
                    };
                    sources.push(Source::Engine { label, generator: Box::new(generator), encode, isa });
                }
                Err(e) => {
                    let label = match kind {
                        EngineKind::Gpu => "gpu".to_string(),
                        EngineKind::Cpu(i, WeightPrecision::F32) => format!("cpu ({})", i.name()),
                        EngineKind::Cpu(i, WeightPrecision::F16) => format!("cpu ({}, f16 weights)", i.name()),
                    };
                    outln!("{label:<40} unavailable: {e:#}")
                }
            }
        }
        for backend in &a.backends {
            let (label, implementation) = match (backend.as_str(), encode) {
                ("torch-fast", false) => ("pytorch official --conv3fast (cpu)", "official-fast"),
                ("torch", false) => ("pytorch official --conv3 (cpu)", "official"),
                ("torch-gathered", false) => ("pytorch gathered (cpu)", "gathered"),
                ("torch", true) => ("pytorch official encoder (cpu)", "encoder"),
                _ => continue,
            };
            sources.push(Source::Torch { label: label.into(), implementation });
        }
    }
    Ok(sources)
}

/// Runs `python/modi_py/bench_reference.py` once over all batch sizes; returns (batch, ms per call).
fn torch_bench(a: &BenchArgs, model: &Model, imp: &str) -> Result<Vec<(usize, f64)>> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../python/modi_py/bench_reference.py");
    if !script.exists() {
        bail!("{} not found (run from a source checkout)", script.display());
    }
    let mut channels: Vec<String> = model.meta.levels.iter().map(|l| l.channels.to_string()).collect();
    let mut extra = Vec::new();
    if imp == "encoder" {
        let e = model.encoder.as_ref().context("no encoder to benchmark")?;
        channels = e.meta.channels.iter().map(|c| c.to_string()).collect();
        extra = vec!["--hidden".to_string(), e.meta.hidden.to_string()];
    }
    let batches: Vec<String> = a.batches.iter().filter(|&&b| b <= a.torch_max_batch).map(|b| b.to_string()).collect();
    if batches.is_empty() {
        bail!("every batch is above --torch-max-batch {}", a.torch_max_batch);
    }
    let out = std::process::Command::new(&a.python)
        .arg(&script)
        .args(["--impl", imp, "--channels", &channels.join(","), "--batches", &batches.join(","), "--seconds", &a.seconds.to_string()])
        .args(&extra)
        .output()
        .with_context(|| format!("running {}", a.python))?;
    if !out.status.success() {
        bail!("{}", String::from_utf8_lossy(&out.stderr).trim());
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut rows = Vec::new();
    for line in text.lines().filter(|l| l.starts_with("batch ")) {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() >= 4 {
            rows.push((f[1].parse()?, f[2].parse()?));
        }
    }
    Ok(rows)
}

/// This machine's roofline: sustained memory bandwidth and FMA throughput, all threads.
struct Roofline {
    read_gbs: f64,
    copy_gbs: f64,
    /// FMA peak GFLOP/s of every instruction set this CPU runs, widest first.
    peaks: Vec<(Isa, f64)>,
    threads: usize,
}

impl Roofline {
    fn describe(&self) -> String {
        let peaks: Vec<String> = self.peaks.iter().map(|(isa, g)| format!("{g:.1} GFLOP/s ({})", isa.name())).collect();
        format!(
            "read {:.1} GB/s, copy {:.1} GB/s (512 MiB, all threads); FMA peak {} ({} threads)",
            self.read_gbs,
            self.copy_gbs,
            peaks.join(", "),
            self.threads
        )
    }

    /// Each quantity's better value of `self` and `other` (same machine, measured twice).
    fn best_with(&self, other: &Roofline) -> Roofline {
        let peaks = self.peaks.iter().zip(&other.peaks).map(|(a, b)| (a.0, a.1.max(b.1))).collect();
        Roofline { read_gbs: self.read_gbs.max(other.read_gbs), copy_gbs: self.copy_gbs.max(other.copy_gbs), peaks, threads: self.threads }
    }

    /// The peak of `isa`'s FMA kernel; the widest one for `None` (a GPU row).
    fn peak(&self, isa: Option<Isa>) -> f64 {
        isa.and_then(|i| self.peaks.iter().find(|p| p.0 == i)).unwrap_or(&self.peaks[0]).1
    }
}

fn measure_machine() -> Roofline {
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    // 512 MiB source + destination, split in one contiguous part per thread; best of 3 passes.
    let n = 128 << 20;
    let src: Vec<f32> = (0..n).map(|i| (i % 1024) as f32).collect();
    let mut dst = vec![0.0f32; n];
    let part = n.div_ceil(threads);
    let mut best_read = f64::MAX;
    let mut best_copy = f64::MAX;
    for _ in 0..3 {
        let t0 = Instant::now();
        let sums: Vec<f32> = std::thread::scope(|s| {
            let handles: Vec<_> = src.chunks(part).map(|c| s.spawn(move || read_sum(c))).collect();
            handles.into_iter().map(|h| h.join().expect("read thread")).collect()
        });
        std::hint::black_box(sums);
        best_read = best_read.min(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        std::thread::scope(|s| {
            for (d, c) in dst.chunks_mut(part).zip(src.chunks(part)) {
                s.spawn(move || d.copy_from_slice(c));
            }
        });
        std::hint::black_box(&dst);
        best_copy = best_copy.min(t0.elapsed().as_secs_f64());
    }
    let bytes = (n * 4) as f64;
    let peaks = Isa::supported().into_iter().map(|isa| (isa, fma_peak(isa, threads))).collect();
    Roofline { read_gbs: bytes / best_read * 1e-9, copy_gbs: 2.0 * bytes / best_copy * 1e-9, peaks, threads }
}

/// GFLOP/s of `isa`'s FMA kernel on every thread: blocks of it for ~0.5 s per thread, best of 3 (iterations
/// counted, so a slow build still ends).
fn fma_peak(isa: Isa, threads: usize) -> f64 {
    let fma = fma_kernel(isa);
    let mut best_rate = 0.0f64;
    for _ in 0..3 {
        let t0 = Instant::now();
        let iters: u64 = std::thread::scope(|s| {
            let hs: Vec<_> = (0..threads)
                .map(|_| {
                    s.spawn(move || {
                        let (mut done, block) = (0u64, 200_000u64);
                        while t0.elapsed().as_secs_f64() < 0.5 {
                            std::hint::black_box(fma(block));
                            done += block;
                        }
                        done
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().expect("fma thread")).sum()
        });
        best_rate = best_rate.max(iters as f64 / t0.elapsed().as_secs_f64());
    }
    let lanes = match isa {
        Isa::Avx512 => 16.0,
        Isa::Avx2 => 8.0,
        Isa::Portable => 4.0,
    };
    best_rate * FMA_CHAINS as f64 * lanes * 2.0 * 1e-9
}

fn read_sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let chunks = x.chunks_exact(16);
    let tail: f32 = chunks.remainder().iter().sum();
    for q in chunks {
        for (a, v) in acc.iter_mut().zip(q) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Independent FMA chains per thread (enough to cover 4-cycle latency on 2 ports, within 16 vector registers).
const FMA_CHAINS: usize = 12;

macro_rules! fma_body {
    ($lanes:expr, $iters:ident, $fma:expr) => {{
        let start: [f32; FMA_CHAINS] = std::hint::black_box(std::array::from_fn(|i| 1.0 + i as f32 * 1e-3));
        let mut acc = start.map(|v| [v; $lanes]);
        let (m, c) = (std::hint::black_box(0.999_999f32), std::hint::black_box(1e-7f32));
        for _ in 0..$iters {
            for chain in acc.iter_mut() {
                for v in chain.iter_mut() {
                    *v = $fma(*v, m, c);
                }
            }
        }
        acc.iter().flatten().sum::<f32>()
    }};
}

/// FMA_CHAINS independent vector accumulators in registers, one `vfmadd` each per iteration: written with the
/// intrinsics (the auto-vectorised `[[f32; 16]; N]` loop measured 3.9 GFLOP/s on an AVX-512 Zen 4 whose kernels run
/// at 99), from distinct opaque start values (identical chains let the optimiser compute one and count twelve).
macro_rules! fma_intrinsics {
    ($iters:ident, $set1:ident, $fmadd:ident, $add:ident, $store:ident, $lanes:expr) => {{
        use std::arch::x86_64::*;
        let m = $set1(std::hint::black_box(0.999_999f32));
        let c = $set1(std::hint::black_box(1e-7f32));
        // Distinct, opaque start values: identical chains would be merged into one by the optimiser.
        let start: [f32; FMA_CHAINS] = std::hint::black_box(std::array::from_fn(|i| 1.0 + i as f32 * 1e-3));
        let mut acc = start.map(|v| $set1(v));
        for _ in 0..$iters {
            for a in acc.iter_mut() {
                *a = $fmadd(*a, m, c);
            }
        }
        let mut sum = acc[0];
        for a in &acc[1..] {
            sum = $add(sum, *a);
        }
        let mut out = [0.0f32; $lanes];
        // SAFETY: `out` holds exactly one vector of $lanes f32 (unaligned store).
        unsafe { $store(out.as_mut_ptr(), sum) };
        out.iter().sum::<f32>()
    }};
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn fma_avx512(iters: u64) -> f32 {
    fma_intrinsics!(iters, _mm512_set1_ps, _mm512_fmadd_ps, _mm512_add_ps, _mm512_storeu_ps, 16)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_avx2(iters: u64) -> f32 {
    fma_intrinsics!(iters, _mm256_set1_ps, _mm256_fmadd_ps, _mm256_add_ps, _mm256_storeu_ps, 8)
}

/// The portable kernels' arithmetic on x86-64: SSE (the baseline) multiply and add, no FMA instruction.
#[cfg(target_arch = "x86_64")]
fn fma_sse(iters: u64) -> f32 {
    // SAFETY: SSE is part of the x86-64 baseline; the intrinsics only touch registers and `out`.
    #[allow(unused_unsafe)]
    unsafe {
        fma_intrinsics!(iters, _mm_set1_ps, mul_add_sse, _mm_add_ps, _mm_storeu_ps, 4)
    }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn mul_add_sse(a: std::arch::x86_64::__m128, m: std::arch::x86_64::__m128, c: std::arch::x86_64::__m128) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::{_mm_add_ps, _mm_mul_ps};
    // SAFETY: SSE is part of the x86-64 baseline.
    unsafe { _mm_add_ps(_mm_mul_ps(a, m), c) }
}

#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn fma_portable(iters: u64) -> f32 {
    // no FMA instruction guaranteed: a multiply and an add (f32::mul_add would be a libm call)
    fma_body!(4, iters, |a: f32, b: f32, c: f32| a * b + c)
}

/// The FMA kernel of `isa` (supported by this CPU), as a safe function pointer.
fn fma_kernel(isa: Isa) -> fn(u64) -> f32 {
    match isa {
        // SAFETY: `Isa::supported()` listed it: AVX-512F and FMA are present.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => |n| unsafe { fma_avx512(n) },
        // SAFETY: as above, AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => |n| unsafe { fma_avx2(n) },
        #[cfg(target_arch = "x86_64")]
        _ => fma_sse,
        #[cfg(not(target_arch = "x86_64"))]
        _ => fma_portable,
    }
}
