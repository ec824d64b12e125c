//! Inversion of a user's motion through the encoder: `x → E(x) = W+ → G(W+)` (MoDi's encoder applications,
//! spec §11), over a clip of any length.
//!
//! Steps ([`motion_from_bvh`] / [`motion_from_normalised`], then [`invert`]):
//! 1. **Mapping onto the model's skeleton** ([`motion_from_bvh`]). Every model joint is paired with a joint of the
//!    file, in this order: an explicit map (`model joint -> file joint`), the same name, the same name after
//!    normalising (case, a `prefix:` such as `mixamorig:`, non-alphanumerics), then the same humanoid role
//!    ([`crate::motion::humanoid::classify`]: Mixamo, CMU, Bandai, Unity/Unreal/VRM-style names). When every model
//!    joint is paired *by name* and the file's rest pose has the model's bone directions (within 1°), the file is
//!    read onto those joints with [`bvh::select_joints`] (exact: rotations of
//!    zero-offset dummies such as the official layout's `Spine2_Neck` are composed in). Otherwise the motion is
//!    retargeted bone by bone: model bone `p → i` gets the world rotation of the file joint paired with `p`, after
//!    a rest-pose correction that turns the model bone onto the file's rest chain `pair(p) → pair(i)`, and then the
//!    smallest rotation that makes it point exactly along the file's bone at that frame (bone directions are exact,
//!    twist follows the file's parent joint). Bones hanging under the root keep the data convention (identity
//!    local rotation), the root's world rotation being the file root's turned by the rest-frame alignment of the
//!    root's children. Unpaired model joints follow their parent (identity local rotation) and are reported. The
//!    root trajectory is scaled by the leg-length ratio (model leg / file leg).
//! 2. **Frame rate**: the motion is resampled to the model's fps (slerp / lerp at `t · fps_in / fps_model`).
//! 3. **Contacts**: recomputed on the model skeleton by the official heuristic (spec §2.1).
//! 4. **Windows** ([`window_starts`]): windows of the model's `T` frames every `hop` frames (default `T / 2`), the
//!    last one aligned to the clip's end. A clip shorter than `T` is padded to `T` by repeating its last frame
//!    (zero root velocity), and [`Inversion::padded_from`] says so.
//! 5. **Normalise, encode, regenerate**: each window is encoded on its own ([`crate::motion::MotionCodec::encode`]:
//!    root velocity `v[0] = 0`, as the training windows), `W+ = E(x)`, `recon = G(W+)` (no truncation).
//! 6. **Stitching** ([`stitch`]) in normalised space, window by window: frames before the overlap with the previous
//!    window are kept, over the overlap `[start_w, end_{w-1})` the result is a linear cross-fade
//!    `(1 - a) · previous + a · window` with `a = (f - start_w) / (end_{w-1} - start_w)`, which is exactly 0 on the
//!    window's first frame, so the artificial `v[0] = 0` of a window's root velocity never enters the stitched clip;
//!    frames after the overlap are the window's. The root velocity is a per-frame quantity, so blending it and then
//!    integrating (decoding) gives a continuous trajectory; quaternions are blended and re-normalised by decoding.
//!
//! Measures ([`Inversion`]): per window the normalised L2 (root mean square of `recon - target` over the window's
//! `4 · J · T` elements), and per joint the mean and largest distance (mm) between the FK positions of the decoded
//! target and reconstruction windows (each window decoded on its own, root starting at the origin), over the
//! windows' frames that are not padding.

use crate::generator::{Generator, GeneratorError};
use crate::motion::{self as mm, Motion, MotionError, Skeleton};
use crate::{FrameMask, Latents, ModelMeta, Request};
use glam::{DQuat, DVec3, Vec3};
use std::collections::HashMap;

/// Errors of the inversion.
#[derive(Debug, thiserror::Error)]
pub enum InvertError {
    #[error("this model has no encoder (docs/MODEL_FORMAT.md §6): it cannot invert motions")]
    NoEncoder,
    #[error("{file}: {msg}")]
    Input { file: String, msg: String },
    #[error("{file}: {source}")]
    Motion {
        file: String,
        #[source]
        source: MotionError,
    },
    #[error(transparent)]
    Generator(#[from] GeneratorError),
    /// Reading the input file (the message names it).
    #[error(transparent)]
    Read(MotionError),
    #[error(transparent)]
    Npy(#[from] crate::npy::NpyError),
    #[error("{0}")]
    Options(String),
}

/// How a model joint got its source.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PairedBy {
    /// The explicit map.
    Map,
    /// The same name.
    Name,
    /// The same name after normalising case, a `prefix:` and punctuation.
    NormalisedName,
    /// The same humanoid role.
    Role,
}

impl PairedBy {
    pub fn label(self) -> &'static str {
        match self {
            PairedBy::Map => "map",
            PairedBy::Name => "name",
            PairedBy::NormalisedName => "normalised name",
            PairedBy::Role => "role",
        }
    }
}

/// One model joint of the mapping.
#[derive(Clone, Debug, PartialEq)]
pub struct JointPair {
    pub model_joint: String,
    /// The file's joint, `None` = unpaired (follows its parent).
    pub source_joint: Option<String>,
    pub by: Option<PairedBy>,
}

/// What mapping the file onto the model's skeleton did.
#[derive(Clone, Debug)]
pub struct Mapping {
    /// `"names"` (exact selection by name, [`mm::bvh::select_joints`]) or `"retarget"` (bone directions).
    pub method: &'static str,
    /// Per model joint, in model order.
    pub pairs: Vec<JointPair>,
    /// The file's joints no model joint uses.
    pub unused_source_joints: Vec<String>,
    /// Root trajectory scale (model leg length / file leg length).
    pub scale: f64,
    /// The file's frame rate (after `fps` override), and its frame count.
    pub source_fps: f64,
    pub source_frames: usize,
    /// Largest distance (m) between a model joint's position (FK of the mapped motion, before resampling, root
    /// trajectory unscaled) and its paired file joint's, relative to the root, over all frames; `None` when
    /// no joint is paired.
    pub max_mapping_error_m: Option<f64>,
    /// One line each: the unit / up axis guesses of the import, what was dropped, unpaired, scaled, resampled.
    pub messages: Vec<String>,
}

/// Options of [`motion_from_bvh`].
#[derive(Clone, Debug)]
pub struct MapOptions {
    /// Explicit pairs `model joint -> file joint`.
    pub map: HashMap<String, String>,
    /// Length unit / up axis of the file.
    pub unit: mm::bvh::BvhUnit,
    pub up: mm::bvh::BvhUp,
    /// The file's frame rate, overriding its Frame Time (e.g. 30 for official MoDi BVHs that claim 24). BVH only:
    /// a glTF animation is sampled at the model's fps.
    pub fps: Option<f64>,
    /// The animation of a `.glb` input, by name or index (`None` = the first).
    pub animation: Option<String>,
}

impl Default for MapOptions {
    fn default() -> Self {
        MapOptions { map: HashMap::new(), unit: mm::bvh::BvhUnit::AutoHumanoid, up: mm::bvh::BvhUp::Auto, fps: None, animation: None }
    }
}

/// The result of [`invert`].
#[derive(Clone, Debug)]
pub struct Inversion {
    /// Frames of the motion at the model's fps (before padding).
    pub frames: usize,
    /// `Some(n)` when the motion had `n < T` frames and was padded to `T` (repeating the last frame).
    pub padded_from: Option<usize>,
    /// The model's window length `T` and the hop between window starts.
    pub window_frames: usize,
    pub hop: usize,
    /// First frame of every window, and its frames that are not padding.
    pub starts: Vec<usize>,
    pub valid_frames: Vec<usize>,
    /// `(W, n_latent, d)`.
    pub wplus: Vec<f32>,
    /// `(W, 4, J, T)` normalised input windows.
    pub target: Vec<f32>,
    /// `(W, 4, J, T)` `G(E(target))`, normalised.
    pub recon: Vec<f32>,
    /// `(1, 4, J, frames)`: the windows stitched back ([`stitch`]), padding cut off.
    pub target_stitched: Vec<f32>,
    pub recon_stitched: Vec<f32>,
    /// Per window: RMS of `recon - target` over its `4 · J · T` elements (normalised units).
    pub window_l2: Vec<f64>,
    /// Per model joint: (mean, max) position error in mm, see the module doc.
    pub joint_error_mm: Vec<(f64, f64)>,
}

impl Inversion {
    /// Number of windows `W`.
    pub fn windows(&self) -> usize {
        self.starts.len()
    }

    /// Mean over joints of the per-joint mean error (mm).
    pub fn mean_error_mm(&self) -> f64 {
        self.joint_error_mm.iter().map(|e| e.0).sum::<f64>() / self.joint_error_mm.len().max(1) as f64
    }
}

/// Normalised joint name: after the last `:`, lower case, alphanumerics only.
pub fn normalise_name(n: &str) -> String {
    let tail = n.rsplit(':').next().unwrap_or(n);
    tail.chars().filter(|c| c.is_ascii_alphanumeric()).map(|c| c.to_ascii_lowercase()).collect()
}

/// A model joint's source joint (index) and how it was paired.
type Pairing = (Option<usize>, Option<PairedBy>);

/// Pairs every model joint with a source joint (see the module doc); `source_is_joint` filters the candidates.
fn pair_joints(
    model_names: &[String],
    model_parents: &[i32],
    source_names: &[String],
    source_parents: &[i32],
    map: &HashMap<String, String>,
    file: &str,
) -> Result<Vec<Pairing>, InvertError> {
    let mut out: Vec<Pairing> = vec![(None, None); model_names.len()];
    let mut used = vec![false; source_names.len()];
    for (m, s) in map {
        let Some(mi) = model_names.iter().position(|n| n == m) else {
            return Err(InvertError::Options(format!("--map: {m:?} is not a joint of the model (joints: {})", model_names.join(", "))));
        };
        let Some(si) = source_names.iter().position(|n| n == s) else {
            return Err(InvertError::Input {
                file: file.into(),
                msg: format!("--map: {s:?} (for {m:?}) is not a joint of the file (joints: {})", source_names.join(", ")),
            });
        };
        out[mi] = (Some(si), Some(PairedBy::Map));
        used[si] = true;
    }
    type NameEq<'a> = &'a dyn Fn(&str, &str) -> bool;
    let rounds: [(PairedBy, NameEq); 2] =
        [(PairedBy::Name, &|a, b| a == b), (PairedBy::NormalisedName, &|a, b| normalise_name(a) == normalise_name(b))];
    for (by, eq) in rounds {
        for (mi, mn) in model_names.iter().enumerate() {
            if out[mi].0.is_some() {
                continue;
            }
            if let Some(si) = (0..source_names.len()).find(|&s| !used[s] && eq(mn, &source_names[s])) {
                out[mi] = (Some(si), Some(by));
                used[si] = true;
            }
        }
    }
    let mr = mm::humanoid::classify(model_names, model_parents);
    let sr = mm::humanoid::classify(source_names, source_parents);
    for mi in 0..model_names.len() {
        if out[mi].0.is_some() {
            continue;
        }
        let Some(role) = mr[mi] else { continue };
        if let Some(si) = (0..source_names.len()).find(|&s| !used[s] && sr[s] == Some(role)) {
            out[mi] = (Some(si), Some(PairedBy::Role));
            used[si] = true;
        }
    }
    Ok(out)
}

fn chain_length(offsets: &[Vec3], parents: &[i32], from: usize, to: usize) -> Option<f64> {
    let mut len = 0.0f64;
    let mut j = to;
    let mut guard = 0;
    while j != from {
        if parents[j] < 0 || guard > parents.len() {
            return None;
        }
        len += offsets[j].length() as f64;
        j = parents[j] as usize;
        guard += 1;
    }
    Some(len)
}

/// The rotation turning unit frame (a, b) onto unit frame (c, d) (two non-parallel vectors each); `None` if
/// degenerate.
fn frame_rotation(a: DVec3, b: DVec3, c: DVec3, d: DVec3) -> Option<DQuat> {
    let frame = |u: DVec3, v: DVec3| -> Option<glam::DMat3> {
        let x = u.try_normalize()?;
        let z = x.cross(v).try_normalize()?;
        let y = z.cross(x);
        Some(glam::DMat3::from_cols(x, y, z))
    };
    let (fm, fs) = (frame(a, b)?, frame(c, d)?);
    Some(DQuat::from_mat3(&(fs * fm.transpose())).normalize())
}

/// A BVH mapped onto the model's skeleton at the model's fps, with the model's contact heuristic (steps 1–3 of
/// the module doc).
pub fn motion_from_bvh(meta: &ModelMeta, bvh: &mm::bvh::Bvh, file: &str, opts: &MapOptions) -> Result<(Motion, Mapping), InvertError> {
    let named = |source: MotionError| InvertError::Motion { file: file.into(), source };
    let model = mm::skeleton_of(meta).map_err(named)?;
    let src_fps = opts.fps.unwrap_or_else(|| bvh.fps());
    if !(src_fps.is_finite() && src_fps > 0.0 && src_fps <= 10_000.0) {
        return Err(InvertError::Input { file: file.into(), msg: format!("frame rate {src_fps} fps is not usable (pass --fps)") });
    }
    let imp = mm::bvh::BvhImportOptions { unit: opts.unit, up: opts.up, fps: Some(src_fps as f32), ..Default::default() };
    let full = mm::bvh::bvh_convert(bvh, &imp).map_err(named)?;
    let mut messages = full.report.messages(file);
    let (src, sm) = (&full.skeleton, &full.motion);
    // candidates: the file's joints (every joint of the file, End Sites named by #name: included)
    let file_names: Vec<String> = full.report.file_joints.clone();
    let file_parents: Vec<i32> = file_names
        .iter()
        .map(|n| {
            let j = bvh.joint_index(n).expect("file joint");
            let mut p = bvh.joints[j].parent;
            while let Some(q) = p {
                if file_names.contains(&bvh.joints[q].name) {
                    return file_names.iter().position(|x| *x == bvh.joints[q].name).unwrap() as i32;
                }
                p = bvh.joints[q].parent;
            }
            -1
        })
        .collect();
    let pairs_f = pair_joints(&model.joint_names, &model.parents, &file_names, &file_parents, &opts.map, file)?;
    let all_by_name = pairs_f.iter().all(|(s, by)| s.is_some() && by.is_some_and(|b| b != PairedBy::Role));
    let pairs: Vec<JointPair> = model
        .joint_names
        .iter()
        .zip(&pairs_f)
        .map(|(m, (s, by))| JointPair { model_joint: m.clone(), source_joint: s.map(|s| file_names[s].clone()), by: *by })
        .collect();
    let used: Vec<&String> = pairs.iter().filter_map(|p| p.source_joint.as_ref()).collect();
    let unused: Vec<String> = file_names.iter().filter(|n| !used.contains(n)).cloned().collect();
    let n = model.len();
    // reading rotations by name is exact only when the file's rest pose is the model's (same bone directions at
    // identity rotations); a file with another rest pose (e.g. a standing T-pose export) is retargeted instead
    let by_names = if all_by_name {
        let names: Vec<String> = pairs.iter().map(|p| p.source_joint.clone().unwrap()).collect();
        let (sel_sk, sel_m, _) = mm::bvh::select_joints(bvh, &names, &imp).map_err(named)?;
        let (worst_deg, at) = rest_direction_difference(&model.offsets_m, &sel_sk.offsets_m);
        if worst_deg <= REST_POSE_TOLERANCE_DEG {
            Some((sel_sk, sel_m))
        } else {
            messages.push(format!(
                "{file}: the file's rest pose differs from the model's (bone into {} off by {worst_deg:.1}°): retargeted bone by bone instead of reading rotations by name",
                model.joint_names[at]
            ));
            None
        }
    } else {
        None
    };
    let (method, motion, mapping_err, src_leg) = if let Some((sel_sk, sel_m)) = by_names {
        let leg = model.foot_joints.first().and_then(|&f| chain_length(&sel_sk.offsets_m, &sel_sk.parents, 0, f));
        // the file's own offsets may differ from the model's: measure on the model skeleton, relative to the root
        let m = Motion::new(sel_m.rotations.clone(), sel_m.root_positions.clone(), Vec::new(), model.foot_joints.len()).map_err(named)?;
        let err = relative_error(&model, &m, &sel_sk, &sel_m, &(0..n).map(Some).collect::<Vec<_>>()).map_err(named)?;
        ("names", m, err, leg)
    } else {
        let src_idx: Vec<Option<usize>> = pairs.iter().map(|p| p.source_joint.as_ref().and_then(|s| src.joint_index(s))).collect();
        let Some(root_src) = src_idx[0] else {
            return Err(InvertError::Input {
                file: file.into(),
                msg: format!(
                    "no joint of the file pairs with the model's root {:?} (file joints: {}); pass --map with {{\"{}\": \"FILE_JOINT\"}}",
                    model.joint_names[0],
                    file_names.join(", "),
                    model.joint_names[0]
                ),
            });
        };
        let m = retarget(&model, src, sm, &src_idx, root_src, &mean_local_rotations(meta, n)).map_err(named)?;
        let err = relative_error(&model, &m, src, sm, &src_idx).map_err(named)?;
        let leg = model.foot_joints.first().and_then(|&f| src_idx[f]).and_then(|sf| chain_length(&src.offsets_m, &src.parents, root_src, sf));
        ("retarget", m, err, leg)
    };
    let model_leg = model.foot_joints.first().and_then(|&f| chain_length(&model.offsets_m, &model.parents, 0, f));
    let scale = match (model_leg, src_leg) {
        (Some(a), Some(b)) if a > 1e-9 && b > 1e-9 => a / b,
        _ => {
            messages.push(format!("{file}: no leg chain paired: the root trajectory is not scaled"));
            1.0
        }
    };
    let mut motion = motion;
    if (scale - 1.0).abs() > 1e-9 {
        for p in &mut motion.root_positions {
            *p = (p.as_dvec3() * scale).as_vec3();
        }
    }
    messages.push(format!(
        "{file}: mapped onto the model's {} joints by {method}: {}",
        n,
        pairs
            .iter()
            .map(|p| match (&p.source_joint, p.by) {
                (Some(s), Some(b)) if s == &p.model_joint => format!("{} ({})", p.model_joint, b.label()),
                (Some(s), Some(b)) => format!("{} <- {s} ({})", p.model_joint, b.label()),
                _ => format!("{} <- none", p.model_joint),
            })
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let unpaired: Vec<&str> = pairs.iter().filter(|p| p.source_joint.is_none()).map(|p| p.model_joint.as_str()).collect();
    if !unpaired.is_empty() {
        messages.push(format!("{file}: {} model joint(s) have no partner and follow their parent: {}", unpaired.len(), unpaired.join(", ")));
    }
    if !unused.is_empty() {
        messages.push(format!("{file}: {} joint(s) of the file are not used (their motion is lost): {}", unused.len(), unused.join(", ")));
    }
    if let Some(e) = mapping_err {
        messages.push(format!("{file}: largest position change of a paired joint (relative to the root, model bone lengths) {:.1} mm", e * 1e3));
    }
    if (scale - 1.0).abs() > 1e-6 {
        messages.push(format!("{file}: root trajectory scaled by {scale:.4} (model leg / file leg)"));
    }
    let source_frames = motion.frames;
    let motion = resample(&motion, src_fps, meta.skeleton.fps as f64).map_err(named)?;
    if motion.frames != source_frames {
        messages
            .push(format!("{file}: resampled {source_frames} frames at {src_fps:.3} fps to {} frames at {} fps", motion.frames, meta.skeleton.fps));
    }
    let mut motion = motion;
    motion.contacts = mm::bvh::official_contacts(&model, &motion).map_err(named)?;
    // the training data's quaternion sign convention (a normalised .npy input is already in it and is left alone)
    align_quaternion_signs(&mut motion, &meta.normalisation.mean);
    let mapping = Mapping {
        method,
        pairs,
        unused_source_joints: unused,
        scale,
        source_fps: src_fps,
        source_frames,
        max_mapping_error_m: mapping_err,
        messages,
    };
    Ok((motion, mapping))
}

/// The training data's mean local rotation of every model joint `p` (unit quaternions): the normalisation mean of
/// an entity that stores it, i.e. of a child edge of `p` (entity `c` holds the local rotation of its parent joint);
/// identity for a joint without children or directly under the root (those entities are identity in the data).
fn mean_local_rotations(meta: &ModelMeta, n: usize) -> Vec<DQuat> {
    let parents = &meta.skeleton.parents;
    (0..n)
        .map(|p| {
            let child = (1..n).find(|&c| parents[c] == p as i32 && parents[p] >= 0);
            child
                .and_then(|c| meta.normalisation.mean.get(c))
                .map(|m| DQuat::from_xyzw(m[1] as f64, m[2] as f64, m[3] as f64, m[0] as f64))
                .filter(|q| q.length() > 1e-6)
                .map_or(DQuat::IDENTITY, |q| q.normalize())
        })
        .collect()
}

/// Largest angle (degrees) between the rest bone directions of two skeletons with the same joints (offsets in
/// their parents' frames at identity rotations), and the joint where it is; bones shorter than 1 mm are skipped.
fn rest_direction_difference(a: &[Vec3], b: &[Vec3]) -> (f64, usize) {
    let mut worst = (0.0f64, 0usize);
    for (j, (x, y)) in a.iter().zip(b).enumerate().skip(1) {
        let (x, y) = (x.as_dvec3(), y.as_dvec3());
        if x.length() < 1e-3 || y.length() < 1e-3 {
            continue;
        }
        let deg = x.angle_between(y).to_degrees();
        if deg > worst.0 {
            worst = (deg, j);
        }
    }
    worst
}

/// Largest rest bone-direction difference (degrees) for which a file paired by names is read rotation by rotation.
const REST_POSE_TOLERANCE_DEG: f64 = 1.0;

/// Largest distance between FK positions of `m` on `model` and of `sm` on `src` at the paired joints, both relative
/// to their root, over all frames.
fn relative_error(model: &Skeleton, m: &Motion, src: &Skeleton, sm: &Motion, pairs: &[Option<usize>]) -> mm::Result<Option<f64>> {
    let pm = mm::fk_positions(model, m)?;
    let ps = mm::fk_positions(src, sm)?;
    let Some(sroot) = pairs[0] else { return Ok(None) };
    let (n, ns) = (model.len(), src.len());
    let mut worst: Option<f64> = None;
    for t in 0..m.frames {
        for (i, p) in pairs.iter().enumerate() {
            let Some(s) = *p else { continue };
            let a = pm[t * n + i] - pm[t * n];
            let b = ps[t * ns + s] - ps[t * ns + sroot];
            let d = (a - b).length() as f64;
            worst = Some(worst.map_or(d, |w: f64| w.max(d)));
        }
    }
    Ok(worst)
}

/// Bone-direction retarget of `sm` (on `src`) onto `model` (module doc, step 1), solved per model joint (the data's
/// entity `c` stores the local rotation of `c`'s parent joint, so every bone leaving a joint shares that joint's
/// world rotation), frame by frame from the root down:
/// - a joint with one paired child bone gets a rotation that aims that bone exactly along the file's bone; its twist
///   about the bone (which moves no joint) is set so that the next bone, bent by the child's mean local rotation in
///   the training data, lies in the plane of the file's two bones (a knee or an elbow then bends about the axis the
///   data bends it about); where the file's two bones are nearly straight (or there is no next bone), the smallest
///   such rotation from the parent's world rotation times the joint's own mean local rotation, the two blended by
///   how well the planes are defined (both aim the bone exactly, so the blend is a twist about it);
/// - a joint with several paired child bones (a chest, where the neck and the shoulders branch): when the file
///   branches the same way (after the rest alignment of the model's child offsets onto the file's rest bones, every
///   one within 10°), the rotation that takes the file's two most independent rest bones to where they are at that
///   frame, times that rest alignment (exact on the model's own skeleton); otherwise (CMU: the neck and the collars
///   hang off joints above the one paired with the chest) its mean local rotation, the data holding it nearly rigid
///   (the Bandai chest's local rotation has a spread of 0.005); the bones below it are aimed again;
/// - a joint without paired children keeps its mean local rotation.
///
/// `mean_local[p]` is joint p's mean local rotation in the training data (the model's normalisation mean).
fn retarget(model: &Skeleton, src: &Skeleton, sm: &Motion, pair: &[Option<usize>], root_src: usize, mean_local: &[DQuat]) -> mm::Result<Motion> {
    let (ps, ws) = mm::fk_positions_rotations(src, sm)?;
    let rest_s: Vec<DVec3> = src.rest_positions().iter().map(|v| v.as_dvec3()).collect();
    let (n, ns) = (model.len(), src.len());
    let children = model.children();
    // world rotation of source joint `a` as applied to its bones: the edge of any child of `a` (all equal in BVH
    // data); a leaf or the root uses its own edge
    let src_children = src.children();
    let joint_rot = |t: usize, a: usize| -> DQuat {
        match src_children[a].first() {
            Some(&c) => ws[t * ns + c].as_dquat(),
            None => ws[t * ns + a].as_dquat(),
        }
    };
    // root rest alignment from the two root children with the most independent bones
    let rc: Vec<(DVec3, DVec3)> = children[0]
        .iter()
        .filter_map(|&c| pair[c].map(|s| (model.offsets_m[c].as_dvec3(), rest_s[s] - rest_s[root_src])))
        .filter(|(a, b)| a.length() > 1e-9 && b.length() > 1e-9)
        .collect();
    let mut best: Option<(f64, DQuat)> = None;
    for i in 0..rc.len() {
        for j in i + 1..rc.len() {
            let area = rc[i].0.normalize().cross(rc[j].0.normalize()).length();
            if let Some(r) = frame_rotation(rc[i].0, rc[j].0, rc[i].1, rc[j].1)
                && best.is_none_or(|(a, _)| area > a)
            {
                best = Some((area, r));
            }
        }
    }
    let root_align = match best {
        Some((_, r)) => r,
        None => rc.first().map(|(a, b)| DQuat::from_rotation_arc(a.normalize(), b.normalize())).unwrap_or(DQuat::IDENTITY),
    };
    // the paired child bones of a model joint: (child, its model offset, the file's rest bone)
    let bones_of = |p: usize| -> Vec<(usize, DVec3, DVec3)> {
        let Some(a) = pair[p] else { return Vec::new() };
        children[p]
            .iter()
            .filter_map(|&c| pair[c].map(|b| (c, model.offsets_m[c].as_dvec3(), rest_s[b] - rest_s[a])))
            .filter(|(_, o, r)| o.length() > 1e-9 && r.length() > 1e-9)
            .collect()
    };
    let bones: Vec<Vec<(usize, DVec3, DVec3)>> = (0..n).map(bones_of).collect();
    // per branching joint: its two most independent child bones (indices into `bones[p]`) and the rest alignment of
    // their model offsets onto the file's rest bones
    let branch: Vec<Option<(usize, usize, DQuat)>> = bones
        .iter()
        .map(|b| {
            let mut best: Option<(f64, usize, usize, DQuat)> = None;
            for i in 0..b.len() {
                for j in i + 1..b.len() {
                    let area = b[i].2.normalize().cross(b[j].2.normalize()).length();
                    if let Some(r) = frame_rotation(b[i].1, b[j].1, b[i].2, b[j].2)
                        && best.is_none_or(|(a, ..)| area > a)
                    {
                        best = Some((area, i, j, r));
                    }
                }
            }
            // only where the file branches like the model: every child offset, aligned, within 10° of its rest bone
            best.map(|(_, i, j, r)| (i, j, r)).filter(|&(_, _, r)| {
                b.iter().all(|(_, o, rest)| (r * *o).normalize().dot(rest.normalize()).clamp(-1.0, 1.0).acos() <= 10f64.to_radians())
            })
        })
        .collect();
    let mut rotations = Vec::with_capacity(sm.frames * n);
    let mut root_positions = Vec::with_capacity(sm.frames);
    // world rotation of every model joint (applied to the offsets of its child bones)
    let mut joint_w = vec![DQuat::IDENTITY; n];
    for t in 0..sm.frames {
        let dir = |a: usize, b: usize| (ps[t * ns + b] - ps[t * ns + a]).as_dvec3();
        joint_w[0] = (joint_rot(t, root_src) * root_align).normalize();
        for p in 1..n {
            let pp = model.parents[p] as usize;
            let start = (joint_w[pp] * mean_local[p]).normalize();
            let aim = |from: DQuat, o: DVec3, d: DVec3| -> DQuat {
                if d.length() < 1e-9 {
                    return from;
                }
                (DQuat::from_rotation_arc((from * o).normalize(), d.normalize()) * from).normalize()
            };
            joint_w[p] = match (pair[p], bones[p].as_slice()) {
                (None, _) | (_, []) => start,
                (Some(a), [(c, o, _)]) => {
                    let b = pair[*c].expect("paired child");
                    let d1 = dir(a, b);
                    // the next bone: the child's first paired child bone, bent by the child's mean local rotation
                    let swing = aim(start, *o, d1);
                    // blended in by how well the two planes are defined (sines of 0.1 .. 0.3 between the bones),
                    // so the twist never jumps where a limb straightens
                    let plane = bones[*c].first().and_then(|(g, og, _)| {
                        let d2 = dir(b, pair[*g].expect("paired grandchild"));
                        let o2 = mean_local[*c] * *og;
                        let sine = |u: DVec3, v: DVec3| u.normalize().cross(v.normalize()).length();
                        if d1.length() < 1e-9 || d2.length() < 1e-9 {
                            return None;
                        }
                        let weight = ((sine(*o, o2) - 0.1) / 0.2).clamp(0.0, 1.0) * ((sine(d1, d2) - 0.1) / 0.2).clamp(0.0, 1.0);
                        (weight > 0.0).then(|| frame_rotation(*o, o2, d1, d2).map(|r| (r, weight))).flatten()
                    });
                    match plane {
                        Some((r, weight)) => swing.slerp(if swing.dot(r) < 0.0 { -r } else { r }, weight).normalize(),
                        None => swing,
                    }
                }
                // a branching joint (the chest): where the file branches like the model, the file's rotation of the
                // two most independent bones from their rest directions after the rest alignment of the model's
                // offsets onto them; otherwise its mean local rotation
                (Some(a), many) => match branch[p] {
                    Some((i, j, align)) => {
                        let (ci, cj) = (pair[many[i].0].expect("paired"), pair[many[j].0].expect("paired"));
                        frame_rotation(many[i].2, many[j].2, dir(a, ci), dir(a, cj)).map_or(start, |d| (d * align).normalize())
                    }
                    None => start,
                },
            };
        }
        // entity i stores the local rotation of its parent joint (identity under the root); entity 0 the root's world
        for i in 0..n {
            let q = match model.parents[i] {
                p if p < 0 => joint_w[0],
                0 => DQuat::IDENTITY,
                p => {
                    let p = p as usize;
                    joint_w[model.parents[p] as usize].inverse() * joint_w[p]
                }
            };
            rotations.push(q.normalize().as_quat());
        }
        root_positions.push(ps[t * ns + root_src]);
    }
    // sign convention: w >= 0 in the first frame, then continuity
    for t in 0..sm.frames {
        for i in 0..n {
            let q = rotations[t * n + i];
            let flip = if t == 0 { q.w < 0.0 } else { q.dot(rotations[(t - 1) * n + i]) < 0.0 };
            if flip {
                rotations[t * n + i] = -q;
            }
        }
    }
    Motion::new(rotations, root_positions, Vec::new(), model.foot_joints.len())
}

/// The motion files `invert` reads, by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotionFile {
    /// A BVH, mapped onto the model's skeleton ([`motion_from_bvh`]).
    Bvh,
    /// A binary glTF: one of its animations read as a BVH ([`mm::gltf_anim::read_glb_animation`], sampled at the
    /// model's fps, metres, +Y up), then mapped like a BVH.
    Glb,
    /// A normalised `(1, 4, J, N)` or `(4, J, N)` tensor on the model's skeleton ([`motion_from_normalised`]).
    Npy,
}

impl MotionFile {
    /// The kind of `path`; `.gltf` (JSON with separate buffers) and other extensions are refused with what is
    /// supported.
    pub fn of(path: &std::path::Path) -> Result<Self, InvertError> {
        let file = path.display().to_string();
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("bvh") => Ok(MotionFile::Bvh),
            Some("npy") => Ok(MotionFile::Npy),
            Some("glb") => Ok(MotionFile::Glb),
            Some("gltf") => Err(InvertError::Input {
                file,
                msg: "a .gltf (JSON + separate buffers) is not read; save it as binary glTF (.glb), e.g. with Blender or gltf-transform".into(),
            }),
            _ => Err(InvertError::Input {
                file,
                msg: "unsupported input (supported: .bvh, .glb with an animation, or a normalised (1, 4, J, N) .npy)".into(),
            }),
        }
    }
}

/// Reads a motion file onto the model's skeleton at its fps: a BVH through [`motion_from_bvh`] with `opts` (its
/// [`Mapping`] is returned), or a normalised `.npy` through [`motion_from_normalised`] (already on the skeleton).
pub fn motion_from_file(meta: &ModelMeta, path: &std::path::Path, opts: &MapOptions) -> Result<(Motion, Option<Mapping>), InvertError> {
    let file = path.display().to_string();
    match MotionFile::of(path)? {
        MotionFile::Bvh => {
            let bvh = mm::bvh::Bvh::read(path).map_err(InvertError::Read)?;
            let (m, mapping) = motion_from_bvh(meta, &bvh, &file, opts)?;
            Ok((m, Some(mapping)))
        }
        MotionFile::Glb => {
            let bytes = mm::io::read_input(path, mm::retarget::MAX_RIG_FILE_BYTES).map_err(InvertError::Read)?;
            let (m, mapping) = motion_from_glb(meta, &bytes, &file, opts)?;
            Ok((m, Some(mapping)))
        }
        MotionFile::Npy => {
            let arr = crate::npy::read(path)?;
            Ok((motion_from_normalised(meta, &arr.shape, &arr.data, &file)?, None))
        }
    }
}

/// A `.glb`'s animation (`opts.animation`) mapped onto the model's skeleton: read at the model's fps with
/// [`mm::gltf_anim::read_glb_animation`] (scene space: metres, +Y up, unless `opts` says otherwise), then
/// [`motion_from_bvh`]. The reader's messages come first in the [`Mapping`]'s.
pub fn motion_from_glb(meta: &ModelMeta, bytes: &[u8], file: &str, opts: &MapOptions) -> Result<(Motion, Mapping), InvertError> {
    if let Some(f) = opts.fps {
        return Err(InvertError::Options(format!("--fps {f} applies to .bvh input; a glTF animation is sampled at the model's fps")));
    }
    let fps = meta.skeleton.fps as f64;
    let anim = mm::gltf_anim::read_glb_animation(bytes, file, fps, opts.animation.as_deref())
        .map_err(|source| InvertError::Motion { file: file.into(), source })?;
    let mut o = opts.clone();
    if o.unit == mm::bvh::BvhUnit::AutoHumanoid {
        o.unit = mm::bvh::BvhUnit::Metres;
    }
    if o.up == mm::bvh::BvhUp::Auto {
        o.up = mm::bvh::BvhUp::Y;
    }
    o.fps = Some(fps);
    let (m, mut mapping) = motion_from_bvh(meta, &anim.bvh, file, &o)?;
    let mut messages = anim.messages;
    messages.append(&mut mapping.messages);
    mapping.messages = messages;
    Ok((m, mapping))
}

/// Resamples `m` from `from` fps to `to` fps: frame `k` is at source time `k · from / to` (slerp of rotations, lerp
/// of root positions and contacts); `floor((T - 1) · to / from) + 1` frames. Rates within 0.1 % count as equal
/// (a Frame Time of `0.033333` is 30 fps) and leave the motion as it is.
pub fn resample(m: &Motion, from: f64, to: f64) -> mm::Result<Motion> {
    if (from - to).abs() <= 1e-3 * to.abs() {
        return Ok(m.clone());
    }
    let frames = (((m.frames - 1) as f64) * to / from + 1e-9).floor() as usize + 1;
    let (e, f) = (m.joints, m.feet());
    let mut rot = Vec::with_capacity(frames * e);
    let mut root = Vec::with_capacity(frames);
    let mut contacts = Vec::with_capacity(frames * f);
    for k in 0..frames {
        let s = k as f64 * from / to;
        let i = (s.floor() as usize).min(m.frames - 1);
        let j = (i + 1).min(m.frames - 1);
        let a = (s - i as f64).clamp(0.0, 1.0) as f32;
        for q in 0..e {
            rot.push(m.rotations[i * e + q].slerp(m.rotations[j * e + q], a));
        }
        root.push(m.root_positions[i].lerp(m.root_positions[j], a));
        for c in 0..f {
            contacts.push(m.contacts[i * f + c] * (1.0 - a) + m.contacts[j * f + c] * a);
        }
    }
    Motion::new(rot, root, contacts, f)
}

/// A normalised tensor `(1, 4, J, N)` (or `(4, J, N)`) on the model's skeleton, any `N ≥ 1`, as a motion (its
/// own contact labels kept; re-encoding sets each window's first root velocity to 0).
pub fn motion_from_normalised(meta: &ModelMeta, shape: &[usize], data: &[f32], file: &str) -> Result<Motion, InvertError> {
    let [k, j, t] = meta.motion_shape();
    let frames = match shape {
        [1, kk, jj, n] | [kk, jj, n] if (*kk, *jj) == (k, j) && *n > 0 => *n,
        s => {
            return Err(InvertError::Input {
                file: file.into(),
                msg: format!(
                    "a motion must have shape (1, {k}, {j}, N) or ({k}, {j}, N) (normalised, N frames at the model's {} fps, e.g. N = {t}), found {s:?}",
                    meta.skeleton.fps
                ),
            });
        }
    };
    let named = |source: MotionError| InvertError::Motion { file: file.into(), source };
    let (skeleton, codec) = codec(meta).map_err(named)?;
    // the tensor's own contact labels are kept
    let _ = skeleton;
    codec.decode(data, 1, frames).map_err(named).map(|mut v| v.remove(0))
}

fn codec(meta: &ModelMeta) -> mm::Result<(Skeleton, mm::MotionCodec)> {
    let skeleton = mm::skeleton_of(meta)?;
    let codec = mm::codec_of(meta, &skeleton)?;
    Ok((skeleton, codec))
}

/// Window starts for a clip of `frames` frames, windows of `t` frames every `hop` frames, the last window ending at
/// the clip's end; `[0]` for `frames <= t`.
pub fn window_starts(frames: usize, t: usize, hop: usize) -> Vec<usize> {
    if frames <= t {
        return vec![0];
    }
    let mut s = Vec::new();
    let mut k = 0;
    while k + t < frames {
        s.push(k);
        k += hop;
    }
    s.push(frames - t);
    s
}

/// Stitches windows `(W, rows, t)` starting at `starts` into `(rows, frames)` (module doc, step 6); frames past
/// `frames` (padding) are cut off.
pub fn stitch(windows: &[f32], starts: &[usize], rows: usize, t: usize, frames: usize) -> Vec<f32> {
    let total = starts.iter().map(|s| s + t).max().unwrap_or(0).max(frames);
    let mut out = vec![0.0f32; rows * total];
    for (w, &s) in starts.iter().enumerate() {
        let prev_end = if w == 0 { s } else { starts[w - 1] + t };
        let x = &windows[w * rows * t..(w + 1) * rows * t];
        for f in s..s + t {
            let a = if f < prev_end { (f - s) as f32 / (prev_end - s) as f32 } else { 1.0 };
            for r in 0..rows {
                let o = &mut out[r * total + f];
                *o = (1.0 - a) * *o + a * x[r * t + f - s];
            }
        }
    }
    (0..rows).flat_map(|r| out[r * total..r * total + frames].to_vec()).collect()
}

/// Most windows encoded and generated per backend call.
pub const WINDOW_BATCH: usize = 64;

/// Puts each joint's quaternions into the sign convention of the training data (`modi_py.dataset`): sign-continuous
/// over time (consecutive frames have a non-negative dot product), and the whole sequence flipped so that its mean
/// lies in the hemisphere of the model's normalisation mean for that entity. `q` and `−q` are the same rotation (FK
/// is unchanged), but the normalised representation is not: a hip rotation stored with the other sign sits ~50
/// standard deviations from the data and the encoder sees nonsense. `mean` is the model's `(J, 4)` (w, x, y, z) table.
pub fn align_quaternion_signs(motion: &mut Motion, mean: &[[f32; 4]]) {
    let e = motion.joints;
    for (j, &[w, x, y, z]) in mean.iter().enumerate().take(e) {
        let mut sum = glam::Quat::from_xyzw(0.0, 0.0, 0.0, 0.0);
        for t in 0..motion.frames {
            if t > 0 && motion.rotations[t * e + j].dot(motion.rotations[(t - 1) * e + j]) < 0.0 {
                motion.rotations[t * e + j] = -motion.rotations[t * e + j];
            }
            sum += motion.rotations[t * e + j];
        }
        if sum.dot(glam::Quat::from_xyzw(x, y, z, w)) < 0.0 {
            for t in 0..motion.frames {
                motion.rotations[t * e + j] = -motion.rotations[t * e + j];
            }
        }
    }
}

/// Inverts `motion` (on the model's skeleton, at its fps, e.g. from [`motion_from_bvh`]): windows, normalises,
/// encodes, regenerates, stitches and measures (module doc, steps 4–6). `hop` defaults to `T / 2` and must be
/// `1..=T`; `progress(done, total)` is called after every batch of windows.
pub fn invert(
    generator: &mut Generator,
    motion: &Motion,
    hop: Option<usize>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Inversion, InvertError> {
    if !generator.has_encoder() {
        return Err(InvertError::NoEncoder);
    }
    let meta = generator.model_meta().clone();
    let named = |source: MotionError| InvertError::Motion { file: "motion".into(), source };
    let (skeleton, codec) = codec(&meta).map_err(named)?;
    motion.validate(&skeleton).map_err(named)?;
    let [k, j, t] = meta.motion_shape();
    let hop = hop.unwrap_or((t / 2).max(1));
    if hop == 0 || hop > t {
        return Err(InvertError::Options(format!("the hop must be 1..={t} frames (the model's window), found {hop}")));
    }
    let frames = motion.frames;
    let (padded, padded_from) = if frames < t {
        let (e, f) = (motion.joints, motion.feet());
        let mut m = motion.clone();
        for _ in frames..t {
            m.rotations.extend_from_within((frames - 1) * e..frames * e);
            m.quat_norms.extend_from_within((frames - 1) * e..frames * e);
            m.root_positions.push(motion.root_positions[frames - 1]);
            m.contacts.extend_from_within((frames - 1) * f..frames * f);
        }
        m.frames = t;
        (m, Some(frames))
    } else {
        (motion.clone(), None)
    };
    let starts = window_starts(padded.frames, t, hop);
    let valid_frames: Vec<usize> = starts.iter().map(|&s| frames.saturating_sub(s).min(t)).collect();
    let windows: Vec<Motion> = starts.iter().map(|&s| padded.slice(s, s + t)).collect::<mm::Result<_>>().map_err(named)?;
    let target = codec.encode(&windows).map_err(named)?;
    let per = k * j * t;
    let (nl, d) = (meta.n_latent, meta.latent_dim);
    let nw = starts.len();
    let mut wplus = Vec::with_capacity(nw * nl * d);
    let mut recon = Vec::with_capacity(nw * per);
    for b0 in (0..nw).step_by(WINDOW_BATCH) {
        let b = (nw - b0).min(WINDOW_BATCH);
        let x = &target[b0 * per..(b0 + b) * per];
        let wp = generator.encode(x, b, FrameMask::None)?;
        let out = generator.generate(&Request { latents: Latents::WPlus(wp.clone()), batch: b, truncation: None, sub_motions: false })?;
        wplus.extend(wp);
        recon.extend(out.motion);
        progress(b0 + b, nw);
    }
    let window_l2 = (0..nw)
        .map(|w| {
            let s: f64 = (0..per).map(|i| (recon[w * per + i] as f64 - target[w * per + i] as f64).powi(2)).sum();
            (s / per as f64).sqrt()
        })
        .collect();
    let joint_error_mm = joint_errors(&skeleton, &codec, &target, &recon, nw, t, &valid_frames).map_err(named)?;
    let rows = k * j;
    let target_stitched = stitch(&target, &starts, rows, t, frames);
    let recon_stitched = stitch(&recon, &starts, rows, t, frames);
    Ok(Inversion {
        frames,
        padded_from,
        window_frames: t,
        hop,
        starts,
        valid_frames,
        wplus,
        target,
        recon,
        target_stitched,
        recon_stitched,
        window_l2,
        joint_error_mm,
    })
}

/// Per joint (mean, max) FK distance in mm between decoded target and recon windows over their valid frames.
pub fn joint_errors(
    skeleton: &Skeleton,
    codec: &mm::MotionCodec,
    target: &[f32],
    recon: &[f32],
    windows: usize,
    t: usize,
    valid: &[usize],
) -> mm::Result<Vec<(f64, f64)>> {
    let mt = codec.decode(target, windows, t)?;
    let mr = codec.decode(recon, windows, t)?;
    let n = skeleton.len();
    let mut sum = vec![0.0f64; n];
    let mut max = vec![0.0f64; n];
    let mut count = 0usize;
    for w in 0..windows {
        let pt = mm::fk_positions(skeleton, &mt[w])?;
        let pr = mm::fk_positions(skeleton, &mr[w])?;
        for f in 0..valid[w] {
            for i in 0..n {
                let dist = ((pt[f * n + i] - pr[f * n + i]).length() as f64) * 1e3;
                sum[i] += dist;
                max[i] = max[i].max(dist);
            }
        }
        count += valid[w];
    }
    Ok(sum.into_iter().zip(max).map(|(s, m)| (s / count.max(1) as f64, m)).collect())
}

/// Decodes the stitched reconstruction `(1, 4, J, frames)` into a motion on the model's skeleton.
pub fn decode_stitched(meta: &ModelMeta, stitched: &[f32], frames: usize) -> mm::Result<(Skeleton, Motion)> {
    let (skeleton, codec) = codec(meta)?;
    let m = codec.decode(stitched, 1, frames)?.remove(0);
    Ok((skeleton, m))
}

/// The JSON report of an inversion (the CLI's `<stem>.invert.json`).
pub fn report_json(meta: &ModelMeta, inv: &Inversion, mapping: Option<&Mapping>) -> serde_json::Value {
    use serde_json::json;
    let windows: Vec<_> = (0..inv.windows())
        .map(|w| json!({"index": w, "start": inv.starts[w], "frames": inv.window_frames, "valid_frames": inv.valid_frames[w], "normalised_l2": inv.window_l2[w]}))
        .collect();
    let joints: Vec<_> = meta
        .skeleton
        .joint_names
        .iter()
        .zip(&inv.joint_error_mm)
        .map(|(n, (mean, max))| json!({"name": n, "mean_mm": mean, "max_mm": max}))
        .collect();
    let mapping = mapping.map(|m| {
        json!({
            "method": m.method,
            "pairs": m.pairs.iter().map(|p| json!({"model": p.model_joint, "source": p.source_joint, "by": p.by.map(|b| b.label())})).collect::<Vec<_>>(),
            "unpaired_model_joints": m.pairs.iter().filter(|p| p.source_joint.is_none()).map(|p| p.model_joint.clone()).collect::<Vec<_>>(),
            "unused_source_joints": m.unused_source_joints,
            "root_scale": m.scale,
            "source_fps": m.source_fps,
            "source_frames": m.source_frames,
            "max_mapping_error_mm": m.max_mapping_error_m.map(|e| e * 1e3),
            "messages": m.messages,
        })
    });
    json!({
        "model": meta.name,
        "fps": meta.skeleton.fps,
        "frames": inv.frames,
        "padded_from": inv.padded_from,
        "window_frames": inv.window_frames,
        "hop": inv.hop,
        "stitching": "linear cross-fade over each window's overlap with the previous one, in normalised space (weight 0 on a window's first frame)",
        "normalised_l2": "per window: RMS of recon - target over its 4*J*T elements",
        "position_error": "per joint: FK distance of decoded target and recon windows (each from its own origin), over the non-padding frames, mm",
        "windows": windows,
        "joints": joints,
        "mean_joint_error_mm": inv.mean_error_mm(),
        "mapping": mapping,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_signs_follow_the_data_hemisphere_and_time() {
        // joint 0 in the data's hemisphere (mean w < 0), joint 1 flipped at every other frame
        let e = 2;
        let q0 = glam::Quat::from_rotation_z(2.9); // w ≈ 0.12, z ≈ 0.99
        let q1 = glam::Quat::from_rotation_x(0.3);
        let frames = 6;
        let mut rotations = Vec::new();
        for t in 0..frames {
            rotations.push(q0);
            rotations.push(if t % 2 == 1 { -q1 } else { q1 });
        }
        let mut m = Motion {
            joints: e,
            frames,
            rotations,
            quat_norms: vec![1.0; e * frames],
            root_positions: vec![Vec3::ZERO; frames],
            contacts: Vec::new(),
        };
        let mean = [[-q0.w, -q0.x, -q0.y, -q0.z], [q1.w, q1.x, q1.y, q1.z]];
        align_quaternion_signs(&mut m, &mean);
        for t in 0..frames {
            assert_eq!(m.rotations[t * e], -q0, "joint 0 flipped into the data hemisphere");
            assert_eq!(m.rotations[t * e + 1], q1, "joint 1 made continuous, in the hemisphere of its mean");
        }
    }

    #[test]
    fn stitch_of_identical_windows_is_the_clip() {
        // a clip (rows 2, 150 frames) cut into windows of 64 every 32 and stitched back is the clip
        let (rows, t, n) = (2, 64, 150);
        let clip: Vec<f32> = (0..rows * n).map(|i| (i as f32 * 0.37).sin()).collect();
        let starts = window_starts(n, t, 32);
        assert_eq!(starts, vec![0, 32, 64, 86]);
        let mut w = Vec::new();
        for &s in &starts {
            for r in 0..rows {
                w.extend_from_slice(&clip[r * n + s..r * n + s + t]);
            }
        }
        let back = stitch(&w, &starts, rows, t, n);
        for (a, b) in back.iter().zip(&clip) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn stitch_weight_is_zero_on_a_window_first_frame() {
        // window 1 holds a spike on its first frame: it must not appear
        let (t, n) = (4, 6);
        let starts = window_starts(n, t, 2);
        assert_eq!(starts, vec![0, 2]);
        let w = vec![1.0, 1.0, 1.0, 1.0, 100.0, 2.0, 2.0, 2.0];
        let s = stitch(&w, &starts, 1, t, n);
        assert_eq!(s[2], 1.0);
        assert!((s[3] - 1.5).abs() < 1e-6);
        assert_eq!(&s[4..], &[2.0, 2.0]);
    }

    #[test]
    fn names_normalise() {
        assert_eq!(normalise_name("mixamorig:LeftUpLeg"), "leftupleg");
        assert_eq!(normalise_name("Left_Up_Leg"), "leftupleg");
    }
}
