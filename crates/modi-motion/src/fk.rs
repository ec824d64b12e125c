//! Forward kinematics in the official MoDi edge semantics (spec §2.3):
//! `world_from_edge[0] = q[0]`, `world_from_edge[i] = world_from_edge[parent(i)] * q[i]`,
//! `position[0] = root_position`, `position[i] = position[parent(i)] + world_from_edge[i] * offset[i]`.
//! `world_from_edge[i]` is the world rotation of joint `parent(i)`'s frame as seen by the bone towards `i`
//! (for a non-branching parent it is simply `world_from_joint[parent(i)]`). Positions are metres.

use crate::error::Result;
use crate::motion::Motion;
use crate::skeleton::Skeleton;
use glam::{Quat, Vec3};

/// FK of one frame. `rotations`: unit quaternions `(E)`; `root`: metres. Writes `positions` `(E)` metres and
/// `world_from_edge` `(E)`. Errors when a slice is shorter than the skeleton.
pub fn fk_frame(skeleton: &Skeleton, rotations: &[Quat], root: Vec3, positions: &mut [Vec3], world_from_edge: &mut [Quat]) -> Result<()> {
    let n = skeleton.parents.len();
    for (what, len) in [("rotations", rotations.len()), ("positions", positions.len()), ("world_from_edge", world_from_edge.len())] {
        if len < n {
            return Err(crate::error::shape(format!("fk_frame {what} (E)"), n, len));
        }
    }
    let (rot, pos, wfe) = (&rotations[..n], &mut positions[..n], &mut world_from_edge[..n]);
    wfe[0] = rot[0];
    pos[0] = root;
    for i in 1..n {
        let p = skeleton.parents[i] as usize;
        let world_from_parent_edge = wfe[p];
        let w = world_from_parent_edge * rot[i];
        wfe[i] = w;
        pos[i] = pos[p] + w * skeleton.offsets_m[i];
    }
    Ok(())
}

/// FK of every frame of `motion` into `pos` / `wfe` (both `(T, E)`), joint-outer and frame-inner so that the
/// independent frames fill the pipeline.
fn fk_all(skeleton: &Skeleton, motion: &Motion, pos: &mut [Vec3], wfe: &mut [Quat]) {
    let (n, tn) = (skeleton.len(), motion.frames);
    let (rot, pos, wfe) = (&motion.rotations[..tn * n], &mut pos[..tn * n], &mut wfe[..tn * n]);
    for t in 0..tn {
        wfe[t * n] = rot[t * n];
        pos[t * n] = motion.root_positions[t];
    }
    for i in 1..n {
        let p = skeleton.parents[i] as usize;
        let off = skeleton.offsets_m[i];
        for t in 0..tn {
            let w = wfe[t * n + p] * rot[t * n + i];
            wfe[t * n + i] = w;
            pos[t * n + i] = pos[t * n + p] + w * off;
        }
    }
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Vec<Quat>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// World joint positions of a motion, metres, frame-major `(T, E)`.
pub fn fk_positions(skeleton: &Skeleton, motion: &Motion) -> Result<Vec<Vec3>> {
    let mut pos = Vec::new();
    fk_positions_into(skeleton, motion, &mut pos)?;
    Ok(pos)
}

/// [`fk_positions`] into `out` (resized to `T * E`), reusing its allocation.
pub fn fk_positions_into(skeleton: &Skeleton, motion: &Motion, out: &mut Vec<Vec3>) -> Result<()> {
    motion.validate(skeleton)?;
    let len = motion.frames * skeleton.len();
    out.clear();
    out.resize(len, Vec3::ZERO);
    SCRATCH.with_borrow_mut(|wfe| {
        wfe.resize(len.max(wfe.len()), Quat::IDENTITY);
        fk_all(skeleton, motion, out, wfe);
    });
    Ok(())
}

/// World joint positions `(T, E)` and world-from-edge rotations `(T, E)` of a motion.
pub fn fk_positions_rotations(skeleton: &Skeleton, motion: &Motion) -> Result<(Vec<Vec3>, Vec<Quat>)> {
    motion.validate(skeleton)?;
    let len = motion.frames * skeleton.len();
    let mut pos = vec![Vec3::ZERO; len];
    let mut wfe = vec![Quat::IDENTITY; len];
    fk_all(skeleton, motion, &mut pos, &mut wfe);
    Ok((pos, wfe))
}

/// FK of a batch of motions: one `(T, E)` position vector (metres) per motion; large batches are split over the
/// available CPU cores.
pub fn fk_batch(skeleton: &Skeleton, motions: &[Motion]) -> Result<Vec<Vec<Vec3>>> {
    let mut out = Vec::new();
    fk_batch_into(skeleton, motions, &mut out)?;
    Ok(out)
}

/// [`fk_batch`] into `out` (resized to the batch), reusing its allocations.
pub fn fk_batch_into(skeleton: &Skeleton, motions: &[Motion], out: &mut Vec<Vec<Vec3>>) -> Result<()> {
    out.truncate(motions.len());
    out.resize_with(motions.len(), Vec::new);
    crate::par::par_for_each_mut(out, |i, o| fk_positions_into(skeleton, &motions[i], o)).into_iter().collect()
}
