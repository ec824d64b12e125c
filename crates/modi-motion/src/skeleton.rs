//! Skeletons and the entity layout of a MoDi motion tensor.
//!
//! A [`Skeleton`] has one joint per skeletal entity: joint `i` is the child joint of edge `i`, joint 0 is the root
//! (its entity is the root's world rotation). Joints are ordered parents before children (`parents[i] < i`).
//! Offsets are in **metres**, joint `i` relative to its parent in the parent's rest frame (rest rotations are identity);
//! the root's offset is the rest-pose root translation and is ignored by FK (the root position is animated).
//!
//! The entity layout of the model tensors is: `J = joints + 1 + feet` entities, i.e. the skeletal entities, one
//! global-position entity (the root velocity) and one contact entity per foot, in the order of `foot_joints`.

use crate::error::{MotionError, Result};
use glam::Vec3;

/// A kinematic skeleton (see the module doc for the conventions).
#[derive(Clone, Debug, PartialEq)]
pub struct Skeleton {
    /// Unique non-empty joint names, one per joint.
    pub joint_names: Vec<String>,
    /// Parent joint index per joint; `parents[0] == -1`, `0 <= parents[i] < i` for `i > 0`.
    pub parents: Vec<i32>,
    /// Joint offsets relative to the parent, metres, `(joints)`.
    pub offsets_m: Vec<Vec3>,
    /// Frames per second of motions on this skeleton.
    pub fps: f32,
    /// Joint indices of the feet that carry a contact entity, in contact-entity order.
    pub foot_joints: Vec<usize>,
}

/// Where each kind of entity sits in a `(B, 4, J, T)` model tensor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EntityLayout {
    /// Number of skeletal entities (= joints); entities `0..joints` are quaternions (w, x, y, z).
    pub joints: usize,
    /// Index of the global-position (root velocity, x y z 0) entity, `== joints`.
    pub global_position: usize,
    /// Indices of the contact entities (label in channel 0), one per foot, `joints + 1 ..`.
    pub contacts: Vec<usize>,
}

impl EntityLayout {
    /// Total number of entities `J = joints + 1 + feet`.
    pub fn entities(&self) -> usize {
        self.joints + 1 + self.contacts.len()
    }
}

/// The 20 joints of the official MoDi Mixamo ("Jasper") skeleton, spec §1.3, in entity order.
pub const JASPER_JOINTS: [&str; 20] = [
    "Hips",
    "Spine",
    "Spine1",
    "Spine2",
    "Neck",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
];
/// Parents of [`JASPER_JOINTS`].
pub const JASPER_PARENTS: [i32; 20] = [-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 0, 14, 15, 0, 17, 18];
/// Offsets of [`JASPER_JOINTS`] in centimetres, from the official generated BVH (`generated_30441.bvh`), digit for
/// digit; `modi_core::builder::jasper_skeleton` holds the spec's rounded, mirrored table that the goldens use.
#[allow(clippy::excessive_precision)] // digits as written in the file
pub const JASPER_OFFSETS_CM: [[f32; 3]; 20] = [
    [0.0, 0.0, 0.0],
    [0.0051, 8.711998, -0.691],
    [-0.0092, 8.660301, -1.275],
    [0.0063, 9.852501, -1.857],
    [0.0163, 11.420799, -0.2633],
    [-0.0192, 9.262405, 2.3625],
    [5.6169, 6.732201, -0.3457],
    [10.664888, -0.183372, -2.4407],
    [27.459126, 0.0, 0.0],
    [21.306858, 0.0, 0.0],
    [-5.5803, 6.737503, -0.3444],
    [-10.679335, -0.188484, -2.3839],
    [-27.503529, 0.0, 0.0],
    [-21.306808, 0.0, 0.0],
    [6.8577, -6.739601, 0.3121],
    [-0.36759, -34.731552, -4.5724],
    [0.36759, -34.656704, -6.0674],
    [-6.8761, -6.733299, 0.301],
    [0.347353, -34.795_16, -4.5159],
    [-0.347353, -34.589367, -6.0703],
];

impl Skeleton {
    /// Build and validate a skeleton.
    pub fn new(joint_names: Vec<String>, parents: Vec<i32>, offsets_m: Vec<Vec3>, fps: f32, foot_joints: Vec<usize>) -> Result<Self> {
        let s = Skeleton { joint_names, parents, offsets_m, fps, foot_joints };
        s.validate()?;
        Ok(s)
    }

    /// The official 20-joint MoDi Jasper skeleton (offsets converted to metres), 30 fps, feet LeftFoot / RightFoot.
    pub fn jasper() -> Self {
        Skeleton {
            joint_names: JASPER_JOINTS.iter().map(|s| s.to_string()).collect(),
            parents: JASPER_PARENTS.to_vec(),
            offsets_m: JASPER_OFFSETS_CM.iter().map(|o| Vec3::from_array(*o) * 0.01).collect(),
            fps: 30.0,
            foot_joints: vec![16, 19],
        }
    }

    /// Number of joints (= skeletal entities).
    pub fn len(&self) -> usize {
        self.parents.len()
    }

    /// True when the skeleton has no joints (never for a validated skeleton).
    pub fn is_empty(&self) -> bool {
        self.parents.is_empty()
    }

    /// Parent of joint `i` (`None` for the root).
    pub fn parent(&self, i: usize) -> Option<usize> {
        let p = self.parents[i];
        (p >= 0).then_some(p as usize)
    }

    /// Children of every joint, ascending.
    pub fn children(&self) -> Vec<Vec<usize>> {
        let mut ch = vec![Vec::new(); self.len()];
        for i in 1..self.len() {
            ch[self.parents[i] as usize].push(i);
        }
        ch
    }

    /// Index of the joint called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joint_names.iter().position(|n| n == name)
    }

    /// The entity layout of this skeleton's model tensors.
    pub fn layout(&self) -> EntityLayout {
        let n = self.len();
        EntityLayout { joints: n, global_position: n, contacts: (0..self.foot_joints.len()).map(|f| n + 1 + f).collect() }
    }

    /// True when names and parents are those of the official 20-joint Jasper skeleton (offsets are not compared).
    pub fn is_jasper(&self) -> bool {
        self.parents == JASPER_PARENTS && self.joint_names.iter().zip(JASPER_JOINTS).all(|(a, b)| a == b)
    }

    /// Rest-pose joint positions in metres, `(joints)`: identity rotations, root at `offsets_m[0]`.
    pub fn rest_positions(&self) -> Vec<Vec3> {
        let mut p = vec![Vec3::ZERO; self.len()];
        p[0] = self.offsets_m[0];
        for i in 1..self.len() {
            p[i] = p[self.parents[i] as usize] + self.offsets_m[i];
        }
        p
    }

    /// Check every invariant listed on the fields; reports all problems at once.
    pub fn validate(&self) -> Result<()> {
        let mut errs = Vec::new();
        let n = self.parents.len();
        if n == 0 {
            errs.push("no joints".to_string());
        }
        if self.joint_names.len() != n {
            errs.push(format!("joint_names has {} entries, parents has {n}", self.joint_names.len()));
        }
        if self.offsets_m.len() != n {
            errs.push(format!("offsets_m has {} entries, parents has {n}", self.offsets_m.len()));
        }
        for (i, &p) in self.parents.iter().enumerate() {
            if i == 0 && p != -1 {
                errs.push(format!("parents[0] must be -1 (root), found {p}"));
            }
            if i > 0 && (p < 0 || p as usize >= i) {
                errs.push(format!("parents[{i}] = {p}: expected 0 <= parent < {i} (parents before children)"));
            }
        }
        let mut seen = std::collections::HashSet::new();
        for (i, name) in self.joint_names.iter().enumerate() {
            if name.is_empty() {
                errs.push(format!("joint {i} has an empty name"));
            } else if !seen.insert(name.as_str()) {
                errs.push(format!("joint name {name:?} (joint {i}) is not unique"));
            }
        }
        for (i, o) in self.offsets_m.iter().enumerate() {
            if !o.is_finite() {
                errs.push(format!("offsets_m[{i}] = {o:?} is not finite"));
            }
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            errs.push(format!("fps must be finite and > 0, found {}", self.fps));
        }
        let mut feet = std::collections::HashSet::new();
        for &f in &self.foot_joints {
            if f >= n {
                errs.push(format!("foot joint {f} out of range (joints: {n})"));
            } else if !feet.insert(f) {
                errs.push(format!("foot joint {f} listed twice"));
            }
        }
        if errs.is_empty() { Ok(()) } else { Err(MotionError::Skeleton(errs.join("; "))) }
    }
}
