//! Motion quality statistics, all in metres / seconds.
//!
//! - **Foot skating** (thresholds in [`StatsOptions`]): a foot-frame `(f, t)`, `t >= 1`, is *low* when the foot's
//!   height above the ground is below `foot_height_m` (default 0.05 m); it *skates* when it is low and its
//!   horizontal (xz) speed `|p(t) - p(t-1)|_xz · fps` exceeds `foot_speed_mps` (default 0.5 m/s).
//!   `foot_skating_ratio = skating / low` (0 when no foot-frame is low). The ground is the lowest foot height of the
//!   clip unless given.
//! - **Contact agreement**: fraction of foot-frames where the generated label (`> 0.5`) equals the kinematic label of
//!   the official heuristic ([`crate::bvh::official_contacts`]).
//! - **Mean jerk**: mean over joints and frames of `|p(t+3) - 3p(t+2) + 3p(t+1) - p(t)| · fps³`, m/s³.
//! - **Bone-length drift**: max over bones and frames of `| |p(c) - p(parent(c))| - |offset(c)| |`, metres
//!   (~0 for rotation-based motion: it measures FK / quaternion damage).
//! - **Quaternion health**: number of quaternions whose pre-normalisation norm is off 1 by more than
//!   `unit_tolerance`, the largest such deviation, and the number of sign flips (`dot(q(t), q(t-1)) < 0`).

use crate::error::{MotionError, Result};
use crate::fk::fk_positions;
use crate::motion::Motion;
use crate::skeleton::Skeleton;

/// Thresholds of [`motion_stats`].
#[derive(Clone, Debug)]
pub struct StatsOptions {
    /// Foot height above ground below which a foot counts as low, metres (default 0.05).
    pub foot_height_m: f32,
    /// Horizontal foot speed above which a low foot skates, m/s (default 0.5).
    pub foot_speed_mps: f32,
    /// Ground height in metres; `None` = the lowest foot height of the clip.
    pub ground_m: Option<f32>,
    /// Allowed deviation of a raw quaternion norm from 1 (default 1e-3).
    pub unit_tolerance: f32,
}

impl Default for StatsOptions {
    fn default() -> Self {
        StatsOptions { foot_height_m: 0.05, foot_speed_mps: 0.5, ground_m: None, unit_tolerance: 1e-3 }
    }
}

/// Statistics of one motion (see the module doc for the definitions).
#[derive(Clone, Debug, PartialEq)]
pub struct MotionStats {
    pub foot_skating_ratio: f32,
    pub foot_skating_frames: usize,
    pub foot_low_frames: usize,
    /// `None` without feet.
    pub contact_agreement: Option<f32>,
    /// `None` for clips shorter than 4 frames.
    pub mean_jerk_mps3: Option<f32>,
    pub bone_length_drift_m: f32,
    pub non_unit_quats: usize,
    pub max_quat_norm_error: f32,
    pub quat_sign_flips: usize,
}

/// Compute [`MotionStats`] of `motion`.
pub fn motion_stats(skeleton: &Skeleton, motion: &Motion, opts: &StatsOptions) -> Result<MotionStats> {
    for (name, v) in [("foot_height_m", opts.foot_height_m), ("foot_speed_mps", opts.foot_speed_mps), ("unit_tolerance", opts.unit_tolerance)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(MotionError::Invalid(format!("StatsOptions::{name} must be finite and >= 0, found {v}")));
        }
    }
    let pos = fk_positions(skeleton, motion)?;
    let (n, tn, fps) = (skeleton.len(), motion.frames, skeleton.fps);
    let feet = &skeleton.foot_joints;
    let ground = opts.ground_m.unwrap_or_else(|| {
        let mut g = f32::INFINITY;
        for t in 0..tn {
            for &j in feet {
                g = g.min(pos[t * n + j].y);
            }
        }
        if g.is_finite() { g } else { 0.0 }
    });
    let (mut low, mut skate) = (0usize, 0usize);
    for &j in feet {
        for t in 1..tn {
            let p = pos[t * n + j];
            if p.y - ground < opts.foot_height_m {
                low += 1;
                let d = p - pos[(t - 1) * n + j];
                if (d.x * d.x + d.z * d.z).sqrt() * fps > opts.foot_speed_mps {
                    skate += 1;
                }
            }
        }
    }
    let contact_agreement = if feet.is_empty() {
        None
    } else {
        let kin = crate::bvh::official_contacts(skeleton, motion)?;
        let agree = kin.iter().zip(&motion.contacts).filter(|(k, c)| (**k > 0.5) == (**c > 0.5)).count();
        Some(agree as f32 / kin.len() as f32)
    };
    let mean_jerk_mps3 = (tn >= 4).then(|| {
        let mut sum = 0.0f64;
        for t in 0..tn - 3 {
            for j in 0..n {
                let jerk = pos[(t + 3) * n + j] - 3.0 * pos[(t + 2) * n + j] + 3.0 * pos[(t + 1) * n + j] - pos[t * n + j];
                sum += (jerk.length() * fps * fps * fps) as f64;
            }
        }
        (sum / ((tn - 3) * n) as f64) as f32
    });
    let mut drift = 0.0f32;
    for t in 0..tn {
        for c in 1..n {
            let p = skeleton.parents[c] as usize;
            let l = (pos[t * n + c] - pos[t * n + p]).length();
            drift = drift.max((l - skeleton.offsets_m[c].length()).abs());
        }
    }
    let mut non_unit = 0;
    let mut max_err = 0.0f32;
    for &q in &motion.quat_norms {
        let e = (q - 1.0).abs();
        max_err = max_err.max(e);
        if e > opts.unit_tolerance {
            non_unit += 1;
        }
    }
    let mut flips = 0;
    for t in 1..tn {
        for e in 0..motion.joints {
            if motion.rotation(t, e).dot(motion.rotation(t - 1, e)) < 0.0 {
                flips += 1;
            }
        }
    }
    Ok(MotionStats {
        foot_skating_ratio: if low == 0 { 0.0 } else { skate as f32 / low as f32 },
        foot_skating_frames: skate,
        foot_low_frames: low,
        contact_agreement,
        mean_jerk_mps3,
        bone_length_drift_m: drift,
        non_unit_quats: non_unit,
        max_quat_norm_error: max_err,
        quat_sign_flips: flips,
    })
}
