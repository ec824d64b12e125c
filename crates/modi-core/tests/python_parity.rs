//! The Rust hierarchy and RNG equal the Python side's (golden JSON written by `python/modi_py/make_goldens.py`).

use modi_core::hierarchy::{LevelTopology, build_hierarchy};
use serde::Deserialize;

fn golden(name: &str) -> String {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden").join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("golden file {} missing: {e}", p.display()))
}

#[derive(Deserialize)]
struct HierarchyGolden {
    parents: Vec<i32>,
    feet: Vec<usize>,
    levels: Vec<LevelTopology>,
}

#[test]
fn hierarchy_equals_python_for_jasper_and_bandai() {
    for file in ["hierarchy_jasper.json", "hierarchy_bandai.json"] {
        let g: HierarchyGolden = serde_json::from_str(&golden(file)).unwrap();
        let ours = build_hierarchy(&g.parents, &g.feet).unwrap();
        assert_eq!(ours.len(), g.levels.len(), "{file}: level count");
        for (l, (a, b)) in ours.iter().zip(&g.levels).enumerate() {
            assert_eq!(a, b, "{file}: level {l} differs");
        }
    }
}

#[derive(Deserialize)]
struct RngSeed {
    z: Vec<f32>,
    splitmix64: Vec<String>,
}

#[derive(Deserialize)]
struct RngGolden {
    seeds: std::collections::BTreeMap<String, RngSeed>,
}

#[test]
fn rng_equals_python() {
    let g: RngGolden = serde_json::from_str(&golden("rng.json")).unwrap();
    assert!(g.seeds.len() >= 3);
    for (seed, want) in &g.seeds {
        let seed: u64 = seed.parse().unwrap();
        let z = modi_core::rng::normal_z(seed, want.z.len());
        assert_eq!(z, want.z, "seed {seed}");
        let mut r = modi_core::rng::SplitMix64::new(seed);
        for s in &want.splitmix64 {
            assert_eq!(r.next_u64(), s.parse::<u64>().unwrap(), "seed {seed}");
        }
    }
}
