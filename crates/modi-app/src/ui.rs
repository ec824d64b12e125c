//! The egui UI: panels that read and mutate [`AppState`]. No logic lives here beyond turning widget input into
//! state calls; the viewport hands its [`Scene`] to the wgpu paint callback ([`Gfx::Wgpu`]) or, on the glow
//! renderer and in display-less UI tests, projects it with the egui painter ([`Gfx::Painter`]).

use std::path::PathBuf;

use eframe::egui::{self, Color32, Pos2, Rect, RichText, Sense, Stroke, Vec2};
use glam::Vec3;

use crate::camera::OrbitCamera;
use crate::latent::{LatentSource, LatentSpec, Space};
use crate::scene::{self, Scene, Style, Uniforms};
use crate::state::{AppState, summary};

/// How the 3D viewport is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gfx {
    /// Through the wgpu paint callback (the normal case).
    Wgpu,
    /// Projected with the egui painter (glow renderer, tests).
    Painter,
}

/// View options that are not part of the latent.
#[derive(Clone, Debug)]
pub struct ViewOptions {
    pub show_trajectory: bool,
    pub show_gallery: bool,
    /// Where the 3D viewport was drawn last frame, points.
    pub last_viewport: Option<Rect>,
}

impl Default for ViewOptions {
    fn default() -> Self {
        ViewOptions { show_trajectory: true, show_gallery: true, last_viewport: None }
    }
}

/// Deferred button actions (applied after the frame's slider changes were recorded).
enum Action {
    RandomA,
    RandomB,
    Swap,
    Undo,
    UseSeedA,
    Pick(usize),
    Gallery,
    LoadModel(PathBuf),
    Export(PathBuf),
    SaveLatent(PathBuf),
    LoadLatent(PathBuf),
    InvertIntoA(PathBuf),
    LoadRig(PathBuf),
    UnloadRig,
    ExportOnRig(PathBuf),
}

fn colour(c: [f32; 4]) -> Color32 {
    Color32::from_rgb((c[0] * 255.0) as u8, (c[1] * 255.0) as u8, (c[2] * 255.0) as u8)
}

const NO_FILE: &str = "no file chosen (if no dialog opened, this desktop has no file-dialog portal: type the path)";

/// Opens a native file dialog; `None` when cancelled or when no dialog service is available.
fn pick_file(save: bool, filters: &[(&str, &[&str])]) -> Option<PathBuf> {
    let mut d = rfd::FileDialog::new();
    for (name, ext) in filters {
        d = d.add_filter(*name, ext);
    }
    if save { d.save_file() } else { d.pick_file() }
}

/// Draws the whole app into `ui`.
pub fn app_ui(ui: &mut egui::Ui, state: &mut AppState, view: &mut ViewOptions, gfx: Gfx) {
    let mut actions = Vec::new();
    let mut spec = state.spec.clone();

    egui::Panel::top("top").show(ui, |ui| {
        ui.horizontal(|ui| {
            ui.heading("MoDi");
            match &state.model {
                Some(m) => ui.label(format!("{} · {} joints · {} frames", m.meta.name, m.skeleton.len(), m.frames())),
                None => ui.label("no model"),
            };
            if state.busy() {
                ui.spinner();
            }
            ui.separator();
            if ui.add_enabled(!state.undo.is_empty(), egui::Button::new(format!("Undo ({})", state.undo.len()))).clicked() {
                actions.push(Action::Undo);
            }
            ui.checkbox(&mut view.show_gallery, "gallery");
        });
    });

    egui::Panel::bottom("status").show(ui, |ui| status_bar(ui, state));
    egui::Panel::bottom("timeline").show(ui, |ui| timeline(ui, state));
    egui::Panel::left("latent").default_size(300.0).max_size(420.0).show(ui, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| {
            latent_panel(ui, state, &mut spec, &mut actions);
            if view.show_gallery {
                ui.separator();
                gallery_panel(ui, state, &mut actions);
            }
        });
    });
    egui::Panel::right("info").default_size(320.0).max_size(420.0).show(ui, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| info_panel(ui, state, &mut actions));
    });
    egui::CentralPanel::default().show(ui, |ui| viewport(ui, state, view, gfx));

    // Slider / field changes first (live regeneration, one undo step per drag), then button actions.
    if spec != state.spec {
        let before = std::mem::replace(&mut state.spec, spec);
        let held = ui.input(|i| i.pointer.any_down());
        state.ui_changed(before, held);
    } else if !ui.input(|i| i.pointer.any_down()) {
        state.end_interaction();
    }
    for a in actions {
        match a {
            Action::RandomA => state.random_a(),
            Action::RandomB => state.random_b(),
            Action::Swap => state.edit(|s| std::mem::swap(&mut s.a, &mut s.b)),
            Action::Undo => {
                state.undo();
            }
            Action::UseSeedA => {
                let seed = state.gallery.first_seed;
                state.edit(|s| s.a = LatentSource::Seed(seed));
            }
            Action::Pick(k) => state.pick_gallery(k),
            Action::Gallery => state.request_gallery(),
            Action::LoadModel(p) => state.load_model_path(&p),
            Action::Export(p) => state.export(&p),
            Action::SaveLatent(p) => state.save_latent(&p),
            Action::LoadLatent(p) => state.load_latent(&p),
            Action::InvertIntoA(p) => state.invert_into_a(&p),
            Action::LoadRig(p) => state.load_rig(&p),
            Action::UnloadRig => state.unload_rig(),
            Action::ExportOnRig(p) => state.export_on_rig(&p),
        }
    }
}

fn seed_row(ui: &mut egui::Ui, label: &str, src: &mut LatentSource, random: bool) -> bool {
    let mut clicked_random = false;
    ui.horizontal(|ui| {
        ui.label(label);
        match src {
            LatentSource::Seed(s) => {
                ui.add(egui::DragValue::new(s).range(0..=u32::MAX as u64).speed(0.2));
            }
            other => {
                ui.label(RichText::new(other.describe()).italics());
            }
        }
        if random && ui.button("random").on_hover_text("a new random seed").clicked() {
            clicked_random = true;
        }
    });
    clicked_random
}

fn latent_panel(ui: &mut egui::Ui, state: &AppState, spec: &mut LatentSpec, actions: &mut Vec<Action>) {
    ui.heading("Latent");
    let n = state.model.as_ref().map(|m| m.meta.n_latent).unwrap_or(spec.row_blend.len());
    if seed_row(ui, "A  seed", &mut spec.a, true) {
        actions.push(Action::RandomA);
    }
    if spec.a.seed().is_none() && ui.small_button("use a seed for A").clicked() {
        actions.push(Action::UseSeedA);
    }
    if seed_row(ui, "B  seed", &mut spec.b, true) {
        actions.push(Action::RandomB);
    }
    if ui.small_button("swap A and B").clicked() {
        actions.push(Action::Swap);
    }
    ui.add(egui::Slider::new(&mut spec.psi, 0.0..=1.5).text("ψ truncation").fixed_decimals(2));
    ui.horizontal(|ui| {
        ui.label("blend in");
        ui.radio_value(&mut spec.space, Space::W, "W").on_hover_text("one A → B weight for every layer");
        ui.radio_value(&mut spec.space, Space::WPlus, "W+").on_hover_text("one A → B weight per W+ row (layer)");
    });
    ui.checkbox(&mut spec.mixing, "style mixing (coarse from A, fine from B)");
    ui.add_enabled(spec.mixing, egui::Slider::new(&mut spec.inject_index, 1..=n.saturating_sub(1).max(1)).text("inject index"));
    ui.add_enabled_ui(!spec.mixing, |ui| match spec.space {
        Space::W => {
            ui.add(egui::Slider::new(&mut spec.blend, 0.0..=1.0).text("A to B"));
        }
        Space::WPlus => {
            let rows = state.model.as_ref().map(|m| m.row_layers()).unwrap_or_default();
            spec.row_blend.resize(n, 0.0);
            for (r, layers) in rows.iter().enumerate() {
                if layers.is_empty() {
                    continue;
                }
                ui.add(egui::Slider::new(&mut spec.row_blend[r], 0.0..=1.0).text(format!("row {r}: {}", layers.join(", "))));
            }
        }
    });
    ui.separator();
    ui.label(RichText::new(format!("latent file: {} (path in Files)", state.paths.latent)).weak());
    latent_file_row(ui, state, actions);
}

fn latent_file_row(ui: &mut egui::Ui, state: &AppState, actions: &mut Vec<Action>) {
    // The path field itself is edited in the info panel's file section; these buttons act on it.
    ui.horizontal(|ui| {
        if ui.button("save W+").on_hover_text("saves the W+ of the motion on screen (after ψ)").clicked() {
            actions.push(Action::SaveLatent(PathBuf::from(&state.paths.latent)));
        }
        if ui.button("load into A").on_hover_text("a z (d) or W+ (n_latent, d) float32 .npy").clicked() {
            actions.push(Action::LoadLatent(PathBuf::from(&state.paths.latent)));
        }
    });
}

fn gallery_panel(ui: &mut egui::Ui, state: &mut AppState, actions: &mut Vec<Action>) {
    ui.heading("Gallery");
    ui.horizontal(|ui| {
        ui.label("seeds from");
        let r1 = ui.add(egui::DragValue::new(&mut state.gallery.first_seed).range(0..=u32::MAX as u64));
        let r2 = ui.add(egui::Slider::new(&mut state.gallery.count, 1..=16).text("samples"));
        if r1.drag_stopped() || r1.lost_focus() || r2.drag_stopped() {
            actions.push(Action::Gallery);
        }
    });
    ui.horizontal(|ui| {
        if ui.button("< prev").clicked() {
            state.gallery.first_seed = state.gallery.first_seed.saturating_sub(state.gallery.count as u64);
            actions.push(Action::Gallery);
        }
        if ui.button("next >").clicked() {
            state.gallery.first_seed += state.gallery.count as u64;
            actions.push(Action::Gallery);
        }
        if ui.button("refresh").clicked() {
            actions.push(Action::Gallery);
        }
        if state.gallery.pending.is_some() {
            ui.spinner();
        }
    });
    let (Some(g), Some(m)) = (&state.gallery.result, &state.model) else {
        ui.label("(generating...)");
        return;
    };
    let n = m.skeleton.len();
    let frame_f = state.playback.frame_f();
    let current_seed = state.spec.a.seed();
    let size = Vec2::splat(((ui.available_width() - 16.0) / 3.0).clamp(60.0, 120.0));
    let style = Style::default();
    egui::Grid::new("gallery").spacing([4.0, 4.0]).show(ui, |ui| {
        for (k, pos) in g.positions.iter().enumerate() {
            let (rect, resp) = ui.allocate_exact_size(size, Sense::click());
            let selected = current_seed == Some(g.seeds[k]);
            let painter = ui.painter_at(rect);
            painter.rect_filled(rect, 4.0, colour(style.background));
            let pose = scene::pose_at(pos, n, frame_f);
            let contacts = scene::contacts_at(&g.contacts[k], m.skeleton.foot_joints.len(), frame_f as usize);
            let ground = scene::ground_height(&m.skeleton, pos);
            let cam = OrbitCamera { distance: 3.2, ..Default::default() };
            let focus = cam.focus(pose[0], ground);
            let vp = cam.view_proj(focus, 1.0);
            let caps = scene::character(&m.skeleton, &pose, &contacts, &scene::bone_radii(&m.skeleton), &style);
            paint_capsules(&painter, rect, vp, &caps, 0.6);
            let label_col = if selected { Color32::YELLOW } else { Color32::LIGHT_GRAY };
            painter.text(
                rect.left_bottom() + egui::vec2(4.0, -4.0),
                egui::Align2::LEFT_BOTTOM,
                format!("{}", g.seeds[k]),
                egui::FontId::monospace(11.0),
                label_col,
            );
            if selected {
                painter.rect_stroke(rect, 4.0, Stroke::new(2.0, Color32::YELLOW), egui::StrokeKind::Inside);
            } else if resp.hovered() {
                painter.rect_stroke(rect, 4.0, Stroke::new(1.0, Color32::GRAY), egui::StrokeKind::Inside);
            }
            if resp.on_hover_text(format!("seed {}: click to use as latent A", g.seeds[k])).clicked() {
                actions.push(Action::Pick(k));
            }
            if k % 3 == 2 {
                ui.end_row();
            }
        }
    });
}

/// Draws capsules as thick projected segments (painter fallback and thumbnails), far ones first.
fn paint_capsules(painter: &egui::Painter, rect: Rect, vp: glam::Mat4, caps: &[scene::Capsule], scale: f32) {
    let origin = [rect.left(), rect.top()];
    let size = [rect.width(), rect.height()];
    let focal = rect.height() * 0.5 / (OrbitCamera::default().fov_y * 0.5).tan();
    let mut items: Vec<(f32, Pos2, Pos2, f32, Color32)> = caps
        .iter()
        .filter_map(|c| {
            let (a, b) = (Vec3::from_array(c.a), Vec3::from_array(c.b));
            let pa = scene::project(vp, origin, size, a)?;
            let pb = scene::project(vp, origin, size, b)?;
            let w = (vp * ((a + b) * 0.5).extend(1.0)).w.max(0.1);
            let width = (2.0 * c.radius * focal / w * scale.max(0.1) / 0.6).max(1.5);
            Some((w, Pos2::new(pa[0], pa[1]), Pos2::new(pb[0], pb[1]), width, colour(c.colour)))
        })
        .collect();
    items.sort_by(|x, y| y.0.total_cmp(&x.0));
    for (_, a, b, w, c) in items {
        if a.distance(b) < 0.5 {
            painter.circle_filled(a, w * 0.5, c);
        } else {
            painter.line_segment([a, b], Stroke::new(w, c));
            painter.circle_filled(a, w * 0.5, c);
            painter.circle_filled(b, w * 0.5, c);
        }
    }
}

/// The scene of the current frame for a viewport of `aspect`.
pub fn build_scene(state: &AppState, view: &ViewOptions, aspect: f32) -> Scene {
    let style = Style::default();
    let (Some(m), Some(c)) = (&state.model, &state.current) else {
        let focus = state.camera.focus(Vec3::ZERO, 0.0);
        return Scene {
            uniforms: Uniforms::new(state.camera.view_proj(focus, aspect), state.camera.eye(focus)),
            capsules: Vec::new(),
            lines: scene::ground_grid(focus, 0.0, 10, &style),
            background: style.background,
        };
    };
    let n = m.skeleton.len();
    let frame_f = state.playback.frame_f();
    let frame = state.playback.frame();
    let pose = scene::pose_at(&c.result.positions, n, frame_f);
    let contacts = scene::contacts_at(&c.result.motion.contacts, m.skeleton.foot_joints.len(), frame);
    let focus = state.camera.focus(pose[0], c.ground);
    let mut lines = scene::ground_grid(Vec3::new(focus.x, c.ground, focus.z), c.ground, 10, &style);
    if view.show_trajectory {
        lines.extend(scene::trajectory(&c.roots, c.ground, frame, &style));
    }
    let mut capsules = scene::character(&m.skeleton, &pose, &contacts, &scene::bone_radii(&m.skeleton), &style);
    if let Some(rig) = &state.rig
        && let Some(clip) = &rig.clip
    {
        // the character rig walks beside the model's skeleton, 1.2 of its heights to the side
        let parents = rig.retargeter.joint_parents();
        let h = rig.retargeter.rig_height();
        let rig_pose = scene::pose_at(&clip.joint_positions, parents.len(), frame_f);
        capsules.extend(scene::rig_bones(parents, &rig_pose, Vec3::new(1.2 * h.max(1.0), 0.0, 0.0), 0.012 * h, &style));
    }
    Scene { uniforms: Uniforms::new(state.camera.view_proj(focus, aspect), state.camera.eye(focus)), capsules, lines, background: style.background }
}

fn viewport(ui: &mut egui::Ui, state: &mut AppState, view: &mut ViewOptions, gfx: Gfx) {
    ui.horizontal(|ui| {
        ui.checkbox(&mut state.camera.follow, "follow root");
        ui.checkbox(&mut view.show_trajectory, "trajectory");
        if ui.button("reset view").clicked() {
            let follow = state.camera.follow;
            let fixed = state.camera.fixed_focus;
            state.camera = OrbitCamera { follow, fixed_focus: fixed, ..Default::default() };
        }
        ui.label(RichText::new("drag: orbit · right/shift-drag: pan · scroll: zoom").weak());
    });
    let (rect, resp) = ui.allocate_exact_size(ui.available_size(), Sense::click_and_drag());
    view.last_viewport = Some(rect);
    let shift = ui.input(|i| i.modifiers.shift);
    if resp.dragged_by(egui::PointerButton::Secondary)
        || resp.dragged_by(egui::PointerButton::Middle)
        || (shift && resp.dragged_by(egui::PointerButton::Primary))
    {
        let d = resp.drag_delta();
        state.camera.pan_by(d.x, d.y, rect.height());
    } else if resp.dragged_by(egui::PointerButton::Primary) {
        let d = resp.drag_delta();
        state.camera.orbit(d.x, d.y);
    }
    if resp.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if scroll != 0.0 {
            state.camera.zoom(scroll);
        }
    }
    if resp.double_clicked() {
        state.camera.pan = Vec3::ZERO;
    }
    let scene = build_scene(state, view, rect.width() / rect.height().max(1.0));
    let painter = ui.painter_at(rect);
    match gfx {
        Gfx::Wgpu => crate::render::paint_viewport(&painter, rect, ui.ctx().pixels_per_point(), scene),
        Gfx::Painter => {
            painter.rect_filled(rect, 0.0, colour(scene.background));
            let vp = glam::Mat4::from_cols_array_2d(&scene.uniforms.view_proj);
            let (o, s) = ([rect.left(), rect.top()], [rect.width(), rect.height()]);
            for l in scene.lines.chunks_exact(2) {
                let (a, b) = (Vec3::new(l[0].pos[0], l[0].pos[1], l[0].pos[2]), Vec3::new(l[1].pos[0], l[1].pos[1], l[1].pos[2]));
                if let (Some(pa), Some(pb)) = (scene::project(vp, o, s, a), scene::project(vp, o, s, b)) {
                    painter.line_segment([Pos2::new(pa[0], pa[1]), Pos2::new(pb[0], pb[1])], Stroke::new(1.0, colour(l[0].colour)));
                }
            }
            paint_capsules(&painter, rect, vp, &scene.capsules, 0.6);
        }
    }
    if state.current.is_none() {
        painter.text(rect.center(), egui::Align2::CENTER_CENTER, "generating...", egui::FontId::proportional(20.0), Color32::LIGHT_GRAY);
    }
}

fn timeline(ui: &mut egui::Ui, state: &mut AppState) {
    let pb = &mut state.playback;
    ui.horizontal(|ui| {
        if ui.button("|<").on_hover_text("first frame").clicked() {
            pb.set_frame(0);
        }
        if ui.button(if pb.playing { "pause" } else { "play" }).clicked() {
            pb.toggle();
        }
        if ui.button(">|").on_hover_text("next frame").clicked() {
            pb.playing = false;
            let k = pb.frame() + 1;
            pb.set_frame(k);
        }
        ui.checkbox(&mut pb.looping, "loop");
        ui.add(egui::Slider::new(&mut pb.speed, 0.1..=4.0).logarithmic(true).text("speed").fixed_decimals(2));
        ui.separator();
        ui.monospace(pb.counter());
    });
    // 1-based, like the frame counter
    let mut frame = pb.frame() + 1;
    let w = ui.available_width();
    ui.spacing_mut().slider_width = (w - 80.0).max(100.0);
    if ui.add(egui::Slider::new(&mut frame, 1..=pb.frames).text("frame")).changed() {
        pb.playing = false;
        pb.set_frame(frame.saturating_sub(1));
    }
    // contact tracks: one row per foot, red where the generated label says contact
    let Some(m) = &state.model else { return };
    let feet: Vec<String> = m.skeleton.foot_joints.iter().map(|&j| m.skeleton.joint_names[j].clone()).collect();
    let contacts = state.current.as_ref().map(|c| c.result.motion.contacts.clone());
    for (f, name) in feet.iter().enumerate() {
        ui.horizontal(|ui| {
            ui.add_sized([90.0, 14.0], egui::Label::new(RichText::new(name).small()));
            let (rect, resp) = ui.allocate_exact_size(egui::vec2(ui.available_width() - 8.0, 14.0), Sense::click_and_drag());
            let painter = ui.painter_at(rect);
            painter.rect_filled(rect, 2.0, Color32::from_gray(40));
            let frames = pb.frames.max(1);
            let fw = rect.width() / frames as f32;
            if let Some(c) = &contacts {
                let nf = feet.len();
                for t in 0..frames {
                    if c.get(t * nf + f).is_some_and(|&v| v > 0.5) {
                        let x = rect.left() + t as f32 * fw;
                        painter.rect_filled(
                            Rect::from_min_max(Pos2::new(x, rect.top()), Pos2::new(x + fw, rect.bottom())),
                            0.0,
                            Color32::from_rgb(220, 50, 50),
                        );
                    }
                }
            }
            let x = rect.left() + (pb.frame_f() + 0.5) * fw;
            painter.line_segment([Pos2::new(x, rect.top()), Pos2::new(x, rect.bottom())], Stroke::new(2.0, Color32::WHITE));
            if let Some(p) = resp.interact_pointer_pos() {
                pb.playing = false;
                pb.set_frame(((p.x - rect.left()) / fw).floor().max(0.0) as usize);
            }
            resp.on_hover_text(format!("{name} contact labels (red = contact); click to scrub"));
        });
    }
}

fn info_panel(ui: &mut egui::Ui, state: &mut AppState, actions: &mut Vec<Action>) {
    ui.heading("Files");
    ui.label("model (.safetensors)");
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut state.paths.model).desired_width(170.0).hint_text("path/to/model.safetensors"));
        if ui.button("browse").on_hover_text("native file dialog").clicked() {
            match pick_file(false, &[("MoDi model", &["safetensors"])]) {
                Some(p) => {
                    state.paths.model = p.display().to_string();
                    actions.push(Action::LoadModel(p));
                }
                None => state.info(NO_FILE),
            }
        }
        if ui.button("load").clicked() {
            actions.push(Action::LoadModel(PathBuf::from(&state.paths.model)));
        }
    });
    if let Some(p) = &state.loading_model {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(format!("loading {p}"));
        });
    }
    ui.label("export motion (.glb .gltf .bvh .npy)");
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut state.paths.export).desired_width(170.0));
        if ui.button("browse").clicked() {
            match pick_file(true, &[("glTF binary", &["glb"]), ("BVH", &["bvh"]), ("NumPy", &["npy"])]) {
                Some(p) => state.paths.export = p.display().to_string(),
                None => state.info(NO_FILE),
            }
        }
        if ui.button("export").clicked() {
            actions.push(Action::Export(PathBuf::from(&state.paths.export)));
        }
    });
    ui.horizontal(|ui| {
        for ext in ["glb", "bvh", "npy"] {
            if ui.small_button(format!(".{ext}")).on_hover_text(format!("switch the export path to .{ext}")).clicked() {
                state.paths.export = PathBuf::from(&state.paths.export).with_extension(ext).display().to_string();
            }
        }
    });
    ui.label("character rig (.glb with a skin)");
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut state.paths.rig).desired_width(170.0).hint_text("path/to/character.glb"));
        if ui.button("browse").on_hover_text("native file dialog").clicked() {
            match pick_file(false, &[("glTF binary", &["glb"])]) {
                Some(p) => {
                    state.paths.rig = p.display().to_string();
                    actions.push(Action::LoadRig(p));
                }
                None => state.info(NO_FILE),
            }
        }
        if ui.button("load").on_hover_text("retarget the motion onto this character and show it beside").clicked() {
            actions.push(Action::LoadRig(PathBuf::from(&state.paths.rig)));
        }
    });
    if let Some(rig) = &state.rig {
        let pairs = rig.retargeter.pairs();
        ui.label(format!("{}: {} of {} joints follow the motion", rig.path, pairs.len(), rig.retargeter.joint_names().len()))
            .on_hover_text(pairs.iter().map(|p| format!("{} <- {}", p.rig_joint, p.motion_joint)).collect::<Vec<_>>().join("\n"));
        ui.horizontal(|ui| {
            if ui.button("export on rig").on_hover_text("the character with this motion added, next to the export path").clicked() {
                let p = PathBuf::from(&state.paths.export);
                let stem = p.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "motion".into());
                actions.push(Action::ExportOnRig(p.with_file_name(format!("{stem}_on_rig.glb"))));
            }
            if ui.button("remove rig").clicked() {
                actions.push(Action::UnloadRig);
            }
        });
    }
    ui.label("latent (.npy)");
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut state.paths.latent).desired_width(170.0));
        if ui.button("browse").clicked() {
            match pick_file(false, &[("NumPy", &["npy"])]) {
                Some(p) => state.paths.latent = p.display().to_string(),
                None => state.info(NO_FILE),
            }
        }
    });
    latent_file_row(ui, state, actions);
    ui.label("motion to invert (.bvh, .glb, normalised .npy)");
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut state.paths.invert).desired_width(170.0).hint_text("path/to/mocap.bvh"));
        if ui.button("browse").clicked() {
            match pick_file(false, &[("BVH", &["bvh"]), ("glTF binary (first animation)", &["glb"]), ("NumPy", &["npy"])]) {
                Some(p) => state.paths.invert = p.display().to_string(),
                None => state.info(NO_FILE),
            }
        }
    });
    let has_encoder = state.model.as_ref().is_some_and(|m| m.meta.encoder.is_some());
    let button = ui
        .add_enabled(has_encoder, egui::Button::new("invert into A"))
        .on_hover_text("E(x) of the motion's first window becomes latent A (G(E(x)) is shown); needs a model with an encoder")
        .on_disabled_hover_text("this model has no encoder (docs/MODEL_FORMAT.md §6)");
    if button.clicked() {
        actions.push(Action::InvertIntoA(PathBuf::from(&state.paths.invert)));
    }

    ui.separator();
    ui.heading("Motion statistics");
    match state.current.as_ref().map(|c| &c.result.stats) {
        None => {
            ui.label("(no motion yet)");
        }
        Some(Err(e)) => {
            ui.colored_label(Color32::RED, e);
        }
        Some(Ok(s)) => {
            egui::Grid::new("stats").striped(true).show(ui, |ui| {
                let mut row = |k: &str, v: String| {
                    ui.label(k);
                    ui.monospace(v);
                    ui.end_row();
                };
                row(
                    "foot skating",
                    format!("{:.1} % ({} / {} low foot-frames)", s.foot_skating_ratio * 100.0, s.foot_skating_frames, s.foot_low_frames),
                );
                row("contact agreement", s.contact_agreement.map(|a| format!("{:.1} %", a * 100.0)).unwrap_or("-".into()));
                row("mean jerk", s.mean_jerk_mps3.map(|j| format!("{j:.1} m/s³")).unwrap_or("-".into()));
                row("bone-length drift", format!("{:.2e} m", s.bone_length_drift_m));
                row("non-unit quats", format!("{} (max |‖q‖−1| {:.3})", s.non_unit_quats, s.max_quat_norm_error));
                row("quat sign flips", format!("{}", s.quat_sign_flips));
            });
        }
    }
    if let Some(c) = &state.current {
        ui.label(RichText::new(format!("{} · generated in {:.1} ms", c.result.spec.a.describe(), c.result.generate_ms)).weak());
    }

    ui.separator();
    if let Some(m) = &state.model {
        egui::CollapsingHeader::new("Model card").default_open(true).show(ui, |ui| {
            for (k, v) in m.card() {
                // long provenance values (training configs) are cut; the full text is on hover
                let short: String = if v.chars().count() > 90 { v.chars().take(90).chain("…".chars()).collect() } else { v.clone() };
                ui.horizontal_wrapped(|ui| {
                    ui.label(RichText::new(format!("{k}:")).strong());
                    ui.label(short).on_hover_text(v);
                });
            }
        });
        egui::CollapsingHeader::new("Architecture").default_open(false).show(ui, |ui| {
            for l in m.architecture() {
                ui.monospace(l);
            }
        });
    }
}

fn status_bar(ui: &mut egui::Ui, state: &AppState) {
    ui.horizontal(|ui| {
        ui.label(format!("generator: {}", state.backend));
        if let Some(n) = &state.backend_note {
            ui.label(RichText::new(format!("({n})")).weak());
        }
        ui.separator();
        ui.label(format!("drawing: {}", state.renderer));
        ui.separator();
        if let Some(l) = state.timings.latency_ms.last() {
            ui.label(format!("latent to screen {l:.0} ms"));
        }
        let recent = &state.timings.frame_ms[state.timings.frame_ms.len().saturating_sub(60)..];
        if let Some(s) = summary(recent) {
            ui.label(format!("frame {:.1} ms ({:.0} fps)", s.mean, 1000.0 / s.mean.max(1e-3)));
        }
    });
    if let Some(m) = state.messages.last() {
        let c = if m.error { Color32::from_rgb(255, 110, 110) } else { Color32::LIGHT_GREEN };
        ui.colored_label(c, &m.text);
    }
}
