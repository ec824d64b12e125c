//! modi-app: the MoDi desktop app, as a library so its logic is testable without a display.
//!
//! - [`state`]: all app state and logic (latent spec + undo, current motion, playback, gallery, files, timings);
//! - [`latent`]: the edited latent (A/B sources, ψ, W / W+ blending, style mixing) and its W+ composition;
//! - [`worker`]: the generator thread (latest request only), decoding, FK and statistics;
//! - [`model_info`]: skeleton / codec / model card of the loaded model;
//! - [`playback`], [`camera`], [`scene`]: timeline, orbit camera, the viewport's scene as plain data;
//! - [`files`]: exports and latent files;
//! - [`render`]: the wgpu paint callback drawing the scene; [`ui`]: the egui panels; [`app`]: the eframe app and
//!   the headless screenshot / measurement scripts.

pub mod app;
pub mod camera;
pub mod files;
pub mod latent;
pub mod model_info;
pub mod playback;
pub mod render;
pub mod scene;
pub mod state;
pub mod ui;
pub mod worker;
