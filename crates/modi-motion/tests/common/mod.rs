//! Shared test helpers: a deterministic RNG, test skeletons, random motions, the glTF-Validator runner, a glTF
//! reader that samples node world positions per keyframe (with the `gltf` crate, independent of the writer).
#![allow(dead_code)]

use glam::Mat4;
use glam::{Quat, Vec3};
use modi_motion::{Motion, Skeleton};
use std::collections::HashMap;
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

/// The glTF-Validator's findings for each file without failing on them: the error and warning counts and the
/// distinct `"SEVERITY CODE at /pointer"` of the printed messages; `None` when the validator is unavailable outside
/// CI (panics in CI, as [`validate_gltf`]).
pub fn validator_issues(files: &[PathBuf]) -> Option<Vec<(usize, usize, std::collections::BTreeSet<String>)>> {
    let dir = repo_root().join("tests/gltf-validator");
    let node_ok = Command::new("node").arg("--version").output().map(|o| o.status.success()).unwrap_or(false);
    if !node_ok || !dir.join("node_modules/gltf-validator").is_dir() {
        assert!(std::env::var_os("CI").is_none(), "glTF-Validator unavailable in CI");
        eprintln!("\n!!!!!!!! SKIPPING glTF-Validator: node or the package is missing (set CI=1 to make this a failure) !!!!!!!!\n");
        return None;
    }
    let mut out = Vec::new();
    for f in files {
        let o = Command::new("node").arg(dir.join("validate.mjs")).arg(f).output().expect("run node");
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(text.contains(&format!("{}: errors=", f.display())), "no report for {}:\n{text}", f.display());
        let header = text.lines().find(|l| l.starts_with(&format!("{}: errors=", f.display()))).unwrap_or("");
        let count =
            |key: &str| -> usize { header.split_whitespace().find_map(|w| w.strip_prefix(key)).and_then(|v| v.parse().ok()).unwrap_or(usize::MAX) };
        let kinds = text
            .lines()
            .map(str::trim)
            .filter(|l| l.starts_with("ERROR ") || l.starts_with("WARNING "))
            .map(|l| l.split(": ").next().unwrap_or(l).to_string())
            .collect();
        out.push((count("errors="), count("warnings="), kinds));
    }
    Some(out)
}

/// World positions that three.js shows (GLTFLoader + AnimationMixer, `tests/gltf-validator/play_three.mjs`) for
/// nodes `nodes` of `file` at every keyframe of animation `anim`: `[node][frame]`. `None` when node or the `three`
/// package is missing outside CI (panics in CI).
pub fn three_play(file: &Path, anim: usize, fps: f32, nodes: &[usize]) -> Option<Vec<Vec<Vec3>>> {
    let dir = repo_root().join("tests/gltf-validator");
    let node_ok = Command::new("node").arg("--version").output().map(|o| o.status.success()).unwrap_or(false);
    if !node_ok || !dir.join("node_modules/three").is_dir() {
        assert!(std::env::var_os("CI").is_none(), "three.js playback check unavailable in CI (bash scripts/install-deps.sh)");
        eprintln!("\n!!!!!!!! SKIPPING three.js playback: node or the three package is missing (set CI=1 to make this a failure) !!!!!!!!\n");
        return None;
    }
    let out = Command::new("node")
        .arg(dir.join("play_three.mjs"))
        .arg(file)
        .arg(anim.to_string())
        .arg(fps.to_string())
        .args(nodes.iter().map(|n| n.to_string()))
        .output()
        .expect("run node");
    assert!(out.status.success(), "three.js playback failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("three.js JSON");
    Some(
        nodes
            .iter()
            .map(|n| {
                v["positions"][n.to_string()]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|p| Vec3::new(p[0].as_f64().unwrap() as f32, p[1].as_f64().unwrap() as f32, p[2].as_f64().unwrap() as f32))
                    .collect()
            })
            .collect(),
    )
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

pub fn b64decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("bad base64 {c}"),
    } as u32;
    let b = s.trim_end_matches('=').as_bytes();
    let mut out = Vec::new();
    for ch in b.chunks(4) {
        let mut n = 0u32;
        for (i, c) in ch.iter().enumerate() {
            n |= val(*c) << (18 - 6 * i);
        }
        out.push((n >> 16) as u8);
        if ch.len() > 2 {
            out.push((n >> 8) as u8);
        }
        if ch.len() > 3 {
            out.push(n as u8);
        }
    }
    out
}

pub struct Loaded {
    pub doc: gltf::Document,
    pub buf: Vec<u8>,
}

pub fn load(path: &Path) -> Loaded {
    let bytes = std::fs::read(path).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let buf = match g.blob.clone() {
        Some(b) => b,
        None => match g.document.buffers().next().unwrap().source() {
            gltf::buffer::Source::Uri(u) => b64decode(u.split_once("base64,").unwrap().1),
            gltf::buffer::Source::Bin => panic!("no blob"),
        },
    };
    Loaded { doc: g.document, buf }
}

/// World positions of every named node at every keyframe of animation `anim`: name -> (T) positions.
pub fn sample_world(l: &Loaded, anim: usize, fps: f32) -> HashMap<String, Vec<Vec3>> {
    let doc = &l.doc;
    let a = doc.animations().nth(anim).unwrap();
    let mut rot: HashMap<usize, Vec<Quat>> = HashMap::new();
    let mut tr: HashMap<usize, Vec<Vec3>> = HashMap::new();
    let mut frames = 0;
    for ch in a.channels() {
        let reader = ch.reader(|_| Some(&l.buf[..]));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        for (k, t) in times.iter().enumerate() {
            assert_eq!(*t, k as f32 / fps, "key time {k}");
        }
        assert!(times.windows(2).all(|w| w[1] > w[0]), "times strictly increasing");
        assert_eq!(ch.sampler().interpolation(), gltf::animation::Interpolation::Linear);
        frames = frames.max(times.len());
        let node = ch.target().node().index();
        match reader.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Rotations(r) => {
                let q: Vec<Quat> = r.into_f32().map(Quat::from_array).collect();
                for (k, x) in q.iter().enumerate() {
                    assert!((x.length() - 1.0).abs() < 1e-6, "unit quaternion");
                    if k > 0 {
                        assert!(x.dot(q[k - 1]) >= 0.0, "sign continuity");
                    }
                }
                assert!(rot.insert(node, q).is_none());
            }
            gltf::animation::util::ReadOutputs::Translations(t) => {
                assert!(tr.insert(node, t.map(Vec3::from).collect()).is_none());
            }
            _ => panic!("unexpected channel"),
        }
    }
    let per_node = sample_nodes(l, &rot, &tr, frames);
    let mut out: HashMap<String, Vec<Vec3>> = HashMap::new();
    for node in doc.nodes() {
        // the first node of a name wins (rigs may name a mesh node like its joint)
        out.entry(node.name().unwrap_or("").to_string()).or_insert_with(|| per_node[node.index()].clone());
    }
    out
}

/// World positions `(frames)` of every node (by index) at every keyframe of animation `anim`.
pub fn sample_world_nodes(l: &Loaded, anim: usize, fps: f32) -> Vec<Vec<Vec3>> {
    let a = l.doc.animations().nth(anim).unwrap();
    let (mut rot, mut tr, mut frames) = (HashMap::new(), HashMap::new(), 0);
    for ch in a.channels() {
        let reader = ch.reader(|_| Some(&l.buf[..]));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        for (k, t) in times.iter().enumerate() {
            assert!((t - k as f32 / fps).abs() < 1e-6, "key time {k}");
        }
        frames = frames.max(times.len());
        let node = ch.target().node().index();
        match reader.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Rotations(r) => {
                rot.insert(node, r.into_f32().map(Quat::from_array).collect::<Vec<_>>());
            }
            gltf::animation::util::ReadOutputs::Translations(t) => {
                tr.insert(node, t.map(Vec3::from).collect::<Vec<_>>());
            }
            _ => panic!("unexpected channel"),
        }
    }
    sample_nodes(l, &rot, &tr, frames)
}

fn sample_nodes(l: &Loaded, rot: &HashMap<usize, Vec<Quat>>, tr: &HashMap<usize, Vec<Vec3>>, frames: usize) -> Vec<Vec<Vec3>> {
    let doc = &l.doc;
    let n = doc.nodes().count();
    let mut parent = vec![None; n];
    let mut rest = vec![(Vec3::ZERO, Quat::IDENTITY, Vec3::ONE); n];
    for node in doc.nodes() {
        for c in node.children() {
            parent[c.index()] = Some(node.index());
        }
        let (t, r, s) = node.transform().decomposed();
        rest[node.index()] = (Vec3::from(t), Quat::from_array(r), Vec3::from(s));
    }
    let (rot, tr) = (rot.clone(), tr.clone());
    let mut out: Vec<Vec<Vec3>> = vec![Vec::with_capacity(frames); n];
    for t in 0..frames {
        let mut world: Vec<Option<Mat4>> = vec![None; n];
        fn get(
            i: usize,
            t: usize,
            w: &mut Vec<Option<Mat4>>,
            parent: &[Option<usize>],
            rest: &[(Vec3, Quat, Vec3)],
            rot: &HashMap<usize, Vec<Quat>>,
            tr: &HashMap<usize, Vec<Vec3>>,
        ) -> Mat4 {
            if let Some(m) = w[i] {
                return m;
            }
            let (mut tt, mut rr, ss) = rest[i];
            if let Some(v) = rot.get(&i) {
                rr = v[t.min(v.len() - 1)];
            }
            if let Some(v) = tr.get(&i) {
                tt = v[t.min(v.len() - 1)];
            }
            let local = Mat4::from_scale_rotation_translation(ss, rr, tt);
            let m = match parent[i] {
                Some(p) => get(p, t, w, parent, rest, rot, tr) * local,
                None => local,
            };
            w[i] = Some(m);
            m
        }
        for node in doc.nodes() {
            let m = get(node.index(), t, &mut world, &parent, &rest, &rot, &tr);
            out[node.index()].push(m.w_axis.truncate());
        }
    }
    out
}

/// Rest-pose world matrix of every node of a glTF (node TRS / matrix, no animation), by node index.
pub fn rest_world_matrices(doc: &gltf::Document) -> Vec<Mat4> {
    let n = doc.nodes().count();
    let mut parent = vec![None; n];
    for node in doc.nodes() {
        for c in node.children() {
            parent[c.index()] = Some(node.index());
        }
    }
    let local: Vec<Mat4> = doc.nodes().map(|nd| Mat4::from_cols_array_2d(&nd.transform().matrix())).collect();
    (0..n)
        .map(|mut i| {
            let mut m = local[i];
            while let Some(p) = parent[i] {
                m = local[p] * m;
                i = p;
            }
            m
        })
        .collect()
}
