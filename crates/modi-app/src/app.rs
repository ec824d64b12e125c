//! The eframe application: wires [`AppState`] to the generator [`Worker`], the UI and the renderer, and runs the
//! headless scripts (`--screenshot`, `--measure`) used for docs, CI and the latency / frame-time measurements.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use eframe::egui;

use crate::scene;
use crate::state::{AppState, Outgoing, summary};
use crate::ui::{self, Gfx, ViewOptions};
use crate::worker::{BackendPlan, ModelSource, Worker};

/// Which generator backend to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendArg {
    /// The GPU generator on the window's device when that is a hardware GPU; the CPU on software rasterisers
    /// (lavapipe), where the CPU generator is faster.
    Auto,
    Cpu,
    /// The GPU generator on the window's device, even a software one.
    Gpu,
}

/// What a headless run does.
#[derive(Clone, Debug, Default)]
pub struct Script {
    /// Write a screenshot of the whole window here, then exit.
    pub screenshot: Option<PathBuf>,
    /// Pause at this motion time (seconds) for the screenshot; default: play from 0 for `play_frames` frames.
    pub shot_time: Option<f64>,
    /// Frames to play before the screenshot when `shot_time` is not given.
    pub play_frames: usize,
    /// Write JSON (viewport rect, character bbox, timings) here.
    pub info_out: Option<PathBuf>,
    /// Measure for this many seconds: play, and change the A → B slider every `change_every_s`.
    pub measure_s: Option<f64>,
    pub change_every_s: f64,
    /// MSAA samples of the 3D viewport (4 or 1).
    pub msaa: u32,
}

impl Script {
    pub fn is_active(&self) -> bool {
        self.screenshot.is_some() || self.measure_s.is_some()
    }
}

/// Outcome of a headless script, read by `main` after the window closed.
pub type ScriptResult = Arc<Mutex<Option<Result<String, String>>>>;

#[derive(Default)]
struct ScriptRun {
    frames_with_motion: usize,
    shot_requested: bool,
    shot: Arc<Mutex<Option<Arc<egui::ColorImage>>>>,
    measure_start: Option<Instant>,
    last_change: Option<Instant>,
    changes: usize,
    done: bool,
    started: Option<Instant>,
}

/// What the app starts with.
pub struct Launch {
    /// The first model (`None` when there is none: `startup_error` says why).
    pub model: Option<ModelSource>,
    pub startup_error: Option<String>,
    /// Seed of latent A.
    pub seed: u64,
    /// Initial truncation ψ.
    pub psi: Option<f32>,
    pub backend: BackendArg,
    pub script: Script,
    pub result: ScriptResult,
}

/// The app.
pub struct ModiApp {
    pub state: AppState,
    pub view: ViewOptions,
    worker: Worker,
    gfx: Gfx,
    script: Script,
    run: ScriptRun,
    result: ScriptResult,
    last_frame: Option<Instant>,
    viewport_px: [f32; 4],
}

impl ModiApp {
    /// Creates the app inside eframe: picks the generator backend from the renderer, starts the worker and queues
    /// the first model.
    pub fn new(cc: &eframe::CreationContext<'_>, launch: Launch) -> Self {
        let Launch { model, startup_error, seed, psi, backend, script, result } = launch;
        let mut state = AppState::new(seed);
        if let Some(p) = psi {
            state.spec.psi = p;
        }
        let (gfx, renderer, plan) = match cc.wgpu_render_state.as_ref() {
            Some(rs) => {
                crate::render::install(rs, script.msaa);
                let info = rs.adapter.get_info();
                let software = info.device_type == eframe::wgpu::DeviceType::Cpu;
                let mut renderer = format!("wgpu {:?} {} ({:?})", info.backend, info.name, info.device_type);
                if software {
                    // measured on lavapipe under Xvfb: glow draws the same window about 3x faster
                    renderer.push_str("; software rasteriser: --renderer glow is faster here");
                }
                let plan = match backend {
                    BackendArg::Cpu => BackendPlan::Cpu { reason: "--backend cpu".into() },
                    #[cfg(feature = "gpu")]
                    BackendArg::Gpu => BackendPlan::Gpu { device: rs.device.clone(), queue: rs.queue.clone(), adapter: info.name.clone() },
                    #[cfg(feature = "gpu")]
                    BackendArg::Auto if !software => {
                        BackendPlan::Gpu { device: rs.device.clone(), queue: rs.queue.clone(), adapter: info.name.clone() }
                    }
                    BackendArg::Auto if software => {
                        BackendPlan::Cpu { reason: format!("{} is a software rasteriser: the CPU generator is faster there", info.name) }
                    }
                    _ => BackendPlan::Cpu { reason: "this build has no GPU generator (feature `gpu`)".into() },
                };
                (Gfx::Wgpu, renderer, plan)
            }
            None => {
                (Gfx::Painter, "glow (OpenGL), painter viewport".to_string(), BackendPlan::Cpu { reason: "glow renderer: no wgpu device".into() })
            }
        };
        eprintln!("modi-app: drawing with {renderer}");
        state.renderer = renderer;
        let ctx = cc.egui_ctx.clone();
        let worker = Worker::spawn(plan, Box::new(move || ctx.request_repaint()));
        match model {
            Some(m) => {
                if let ModelSource::Path(p) = &m {
                    state.paths.model = p.display().to_string();
                    state.loading_model = Some(p.display().to_string());
                }
                worker.load_model(m);
            }
            None => state.error(startup_error.unwrap_or_else(|| "no model".into())),
        }
        if script.screenshot.is_some() && script.shot_time.is_none() {
            state.playback.playing = true;
        }
        ModiApp {
            state,
            view: ViewOptions::default(),
            worker,
            gfx,
            script,
            run: ScriptRun { started: Some(Instant::now()), ..Default::default() },
            result,
            last_frame: None,
            viewport_px: [0.0; 4],
        }
    }

    fn finish(&mut self, ctx: &egui::Context, outcome: Result<String, String>) {
        if let Ok(mut r) = self.result.lock() {
            *r = Some(outcome);
        }
        self.run.done = true;
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
    }

    /// Timings and geometry as JSON.
    fn report(&self, ctx: &egui::Context) -> serde_json::Value {
        let t = &self.state.timings;
        let s = |v: &[f64]| summary(v).map(|s| serde_json::json!({"n": s.n, "mean": s.mean, "p50": s.p50, "p95": s.p95, "max": s.max}));
        let skip = t.frame_ms.len().min(10);
        let mut bbox = serde_json::Value::Null;
        if let (Some(m), Some(c)) = (&self.state.model, &self.state.current) {
            let [x0, y0, x1, y1] = self.viewport_px;
            let aspect = (x1 - x0) / (y1 - y0).max(1.0);
            let sc = ui::build_scene(&self.state, &self.view, aspect);
            let vp = glam::Mat4::from_cols_array_2d(&sc.uniforms.view_proj);
            let pose = scene::pose_at(&c.result.positions, m.skeleton.len(), self.state.playback.frame_f());
            let pts: Vec<[f32; 2]> = pose.iter().filter_map(|p| scene::project(vp, [x0, y0], [x1 - x0, y1 - y0], *p)).collect();
            if !pts.is_empty() {
                let f = |i: usize, min: bool| {
                    pts.iter().map(|p| p[i]).fold(if min { f32::INFINITY } else { f32::NEG_INFINITY }, |a, b| if min { a.min(b) } else { a.max(b) })
                };
                bbox = serde_json::json!([f(0, true), f(1, true), f(0, false), f(1, false)]);
            }
        }
        serde_json::json!({
            "renderer": self.state.renderer,
            "generator": self.state.backend,
            "generator_note": self.state.backend_note,
            "pixels_per_point": ctx.pixels_per_point(),
            "viewport_px": self.viewport_px,
            "character_bbox_px": bbox,
            "frame": self.state.playback.frame(),
            "time_s": self.state.playback.time_s,
            "latency_ms": s(&t.latency_ms),
            "generate_ms": s(&t.generate_ms),
            "frame_ms": s(&t.frame_ms[skip..]),
            "ui_ms": s(&t.ui_ms[t.ui_ms.len().min(10)..]),
            "latent_changes": self.run.changes,
            "messages": self.state.messages.iter().map(|m| m.text.clone()).collect::<Vec<_>>(),
        })
    }

    fn step_script(&mut self, ctx: &egui::Context) {
        if self.run.done || !self.script.is_active() {
            return;
        }
        if let Some(m) = self.state.messages.iter().find(|m| m.error) {
            let text = m.text.clone();
            return self.finish(ctx, Err(text));
        }
        if self.run.started.is_some_and(|t| t.elapsed().as_secs_f64() > 240.0 + self.script.measure_s.unwrap_or(0.0)) {
            return self.finish(ctx, Err("timed out waiting for the first motion / screenshot".into()));
        }
        if self.state.current.is_none() {
            return;
        }
        self.run.frames_with_motion += 1;
        if let Some(total) = self.script.measure_s {
            let now = Instant::now();
            let start = *self.run.measure_start.get_or_insert(now);
            if now.duration_since(start).as_secs_f64() < total {
                let due = self.run.last_change.is_none_or(|t| now.duration_since(t).as_secs_f64() >= self.script.change_every_s);
                if due && !self.state.busy() && self.state.undrawn.is_none() {
                    self.run.last_change = Some(now);
                    self.run.changes += 1;
                    let k = self.run.changes;
                    let before = self.state.spec.clone();
                    // a slider move: the A → B blend steps through 0.05 .. 0.95
                    self.state.spec.blend = 0.05 + 0.9 * ((k * 7) % 19) as f32 / 18.0;
                    self.state.ui_changed(before, false);
                }
                return;
            }
            if self.script.screenshot.is_none() {
                let rep = self.report(ctx);
                if let Some(p) = &self.script.info_out
                    && let Err(e) = write_info(p, &rep)
                {
                    return self.finish(ctx, Err(e));
                }
                return self.finish(ctx, Ok(rep.to_string()));
            }
        }
        let Some(out) = self.script.screenshot.clone() else { return };
        if let Some(t) = self.script.shot_time {
            self.state.playback.playing = false;
            self.state.playback.time_s = t.clamp(0.0, self.state.playback.last_time());
        }
        // wait for the gallery too, so the screenshot shows the whole app
        let frames_ok = if self.script.shot_time.is_some() {
            self.run.frames_with_motion >= 3
        } else {
            self.run.frames_with_motion >= self.script.play_frames.max(3)
        };
        let ready = frames_ok && self.state.gallery.pending.is_none() && !self.state.busy();
        if !ready {
            return;
        }
        if !self.run.shot_requested {
            self.run.shot_requested = true;
            let slot = self.run.shot.clone();
            let c2 = ctx.clone();
            ctx.request_screenshot(move |img| {
                if let Ok(mut s) = slot.lock() {
                    *s = Some(img);
                }
                c2.request_repaint();
            });
            return;
        }
        let img = self.run.shot.lock().ok().and_then(|mut s| s.take());
        if let Some(img) = img {
            let rep = self.report(ctx);
            let outcome = save_png(&out, &img).and_then(|()| {
                if let Some(p) = &self.script.info_out {
                    write_info(p, &rep)?;
                }
                Ok(format!("wrote {} ({}x{})", out.display(), img.size[0], img.size[1]))
            });
            self.finish(ctx, outcome.map(|s| format!("{s}\n{rep}")));
        }
    }
}

/// Encodes a screenshot as PNG and writes it atomically.
pub fn save_png(path: &std::path::Path, img: &egui::ColorImage) -> Result<(), String> {
    let [w, h] = img.size;
    let mut rgba = Vec::with_capacity(w * h * 4);
    for p in &img.pixels {
        rgba.extend_from_slice(&p.to_array());
    }
    let buf = image::RgbaImage::from_raw(w as u32, h as u32, rgba).ok_or("screenshot has inconsistent size")?;
    let mut bytes = Vec::new();
    buf.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).map_err(|e| format!("{}: encoding PNG: {e}", path.display()))?;
    modi::core::io::write_atomic(path, &bytes).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Writes the script mode's measurement report as pretty JSON, atomically.
fn write_info(path: &std::path::Path, report: &serde_json::Value) -> Result<(), String> {
    let text = serde_json::to_string_pretty(report).map_err(|e| format!("{}: encoding JSON: {e}", path.display()))?;
    modi::core::io::write_atomic(path, text.as_bytes()).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

impl eframe::App for ModiApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let t0 = Instant::now();
        if let Some(prev) = self.last_frame
            && self.state.playback.playing
            && self.state.current.is_some()
        {
            self.state.timings.frame_ms.push(t0.duration_since(prev).as_secs_f64() * 1e3);
        }
        self.last_frame = Some(t0);
        while let Some(reply) = self.worker.try_recv() {
            self.state.handle(reply);
        }
        let dt = ui.input(|i| i.unstable_dt) as f64;
        self.state.playback.advance(dt.min(0.1));
        if !self.script.is_active() && ui.input(|i| i.key_pressed(egui::Key::Space)) && !ui.ctx().egui_wants_keyboard_input() {
            self.state.playback.toggle();
        }
        if ui.input(|i| i.modifiers.command && i.key_pressed(egui::Key::Z)) && !ui.ctx().egui_wants_keyboard_input() {
            self.state.undo();
        }
        ui::app_ui(ui, &mut self.state, &mut self.view, self.gfx);
        // the viewport rect in pixels, for the report
        let ppp = ui.ctx().pixels_per_point();
        if let Some(r) = self.view.last_viewport {
            self.viewport_px = [r.left() * ppp, r.top() * ppp, r.right() * ppp, r.bottom() * ppp];
        }
        let ctx = ui.ctx().clone();
        self.step_script(&ctx);
        for o in self.state.outbox.drain(..) {
            match o {
                Outgoing::Motion(j) => self.worker.submit(j),
                Outgoing::Gallery(j) => self.worker.submit_gallery(j),
                Outgoing::Model(m) => self.worker.load_model(m),
                Outgoing::Invert(j) => self.worker.submit_invert(j),
            }
        }
        let now = Instant::now();
        if self.state.current.is_some() {
            self.state.frame_drawn(now);
        }
        self.state.timings.ui_ms.push(now.duration_since(t0).as_secs_f64() * 1e3);
        if self.state.playback.playing || self.state.busy() || self.script.is_active() {
            ui.ctx().request_repaint();
        }
    }
}
