//! `modi-app`: the MoDi desktop app (eframe on wgpu). See `modi-app --help`.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::{Result, bail};
use clap::{Parser, ValueEnum};
use eframe::egui;
use modi_app::app::{BackendArg, Launch, ModiApp, Script, ScriptResult};
use modi_app::model_info::{DEV_CHANNELS, random_model};
use modi_app::worker::ModelSource;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Backend {
    /// GPU generator on the window's device when it is a hardware GPU, else CPU.
    Auto,
    Cpu,
    Gpu,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
enum RendererArg {
    /// wgpu (Vulkan / Metal / DX12 / GL); falls back to glow if it cannot start.
    Wgpu,
    /// OpenGL through glow (the viewport is drawn with the egui painter).
    Glow,
}

/// MoDi desktop app: sample motions, scrub the latent space, watch, export glTF / BVH / npy.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Model file (.safetensors); the embedded default model when omitted.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Development: a random model with this seed instead of a file (weights are noise; motions are not natural).
    #[arg(long, num_args = 0..=1, default_missing_value = "1", conflicts_with = "model")]
    random_model: Option<u64>,
    /// Channels per level of --random-model, coarse to fine.
    #[arg(long, value_delimiter = ',', default_value = "64,32,32,16,16")]
    random_channels: Vec<usize>,
    /// Seed of latent A.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Truncation psi at start.
    #[arg(long)]
    psi: Option<f32>,
    /// Generator backend.
    #[arg(long, value_enum, default_value = "auto")]
    backend: Backend,
    /// Renderer.
    #[arg(long, value_enum, default_value = "wgpu")]
    renderer: RendererArg,
    /// Headless: render the first frames, write a screenshot of the whole window to this PNG and exit.
    #[arg(long)]
    screenshot: Option<PathBuf>,
    /// With --screenshot: pause at this motion time (seconds) instead of playing from 0.
    #[arg(long)]
    screenshot_time: Option<f64>,
    /// With --screenshot (no --screenshot-time): frames to play first.
    #[arg(long, default_value_t = 20)]
    screenshot_frames: usize,
    /// Headless: write JSON (viewport rect, character bbox, latencies, frame times) here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Headless: play for SECONDS, moving the A → B slider every --change-every seconds; report latencies and
    /// frame times (JSON on stdout and in --report), then exit.
    #[arg(long)]
    measure: Option<f64>,
    #[arg(long, default_value_t = 0.5)]
    change_every: f64,
    /// MSAA samples of the 3D viewport: 4 (smooth) or 1 (cheapest on software rasterisers).
    #[arg(long, default_value_t = 4)]
    msaa: u32,
    /// Present without waiting for vertical sync.
    #[arg(long)]
    no_vsync: bool,
    /// Window size in points, WxH.
    #[arg(long, default_value = "1280x800")]
    size: String,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let (w, h) = args
        .size
        .split_once('x')
        .and_then(|(a, b)| Some((a.parse::<f32>().ok()?, b.parse::<f32>().ok()?)))
        .filter(|(a, b)| *a >= 320.0 && *b >= 240.0)
        .ok_or_else(|| anyhow::anyhow!("--size {:?}: expected WxH, at least 320x240", args.size))?;
    let script = Script {
        screenshot: args.screenshot.clone(),
        shot_time: args.screenshot_time,
        play_frames: args.screenshot_frames,
        info_out: args.report.clone(),
        measure_s: args.measure,
        change_every_s: args.change_every.max(0.05),
        msaa: args.msaa,
    };
    let headless = script.is_active();
    let backend = match args.backend {
        Backend::Auto => BackendArg::Auto,
        Backend::Cpu => BackendArg::Cpu,
        Backend::Gpu => BackendArg::Gpu,
    };
    let result: ScriptResult = Arc::new(Mutex::new(None));
    let mut renderer = args.renderer;
    loop {
        // The model source is rebuilt per attempt (a fallback to glow starts the app again).
        let (model, startup_error) = match (&args.model, args.random_model) {
            (Some(p), _) => (Some(ModelSource::Path(p.clone())), None),
            (None, Some(seed)) => match random_model(seed, if args.random_channels.is_empty() { &DEV_CHANNELS } else { &args.random_channels }) {
                Ok(m) => (Some(ModelSource::Loaded(Box::new(m), format!("random model (seed {seed})"))), None),
                Err(e) => bail!("--random-model: {e}"),
            },
            (None, None) => match modi::default_model() {
                Ok(m) => (Some(ModelSource::Loaded(Box::new(m), "embedded default model".into())), None),
                Err(e) => {
                    if headless {
                        bail!("{e}");
                    }
                    (None, Some(format!("{e} (or --random-model for development); load one under Files")))
                }
            },
        };
        let options = eframe::NativeOptions {
            viewport: egui::ViewportBuilder::default().with_inner_size([w, h]).with_title("MoDi"),
            renderer: match renderer {
                RendererArg::Wgpu => eframe::Renderer::Wgpu,
                RendererArg::Glow => eframe::Renderer::Glow,
            },
            centered: true,
            ..Default::default()
        };
        let mut options = options;
        if args.no_vsync {
            options.wgpu_options.surface.present_mode = eframe::wgpu::PresentMode::AutoNoVsync;
        }
        let (seed, psi, script, res) = (args.seed, args.psi, script.clone(), result.clone());
        let run = eframe::run_native(
            "modi-app",
            options,
            Box::new(move |cc| Ok(Box::new(ModiApp::new(cc, Launch { model, startup_error, seed, psi, backend, script, result: res })))),
        );
        match run {
            Ok(()) => break,
            Err(e) if renderer == RendererArg::Wgpu => {
                eprintln!("modi-app: the wgpu renderer could not start ({e}); trying OpenGL (glow)");
                renderer = RendererArg::Glow;
            }
            Err(e) => bail!("cannot open the window: {e}"),
        }
    }
    if headless {
        match result.lock().ok().and_then(|mut r| r.take()) {
            Some(Ok(msg)) => println!("{msg}"),
            Some(Err(e)) => bail!("{e}"),
            None => bail!("the window closed before the screenshot / measurement finished"),
        }
    }
    Ok(())
}
