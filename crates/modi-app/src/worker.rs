//! The generation worker: one thread owns the [`modi::Generator`] and runs model loads, motion generations and
//! gallery batches, so the UI never waits on the network.
//!
//! Each kind of job has a one-element slot: submitting replaces what is still waiting (keep the latest request
//! only), so dragging a slider queues at most one generation behind the one running. Priority: model load, then
//! motion, then gallery; when idle it precomputes the mean latent used for truncation. Replies go through a channel,
//! and a `notify` callback (the UI's `request_repaint`) is called after each.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use glam::Vec3;
use modi::{BackendChoice, Generator, Latents, Model, Request, Truncation};

use modi_motion::Motion;
use modi_motion::stats::{MotionStats, StatsOptions, motion_stats};

use crate::latent::{LatentSource, LatentSpec, blend_rows, broadcast};
use crate::model_info::ModelInfo;

/// Which generator backend the worker opens for each model.
#[derive(Clone)]
pub enum BackendPlan {
    /// The CPU generator; `reason` says why (shown in the UI).
    Cpu { reason: String },
    /// modi-gpu on the given (eframe's) device; falls back to the CPU if the model cannot be opened there.
    #[cfg(feature = "gpu")]
    Gpu { device: eframe::wgpu::Device, queue: eframe::wgpu::Queue, adapter: String },
}

/// A model to open.
pub enum ModelSource {
    /// A `.safetensors` model file.
    Path(PathBuf),
    /// An in-memory model and its description ("embedded default model", "random model (seed 1)").
    Loaded(Box<Model>, String),
}

/// Generate the motion of a latent spec.
#[derive(Clone, Debug)]
pub struct MotionJob {
    pub id: u64,
    /// Model epoch the spec was made for; stale jobs are dropped.
    pub epoch: u64,
    pub spec: LatentSpec,
    pub submitted: Instant,
}

/// Generate `count` gallery samples from seeds `first_seed..`.
#[derive(Clone, Debug)]
pub struct GalleryJob {
    pub id: u64,
    pub epoch: u64,
    pub first_seed: u64,
    pub count: usize,
    pub psi: f32,
}

/// Invert a user's motion file (`.bvh`, or a normalised `.npy`) with the model's encoder, for latent slot A.
#[derive(Clone, Debug)]
pub struct InvertJob {
    pub epoch: u64,
    pub path: PathBuf,
}

/// The inversion of a motion file: the W+ of its first window and how well G(E(x)) reproduces it.
#[derive(Clone, Debug)]
pub struct InvertResult {
    pub epoch: u64,
    pub path: PathBuf,
    /// W+ `(n_latent, latent_dim)` of the first window (frames 0..T of the file, resampled to the model's fps).
    pub wplus: Vec<f32>,
    /// Windows the whole file was cut into.
    pub windows: usize,
    /// Normalised RMS error of G(E(x)) on the first window.
    pub l2: f64,
    /// Mean joint position error over all windows, mm.
    pub mean_error_mm: f64,
    /// What the name mapping did (pairs, dropped joints), for the status line.
    pub mapping_note: String,
}

/// A generated and decoded motion.
#[derive(Clone, Debug)]
pub struct MotionResult {
    pub id: u64,
    pub epoch: u64,
    pub spec: LatentSpec,
    /// Normalised model output `(1, 4, J, T)`.
    pub tensor: Vec<f32>,
    /// W+ that was used (after truncation) `(n_latent, latent_dim)`.
    pub wplus: Vec<f32>,
    pub motion: Motion,
    /// FK world joint positions, metres, frame-major `(T, joints)`.
    pub positions: Vec<Vec3>,
    pub stats: Result<MotionStats, String>,
    /// Time in the generator (mapping + synthesis), decode and FK excluded.
    pub generate_ms: f64,
    /// Time spent from submission to the reply (waiting + generation + decode + FK + stats).
    pub worker_ms: f64,
    pub submitted: Instant,
}

/// Gallery samples.
#[derive(Clone, Debug)]
pub struct GalleryResult {
    pub id: u64,
    pub epoch: u64,
    pub seeds: Vec<u64>,
    /// Per sample: FK positions `(T, joints)`, metres.
    pub positions: Vec<Vec<Vec3>>,
    /// Per sample: contact labels `(T, feet)`.
    pub contacts: Vec<Vec<f32>>,
    pub generate_ms: f64,
}

/// What the worker sends back.
pub enum Reply {
    ModelLoaded {
        info: Box<ModelInfo>,
        epoch: u64,
        backend: String,
        note: Option<String>,
    },
    Motion(Box<MotionResult>),
    Gallery(Box<GalleryResult>),
    Inverted(Box<InvertResult>),
    /// A job failed; the previous state stays valid. `what` is the job ("loading model x.safetensors").
    Error {
        what: String,
        message: String,
    },
}

#[derive(Default)]
struct Slots {
    model: Option<ModelSource>,
    motion: Option<MotionJob>,
    gallery: Option<GalleryJob>,
    invert: Option<InvertJob>,
    quit: bool,
}

struct Shared {
    slots: Mutex<Slots>,
    cv: Condvar,
}

/// Handle of the worker thread (stops it on drop).
pub struct Worker {
    shared: Arc<Shared>,
    rx: Receiver<Reply>,
    handle: Option<JoinHandle<()>>,
}

impl Worker {
    /// Starts the thread. `notify` is called after every reply (e.g. `egui::Context::request_repaint`).
    pub fn spawn(plan: BackendPlan, notify: Box<dyn Fn() + Send>) -> Self {
        let shared = Arc::new(Shared { slots: Mutex::new(Slots::default()), cv: Condvar::new() });
        let (tx, rx) = channel();
        let s = shared.clone();
        let handle =
            std::thread::Builder::new().name("modi-generator".into()).spawn(move || run(s, plan, tx, notify)).expect("spawning the generator thread");
        Worker { shared, rx, handle: Some(handle) }
    }

    fn with_slots(&self, f: impl FnOnce(&mut Slots)) {
        let mut g = self.shared.slots.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut g);
        self.shared.cv.notify_all();
    }

    pub fn load_model(&self, source: ModelSource) {
        self.with_slots(|s| s.model = Some(source));
    }

    /// Queues a motion job, replacing one that has not started yet.
    pub fn submit(&self, job: MotionJob) {
        self.with_slots(|s| s.motion = Some(job));
    }

    /// Queues an inversion, replacing one that has not started yet.
    pub fn submit_invert(&self, job: InvertJob) {
        self.with_slots(|s| s.invert = Some(job));
    }

    /// Queues a gallery job, replacing one that has not started yet.
    pub fn submit_gallery(&self, job: GalleryJob) {
        self.with_slots(|s| s.gallery = Some(job));
    }

    pub fn try_recv(&self) -> Option<Reply> {
        self.rx.try_recv().ok()
    }

    pub fn recv_timeout(&self, timeout: Duration) -> Option<Reply> {
        self.rx.recv_timeout(timeout).ok()
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.with_slots(|s| s.quit = true);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The opened model on its backend.
struct Engine {
    generator: Generator,
    info: ModelInfo,
    epoch: u64,
    /// w `(d)` per seed (mapping is cheap, but scrubbing re-uses the same two seeds all the time).
    w_cache: HashMap<u64, Vec<f32>>,
    /// Incremental mean latent while idle: next sample index and the running f64 sum.
    mean_progress: Option<(usize, Vec<f64>)>,
    mean_ready: bool,
}

/// Samples of the mean latent mapped per idle step (keeps a slider move waiting at most one step).
const MEAN_CHUNK: usize = 128;

enum Task {
    Model(ModelSource),
    Motion(MotionJob),
    Gallery(GalleryJob),
    Invert(InvertJob),
    Mean,
    Quit,
}

fn run(shared: Arc<Shared>, plan: BackendPlan, tx: Sender<Reply>, notify: Box<dyn Fn() + Send>) {
    let mut engine: Option<Engine> = None;
    let mut epoch = 0u64;
    loop {
        let task = {
            let mut s = shared.slots.lock().unwrap_or_else(|p| p.into_inner());
            loop {
                if s.quit {
                    break Task::Quit;
                }
                if let Some(m) = s.model.take() {
                    break Task::Model(m);
                }
                if let Some(j) = s.invert.take() {
                    break Task::Invert(j);
                }
                if let Some(j) = s.motion.take() {
                    break Task::Motion(j);
                }
                if let Some(j) = s.gallery.take() {
                    break Task::Gallery(j);
                }
                if engine.as_ref().is_some_and(|e| !e.mean_ready) {
                    break Task::Mean;
                }
                s = shared.cv.wait(s).unwrap_or_else(|p| p.into_inner());
            }
        };
        let reply = match task {
            Task::Quit => return,
            Task::Model(src) => {
                let what = match &src {
                    ModelSource::Path(p) => format!("loading model {}", p.display()),
                    ModelSource::Loaded(_, d) => format!("opening {d}"),
                };
                match open(src, &plan) {
                    Ok((generator, info, note)) => {
                        epoch += 1;
                        let backend = generator.backend_name();
                        let reply = Reply::ModelLoaded { info: Box::new(info.clone()), epoch, backend, note };
                        let d = info.meta.latent_dim;
                        engine = Some(Engine {
                            generator,
                            info,
                            epoch,
                            w_cache: HashMap::new(),
                            mean_progress: Some((0, vec![0.0; d])),
                            mean_ready: false,
                        });
                        Some(reply)
                    }
                    Err(message) => Some(Reply::Error { what, message }),
                }
            }
            Task::Motion(job) => match engine.as_mut() {
                Some(e) if e.epoch == job.epoch => Some(match e.motion(&job) {
                    Ok(r) => Reply::Motion(Box::new(r)),
                    Err(message) => Reply::Error { what: format!("generating {}", job.spec.a.describe()), message },
                }),
                _ => None,
            },
            Task::Gallery(job) => match engine.as_mut() {
                Some(e) if e.epoch == job.epoch => Some(match e.gallery(&job) {
                    Ok(r) => Reply::Gallery(Box::new(r)),
                    Err(message) => Reply::Error { what: "generating the gallery".into(), message },
                }),
                _ => None,
            },
            Task::Invert(job) => match engine.as_mut() {
                Some(e) if e.epoch == job.epoch => Some(match e.invert(&job) {
                    Ok(r) => Reply::Inverted(Box::new(r)),
                    Err(message) => Reply::Error { what: format!("inverting {}", job.path.display()), message },
                }),
                _ => None,
            },
            Task::Mean => {
                let e = engine.as_mut().expect("engine");
                e.mean_step(MEAN_CHUNK).err().map(|message| Reply::Error { what: "computing the mean latent".into(), message })
            }
        };
        if let Some(r) = reply {
            if tx.send(r).is_err() {
                return;
            }
            notify();
        }
    }
}

fn open(src: ModelSource, plan: &BackendPlan) -> Result<(Generator, ModelInfo, Option<String>), String> {
    let (model, source) = match src {
        ModelSource::Path(p) => (Model::load(&p).map_err(|e| e.to_string())?, p.display().to_string()),
        ModelSource::Loaded(m, d) => (*m, d),
    };
    let info = ModelInfo::new(model.meta.clone(), source, model.parameter_count())?;
    let cpu = |model: Model| Generator::new(model, BackendChoice::Cpu).map_err(|e| e.to_string());
    match plan {
        BackendPlan::Cpu { reason } => Ok((cpu(model)?, info, Some(reason.clone()))),
        #[cfg(feature = "gpu")]
        BackendPlan::Gpu { device, queue, adapter } => match modi_gpu::GpuGenerator::with_device(&model, device.clone(), queue.clone()) {
            Ok(g) => {
                let meta = model.meta.clone();
                Ok((Generator::with_backend(meta, Box::new(g)), info, Some(format!("generator on the window's device ({adapter})"))))
            }
            Err(e) => Ok((cpu(model)?, info, Some(format!("GPU generator unavailable on {adapter} ({e}); using the CPU")))),
        },
    }
}

impl Engine {
    /// Per-row form `(n, d)` of one latent source.
    fn rows(&mut self, src: &LatentSource) -> Result<Vec<f32>, String> {
        let (n, d) = (self.info.meta.n_latent, self.info.meta.latent_dim);
        Ok(match src {
            LatentSource::Seed(s) => {
                if !self.w_cache.contains_key(s) {
                    if self.w_cache.len() > 512 {
                        self.w_cache.clear();
                    }
                    let z = self.generator.z_for_seeds(*s, 1);
                    let w = self.generator.map(&z, 1).map_err(|e| e.to_string())?;
                    self.w_cache.insert(*s, w);
                }
                broadcast(&self.w_cache[s], n)
            }
            LatentSource::Z(z) => broadcast(&self.generator.map(z, 1).map_err(|e| e.to_string())?, n),
            LatentSource::WPlus(w) => {
                if w.len() != n * d {
                    return Err(format!("W+ has {} values, expected {n} x {d}", w.len()));
                }
                w.clone()
            }
        })
    }

    /// Maps up to `chunk` more samples of the mean latent (the same [`modi::MEAN_LATENT_SAMPLES`] z of the project
    /// RNG at [`modi::MEAN_LATENT_SEED`] and f64 summation order as [`Generator::mean_latent`], so equal up to the
    /// mapping's float rounding at another batch size); installs it when complete.
    fn mean_step(&mut self, chunk: usize) -> Result<(), String> {
        let d = self.info.meta.latent_dim;
        let Some((start, sum)) = self.mean_progress.as_mut() else {
            self.mean_ready = true;
            return Ok(());
        };
        let n = chunk.min(modi::MEAN_LATENT_SAMPLES - *start);
        let z = modi::rng::z_for_seeds(modi::MEAN_LATENT_SEED.wrapping_add(*start as u64), n, d);
        let w = self.generator.map(&z, n).map_err(|e| e.to_string())?;
        for row in w.chunks_exact(d) {
            sum.iter_mut().zip(row).for_each(|(s, &v)| *s += v as f64);
        }
        *start += n;
        if *start >= modi::MEAN_LATENT_SAMPLES {
            let mean = sum.iter().map(|s| (s / modi::MEAN_LATENT_SAMPLES as f64) as f32).collect();
            self.generator.set_mean_latent(mean);
            self.mean_progress = None;
            self.mean_ready = true;
        }
        Ok(())
    }

    fn truncation(&mut self, psi: f32) -> Result<Option<Truncation>, String> {
        if psi == 1.0 {
            return Ok(None);
        }
        while !self.mean_ready {
            self.mean_step(1024)?;
        }
        Ok(Some(Truncation { psi, mean: self.generator.mean_latent().map_err(|e| e.to_string())? }))
    }

    fn motion(&mut self, job: &MotionJob) -> Result<MotionResult, String> {
        let (n, d) = (self.info.meta.n_latent, self.info.meta.latent_dim);
        let spec = &job.spec;
        spec.validate(d, n)?;
        let weights = spec.row_weights(n);
        let a = self.rows(&spec.a)?;
        let wplus = if spec.uses_b(n) {
            let b = self.rows(&spec.b)?;
            blend_rows(&a, &b, &weights, d)
        } else {
            a
        };
        let truncation = self.truncation(spec.psi)?;
        let t0 = Instant::now();
        let out = self
            .generator
            .generate(&Request { latents: Latents::WPlus(wplus), batch: 1, truncation, sub_motions: false })
            .map_err(|e| e.to_string())?;
        let generate_ms = t0.elapsed().as_secs_f64() * 1e3;
        let frames = self.info.frames();
        let mut motion = self.info.codec.decode(&out.motion, 1, frames).map_err(|e| e.to_string())?.remove(0);
        // the exporters' world frame: the lowest foot of the clip on y = 0
        modi_motion::pose::place_on_ground(&self.info.skeleton, &mut motion).map_err(|e| e.to_string())?;
        let positions = modi_motion::fk_positions(&self.info.skeleton, &motion).map_err(|e| e.to_string())?;
        let stats = motion_stats(&self.info.skeleton, &motion, &StatsOptions::default()).map_err(|e| e.to_string());
        Ok(MotionResult {
            id: job.id,
            epoch: job.epoch,
            spec: spec.clone(),
            tensor: out.motion,
            wplus: out.wplus,
            motion,
            positions,
            stats,
            generate_ms,
            worker_ms: job.submitted.elapsed().as_secs_f64() * 1e3,
            submitted: job.submitted,
        })
    }

    /// Reads the file onto the model's skeleton (by joint names / humanoid roles, resampled to the model's fps),
    /// inverts it window by window (`modi::invert::invert`) and returns the first window's W+.
    fn invert(&mut self, job: &InvertJob) -> Result<InvertResult, String> {
        let meta = &self.info.meta;
        if meta.encoder.is_none() {
            return Err("this model has no encoder (docs/MODEL_FORMAT.md §6); load a model file with one".into());
        }
        let (motion, mapping) = modi::invert::motion_from_file(meta, &job.path, &Default::default()).map_err(|e| e.to_string())?;
        let note = match &mapping {
            Some(m) => format!("{} joints paired", m.pairs.len()),
            None => "normalised motion".into(),
        };
        let inv = modi::invert::invert(&mut self.generator, &motion, None, &mut |_, _| {}).map_err(|e| e.to_string())?;
        let row = meta.n_latent * meta.latent_dim;
        Ok(InvertResult {
            epoch: job.epoch,
            path: job.path.clone(),
            wplus: inv.wplus[..row].to_vec(),
            windows: inv.windows(),
            l2: inv.window_l2[0],
            mean_error_mm: inv.mean_error_mm(),
            mapping_note: note,
        })
    }

    fn gallery(&mut self, job: &GalleryJob) -> Result<GalleryResult, String> {
        let count = job.count.max(1);
        let truncation = self.truncation(job.psi)?;
        let z = self.generator.z_for_seeds(job.first_seed, count);
        let t0 = Instant::now();
        let out = self
            .generator
            .generate(&Request { latents: Latents::Z { z, mix: None }, batch: count, truncation, sub_motions: false })
            .map_err(|e| e.to_string())?;
        let generate_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut motions = self.info.codec.decode(&out.motion, count, self.info.frames()).map_err(|e| e.to_string())?;
        let mut positions = Vec::with_capacity(count);
        let mut contacts = Vec::with_capacity(count);
        for m in &mut motions {
            modi_motion::pose::place_on_ground(&self.info.skeleton, m).map_err(|e| e.to_string())?;
            positions.push(modi_motion::fk_positions(&self.info.skeleton, m).map_err(|e| e.to_string())?);
            contacts.push(m.contacts.clone());
        }
        Ok(GalleryResult {
            id: job.id,
            epoch: job.epoch,
            seeds: (0..count as u64).map(|k| job.first_seed.wrapping_add(k)).collect(),
            positions,
            contacts,
            generate_ms,
        })
    }
}
