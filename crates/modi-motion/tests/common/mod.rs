//! Shared test helpers: a deterministic RNG, test skeletons, random motions, the glTF-Validator runner.
#![allow(dead_code)]

use glam::{Quat, Vec3};
use modi_motion::{Motion, Skeleton};
use std::path::{Path, PathBuf};
use std::process::Command;

/// SplitMix64, for reproducible test data.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }
    pub fn unit_quat(&mut self) -> Quat {
        loop {
            let q = Quat::from_xyzw(self.range(-1., 1.), self.range(-1., 1.), self.range(-1., 1.), self.range(-1., 1.));
            let n = q.length();
            if n > 0.1 && n <= 1.0 {
                return q / n;
            }
        }
    }
}

/// A 7-joint skeleton with a branching inner joint (2 -> 3, 4) and a branching root (0 -> 1, 5).
pub fn branchy_skeleton() -> Skeleton {
    Skeleton::new(
        ["root", "a", "b", "c", "d", "e", "f"].iter().map(|s| s.to_string()).collect(),
        vec![-1, 0, 1, 2, 2, 0, 5],
        vec![
            Vec3::new(0.0, 0.9, 0.0),
            Vec3::new(0.0, 0.2, 0.0),
            Vec3::new(0.05, 0.25, -0.02),
            Vec3::new(0.2, 0.1, 0.0),
            Vec3::new(-0.2, 0.1, 0.03),
            Vec3::new(0.1, -0.4, 0.0),
            Vec3::new(0.0, -0.45, 0.05),
        ],
        30.0,
        vec![6],
    )
    .unwrap()
}

/// A smooth random motion: every edge (including under-root edges) rotates, so branching children differ.
pub fn random_motion(skel: &Skeleton, frames: usize, seed: u64) -> Motion {
    let mut rng = Rng(seed);
    let n = skel.len();
    let a: Vec<Quat> = (0..n).map(|_| rng.unit_quat()).collect();
    let b: Vec<Quat> = (0..n).map(|_| rng.unit_quat()).collect();
    let mut rot = Vec::with_capacity(frames * n);
    let mut root = Vec::with_capacity(frames);
    let mut p = Vec3::new(0.0, 0.9, 0.0);
    for t in 0..frames {
        let s = t as f32 / frames.max(2) as f32;
        for j in 0..n {
            rot.push(a[j].slerp(b[j], s));
        }
        p += Vec3::new(rng.range(-0.03, 0.05), rng.range(-0.01, 0.01), rng.range(-0.02, 0.03));
        root.push(p);
    }
    let contacts = (0..frames * skel.foot_joints.len()).map(|_| if rng.f32() > 0.5 { 1.0 } else { 0.0 }).collect();
    Motion::new(rot, root, contacts, skel.foot_joints.len()).unwrap()
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

/// Run the Khronos glTF-Validator on `files`; panics on any error / warning. When node or the npm package is
/// missing: panics if `CI` is set, otherwise skips with a loud message. Returns the validator output (or None).
pub fn validate_gltf(files: &[PathBuf]) -> Option<String> {
    let dir = repo_root().join("tests/gltf-validator");
    let script = dir.join("validate.mjs");
    let ci = std::env::var_os("CI").is_some();
    let node_ok = Command::new("node").arg("--version").output().map(|o| o.status.success()).unwrap_or(false);
    let pkg_ok = dir.join("node_modules/gltf-validator").is_dir();
    if !node_ok || !pkg_ok {
        let why = if !node_ok { "node is not installed".to_string() } else { format!("run `npm install` in {}", dir.display()) };
        if ci {
            panic!("glTF-Validator unavailable in CI: {why}");
        }
        eprintln!("\n!!!!!!!! SKIPPING glTF-Validator: {why} (set CI=1 to make this a failure) !!!!!!!!\n");
        return None;
    }
    let out = Command::new("node").arg(&script).args(files).output().expect("run node");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{text}");
    assert!(out.status.success(), "glTF-Validator reported problems:\n{text}");
    for f in files {
        assert!(text.contains(&format!("{}: errors=0 warnings=0", f.display())), "no clean report for {}:\n{text}", f.display());
    }
    Some(text)
}

/// `MODI_DATA_DIR` (relative paths are taken relative to the repository root), if set.
pub fn data_dir() -> Option<PathBuf> {
    let d = std::env::var_os("MODI_DATA_DIR")?;
    let p = PathBuf::from(d);
    Some(if p.is_absolute() { p } else { repo_root().join(p) })
}

pub fn max_dist(a: &[Vec3], b: &[Vec3]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (*x - *y).length()).fold(0.0, f32::max)
}

/// A random tree skeleton with `n` joints (random parents, so random branching), offsets up to 0.3 m, 1-2 feet.
pub fn random_skeleton(n: usize, seed: u64) -> Skeleton {
    let mut rng = Rng(seed);
    let parents: Vec<i32> = (0..n).map(|i| if i == 0 { -1 } else { (rng.next_u64() % i as u64) as i32 }).collect();
    let offsets = (0..n)
        .map(|i| if i == 0 { Vec3::new(0.0, 1.0, 0.0) } else { Vec3::new(rng.range(-0.3, 0.3), rng.range(-0.3, 0.3), rng.range(-0.3, 0.3)) })
        .collect();
    let names = (0..n).map(|i| format!("j{i}")).collect();
    let feet = if n > 2 { vec![n - 1, n / 2] } else { vec![n - 1] };
    Skeleton::new(names, parents, offsets, 20.0 + (seed % 40) as f32, feet).unwrap()
}
