//! App logic without a display: the generator worker against a direct `modi::Generator` oracle (slider → latent →
//! regenerate), "latest request only", bad model files, and UI interactions through egui_kittest (buttons → state →
//! jobs, undo).

use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use modi::{BackendChoice, Generator, Latents, Mix, Request, Truncation};
use modi_app::latent::{LatentSource, LatentSpec, Space};
use modi_app::model_info::{DEV_CHANNELS, random_model};
use modi_app::state::{AppState, Outgoing};
use modi_app::ui::{self, Gfx, ViewOptions};
use modi_app::worker::{BackendPlan, ModelSource, MotionJob, MotionResult, Reply, Worker};

const WAIT: Duration = Duration::from_secs(120);

fn worker_with_model(seed: u64) -> (Worker, u64, modi_app::model_info::ModelInfo) {
    let w = Worker::spawn(BackendPlan::Cpu { reason: "test".into() }, Box::new(|| {}));
    w.load_model(ModelSource::Loaded(Box::new(random_model(seed, &DEV_CHANNELS).unwrap()), "random".into()));
    match w.recv_timeout(WAIT) {
        Some(Reply::ModelLoaded { info, epoch, .. }) => (w, epoch, *info),
        _ => panic!("model did not load"),
    }
}

fn wait_motion(w: &Worker, id: u64) -> MotionResult {
    let t0 = Instant::now();
    while t0.elapsed() < WAIT {
        match w.recv_timeout(WAIT) {
            Some(Reply::Motion(r)) if r.id == id => return *r,
            Some(Reply::Error { what, message }) => panic!("{what}: {message}"),
            _ => {}
        }
    }
    panic!("no reply for job {id}");
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// The worker's W-space blend, W+ rows and style mixing give the motions the generator computes from its own
/// latent paths (Latents::W with a lerped w, Latents::Z with Mix, Latents::WPlus built by hand).
#[test]
fn worker_latents_match_generator_oracle() {
    let (w, epoch, info) = worker_with_model(11);
    let mut oracle = Generator::new(random_model(11, &DEV_CHANNELS).unwrap(), BackendChoice::Cpu).unwrap();
    let (d, n) = (info.meta.latent_dim, info.meta.n_latent);
    let za = oracle.z_for_seeds(5, 1);
    let zb = oracle.z_for_seeds(9, 1);
    let wa = oracle.map(&za, 1).unwrap();
    let wb = oracle.map(&zb, 1).unwrap();
    let mean = oracle.mean_latent().unwrap();

    // 1. W blend t = 0.3 with truncation psi = 0.7
    let mut spec = LatentSpec::new(5, n);
    spec.b = LatentSource::Seed(9);
    spec.blend = 0.3;
    spec.psi = 0.7;
    w.submit(MotionJob { id: 1, epoch, spec: spec.clone(), submitted: Instant::now() });
    let got = wait_motion(&w, 1);
    let lerp: Vec<f32> = wa.iter().zip(&wb).map(|(a, b)| a + 0.3 * (b - a)).collect();
    let want = oracle
        .generate(&Request {
            latents: Latents::W { w: lerp, mix: None },
            batch: 1,
            truncation: Some(Truncation { psi: 0.7, mean: mean.clone() }),
            sub_motions: false,
        })
        .unwrap();
    let e1 = max_abs_diff(&got.tensor, &want.motion);
    // the mean latent is accumulated in other batch sizes by the worker: equal up to float rounding
    let e1w = max_abs_diff(&got.wplus, &want.wplus);
    assert!(e1 < 1e-4 && e1w < 1e-5, "W blend: motion err {e1}, W+ err {e1w}");

    // 2. style mixing at inject index 5, no truncation: exactly the generator's own Mix path
    let mut spec2 = spec.clone();
    spec2.psi = 1.0;
    spec2.mixing = true;
    spec2.inject_index = 5;
    w.submit(MotionJob { id: 2, epoch, spec: spec2, submitted: Instant::now() });
    let got = wait_motion(&w, 2);
    let want = oracle
        .generate(&Request {
            latents: Latents::Z { z: za.clone(), mix: Some(Mix { other: zb.clone(), inject_index: 5 }) },
            batch: 1,
            truncation: None,
            sub_motions: false,
        })
        .unwrap();
    let e2 = max_abs_diff(&got.tensor, &want.motion);
    assert!(e2 <= 1e-6, "mixing: err {e2}");
    assert_eq!(got.wplus, want.wplus, "mixing W+ rows are copies of w_A / w_B");

    // 3. W+ rows: per-row weights, oracle builds the W+ by hand
    let mut spec3 = LatentSpec::new(5, n);
    spec3.b = LatentSource::Seed(9);
    spec3.space = Space::WPlus;
    spec3.row_blend = (0..n).map(|r| r as f32 / (n - 1) as f32).collect();
    w.submit(MotionJob { id: 3, epoch, spec: spec3.clone(), submitted: Instant::now() });
    let got = wait_motion(&w, 3);
    let mut wp = Vec::with_capacity(n * d);
    for r in 0..n {
        let t = r as f32 / (n - 1) as f32;
        wp.extend(wa.iter().zip(&wb).map(|(a, b)| a + t * (b - a)));
    }
    let want = oracle.generate(&Request { latents: Latents::WPlus(wp), batch: 1, truncation: None, sub_motions: false }).unwrap();
    let e3 = max_abs_diff(&got.tensor, &want.motion);
    assert!(e3 <= 1e-6, "W+ rows: err {e3}");
    // decoded motion / FK are those of modi-motion on the returned tensor, placed on the floor like every export
    let mut m = info.codec.decode(&got.tensor, 1, info.frames()).unwrap().remove(0);
    modi_motion::pose::place_on_ground(&info.skeleton, &mut m).unwrap();
    assert_eq!(got.positions, modi_motion::fk_positions(&info.skeleton, &m).unwrap());
    assert_eq!(got.motion, m);
    assert_eq!(got.positions.len(), info.frames() * 20);
    assert!(got.stats.is_ok());
    eprintln!("oracle errors: W blend {e1:.2e} (W+ {e1w:.2e}), mixing {e2:.2e}, W+ rows {e3:.2e}");
}

/// Submitting faster than the worker generates keeps only the latest request: fewer replies than jobs, and the
/// last reply is the last job.
#[test]
fn worker_keeps_latest_request_only() {
    let (w, epoch, info) = worker_with_model(2);
    let n = info.meta.n_latent;
    for id in 1..=30u64 {
        let mut spec = LatentSpec::new(1, n);
        spec.blend = id as f32 / 30.0;
        w.submit(MotionJob { id, epoch, spec, submitted: Instant::now() });
    }
    let mut ids = Vec::new();
    let t0 = Instant::now();
    while !ids.contains(&30) && t0.elapsed() < WAIT {
        if let Some(Reply::Motion(r)) = w.recv_timeout(WAIT) {
            ids.push(r.id);
        }
    }
    assert_eq!(ids.last(), Some(&30));
    assert!(ids.len() < 30, "replies: {ids:?}");
    assert!(ids.windows(2).all(|p| p[0] < p[1]));
}

/// A model file that fails to load gives an error naming it; the previous model keeps working.
#[test]
fn bad_model_file_keeps_previous_model() {
    let (w, epoch, info) = worker_with_model(3);
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("broken.safetensors");
    std::fs::write(&bad, b"this is not a safetensors file").unwrap();
    w.load_model(ModelSource::Path(bad));
    match w.recv_timeout(WAIT) {
        Some(Reply::Error { what, message }) => {
            assert!(what.contains("broken.safetensors"), "{what}: {message}");
        }
        _ => panic!("expected an error"),
    }
    w.submit(MotionJob { id: 7, epoch, spec: LatentSpec::new(0, info.meta.n_latent), submitted: Instant::now() });
    assert_eq!(wait_motion(&w, 7).epoch, epoch);

    let mut state = AppState::new(0);
    state.handle(Reply::Error { what: "loading model broken.safetensors".into(), message: "bad header".into() });
    assert!(state.messages.last().unwrap().error);
}

/// Forwards the state's jobs to the worker and applies replies until `done` (or a timeout).
fn pump(w: &Worker, state: &mut AppState, done: impl Fn(&AppState) -> bool) {
    let t0 = Instant::now();
    loop {
        for o in state.outbox.drain(..).collect::<Vec<_>>() {
            match o {
                Outgoing::Motion(j) => w.submit(j),
                Outgoing::Gallery(j) => w.submit_gallery(j),
                Outgoing::Model(m) => w.load_model(m),
                Outgoing::Invert(j) => w.submit_invert(j),
            }
        }
        if done(state) {
            return;
        }
        assert!(t0.elapsed() < WAIT, "timed out");
        if let Some(r) = w.recv_timeout(Duration::from_millis(200)) {
            state.handle(r);
        }
    }
}

/// A worker and a state with a model and its first motion.
fn ready() -> (Worker, AppState) {
    let w = Worker::spawn(BackendPlan::Cpu { reason: "test".into() }, Box::new(|| {}));
    let mut state = AppState::new(3);
    w.load_model(ModelSource::Loaded(Box::new(random_model(4, &DEV_CHANNELS).unwrap()), "random".into()));
    pump(&w, &mut state, |s| s.current.is_some() && s.pending.is_none());
    (w, state)
}

fn ready_state() -> AppState {
    ready().1
}

/// Save the W+ on screen, change the latent, load the file back into A: the same motion comes back (ψ = 1), and
/// bad files / paths leave the state as it was, with a message.
#[test]
fn latent_files_round_trip_and_bad_input_through_the_state() {
    let (w, mut state) = ready();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("w.npy");
    // a truncated motion first, so the saved W+ is the truncated one
    state.edit(|s| s.psi = 0.6);
    pump(&w, &mut state, |s| s.pending.is_none() && s.current.as_ref().is_some_and(|c| c.result.spec.psi == 0.6));
    let shown = state.current.as_ref().unwrap().result.tensor.clone();
    state.save_latent(&p);
    assert!(!state.messages.last().unwrap().error, "{:?}", state.messages.last());
    state.random_a();
    pump(&w, &mut state, |s| s.pending.is_none());
    assert_ne!(state.current.as_ref().unwrap().result.tensor, shown);
    state.load_latent(&p);
    assert!(matches!(state.spec.a, LatentSource::WPlus(_)) && state.spec.psi == 1.0);
    pump(&w, &mut state, |s| s.pending.is_none());
    let back = &state.current.as_ref().unwrap().result.tensor;
    let err = max_abs_diff(back, &shown);
    assert!(err == 0.0, "reloaded W+ motion differs by {err}");

    let spec = state.spec.clone();
    let undo = state.undo.len();
    state.export(&dir.path().join("missing/dir/m.glb"));
    let m = state.messages.last().unwrap();
    assert!(m.error && m.text.contains("missing/dir"), "{m:?}");
    std::fs::write(dir.path().join("bad.npy"), b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f4'}").unwrap();
    state.load_latent(&dir.path().join("bad.npy"));
    assert!(state.messages.last().unwrap().error);
    // a model file that fails to load: message, previous model and motion stay
    let bad = dir.path().join("broken.safetensors");
    std::fs::write(&bad, [0u8; 64]).unwrap();
    let name = state.model.as_ref().unwrap().meta.name.clone();
    state.load_model_path(&bad);
    pump(&w, &mut state, |s| s.loading_model.is_none());
    assert!(state.messages.last().unwrap().text.contains("broken.safetensors"));
    assert_eq!(state.model.as_ref().unwrap().meta.name, name);
    assert!(state.current.is_some());
    assert_eq!((state.spec.clone(), state.undo.len()), (spec, undo));
    // the app still generates after all that
    state.edit(|s| s.blend = 0.5);
    pump(&w, &mut state, |s| s.pending.is_none());
    assert_eq!(state.current.as_ref().unwrap().result.spec.blend, 0.5);
}

fn motion_jobs(state: &mut AppState) -> Vec<MotionJob> {
    state
        .outbox
        .drain(..)
        .filter_map(|o| match o {
            Outgoing::Motion(j) => Some(j),
            _ => None,
        })
        .collect()
}

/// Clicking through the real UI (no display, egui_kittest): random seed → one job and one undo step; style mixing
/// checkbox → a mixing job; undo twice restores the first spec; panels show statistics and the model card.
#[test]
fn ui_buttons_drive_state_and_undo() {
    let state = ready_state();
    let first = state.spec.clone();
    let mut harness = Harness::new_ui_state(
        |ui, s: &mut (AppState, ViewOptions)| ui::app_ui(ui, &mut s.0, &mut s.1, Gfx::Painter),
        (state, ViewOptions::default()),
    );
    harness.set_size(eframe::egui::vec2(1280.0, 800.0));
    harness.run_steps(2);
    harness.state_mut().0.outbox.clear();
    assert!(harness.query_by_label_contains("foot skating").is_some());
    assert!(harness.query_by_label_contains("parameters").is_some());

    harness.get_all_by_label("random").next().unwrap().click();
    harness.run_steps(2);
    let jobs = motion_jobs(&mut harness.state_mut().0);
    assert_eq!(jobs.len(), 1);
    assert_ne!(jobs[0].spec.a, first.a);
    assert_eq!(harness.state().0.undo.len(), 1);

    harness.get_by_label("style mixing (coarse from A, fine from B)").click();
    harness.run_steps(2);
    let jobs = motion_jobs(&mut harness.state_mut().0);
    assert_eq!(jobs.len(), 1);
    assert!(jobs[0].spec.mixing);
    assert_eq!(harness.state().0.undo.len(), 2);

    harness.get_by_label("Undo (2)").click();
    harness.run_steps(2);
    harness.get_by_label("Undo (1)").click();
    harness.run_steps(2);
    assert_eq!(harness.state().0.spec, first);
    assert_eq!(motion_jobs(&mut harness.state_mut().0).len(), 2, "each undo regenerates");
}

/// World position of every node at every key of animation `anim` of a .glb, read with the `gltf` crate.
fn sample_glb(path: &std::path::Path, anim: usize) -> Vec<Vec<glam::Vec3>> {
    use glam::{Mat4, Quat, Vec3};
    let g = gltf::Gltf::open(path).unwrap();
    let blob = g.blob.clone().unwrap();
    let doc = g.document;
    let n = doc.nodes().count();
    let mut parent = vec![None; n];
    let mut rest = vec![(Vec3::ZERO, Quat::IDENTITY, Vec3::ONE); n];
    for node in doc.nodes() {
        for c in node.children() {
            parent[c.index()] = Some(node.index());
        }
        let (t, r, s) = node.transform().decomposed();
        rest[node.index()] = (Vec3::from(t), Quat::from_array(r), Vec3::from(s));
    }
    let (mut rot, mut tr, mut frames) = (std::collections::HashMap::new(), std::collections::HashMap::new(), 0);
    for ch in doc.animations().nth(anim).unwrap().channels() {
        let reader = ch.reader(|_| Some(&blob[..]));
        frames = frames.max(reader.read_inputs().unwrap().count());
        match reader.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Rotations(r) => {
                rot.insert(ch.target().node().index(), r.into_f32().map(Quat::from_array).collect::<Vec<_>>());
            }
            gltf::animation::util::ReadOutputs::Translations(t) => {
                tr.insert(ch.target().node().index(), t.map(Vec3::from).collect::<Vec<_>>());
            }
            _ => {}
        }
    }
    let mut order: Vec<usize> = (0..n).filter(|&i| parent[i].is_none()).collect();
    let mut k = 0;
    while k < order.len() {
        let i = order[k];
        order.extend(doc.nodes().nth(i).unwrap().children().map(|c| c.index()));
        k += 1;
    }
    let mut out = vec![Vec::new(); n];
    for t in 0..frames {
        let mut w = vec![Mat4::IDENTITY; n];
        for &i in &order {
            let (mut tt, mut rr, ss) = rest[i];
            if let Some(v) = rot.get(&i) {
                rr = v[t];
            }
            if let Some(v) = tr.get(&i) {
                tt = v[t];
            }
            w[i] = parent[i].map(|p| w[p]).unwrap_or(Mat4::IDENTITY) * Mat4::from_scale_rotation_translation(ss, rr, tt);
            out[i].push(w[i].w_axis.truncate());
        }
    }
    out
}

/// A character rig loaded into the state follows every new motion: the preview is what the exported file plays
/// (read back with the `gltf` crate), the rig's hips follow the motion's hips (same skeleton: scale 1, one constant
/// lift onto the rig's floor), and a file that is not a rig leaves the state with a message naming it.
#[test]
fn character_rig_previews_and_exports_the_motion() {
    let (w, mut state) = ready();
    let dir = tempfile::tempdir().unwrap();
    let skeleton = state.model.as_ref().unwrap().skeleton.clone();
    let rig_path = dir.path().join("character.glb");
    let still =
        modi_motion::Motion::new(vec![glam::Quat::IDENTITY; skeleton.len()], vec![glam::Vec3::ZERO], vec![], skeleton.foot_joints.len()).unwrap();
    let opts = modi_motion::GltfOptions { name_prefix: "mixamorig:".into(), ..Default::default() };
    modi_motion::write_gltf(&rig_path, &skeleton, &[modi_motion::Clip { name: "bind", motion: &still }], &opts).unwrap();
    let bad = dir.path().join("not_a_rig.glb");
    std::fs::write(&bad, b"not glTF").unwrap();
    state.load_rig(&bad);
    assert!(state.rig.is_none() && state.messages.last().unwrap().error && state.messages.last().unwrap().text.contains("not_a_rig.glb"));
    state.load_rig(&rig_path);
    assert!(!state.messages.last().unwrap().error, "{:?}", state.messages.last());
    // a new motion is retargeted as it arrives
    state.random_a();
    pump(&w, &mut state, |s| s.pending.is_none() && s.rig.as_ref().is_some_and(|r| r.clip.is_some()));
    let out = dir.path().join("on_rig.glb");
    state.export_on_rig(&out);
    assert!(!state.messages.last().unwrap().error, "{:?}", state.messages.last());
    let rig = state.rig.as_ref().unwrap();
    let clip = rig.clip.as_ref().unwrap();
    let motion = &state.current.as_ref().unwrap().result.motion;
    let names = rig.retargeter.joint_names().to_vec();
    let kk = names.len();
    let played = sample_glb(&out, 1);
    let doc = gltf::Gltf::open(&out).unwrap();
    assert_eq!(doc.animations().count(), 2, "the rig's own clip and the motion");
    let node_of = |name: &str| doc.nodes().find(|nd| nd.name() == Some(name)).unwrap().index();
    let (mut err, mut lift_spread) = (0.0f32, (f32::INFINITY, f32::NEG_INFINITY));
    let fk = modi_motion::fk_positions(&skeleton, motion).unwrap();
    for t in 0..motion.frames {
        for (k, name) in names.iter().enumerate() {
            err = err.max((clip.joint_positions[t * kk + k] - played[node_of(name)][t]).length());
        }
        let d = clip.joint_positions[t * kk + names.iter().position(|n| n == "mixamorig:Hips").unwrap()] - fk[t * skeleton.len()];
        assert!(d.x.abs() < 1e-4 && d.z.abs() < 1e-4, "hips off the motion's at frame {t}: {d}");
        lift_spread = (lift_spread.0.min(d.y), lift_spread.1.max(d.y));
    }
    println!("rig preview vs the exported file: max {err:.2e} m; hips lift {:.4}..{:.4} m", lift_spread.0, lift_spread.1);
    assert!(err < 1e-4, "{err}");
    assert!(lift_spread.1 - lift_spread.0 < 1e-4, "one constant lift");
    // the scene shows the rig's bones beside the model's skeleton
    let scene = ui::build_scene(&state, &ViewOptions::default(), 1.5);
    let n = skeleton.len();
    let skeleton_caps =
        modi_app::scene::character(&skeleton, &vec![glam::Vec3::ZERO; n], &[], &modi_app::scene::bone_radii(&skeleton), &Default::default()).len();
    let rig_bones = rig.retargeter.joint_parents().iter().filter(|&&p| p >= 0).count();
    assert_eq!(scene.capsules.len(), skeleton_caps + rig_bones, "model capsules + one per rig bone");
}

/// "invert into A": the worker reads a motion file onto the model, inverts it with the model's encoder and latent A
/// becomes the first window's W+: equal to `Generator::encode` of that window (the library's own target window),
/// and the motion on screen is G(E(x)). A model without an encoder refuses with a message.
#[test]
fn invert_into_a_puts_the_encoders_wplus_into_latent_a() {
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden");
    let model = modi::Model::load(golden.join("model_small_encoder.safetensors")).unwrap();
    let meta = model.meta.clone();
    let w = Worker::spawn(BackendPlan::Cpu { reason: "test".into() }, Box::new(|| {}));
    let mut state = AppState::new(3);
    w.load_model(ModelSource::Loaded(Box::new(model.clone()), "golden encoder model".into()));
    pump(&w, &mut state, |s| s.current.is_some() && s.pending.is_none());
    // A motion file: a generated sample of the model (normalised (1, 4, J, T)).
    let mut oracle = Generator::new(model, BackendChoice::Cpu).unwrap();
    let sample = oracle.sample_seeds(21, 1, None).unwrap();
    let [c, j, t] = meta.motion_shape();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("clip.npy");
    modi::npy::write(&file, &[1, c, j, t], &sample.motion).unwrap();
    state.invert_into_a(&file);
    pump(&w, &mut state, |s| {
        matches!(s.spec.a, LatentSource::WPlus(_))
            && s.pending.is_none()
            && s.current.as_ref().is_some_and(|c| matches!(c.result.spec.a, LatentSource::WPlus(_)))
    });
    let LatentSource::WPlus(got) = &state.spec.a else { unreachable!() };
    let motion = modi::invert::motion_from_normalised(&meta, &[1, c, j, t], &sample.motion, "clip.npy").unwrap();
    let inv = modi::invert::invert(&mut oracle, &motion, None, &mut |_, _| {}).unwrap();
    let want = oracle.encode(&inv.target[..c * j * t], 1, modi::FrameMask::None).unwrap();
    let e = max_abs_diff(got, &want);
    println!("app invert into A vs Generator::encode of the first window: max abs {e:.2e}; {}", state.messages.last().unwrap().text);
    assert!(e <= 1e-6, "{e}");
    assert_eq!(state.spec.psi, 1.0);
    assert!(state.messages.last().unwrap().text.contains("latent A = E("), "{}", state.messages.last().unwrap().text);
    // On screen: G(E(x)).
    let shown = &state.current.as_ref().unwrap().result.tensor;
    let recon = &inv.recon[..c * j * t];
    assert!(max_abs_diff(shown, recon) <= 1e-5);
    // A model without an encoder refuses before any job is queued.
    let (_w2, mut plain) = ready();
    plain.outbox.clear();
    plain.invert_into_a(&file);
    assert!(plain.outbox.is_empty());
    assert!(plain.messages.last().unwrap().error && plain.messages.last().unwrap().text.contains("has no encoder"));
}
