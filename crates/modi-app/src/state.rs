//! The app's state and logic, without any drawing: the latent being edited and its undo stack, the current
//! motion, playback and camera, the gallery, file actions, messages and timings. The UI mutates it and reads it;
//! jobs for the generator worker are queued in [`AppState::outbox`] (the app forwards them), replies come back
//! through [`AppState::handle`]. A loaded character rig ([`RigView`]) gets every new motion retargeted onto it
//! (`modi_motion::retarget`) for the preview and for export. Everything here is unit-testable without a display.

use std::path::Path;
use std::time::Instant;

use glam::Vec3;

use crate::camera::OrbitCamera;
use crate::files;
use crate::latent::{LatentSource, LatentSpec, next_random_seed};
use crate::model_info::ModelInfo;
use crate::playback::Playback;
use crate::scene;
use crate::worker::{GalleryJob, GalleryResult, InvertJob, ModelSource, MotionJob, MotionResult, Reply};

/// Most undo steps kept.
pub const UNDO_DEPTH: usize = 100;

/// A message shown in the status area.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    pub error: bool,
    pub text: String,
    pub at: Instant,
}

/// A job for the worker.
pub enum Outgoing {
    Motion(MotionJob),
    Gallery(GalleryJob),
    Model(ModelSource),
    Invert(InvertJob),
}

/// The motion on screen.
#[derive(Clone, Debug)]
pub struct Current {
    pub result: MotionResult,
    /// Root position per frame, metres.
    pub roots: Vec<Vec3>,
    /// Ground height (lowest foot), metres.
    pub ground: f32,
}

/// Gallery of samples from consecutive seeds.
#[derive(Clone, Debug)]
pub struct Gallery {
    pub first_seed: u64,
    pub count: usize,
    pub result: Option<GalleryResult>,
    pub pending: Option<u64>,
}

/// Measured latencies and frame times (milliseconds).
#[derive(Clone, Debug, Default)]
pub struct Timings {
    /// Latent change → first UI frame drawing the new motion.
    pub latency_ms: Vec<f64>,
    /// Generator time of each motion.
    pub generate_ms: Vec<f64>,
    /// Wall time between consecutive frames while playing.
    pub frame_ms: Vec<f64>,
    /// CPU time of building the UI of each frame.
    pub ui_ms: Vec<f64>,
}

/// Summary statistics of a sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

/// Mean, median, 95th percentile and max of `v` (`None` when empty).
pub fn summary(v: &[f64]) -> Option<Summary> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
    Some(Summary { n: s.len(), mean: s.iter().sum::<f64>() / s.len() as f64, p50: q(0.5), p95: q(0.95), max: s[s.len() - 1] })
}

/// Text fields of the file actions.
#[derive(Clone, Debug, Default)]
pub struct Paths {
    pub model: String,
    pub export: String,
    pub latent: String,
    /// A character to preview and export the motion on (`.glb` with a skin).
    pub rig: String,
    /// A motion file to invert into latent A (`.bvh`, `.glb` with an animation, or normalised `.npy`).
    pub invert: String,
}

/// A loaded character rig: the retargeting onto it and the current motion on it.
pub struct RigView {
    /// The file it came from.
    pub path: String,
    bytes: Vec<u8>,
    pub retargeter: modi_motion::retarget::Retargeter,
    /// The current motion on the rig (joint world positions per frame).
    pub clip: Option<modi_motion::retarget::RigClip>,
}

/// All app state.
pub struct AppState {
    pub model: Option<ModelInfo>,
    pub epoch: u64,
    /// Generator backend in use, and why.
    pub backend: String,
    pub backend_note: Option<String>,
    /// Renderer / adapter drawing the window.
    pub renderer: String,
    pub spec: LatentSpec,
    pub undo: Vec<LatentSpec>,
    /// A continuous edit (slider drag) is in progress: further changes do not push undo steps.
    editing: bool,
    pub current: Option<Current>,
    /// Latest submitted motion job (id, time).
    pub pending: Option<(u64, Instant)>,
    /// A received result not yet drawn (id, submission time), for the latency measurement.
    pub undrawn: Option<(u64, Instant)>,
    next_id: u64,
    pub playback: Playback,
    pub camera: OrbitCamera,
    pub gallery: Gallery,
    pub messages: Vec<Message>,
    pub paths: Paths,
    pub timings: Timings,
    pub outbox: Vec<Outgoing>,
    rng: u64,
    /// A model load was requested by the user and has not answered yet.
    pub loading_model: Option<String>,
    /// The character the motion is previewed on, if one is loaded.
    pub rig: Option<RigView>,
}

impl AppState {
    pub fn new(seed: u64) -> Self {
        let rng = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(1);
        AppState {
            model: None,
            epoch: 0,
            backend: "(starting)".into(),
            backend_note: None,
            renderer: String::new(),
            spec: LatentSpec::new(seed, 14),
            undo: Vec::new(),
            editing: false,
            current: None,
            pending: None,
            undrawn: None,
            next_id: 1,
            playback: Playback::new(64, 30.0),
            camera: OrbitCamera::default(),
            gallery: Gallery { first_seed: seed, count: 9, result: None, pending: None },
            messages: Vec::new(),
            paths: Paths {
                model: String::new(),
                export: "motion.glb".into(),
                latent: "latent.npy".into(),
                rig: String::new(),
                invert: String::new(),
            },
            timings: Timings::default(),
            outbox: Vec::new(),
            rng: rng | 1,
            loading_model: None,
            rig: None,
        }
    }

    pub fn info(&mut self, text: impl Into<String>) {
        self.push_message(false, text.into());
    }

    pub fn error(&mut self, text: impl Into<String>) {
        self.push_message(true, text.into());
    }

    fn push_message(&mut self, error: bool, text: String) {
        if error {
            eprintln!("modi-app: error: {text}");
        }
        self.messages.push(Message { error, text, at: Instant::now() });
        if self.messages.len() > 50 {
            self.messages.remove(0);
        }
    }

    /// Queues generation of the current spec (the worker keeps only the latest).
    pub fn regenerate(&mut self) {
        let Some(m) = &self.model else { return };
        if let Err(e) = self.spec.validate(m.meta.latent_dim, m.meta.n_latent) {
            self.error(e);
            return;
        }
        let id = self.next_id;
        self.next_id += 1;
        let now = Instant::now();
        self.pending = Some((id, now));
        self.outbox.push(Outgoing::Motion(MotionJob { id, epoch: self.epoch, spec: self.spec.clone(), submitted: now }));
    }

    /// Queues the gallery batch.
    pub fn request_gallery(&mut self) {
        if self.model.is_none() {
            return;
        }
        let id = self.next_id;
        self.next_id += 1;
        self.gallery.pending = Some(id);
        self.outbox.push(Outgoing::Gallery(GalleryJob {
            id,
            epoch: self.epoch,
            first_seed: self.gallery.first_seed,
            count: self.gallery.count,
            psi: self.spec.psi,
        }));
    }

    /// A programmatic latent change (button, file, gallery pick): one undo step, then regenerate.
    pub fn edit(&mut self, f: impl FnOnce(&mut LatentSpec)) {
        let before = self.spec.clone();
        f(&mut self.spec);
        if self.spec != before {
            self.push_undo(before);
            self.editing = false;
            self.regenerate();
        }
    }

    /// The UI changed the spec from `before` this frame; `continuous` while a pointer is held (slider drag): a
    /// drag makes one undo step, and every frame of it regenerates (live scrubbing).
    pub fn ui_changed(&mut self, before: LatentSpec, continuous: bool) {
        if self.spec == before {
            return;
        }
        if !self.editing {
            self.push_undo(before);
        }
        self.editing = continuous;
        self.regenerate();
    }

    /// No pointer is held any more: the next change starts a new undo step.
    pub fn end_interaction(&mut self) {
        self.editing = false;
    }

    fn push_undo(&mut self, spec: LatentSpec) {
        self.undo.push(spec);
        if self.undo.len() > UNDO_DEPTH {
            self.undo.remove(0);
        }
    }

    /// Restores the spec before the last latent change.
    pub fn undo(&mut self) -> bool {
        match self.undo.pop() {
            Some(prev) => {
                self.spec = prev;
                self.editing = false;
                self.regenerate();
                true
            }
            None => false,
        }
    }

    pub fn random_seed(&mut self) -> u64 {
        next_random_seed(&mut self.rng)
    }

    /// Sets latent A to a fresh random seed.
    pub fn random_a(&mut self) {
        let s = self.random_seed();
        self.edit(|spec| spec.a = LatentSource::Seed(s));
    }

    /// Sets latent B to a fresh random seed.
    pub fn random_b(&mut self) {
        let s = self.random_seed();
        self.edit(|spec| spec.b = LatentSource::Seed(s));
    }

    /// Gallery sample `k` becomes latent A.
    pub fn pick_gallery(&mut self, k: usize) {
        let Some(seed) = self.gallery.result.as_ref().and_then(|g| g.seeds.get(k).copied()) else { return };
        self.edit(|spec| spec.a = LatentSource::Seed(seed));
    }

    /// Asks the worker to load a model file; the current model stays until it succeeds.
    pub fn load_model_path(&mut self, path: &Path) {
        self.loading_model = Some(path.display().to_string());
        self.outbox.push(Outgoing::Model(ModelSource::Path(path.to_path_buf())));
    }

    /// Loads a latent file into A (a W+ file also sets ψ = 1: saved W+ are already truncated).
    pub fn load_latent(&mut self, path: &Path) {
        let Some(m) = &self.model else {
            self.error("no model loaded");
            return;
        };
        match files::load_latent(path, m.meta.latent_dim, m.meta.n_latent) {
            Ok(src) => {
                let wplus = matches!(src, LatentSource::WPlus(_));
                self.edit(|s| {
                    s.a = src;
                    if wplus {
                        s.psi = 1.0;
                    }
                });
                self.info(format!("loaded latent A from {}{}", path.display(), if wplus { " (W+, ψ set to 1)" } else { " (z)" }));
            }
            Err(e) => self.error(e),
        }
    }

    /// Inverts a motion file (`.bvh`, `.glb` (its first animation) or normalised `.npy`) with the model's encoder; the first window's W+ becomes
    /// latent A (ψ set to 1), to scrub, mix and interpolate with samples.
    pub fn invert_into_a(&mut self, path: &Path) {
        let Some(m) = &self.model else {
            self.error("no model loaded");
            return;
        };
        if m.meta.encoder.is_none() {
            self.error(format!("the model {} has no encoder: load a model file with one to invert motions", m.meta.name));
            return;
        }
        self.info(format!("inverting {} ...", path.display()));
        self.outbox.push(Outgoing::Invert(InvertJob { epoch: self.epoch, path: path.to_path_buf() }));
    }

    /// Saves the W+ of the motion on screen (after truncation).
    pub fn save_latent(&mut self, path: &Path) {
        let (Some(m), Some(c)) = (&self.model, &self.current) else {
            self.error("no motion to save yet");
            return;
        };
        match files::save_latent(path, &c.result.wplus, m.meta.n_latent, m.meta.latent_dim) {
            Ok(()) => self.info(format!("saved W+ (1, {}, {}) to {}", m.meta.n_latent, m.meta.latent_dim, path.display())),
            Err(e) => self.error(e),
        }
    }

    /// Exports the motion on screen.
    pub fn export(&mut self, path: &Path) {
        let (Some(m), Some(c)) = (&self.model, &self.current) else {
            self.error("no motion to export yet");
            return;
        };
        let name = c.result.spec.a.describe().replace(' ', "_");
        match files::export_motion(path, m, &c.result.motion, &c.result.tensor, &name) {
            Ok(()) => self.info(format!("exported {}", path.display())),
            Err(e) => self.error(e),
        }
    }

    /// Loads a character (`.glb` with a skin) to preview and export the motion on; the previous one stays on
    /// failure.
    pub fn load_rig(&mut self, path: &Path) {
        let Some(m) = &self.model else {
            self.error("no model loaded");
            return;
        };
        let bytes = match modi::core::io::read_input(path, modi_motion::retarget::MAX_RIG_FILE_BYTES) {
            Ok(b) => b,
            Err(e) => return self.error(format!("{}: {e}", path.display())),
        };
        match Self::rig_view(path.display().to_string(), bytes, &m.skeleton) {
            Ok(mut rig) => {
                let pairs = rig.retargeter.pairs().len();
                let joints = rig.retargeter.joint_names().len();
                if let Some(c) = &self.current {
                    rig.clip = rig.retargeter.animate(&c.result.motion).ok();
                }
                self.info(format!("rig {}: {pairs} of its {joints} joints follow the motion", rig.path));
                self.rig = Some(rig);
            }
            Err(e) => self.error(e),
        }
    }

    fn rig_view(path: String, bytes: Vec<u8>, skeleton: &modi_motion::Skeleton) -> Result<RigView, String> {
        let retargeter = modi_motion::retarget::Retargeter::new(&bytes, &path, skeleton, &Default::default()).map_err(|e| e.to_string())?;
        Ok(RigView { path, bytes, retargeter, clip: None })
    }

    /// Removes the character rig.
    pub fn unload_rig(&mut self) {
        self.rig = None;
    }

    /// Exports the motion on screen on the loaded character (a `.glb`: the character with the motion added).
    pub fn export_on_rig(&mut self, path: &Path) {
        let (Some(c), Some(rig)) = (&self.current, &self.rig) else {
            self.error("load a character rig and a motion first");
            return;
        };
        let name = c.result.spec.a.describe().replace(' ', "_");
        let clip = modi_motion::Clip { name: &name, motion: &c.result.motion };
        let result = rig
            .retargeter
            .write_glb(&[clip])
            .map_err(|e| format!("{}: {e}", path.display()))
            .and_then(|(bytes, _)| modi::core::io::write_atomic(path, &bytes).map_err(|e| format!("{}: {e}", path.display())));
        match result {
            Ok(()) => self.info(format!("exported {} on {}", path.display(), rig.path)),
            Err(e) => self.error(e),
        }
    }

    /// Applies a worker reply.
    pub fn handle(&mut self, reply: Reply) {
        match reply {
            Reply::ModelLoaded { info, epoch, backend, note } => {
                let (d, n) = (info.meta.latent_dim, info.meta.n_latent);
                let seed = self.spec.a.seed().unwrap_or(0);
                self.spec = self.spec.adapted(d, n, seed);
                self.undo.clear();
                self.playback.set_clip(info.frames(), info.skeleton.fps);
                if self.loading_model.take().is_some() {
                    self.info(format!("loaded model {} ({})", info.meta.name, info.source));
                }
                // a loaded rig follows the new model's skeleton
                if let Some(rig) = self.rig.take() {
                    match Self::rig_view(rig.path.clone(), rig.bytes, &info.skeleton) {
                        Ok(r) => self.rig = Some(r),
                        Err(e) => self.error(format!("rig dropped: {e}")),
                    }
                }
                self.model = Some(*info);
                self.epoch = epoch;
                self.backend = backend;
                self.backend_note = note;
                self.current = None;
                self.gallery.result = None;
                self.regenerate();
                self.request_gallery();
            }
            Reply::Motion(r) => {
                if r.epoch != self.epoch {
                    return;
                }
                let latest = self.pending.is_some_and(|(id, _)| id == r.id);
                if latest {
                    self.pending = None;
                }
                let Some(m) = &self.model else { return };
                let n = m.skeleton.len();
                let roots = scene::roots(&r.positions, n);
                let ground = scene::ground_height(&m.skeleton, &r.positions);
                if self.current.is_none() {
                    self.camera.fixed_focus = Vec3::new(roots[0].x, ground + 0.9, roots[0].z);
                }
                self.timings.generate_ms.push(r.generate_ms);
                self.undrawn = Some((r.id, r.submitted));
                if let Some(rig) = &mut self.rig {
                    rig.clip = rig.retargeter.animate(&r.motion).ok();
                }
                self.current = Some(Current { result: *r, roots, ground });
            }
            Reply::Inverted(r) => {
                if r.epoch != self.epoch {
                    return;
                }
                self.edit(|s| {
                    s.a = LatentSource::WPlus(r.wplus.clone());
                    s.psi = 1.0;
                });
                self.info(format!(
                    "latent A = E({}) (first of {} windows; {}): normalised L2 {:.3}, mean joint error {:.0} mm",
                    r.path.display(),
                    r.windows,
                    r.mapping_note,
                    r.l2,
                    r.mean_error_mm
                ));
            }
            Reply::Gallery(g) => {
                if g.epoch == self.epoch && self.gallery.pending == Some(g.id) {
                    self.gallery.pending = None;
                    self.gallery.result = Some(*g);
                }
            }
            Reply::Error { what, message } => {
                if what.starts_with("loading model") {
                    self.loading_model = None;
                }
                if what.starts_with("generating") && !what.contains("gallery") {
                    self.pending = None;
                }
                if what.contains("gallery") {
                    self.gallery.pending = None;
                }
                self.error(format!("{what}: {message}"));
            }
        }
    }

    /// Called at the end of a UI frame that drew the current motion: records the latency of a fresh result.
    pub fn frame_drawn(&mut self, now: Instant) -> Option<f64> {
        let (_, submitted) = self.undrawn.take()?;
        let ms = now.duration_since(submitted).as_secs_f64() * 1e3;
        self.timings.latency_ms.push(ms);
        Some(ms)
    }

    /// Whether a generation is running or queued.
    pub fn busy(&self) -> bool {
        self.pending.is_some() || self.loading_model.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jobs(s: &mut AppState) -> Vec<MotionJob> {
        s.outbox
            .drain(..)
            .filter_map(|o| match o {
                Outgoing::Motion(j) => Some(j),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn edits_regenerate_and_undo_coalesces_drags() {
        let mut s = AppState::new(7);
        s.regenerate();
        assert!(jobs(&mut s).is_empty(), "no model, no job");
        let model = crate::model_info::random_model(1, &crate::model_info::DEV_CHANNELS).unwrap();
        s.model = Some(ModelInfo::new(model.meta.clone(), "r".into(), 0).unwrap());
        // a drag over 3 frames: 3 jobs, 1 undo step
        for psi in [0.9, 0.8, 0.7] {
            let before = s.spec.clone();
            s.spec.psi = psi;
            s.ui_changed(before, true);
        }
        s.end_interaction();
        let js = jobs(&mut s);
        assert_eq!(js.len(), 3);
        assert_eq!(js[2].spec.psi, 0.7);
        assert!(js[0].id < js[1].id && js[1].id < js[2].id);
        assert_eq!(s.undo.len(), 1);
        s.edit(|sp| sp.a = LatentSource::Seed(99));
        assert_eq!(s.undo.len(), 2);
        assert!(s.undo());
        assert_eq!(s.spec.a, LatentSource::Seed(7));
        assert_eq!(s.spec.psi, 0.7);
        assert!(s.undo());
        assert_eq!(s.spec.psi, 1.0);
        assert!(!s.undo());
        assert_eq!(jobs(&mut s).len(), 3, "edit + two undos regenerate");
        // an unchanged spec is not an edit
        s.edit(|_| {});
        assert!(jobs(&mut s).is_empty());
    }

    #[test]
    fn bad_latent_file_keeps_state() {
        let mut s = AppState::new(3);
        let model = crate::model_info::random_model(1, &crate::model_info::DEV_CHANNELS).unwrap();
        s.model = Some(ModelInfo::new(model.meta.clone(), "r".into(), 0).unwrap());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("corrupt.npy");
        std::fs::write(&p, b"\x93NUMPY\x01\x00garbage").unwrap();
        let before = s.spec.clone();
        s.load_latent(&p);
        assert_eq!(s.spec, before);
        assert!(s.undo.is_empty());
        assert!(s.messages.last().unwrap().error && s.messages.last().unwrap().text.contains("corrupt.npy"));
        s.export(&dir.path().join("x.glb"));
        assert!(s.messages.last().unwrap().text.contains("no motion"));
    }

    #[test]
    fn summary_hand_values() {
        let s = summary(&[4.0, 1.0, 3.0, 2.0, 10.0]).unwrap();
        assert_eq!((s.n, s.mean, s.p50, s.max), (5, 4.0, 3.0, 10.0));
        assert_eq!(s.p95, 10.0);
        assert!(summary(&[]).is_none());
    }
}
