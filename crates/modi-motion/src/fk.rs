//! Forward kinematics in the official MoDi edge semantics (reference §2.3):
//! `world_from_edge[0] = q[0]`, `world_from_edge[i] = world_from_edge[parent(i)] * q[i]`,
//! `position[0] = root_position`, `position[i] = position[parent(i)] + world_from_edge[i] * offset[i]`.
//! `world_from_edge[i]` is the world rotation of joint `parent(i)`'s frame as seen by the bone towards `i`
//! (for a non-branching parent it is simply `world_from_joint[parent(i)]`). Positions are metres.

use crate::error::Result;
use crate::motion::Motion;
use crate::skeleton::Skeleton;
use glam::{Quat, Vec3};

/// FK of one frame. `rotations`: unit quaternions `(E)`; `root`: metres. Writes `positions` `(E)` metres and
/// `world_from_edge` `(E)`. Slices must have the skeleton's length (checked by the callers of the public API).
#[inline]
pub fn fk_frame(
    skeleton: &Skeleton,
    rotations: &[Quat],
    root: Vec3,
    positions: &mut [Vec3],
    world_from_edge: &mut [Quat],
) {
    let n = skeleton.parents.len();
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
}

/// World joint positions of a motion, metres, frame-major `(T, E)`.
pub fn fk_positions(skeleton: &Skeleton, motion: &Motion) -> Result<Vec<Vec3>> {
    motion.validate(skeleton)?;
    let n = skeleton.len();
    let mut pos = vec![Vec3::ZERO; motion.frames * n];
    let mut wfe = vec![Quat::IDENTITY; n];
    for t in 0..motion.frames {
        fk_frame(
            skeleton,
            &motion.rotations[t * n..(t + 1) * n],
            motion.root_positions[t],
            &mut pos[t * n..(t + 1) * n],
            &mut wfe,
        );
    }
    Ok(pos)
}

/// World joint positions `(T, E)` and world-from-edge rotations `(T, E)` of a motion.
pub fn fk_positions_rotations(skeleton: &Skeleton, motion: &Motion) -> Result<(Vec<Vec3>, Vec<Quat>)> {
    motion.validate(skeleton)?;
    let n = skeleton.len();
    let mut pos = vec![Vec3::ZERO; motion.frames * n];
    let mut wfe = vec![Quat::IDENTITY; motion.frames * n];
    for t in 0..motion.frames {
        let r = t * n..(t + 1) * n;
        fk_frame(skeleton, &motion.rotations[r.clone()], motion.root_positions[t], &mut pos[r.clone()], &mut wfe[r]);
    }
    Ok((pos, wfe))
}

/// FK of a batch of motions: one `(T, E)` position vector (metres) per motion; large batches are split over the
/// available CPU cores.
pub fn fk_batch(skeleton: &Skeleton, motions: &[Motion]) -> Result<Vec<Vec<Vec3>>> {
    crate::par::par_map(motions.len(), |i| fk_positions(skeleton, &motions[i])).into_iter().collect()
}
