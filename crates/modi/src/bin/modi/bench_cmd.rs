//! `modi bench`: motions/s and latency of every backend on one network, beside the official code's PyTorch paths,
//! with the machine (CPU model, ISA, threads) printed with every table.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use modi::{BackendChoice, FrameMask, Generator, Latents, Model, Request};

use crate::engine_cmds::load_model;

#[derive(Args)]
pub struct BenchArgs {
    /// Batch sizes to measure (each 1..=65536).
    #[arg(long, value_delimiter = ',', default_value = "1,16,256", value_parser = crate::motions_in(1, 65_536))]
    pub batches: Vec<usize>,
    /// Minimum measuring time per (backend, batch), seconds.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// Backends to measure.
    /// (torch = the official dense-weight layout in PyTorch, torch-gathered = PyTorch over the neighbour edges)
    #[arg(long, value_delimiter = ',', default_value = "cpu,gpu,torch,torch-gathered")]
    pub backends: Vec<String>,
    /// Benchmark this model file instead of a random official-size network (channels 256/128/64/64/32, Jasper).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Python interpreter for the PyTorch reference.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Also time the encoder (motion → W+): the model's own, or for the random network (or a model without one) a
    /// random official-size encoder (channels 256/128/64/64/32, predictor 7168 wide, 107 M parameters).
    #[arg(long)]
    pub encode: bool,
}

/// Times `run(batch)` until `seconds` have passed (after one warm-up call); returns (ms per call, motions/s).
fn time_it(batch: usize, seconds: f64, mut run: impl FnMut(usize) -> Result<()>) -> Result<(f64, f64)> {
    run(batch)?;
    let start = Instant::now();
    let mut calls = 0usize;
    while calls == 0 || start.elapsed().as_secs_f64() < seconds {
        run(batch)?;
        calls += 1;
    }
    let per_call = start.elapsed().as_secs_f64() / calls as f64;
    Ok((per_call * 1e3, batch as f64 / per_call))
}

pub fn bench(a: BenchArgs) -> Result<()> {
    let model = match &a.model {
        Some(p) => load_model(Some(p))?,
        None => modi::builder::random_model(
            modi::builder::meta_for(modi::builder::jasper_skeleton(), &modi::builder::OFFICIAL_CHANNELS, 4, 512)
                .map_err(anyhow::Error::msg)?,
            7,
        ),
    };
    let cpu_info = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    outln!("machine: {cpu_info}, {} threads", std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let mut model = model;
    if a.encode && model.encoder.is_none() {
        let hidden = model.meta.n_latent * model.meta.latent_dim;
        modi::builder::add_random_encoder(&mut model, modi::builder::OFFICIAL_CHANNELS.to_vec(), 1, hidden, 8);
    }
    outln!("network: {} parameters, output {:?}", model.parameter_count(), model.meta.motion_shape());
    if let Some(e) = model.encoder.as_ref().filter(|_| a.encode) {
        outln!("encoder: {} parameters, channels {:?}, predictor hidden {}", e.parameter_count(), e.meta.channels, e.meta.hidden);
    }
    outln!("{:<34} {:>6} {:>12} {:>12}", "backend", "batch", "ms/call", "motions/s");
    let d = model.meta.latent_dim;
    let mut rows: Vec<(String, usize, f64, f64)> = Vec::new();
    for backend in &a.backends {
        match backend.as_str() {
            "cpu" | "gpu" => {
                let choice = if backend == "cpu" { BackendChoice::Cpu } else { BackendChoice::Gpu };
                let mut g = match Generator::new(model.clone(), choice) {
                    Ok(g) => g,
                    Err(e) => {
                        outln!("{backend:<34} unavailable: {e}");
                        continue;
                    }
                };
                let name = g.backend_name();
                for &b in &a.batches {
                    let z = modi::rng::z_for_seeds(1, b, d);
                    let (ms, mps) = time_it(b, a.seconds, |b| {
                        g.generate(&Request { latents: Latents::Z { z: z.clone(), mix: None }, batch: b, truncation: None, sub_motions: false })?;
                        Ok(())
                    })?;
                    outln!("{name:<34} {b:>6} {ms:>12.2} {mps:>12.1}");
                    rows.push((name.clone(), b, ms, mps));
                }
                if a.encode {
                    let [c, j, t] = model.meta.motion_shape();
                    for &b in &a.batches {
                        let x = modi::rng::z_for_seeds(3, b, c * j * t);
                        let (ms, mps) = time_it(b, a.seconds, |b| {
                            g.encode(&x, b, FrameMask::None)?;
                            Ok(())
                        })?;
                        let label = format!("{name} encode");
                        outln!("{label:<34} {b:>6} {ms:>12.2} {mps:>12.1}");
                    }
                }
            }
            "torch" | "torch-gathered" => {
                let (imp, label) = if backend == "torch" { ("official", "pytorch official layout (cpu)") } else { ("gathered", "pytorch gathered (cpu)") };
                match torch_bench(&a, &model, imp) {
                    Ok(lines) => {
                        for (b, ms, mps) in lines {
                            outln!("{label:<34} {b:>6} {ms:>12.2} {mps:>12.1}");
                        }
                    }
                    Err(e) => outln!("{label:<34} unavailable: {e:#}"),
                }
                if a.encode && backend == "torch" {
                    let label = "pytorch official encoder (cpu)";
                    match torch_bench(&a, &model, "encoder") {
                        Ok(lines) => {
                            for (b, ms, mps) in lines {
                                outln!("{label:<34} {b:>6} {ms:>12.2} {mps:>12.1}");
                            }
                        }
                        Err(e) => outln!("{label:<34} unavailable: {e:#}"),
                    }
                }
            }
            other => bail!("unknown backend {other:?} (expected cpu, gpu, torch, torch-gathered)"),
        }
    }
    Ok(())
}

/// Runs `python/modi_py/bench_reference.py` (the official dense-weight layout re-implemented in PyTorch).
fn torch_bench(a: &BenchArgs, model: &Model, imp: &str) -> Result<Vec<(usize, f64, f64)>> {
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
    let batches: Vec<String> = a.batches.iter().map(|b| b.to_string()).collect();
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
            rows.push((f[1].parse()?, f[2].parse()?, f[3].parse()?));
        }
    }
    Ok(rows)
}
