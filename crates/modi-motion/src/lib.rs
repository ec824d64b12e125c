//! modi-motion: everything MoDi does with motions once the generator has run, on plain data (no GPU, no other
//! project crate).
//!
//! - [`skeleton`]: [`Skeleton`] (names, parents, offsets in metres, fps, feet) and the model tensor
//!   [`EntityLayout`] (`J = joints + 1 + feet`).
//! - [`motion`]: [`Motion`] (edge representation, unit quaternions `(T, E)`, root positions `(T)` metres, contact
//!   labels `(T, F)`) and [`MotionCodec`] decoding / encoding normalised `(B, 4, J, T)` channel-major tensors.
//! - [`fk`]: forward kinematics in the official edge semantics.
//! - [`gltf`]: glTF 2.0 export (skinned capsule preview or animation only, several clips, crowds).
//! - [`gltf_anim`]: a glTF animation (`.glb`) read as a [`bvh::Bvh`] in the file's joints (for `invert`).
//! - [`bvh`]: BVH parsing, writing (official MoDi layout and a generic one) and conversion to the edge
//!   representation.
//! - [`pose`]: the world frame of exports: characters on the floor ([`Ground`]) and a standing rest pose
//!   ([`RestPose`]), built on the humanoid roles of [`humanoid`].
//! - [`render`]: PNG filmstrips / contact sheets of a motion.
//! - [`retarget`]: the motion put onto a user's own glTF character (joint pairing by humanoid roles, rest-pose
//!   aware rotation transfer, leg-length scaled root), with a report of what it did and measured.
//! - [`stats`]: foot skating, contact agreement, jerk, bone-length drift, quaternion health.
//!
//! Every file write is atomic ([`io::write_atomic`]). Errors are [`MotionError`].

pub mod bvh;
pub mod capsule;
pub mod error;
pub mod fk;
pub mod gltf;
pub mod gltf_anim;
pub mod humanoid;
pub mod io;
pub mod motion;
mod par;
pub mod pose;
pub mod render;
pub mod retarget;
mod rig;
pub mod skeleton;
pub mod stats;

pub use error::{MotionError, Result};
pub use fk::{fk_batch, fk_batch_into, fk_frame, fk_positions, fk_positions_into, fk_positions_rotations};
pub use gltf::{Clip, GltfFormat, GltfOptions, crowd_gltf_bytes, gltf_bytes, write_crowd_gltf, write_gltf};
pub use motion::{Motion, MotionCodec, contact_probability};
pub use pose::{Ground, RestPose};
pub use rig::BranchMode;
pub use skeleton::{EntityLayout, Skeleton};
