//! `modi generate --count N` streams its outputs to disk in chunks: the peak memory does not grow with N, the
//! streamed files equal an in-memory run of the same seeds, and an interrupted / failed run leaves nothing behind.
//! (Its own test binary: peak memory is read with `getrusage(RUSAGE_CHILDREN)`, which covers every child of the
//! process, so no other test may spawn children meanwhile.)

use std::path::Path;
use std::process::Command;

mod common;
use common::repo;

/// Largest resident set (bytes) of any child waited for so far.
fn children_peak_rss() -> u64 {
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage writes one rusage struct.
    assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) }, 0);
    u.ru_maxrss as u64 * 1024
}

fn generate(model: &Path, count: usize, out: &Path) {
    let st = Command::new(env!("CARGO_BIN_EXE_modi"))
        .args(["generate", "--backend", "cpu", "--seed", "3", "--count", &count.to_string(), "--model"])
        .arg(model)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
}

#[test]
fn generate_streams_with_bounded_memory_and_equals_the_in_memory_result() {
    let model = repo().join("tests/golden/model_bandai_tiny.safetensors");
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small.npy");
    generate(&model, 300, &small);
    let after_small = children_peak_rss();
    let big = dir.path().join("big.npy");
    let n = 30_000;
    generate(&model, n, &big);
    let after_big = children_peak_rss();
    let bytes = std::fs::metadata(&big).unwrap().len() + std::fs::metadata(dir.path().join("big.w.npy")).unwrap().len();
    println!(
        "generate --count 300: peak RSS {:.1} MB; --count {n}: peak RSS {:.1} MB (outputs {:.0} MB on disk)",
        after_small as f64 / 1e6,
        after_big as f64 / 1e6,
        bytes as f64 / 1e6
    );
    // Holding the outputs in memory would add their size (~780 MB); streamed, the peak stays where it was.
    assert!(after_big < after_small + 64 * 1024 * 1024, "peak RSS grew from {after_small} to {after_big} bytes");
    // The first 300 motions of the streamed file equal the small run (same seeds, chunk-independent).
    let a = modi::npy::read(&small).unwrap();
    let b = modi::npy::read(&big).unwrap();
    assert_eq!(b.shape[0], n);
    assert_eq!(&b.data[..a.data.len()], &a.data[..], "streamed chunks differ from the in-memory run");
    let wa = modi::npy::read(&dir.path().join("small.w.npy")).unwrap();
    let wb = modi::npy::read(&dir.path().join("big.w.npy")).unwrap();
    assert_eq!(&wb.data[..wa.data.len()], &wa.data[..]);
    // A failed streamed run (its W+ sibling cannot be written: a folder is in the way) leaves no output and no
    // temporary file.
    std::fs::create_dir(dir.path().join("fail.w.npy")).unwrap();
    let st = Command::new(env!("CARGO_BIN_EXE_modi"))
        .args(["generate", "--backend", "cpu", "--count", "600", "--model"])
        .arg(&model)
        .arg("--out")
        .arg(dir.path().join("fail.npy"))
        .output()
        .unwrap();
    assert_eq!(st.status.code(), Some(2), "{}", String::from_utf8_lossy(&st.stderr));
    let names: Vec<String> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(!names.iter().any(|n| n == "fail.npy" || n.contains(".tmp-")), "{names:?}");
}
