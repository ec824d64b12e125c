//! Decoded motions in the MoDi edge representation, and decoding / encoding of model tensors.
//!
//! Model tensors are **normalised `(B, 4, J, T)` float32 in C order, channel-major**: element `[b][k][j][t]` is at
//! `((b * 4 + k) * J + j) * T + t`. Un-normalising is `raw[b][k][j][t] = x * std[j][k] + mean[j][k]` with the
//! entity-major `(J, 4)` tables of the model file. Decoding (spec §2.2) then reads:
//! - entities `0..joints`: quaternions `(w, x, y, z)`, normalised here (the raw norm is kept in
//!   [`Motion::quat_norms`] for statistics);
//! - entity `joints`: the root velocity `(vx, vy, vz, 0)` in model units per frame; the root position is the
//!   cumulative sum over frames (`p[0] = v[0]`, as the official code), times `unit_m` to get metres;
//! - entities `joints + 1 ..`: foot-contact labels in channel 0 (`> 0.5` means contact).
//!
//! Edge semantics: rotation `0` is the root's world rotation; rotation `i > 0` is the local rotation of joint
//! `parent(i)` as applied to the bone towards joint `i` (identity for bones hanging under the root in the data).

use crate::error::{MotionError, Result, shape};
use crate::skeleton::{EntityLayout, Skeleton};
use glam::{Quat, Vec3};

/// One motion clip in the edge representation (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// Number of frames `T`.
    pub frames: usize,
    /// Number of skeletal entities (= joints) `E`.
    pub joints: usize,
    /// Unit quaternions, frame-major `(T, E)`: `rotations[t * E + e]`.
    pub rotations: Vec<Quat>,
    /// Root (joint 0) world position per frame, metres, `(T)`.
    pub root_positions: Vec<Vec3>,
    /// Contact label per frame and foot, frame-major `(T, F)` in `Skeleton::foot_joints` order; `> 0.5` = contact.
    pub contacts: Vec<f32>,
    /// Norm of each quaternion before normalisation, `(T, E)` (all 1 for motions not decoded from a tensor).
    pub quat_norms: Vec<f32>,
}

impl Motion {
    /// Build a motion, normalising the quaternions. `rotations` is `(T, E)`, `root_positions` `(T)` metres,
    /// `contacts` `(T, F)` (may be empty = no contact data: filled with zeros for `feet` feet).
    /// Errors on non-finite values, zero quaternions or inconsistent sizes.
    pub fn new(rotations: Vec<Quat>, root_positions: Vec<Vec3>, contacts: Vec<f32>, feet: usize) -> Result<Self> {
        let frames = root_positions.len();
        if frames == 0 {
            return Err(MotionError::Invalid("a motion needs at least one frame".into()));
        }
        if !rotations.len().is_multiple_of(frames) || rotations.is_empty() {
            return Err(shape("Motion rotations (T*E)", format!("a multiple of T = {frames}"), rotations.len()));
        }
        let joints = rotations.len() / frames;
        let contacts = if contacts.is_empty() { vec![0.0; frames * feet] } else { contacts };
        if contacts.len() != frames * feet {
            return Err(shape("Motion contacts (T*F)", frames * feet, contacts.len()));
        }
        let mut m = Motion { frames, joints, rotations, root_positions, contacts, quat_norms: Vec::new() };
        m.quat_norms = m.rotations.iter().map(|q| q.length()).collect();
        for (i, q) in m.rotations.iter_mut().enumerate() {
            *q = normalise_quat(*q, i / joints, i % joints)?;
        }
        m.check_finite()?;
        Ok(m)
    }

    /// Number of feet `F` (contact columns).
    pub fn feet(&self) -> usize {
        self.contacts.len() / self.frames.max(1)
    }

    /// Contact labels `(T, F)`: `contacts > 0.5` (the official scripts' threshold).
    pub fn contact_labels(&self) -> Vec<bool> {
        self.contacts.iter().map(|&c| c > 0.5).collect()
    }

    /// Contact probabilities `(T, F)`: [`contact_probability`] of each label.
    pub fn contact_probabilities(&self) -> Vec<f32> {
        self.contacts.iter().map(|&c| contact_probability(c)).collect()
    }

    /// Rotation of entity `e` at frame `t`.
    pub fn rotation(&self, t: usize, e: usize) -> Quat {
        self.rotations[t * self.joints + e]
    }

    /// Check sizes against `skeleton` and that every value is finite.
    pub fn validate(&self, skeleton: &Skeleton) -> Result<()> {
        if self.joints != skeleton.len() {
            return Err(shape("Motion joints", skeleton.len(), self.joints));
        }
        if self.rotations.len() != self.frames * self.joints {
            return Err(shape("Motion rotations (T*E)", self.frames * self.joints, self.rotations.len()));
        }
        if self.root_positions.len() != self.frames {
            return Err(shape("Motion root_positions (T)", self.frames, self.root_positions.len()));
        }
        if self.frames == 0 {
            return Err(MotionError::Invalid("a motion needs at least one frame".into()));
        }
        let feet = skeleton.foot_joints.len();
        if self.contacts.len() != self.frames * feet {
            return Err(shape("Motion contacts (T*F)", self.frames * feet, self.contacts.len()));
        }
        self.check_finite()
    }

    fn check_finite(&self) -> Result<()> {
        // branch-free pass first (vectorises); locate the culprit only on failure
        let ok = self.rotations.iter().fold(true, |ok, q| ok & q.is_finite())
            & self.root_positions.iter().fold(true, |ok, p| ok & p.is_finite())
            & self.contacts.iter().fold(true, |ok, c| ok & c.is_finite());
        if ok {
            return Ok(());
        }
        let nf = |what: &str, at: String| MotionError::NonFinite { what: what.into(), at };
        if let Some(i) = self.rotations.iter().position(|q| !q.is_finite()) {
            return Err(nf("rotations", format!("frame {} entity {}", i / self.joints, i % self.joints)));
        }
        if let Some(t) = self.root_positions.iter().position(|p| !p.is_finite()) {
            return Err(nf("root_positions", format!("frame {t}")));
        }
        if let Some(i) = self.contacts.iter().position(|c| !c.is_finite()) {
            let f = self.feet().max(1);
            return Err(nf("contacts", format!("frame {} foot {}", i / f, i % f)));
        }
        Ok(())
    }

    /// A copy of frames `start..end`.
    pub fn slice(&self, start: usize, end: usize) -> Result<Motion> {
        if start >= end || end > self.frames {
            return Err(MotionError::Invalid(format!("frame range {start}..{end} outside 0..{}", self.frames)));
        }
        let (e, f) = (self.joints, self.feet());
        Ok(Motion {
            frames: end - start,
            joints: e,
            rotations: self.rotations[start * e..end * e].to_vec(),
            root_positions: self.root_positions[start..end].to_vec(),
            contacts: self.contacts[start * f..end * f].to_vec(),
            quat_norms: self.quat_norms[start * e..end * e].to_vec(),
        })
    }
}

fn normalise_quat(q: Quat, t: usize, e: usize) -> Result<Quat> {
    if !q.is_finite() {
        return Err(MotionError::NonFinite { what: "quaternion".into(), at: format!("frame {t} entity {e}") });
    }
    let n = q.length();
    if n < 1e-12 {
        return Err(MotionError::Invalid(format!("zero quaternion at frame {t} entity {e}: cannot normalise")));
    }
    Ok(q / n)
}

/// The normalisation of a model (entity-major `(J, 4)` tables) plus its position unit.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionCodec {
    /// Entity layout the tables refer to.
    pub layout: EntityLayout,
    /// `mean[j][k]`, `(J, 4)`.
    pub mean: Vec<[f32; 4]>,
    /// `std[j][k]`, `(J, 4)`.
    pub std: Vec<[f32; 4]>,
    /// Metres per model position unit (0.01 for `offset_unit = "cm"`, 1 for `"m"`).
    pub unit_m: f32,
}

impl MotionCodec {
    /// A codec for `skeleton` with the model's tables (`(J, 4)` each, `J = joints + 1 + feet`).
    pub fn new(skeleton: &Skeleton, mean: Vec<[f32; 4]>, std: Vec<[f32; 4]>, unit_m: f32) -> Result<Self> {
        let layout = skeleton.layout();
        let j = layout.entities();
        if mean.len() != j {
            return Err(shape("normalisation mean (J, 4)", format!("({j}, 4)"), format!("({}, 4)", mean.len())));
        }
        if std.len() != j {
            return Err(shape("normalisation std (J, 4)", format!("({j}, 4)"), format!("({}, 4)", std.len())));
        }
        for (name, t) in [("mean", &mean), ("std", &std)] {
            for (e, row) in t.iter().enumerate() {
                if let Some(k) = row.iter().position(|v| !v.is_finite()) {
                    return Err(MotionError::NonFinite { what: format!("normalisation {name}"), at: format!("[{e}][{k}]") });
                }
            }
        }
        if !(unit_m.is_finite() && unit_m > 0.0) {
            return Err(MotionError::Invalid(format!("unit_m must be > 0, found {unit_m}")));
        }
        Ok(MotionCodec { layout, mean, std, unit_m })
    }

    /// The identity normalisation (mean 0, std 1) for `skeleton`.
    pub fn identity(skeleton: &Skeleton, unit_m: f32) -> Self {
        let j = skeleton.layout().entities();
        MotionCodec { layout: skeleton.layout(), mean: vec![[0.0; 4]; j], std: vec![[1.0; 4]; j], unit_m }
    }

    /// Decode a normalised `(B, 4, J, T)` channel-major tensor into `B` motions (see the module doc); large batches
    /// are split over the available CPU cores. Errors on a size mismatch, NaN/inf anywhere in the tensor, or a zero
    /// quaternion.
    pub fn decode(&self, tensor: &[f32], batch: usize, frames: usize) -> Result<Vec<Motion>> {
        let mut out = Vec::new();
        self.decode_into(tensor, batch, frames, &mut out)?;
        Ok(out)
    }

    /// [`decode`](Self::decode) into `out` (resized to `batch`), reusing its allocations: the fast path for
    /// repeated decoding (no page faults for fresh output memory).
    pub fn decode_into(&self, tensor: &[f32], batch: usize, frames: usize, out: &mut Vec<Motion>) -> Result<()> {
        let jn = self.layout.entities();
        let want = batch * 4 * jn * frames;
        if tensor.len() != want || frames == 0 {
            return Err(shape(
                "motion tensor (B, 4, J, T)",
                format!("({batch}, 4, {jn}, {frames}) = {want} floats"),
                format!("{} floats", tensor.len()),
            ));
        }
        let empty =
            || Motion { frames: 0, joints: 0, rotations: Vec::new(), root_positions: Vec::new(), contacts: Vec::new(), quat_norms: Vec::new() };
        out.truncate(batch);
        out.resize_with(batch, empty);
        let results = crate::par::par_for_each_mut(out, |b, m| self.decode_one(tensor, b, frames, m));
        results.into_iter().collect()
    }

    fn decode_one(&self, tensor: &[f32], b: usize, frames: usize, m: &mut Motion) -> Result<()> {
        let jn = self.layout.entities();
        let e = self.layout.joints;
        let nf = self.layout.contacts.len();
        let base = b * 4 * jn * frames;
        let row = |k: usize, j: usize| &tensor[base + (k * jn + j) * frames..base + (k * jn + j + 1) * frames];
        m.frames = frames;
        m.joints = e;
        m.rotations.clear();
        m.rotations.resize(frames * e, Quat::IDENTITY);
        m.quat_norms.clear();
        m.quat_norms.resize(frames * e, 0.0);
        let mut bad = false;
        for j in 0..e {
            let (w, x, y, z) = (row(0, j), row(1, j), row(2, j), row(3, j));
            let (sd, mu) = (self.std[j], self.mean[j]);
            for t in 0..frames {
                let (qw, qx, qy, qz) = (w[t] * sd[0] + mu[0], x[t] * sd[1] + mu[1], y[t] * sd[2] + mu[2], z[t] * sd[3] + mu[3]);
                let n = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
                // false for NaN too
                bad |= !(1e-12..f32::INFINITY).contains(&n);
                let inv = 1.0 / n;
                m.quat_norms[t * e + j] = n;
                m.rotations[t * e + j] = Quat::from_xyzw(qx * inv, qy * inv, qz * inv, qw * inv);
            }
        }
        let g = self.layout.global_position;
        let (vx, vy, vz) = (row(0, g), row(1, g), row(2, g));
        let (sd, mu) = (self.std[g], self.mean[g]);
        let mut p = Vec3::ZERO;
        m.root_positions.clear();
        for t in 0..frames {
            p += Vec3::new(vx[t] * sd[0] + mu[0], vy[t] * sd[1] + mu[1], vz[t] * sd[2] + mu[2]);
            m.root_positions.push(p * self.unit_m);
        }
        m.contacts.clear();
        m.contacts.resize(frames * nf, 0.0);
        for (f, &c) in self.layout.contacts.iter().enumerate() {
            let (r, sd, mu) = (row(0, c), self.std[c][0], self.mean[c][0]);
            for (t, &v) in r.iter().enumerate() {
                m.contacts[t * nf + f] = v * sd + mu;
            }
        }
        // the norms catch non-finite rotations; a non-finite velocity propagates to the last position
        bad |= !p.is_finite() || !m.contacts.iter().fold(true, |ok, c| ok & c.is_finite());
        if bad {
            // locate the cause: a non-finite tensor element, else a (near) zero quaternion
            let block = &tensor[base..base + 4 * jn * frames];
            if let Some(i) = block.iter().position(|v| !v.is_finite()) {
                let (t, j, k) = (i % frames, (i / frames) % jn, i / (frames * jn));
                return Err(MotionError::NonFinite { what: "motion tensor".into(), at: format!("[b={b}][k={k}][j={j}][t={t}]") });
            }
            if let Some(i) = m.quat_norms.iter().position(|n| !(*n >= 1e-12 && n.is_finite())) {
                let (t, j, n) = (i / e, i % e, m.quat_norms[i]);
                return Err(MotionError::Invalid(format!("motion {b}: quaternion of entity {j} at frame {t} has norm {n}: cannot normalise")));
            }
            m.check_finite().map_err(|err| MotionError::Invalid(format!("motion {b}: {err}")))?;
        }
        Ok(())
    }

    /// Encode motions (all with the same frame count `T`) into a normalised `(B, 4, J, T)` channel-major tensor,
    /// the inverse of [`decode`](Self::decode): the root velocity is `v[0] = 0, v[t] = p[t] - p[t-1]` in model units
    /// (the official data convention, spec §2.1: the first frame's position is dropped), contacts go to
    /// channel 0 of the contact entities, all other channels are 0 before normalisation.
    pub fn encode(&self, motions: &[Motion]) -> Result<Vec<f32>> {
        let jn = self.layout.entities();
        let e = self.layout.joints;
        let nf = self.layout.contacts.len();
        let frames = motions.first().map(|m| m.frames).unwrap_or(0);
        let mut out = vec![0.0f32; motions.len() * 4 * jn * frames];
        for (b, m) in motions.iter().enumerate() {
            if m.frames != frames {
                return Err(shape(format!("frames of motion {b}"), frames, m.frames));
            }
            if m.joints != e {
                return Err(shape(format!("joints of motion {b}"), e, m.joints));
            }
            if m.contacts.len() != frames * nf {
                return Err(shape(format!("contacts of motion {b} (T*F)"), frames * nf, m.contacts.len()));
            }
            m.check_finite()?;
            let mut put = |k: usize, j: usize, t: usize, raw: f32| {
                out[((b * 4 + k) * jn + j) * frames + t] = (raw - self.mean[j][k]) / self.std[j][k];
            };
            for t in 0..frames {
                for j in 0..e {
                    let q = m.rotations[t * e + j];
                    for (k, v) in [q.w, q.x, q.y, q.z].into_iter().enumerate() {
                        put(k, j, t, v);
                    }
                }
                let v = if t == 0 { Vec3::ZERO } else { (m.root_positions[t] - m.root_positions[t - 1]) / self.unit_m };
                let g = self.layout.global_position;
                for (k, c) in [v.x, v.y, v.z, 0.0].into_iter().enumerate() {
                    put(k, g, t, c);
                }
                for (f, &c) in self.layout.contacts.iter().enumerate() {
                    put(0, c, t, m.contacts[t * nf + f]);
                    for k in 1..4 {
                        put(k, c, t, 0.0);
                    }
                }
            }
        }
        if let Some(i) = out.iter().position(|v| !v.is_finite()) {
            return Err(MotionError::NonFinite { what: "encoded tensor (std 0?)".into(), at: format!("flat index {i}") });
        }
        Ok(out)
    }
}

/// Contact probability as in the official v2 contact loss: `sigmoid(12 (x - 0.5))` of a contact label `x`.
pub fn contact_probability(label: f32) -> f32 {
    1.0 / (1.0 + (-12.0 * (label - 0.5)).exp())
}
