//! The fuzz corpora as regression tests: every input saved under `fuzz/corpus/<target>/` (seeds and what the fuzzer
//! found interesting) and `fuzz/artifacts/<target>/` (crash reproducers, once fixed) goes through the same code as
//! the fuzz target (`fuzz/fuzz_targets/bodies.rs`) and must return without a panic. Run the fuzzers themselves with
//! `cargo xtask fuzz --minutes N` (nightly Rust + cargo-fuzz).

include!("../../../fuzz/fuzz_targets/bodies.rs");

use std::path::Path;

fn run_corpus(target: &str, body: fn(&[u8])) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    let mut files = Vec::new();
    for dir in [root.join("corpus").join(target), root.join("artifacts").join(target)] {
        if let Ok(rd) = std::fs::read_dir(&dir) {
            files.extend(rd.flatten().map(|e| e.path()).filter(|p| p.is_file()));
        }
    }
    files.sort();
    assert!(!files.is_empty(), "fuzz/corpus/{target} is empty: the seed corpus is part of the repository");
    for f in &files {
        let data = std::fs::read(f).unwrap();
        if std::panic::catch_unwind(|| body(&data)).is_err() {
            panic!("{target}: {} panics", f.display());
        }
    }
    println!("{target}: {} corpus inputs, 0 panics", files.len());
}

#[test]
fn model_file_corpus() {
    run_corpus("model_file", model_file);
}

#[test]
fn npy_file_corpus() {
    run_corpus("npy_file", npy_file);
}

#[test]
fn bvh_file_corpus() {
    run_corpus("bvh_file", bvh_file);
}

#[test]
fn rig_file_corpus() {
    run_corpus("rig_file", rig_file);
}
