//! The export hierarchy shared by the glTF and BVH writers: joint nodes carrying LOCAL rotations, plus zero-offset
//! dummy nodes where the edge representation cannot be expressed with one rotation per joint.
//!
//! In the edge representation the bone towards child `c` of joint `p` is rotated by `q[c]` relative to the frame
//! of the bone into `p` (for the root: by `q[0] * q[c]` in world). When all children of `p` carry the same rotation,
//! the node of `p` gets it as its local rotation. When they differ (possible in generated data, and at the root when
//! under-root edges differ) one dummy node `P_C` with zero translation is inserted between `p` and each
//! child `c`; the dummy gets `q[c]`, the node of `p` gets identity (the root: `q[0]`). This is the official BVH
//! layout (spec §2.4), and it makes exports exact.

use crate::motion::Motion;
use crate::skeleton::Skeleton;
use glam::{Quat, Vec3};

/// Where dummy nodes are inserted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BranchMode {
    /// Only at branching joints whose child rotations differ in some frame of the exported clips (angle > ~3e-6 rad),
    /// exact (the root folds `q[0] * q[c]` when its children agree), and node names stay the joint names otherwise.
    #[default]
    Auto,
    /// At every joint with two or more children (the official MoDi BVH layout). Exact.
    Always,
    /// Never: a branching joint takes its first child's rotation. Lossy when children differ (for retargeting onto
    /// rigs that cannot hold dummies).
    FirstChild,
}

/// How a node's local rotation is computed from a motion frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum RotSource {
    Identity,
    /// `q[0]`.
    Root,
    /// `q[e]`.
    Edge(usize),
    /// `q[0] * q[e]`.
    RootTimesEdge(usize),
}

/// One node of the export hierarchy.
#[derive(Clone, Debug)]
pub(crate) struct RigNode {
    pub name: String,
    pub parent: Option<usize>,
    /// Rest translation relative to the parent node, metres.
    pub translation: Vec3,
    pub rot: RotSource,
    pub children: Vec<usize>,
}

#[derive(Clone, Debug)]
pub(crate) struct Rig {
    /// Parents before children (depth-first, children in joint order, each dummy right before its child).
    pub nodes: Vec<RigNode>,
    /// Node of each skeleton joint.
    pub joint_node: Vec<usize>,
    /// For each skeleton joint `c > 0`: the node whose world transform carries the bone `parent(c) -> c`.
    pub bone_node: Vec<usize>,
}

/// Rotations equal within ~3e-6 rad; compared as normalised f64 so that f32 quaternions a few ulps off unit length
/// (every product of rotations) still compare equal to themselves.
fn same_rotation(a: Quat, b: Quat) -> bool {
    let (a, b) = (a.as_dquat(), b.as_dquat());
    let d = a.dot(b).abs() / (a.length() * b.length());
    d > 1.0 - 1e-12
}

impl Rig {
    /// Build the hierarchy for `skeleton`, deciding dummies from `motions` (all exported clips) in `Auto` mode.
    pub fn build(skeleton: &Skeleton, motions: &[&Motion], mode: BranchMode, names: &dyn Fn(&str) -> String) -> Rig {
        let n = skeleton.len();
        let children = skeleton.children();
        let mut needs_dummies = vec![false; n];
        for p in 0..n {
            let ch = &children[p];
            if ch.is_empty() {
                continue;
            }
            needs_dummies[p] = match mode {
                BranchMode::FirstChild => false,
                BranchMode::Always => ch.len() >= 2,
                BranchMode::Auto => motions.iter().any(|m| {
                    (0..m.frames).any(|t| {
                        let q0 = m.rotation(t, ch[0]);
                        ch[1..].iter().any(|&c| !same_rotation(m.rotation(t, c), q0))
                    })
                }),
            };
        }
        let mut used = std::collections::HashSet::new();
        let mut unique = |base: String| {
            let mut s = base.clone();
            let mut k = 1;
            while !used.insert(s.clone()) {
                s = format!("{base}.{k:03}");
                k += 1;
            }
            s
        };
        // reserve the joint names first so dummies never steal them
        let joint_names: Vec<String> = skeleton.joint_names.iter().map(|j| unique(names(j))).collect();
        let mut rig = Rig { nodes: Vec::new(), joint_node: vec![0; n], bone_node: vec![0; n] };
        // iterative DFS: (joint, parent node)
        let mut stack = vec![(0usize, None::<usize>)];
        while let Some((j, parent_node)) = stack.pop() {
            let ch = &children[j];
            let rot = if ch.is_empty() {
                RotSource::Identity
            } else if needs_dummies[j] {
                if j == 0 { RotSource::Root } else { RotSource::Identity }
            } else if j == 0 {
                RotSource::RootTimesEdge(ch[0])
            } else {
                RotSource::Edge(ch[0])
            };
            let translation = skeleton.offsets_m[j];
            let idx = rig.push(RigNode { name: joint_names[j].clone(), parent: parent_node, translation, rot, children: Vec::new() });
            rig.joint_node[j] = idx;
            let mut next = Vec::new();
            for &c in ch {
                if needs_dummies[j] {
                    let d = rig.push(RigNode {
                        name: unique(names(&format!("{}_{}", skeleton.joint_names[j], skeleton.joint_names[c]))),
                        parent: Some(idx),
                        translation: Vec3::ZERO,
                        rot: RotSource::Edge(c),
                        children: Vec::new(),
                    });
                    rig.bone_node[c] = d;
                    next.push((c, Some(d)));
                } else {
                    rig.bone_node[c] = idx;
                    next.push((c, Some(idx)));
                }
            }
            // pushed in reverse so that children pop (and get numbered) in joint order
            for item in next.into_iter().rev() {
                stack.push(item);
            }
        }
        rig
    }

    fn push(&mut self, node: RigNode) -> usize {
        let i = self.nodes.len();
        if let Some(p) = node.parent {
            self.nodes[p].children.push(i);
        }
        self.nodes.push(node);
        i
    }

    /// Local rotation of node `n` at frame `t` of `m`.
    pub fn local_rotation(&self, n: usize, m: &Motion, t: usize) -> Quat {
        match self.nodes[n].rot {
            RotSource::Identity => Quat::IDENTITY,
            RotSource::Root => m.rotation(t, 0),
            RotSource::Edge(e) => m.rotation(t, e),
            RotSource::RootTimesEdge(e) => (m.rotation(t, 0) * m.rotation(t, e)).normalize(),
        }
    }

    /// Rest-pose world position of every node relative to the rig's root parent, metres (rest rotations are identity).
    pub fn rest_world(&self) -> Vec<Vec3> {
        let mut w = vec![Vec3::ZERO; self.nodes.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            w[i] = n.parent.map(|p| w[p]).unwrap_or(Vec3::ZERO) + n.translation;
        }
        w
    }
}
