//! The world frame of exported motions: characters standing on the floor, and a standing rest (bind) pose.
//!
//! **Ground.** MoDi's representation subtracts the first frame's root position, so a decoded motion has its hips
//! near `y = 0` and its feet below the floor. [`ground_offset`] is the height of the lowest foot joint over the
//! whole clip (the lowest joint when the skeleton names no feet), and [`place_on_ground`] lifts the root by it, so
//! the lowest foot of the clip touches `y = 0` and no foot joint ever goes below it. The lowest foot over the clip
//! is used rather than the contact labels, which are themselves generated and may be wrong; for the MoDi
//! skeletons the foot joint is the ankle (they have no toe joint), so the ankle touches the floor. Every writer
//! (glTF, BVH, positions), the renderer and the app use this frame by default ([`Ground::LowestFoot`]);
//! [`Ground::Raw`] keeps the decoded root.
//!
//! **Rest pose.** The Bandai offsets point along each bone's local X, so zero rotations give a flat bundle of
//! bones. [`standing_rest`] finds, per joint, the world rotation `R_j` of a standing T-pose facing +Z with +Y up
//! (torso up, arms out along ±X, legs down, toes forward; roles from [`crate::humanoid`]): for a joint whose
//! children fall into several direction groups (hips: spine up, upper legs left / right) the rotation maps the
//! groups' mean directions onto their targets (TRIAD), for one group it is the shortest arc from the parent's
//! corrected direction (no added twist), and joints without known children move with their parent.
//! [`rebind`] then re-expresses the skeleton and motion relative to that rest, exactly (FK positions unchanged):
//! with `RW_0 = R_0`, `RW_i = R_parent(i)` the rest frame of edge `i`,
//! `offset'_i = RW_i · offset_i`, `q'_0 = q_0 · RW_0⁻¹` and `q'_i = RW_parent(i) · q_i · RW_i⁻¹`.

use crate::error::Result;
use crate::humanoid::{HumanBone, classify};
use crate::motion::Motion;
use crate::skeleton::Skeleton;
use glam::{Mat3, Quat, Vec3};

/// Where the floor of an exported clip is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Ground {
    /// Lift the root so that the lowest foot joint of the clip is at `y = 0` (see the module doc).
    #[default]
    LowestFoot,
    /// Keep the decoded root position (hips start near `y = 0`, feet below the floor).
    Raw,
}

/// Which rest (bind) pose exported skeletons have.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RestPose {
    /// The standing T-pose of [`standing_rest`] (the motion re-expressed relative to it, exactly).
    #[default]
    Standing,
    /// The skeleton's own offsets with identity rotations (for Bandai: bones along local X).
    Raw,
}

/// Height (metres, +Y) of the lowest foot joint of `motion` over all frames; the lowest joint of all when the
/// skeleton has no feet.
pub fn ground_offset(skeleton: &Skeleton, motion: &Motion) -> Result<f32> {
    let pos = crate::fk::fk_positions(skeleton, motion)?;
    let n = skeleton.len();
    let joints: Vec<usize> = if skeleton.foot_joints.is_empty() { (0..n).collect() } else { skeleton.foot_joints.clone() };
    let mut low = f32::INFINITY;
    for t in 0..motion.frames {
        for &j in &joints {
            low = low.min(pos[t * n + j].y);
        }
    }
    Ok(low)
}

/// Lift (or lower) `motion`'s root so that [`ground_offset`] becomes 0; returns the shift applied (metres).
pub fn place_on_ground(skeleton: &Skeleton, motion: &mut Motion) -> Result<f32> {
    let low = ground_offset(skeleton, motion)?;
    for p in &mut motion.root_positions {
        p.y -= low;
    }
    Ok(-low)
}

/// Rotation `R` with `R·a_s ∥ a_t` exactly and `R·b_s` as close to `b_t` as the first allows (TRIAD); `None` when
/// a pair is (nearly) parallel.
fn triad(a_s: Vec3, b_s: Vec3, a_t: Vec3, b_t: Vec3) -> Option<Quat> {
    let frame = |a: Vec3, b: Vec3| -> Option<Mat3> {
        let a = a.try_normalize()?;
        let c = a.cross(b).try_normalize()?;
        Some(Mat3::from_cols(a, c, a.cross(c)))
    };
    let (s, t) = (frame(a_s, b_s)?, frame(a_t, b_t)?);
    Some(Quat::from_mat3(&(t * s.transpose())).normalize())
}

/// Per joint `j`, the world rotation that turns the bind pose into the standing T-pose of the module doc: applied
/// to the bind-pose world direction of each child bone of `j`, it gives the T-pose direction of the child's role.
/// `bones[c]` is the bind-pose world vector from `parents[c]` to `c` (ignored for the root), `roles` from
/// [`classify`]. Joints without role-carrying children keep their parent's correction.
pub fn t_pose_corrections(parents: &[i32], roles: &[Option<HumanBone>], bones: &[Vec3]) -> Vec<Quat> {
    let n = parents.len();
    let mut children = vec![Vec::new(); n];
    for c in 0..n {
        if parents[c] >= 0 {
            children[parents[c] as usize].push(c);
        }
    }
    // the bone into an upper leg is the pelvis: sideways, like the shoulders
    let target = |r: HumanBone| match r {
        HumanBone::LeftUpperLeg => Vec3::X,
        HumanBone::RightUpperLeg => Vec3::NEG_X,
        r => r.t_pose_direction(),
    };
    let mut out = vec![Quat::IDENTITY; n];
    // parents before children is not required of a glTF rig: visit in depth order
    let mut order = Vec::with_capacity(n);
    let mut stack: Vec<usize> = (0..n).filter(|&j| parents[j] < 0).collect();
    stack.reverse();
    while let Some(j) = stack.pop() {
        order.push(j);
        for &c in children[j].iter().rev() {
            stack.push(c);
        }
    }
    for j in order {
        let up = if parents[j] >= 0 { out[parents[j] as usize] } else { Quat::IDENTITY };
        // mean bind direction and target per axis group (Y, X, Z), signs folded in
        let mut groups = [(Vec3::ZERO, Vec3::ZERO, 0usize); 3];
        for &c in &children[j] {
            let (Some(r), Some(u)) = (roles[c], bones[c].try_normalize()) else { continue };
            let t = target(r);
            let axis = if t.y != 0.0 {
                0
            } else if t.x != 0.0 {
                1
            } else {
                2
            };
            let sign = t.x + t.y + t.z;
            groups[axis].0 += u * sign;
            groups[axis].1 += t * sign;
            groups[axis].2 += 1;
        }
        let present: Vec<usize> = (0..3).filter(|&g| groups[g].2 > 0 && groups[g].0.length() > 1e-6).collect();
        out[j] = match present.as_slice() {
            [] => up,
            [g] => {
                let (s, t) = (groups[*g].0.normalize(), groups[*g].1.normalize());
                (Quat::from_rotation_arc((up * s).normalize(), t) * up).normalize()
            }
            [a, b, ..] => triad(groups[*a].0, groups[*b].0, groups[*a].1.normalize(), groups[*b].1.normalize()).unwrap_or_else(|| {
                let (s, t) = (groups[*a].0.normalize(), groups[*a].1.normalize());
                (Quat::from_rotation_arc((up * s).normalize(), t) * up).normalize()
            }),
        };
    }
    out
}

/// The standing rest frames `R_j` of a MoDi skeleton (rest rotations identity, offsets in the parent's frame):
/// [`t_pose_corrections`] with the offsets as bind-pose bones.
pub fn standing_rest(skeleton: &Skeleton) -> Vec<Quat> {
    let roles = classify(&skeleton.joint_names, &skeleton.parents);
    t_pose_corrections(&skeleton.parents, &roles, &skeleton.offsets_m)
}

/// Rest frame of every edge: `RW_0 = R_0`, `RW_i = R_parent(i)`.
fn edge_rest(skeleton: &Skeleton, rest: &[Quat]) -> Vec<Quat> {
    (0..skeleton.len()).map(|i| if i == 0 { rest[0] } else { rest[skeleton.parents[i] as usize] }).collect()
}

/// The skeleton re-expressed relative to the rest frames `rest` (`(joints)`, e.g. [`standing_rest`]):
/// `offset'_i = RW_i · offset_i`; the root's offset (its rest position, which FK ignores) becomes `(0, h, 0)` with
/// `h` the height that puts the rest pose's lowest foot joint (lowest joint without feet) on `y = 0`, so the bind
/// pose stands on the floor at the origin. Names, fps and feet are unchanged.
pub fn rebind_skeleton(skeleton: &Skeleton, rest: &[Quat]) -> Skeleton {
    let rw = edge_rest(skeleton, rest);
    let mut s = skeleton.clone();
    s.offsets_m[0] = Vec3::ZERO;
    for (i, r) in rw.iter().enumerate().skip(1) {
        s.offsets_m[i] = *r * skeleton.offsets_m[i];
    }
    let p = s.rest_positions();
    let feet: Vec<usize> = if s.foot_joints.is_empty() { (0..s.len()).collect() } else { s.foot_joints.clone() };
    let low = feet.iter().map(|&j| p[j].y).fold(f32::INFINITY, f32::min);
    s.offsets_m[0] = Vec3::new(0.0, -low.min(0.0), 0.0);
    s
}

/// `motion` re-expressed relative to the rest frames `rest` (see the module doc); FK on
/// [`rebind_skeleton`]`(skeleton, rest)` gives the same positions as FK of `motion` on `skeleton`.
pub fn rebind_motion(skeleton: &Skeleton, motion: &Motion, rest: &[Quat]) -> Result<Motion> {
    motion.validate(skeleton)?;
    let rw = edge_rest(skeleton, rest);
    let inv: Vec<Quat> = rw.iter().map(|q| q.inverse()).collect();
    let n = skeleton.len();
    let mut m = motion.clone();
    for t in 0..m.frames {
        for i in 0..n {
            let q = motion.rotations[t * n + i];
            let r = if i == 0 { q * inv[0] } else { rw[skeleton.parents[i] as usize] * q * inv[i] };
            m.rotations[t * n + i] = r.normalize();
        }
    }
    Ok(m)
}

/// Everything an exporter does to put a clip into the world frame: the rest pose, then the ground. Returns the
/// skeleton to write and the motions on it.
pub fn to_world(skeleton: &Skeleton, motions: &[&Motion], rest: RestPose, ground: Ground) -> Result<(Skeleton, Vec<Motion>)> {
    let (sk, mut out) = match rest {
        RestPose::Raw => (skeleton.clone(), motions.iter().map(|m| (*m).clone()).collect::<Vec<_>>()),
        RestPose::Standing => {
            let r = standing_rest(skeleton);
            let ms = motions.iter().map(|m| rebind_motion(skeleton, m, &r)).collect::<Result<Vec<_>>>()?;
            (rebind_skeleton(skeleton, &r), ms)
        }
    };
    if ground == Ground::LowestFoot {
        for m in &mut out {
            place_on_ground(&sk, m)?;
        }
    }
    Ok((sk, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_motion(sk: &Skeleton, frames: usize, seed: u64) -> Motion {
        let mut s = seed;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        };
        let rot: Vec<Quat> = (0..frames * sk.len()).map(|_| Quat::from_xyzw(r(), r(), r(), 1.5 + r()).normalize()).collect();
        let root: Vec<Vec3> = (0..frames).map(|_| Vec3::new(r(), r() - 0.8, r())).collect();
        Motion::new(rot, root, Vec::new(), sk.foot_joints.len()).unwrap()
    }

    #[test]
    fn rebind_keeps_fk_positions_and_stands_up() {
        let mut sk = Skeleton::jasper();
        // put the bones along local X like the Bandai data: rotate every offset by a per-joint rotation
        for (i, o) in sk.offsets_m.iter_mut().enumerate() {
            *o = Quat::from_rotation_z(0.3 * i as f32 + 1.0) * *o;
        }
        let m = random_motion(&sk, 7, 3);
        let rest = standing_rest(&sk);
        let sk2 = rebind_skeleton(&sk, &rest);
        let m2 = rebind_motion(&sk, &m, &rest).unwrap();
        let (a, b) = (crate::fk::fk_positions(&sk, &m).unwrap(), crate::fk::fk_positions(&sk2, &m2).unwrap());
        let err = a.iter().zip(&b).map(|(p, q)| (*p - *q).length()).fold(0.0f32, f32::max);
        assert!(err < 2e-6, "FK changed by {err} m");
        let p = sk2.rest_positions();
        let (hips, head, lf, rf, lh, rh) = (p[0], p[5], p[16], p[19], p[9], p[13]);
        assert!(head.y > hips.y + 0.4 && hips.y > lf.y + 0.6 && hips.y > rf.y + 0.6, "{p:?}");
        assert!(lh.x > 0.6 && rh.x < -0.6, "hands {lh} {rh}");
        assert!((lh.y - p[7].y).abs() < 0.02, "arm horizontal: hand {lh} upper arm {}", p[7]);
    }

    #[test]
    fn ground_puts_lowest_foot_on_the_floor() {
        let sk = Skeleton::jasper();
        let mut m = random_motion(&sk, 9, 5);
        let shift = place_on_ground(&sk, &mut m).unwrap();
        assert!(shift.is_finite());
        let low = ground_offset(&sk, &m).unwrap();
        assert!(low.abs() < 1e-5, "lowest foot at {low}");
    }
}
