//! Fault cases of the `modi` CLI that once panicked, aborted or read without bound: each must now exit with code 2,
//! print a message that names the file (or the option) and the problem, and leave no output or temporary file.

use std::path::Path;
use std::process::Command;

mod common;
use common::small_model;

/// Runs `modi` in `dir`; returns (exit code, stderr).
fn modi_in(dir: &Path, args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_modi")).current_dir(dir).args(args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into())
}

/// A valid two-joint BVH with 2 frames.
const TWO_JOINT_BVH: &str = "HIERARCHY\nROOT r\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n  JOINT a\n  {\n    OFFSET 0 1 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n    {\n      OFFSET 0 1 0\n    }\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n0 0 0 0 0 0 1 2 3\n0 0 0 0 0 0 4 5 6\n";

/// A .npy header with `shape` and no data.
fn npy_header_only(path: &Path, shape: &str) {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
    header.push_str(&" ".repeat((64 - (11 + header.len()) % 64) % 64));
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    std::fs::write(path, bytes).unwrap();
}

/// Files in `dir` other than the inputs listed.
fn outputs(dir: &Path, inputs: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !inputs.contains(&n.as_str()))
        .collect();
    v.sort();
    v
}

fn expect_refused(dir: &Path, args: &[&str], names: &str, problem: &str, inputs: &[&str]) {
    let (code, err) = modi_in(dir, args);
    assert_eq!(code, 2, "modi {args:?}: exit {code}, stderr: {err}");
    assert!(!err.contains("panicked"), "modi {args:?} panicked: {err}");
    assert!(err.contains(names) && err.contains(problem), "modi {args:?}: message lacks {names:?} / {problem:?}: {err}");
    assert!(err.len() < 2000, "modi {args:?}: {} bytes of message", err.len());
    assert_eq!(outputs(dir, inputs), Vec::<String>::new(), "modi {args:?} left files behind");
    println!("refused as expected: modi {}\n  {}", args.join(" "), err.lines().next().unwrap_or(""));
}

#[test]
fn npy_shape_that_overflows_is_refused_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    npy_header_only(&d.join("huge.npy"), "(4611686018427387904, 512)");
    let m = small_model();
    for flag in ["--z", "--w", "--wplus"] {
        expect_refused(
            d,
            &["generate", "--model", &m, "--backend", "cpu", flag, "huge.npy", "--out", "o.npy"],
            "huge.npy",
            "more elements than fit",
            &["huge.npy"],
        );
    }
    expect_refused(
        d,
        &["export", "--input", "huge.npy", "--model", &m, "--format", "bvh", "--out", "o.bvh"],
        "huge.npy",
        "more elements than fit",
        &["huge.npy"],
    );
}

#[test]
fn absurd_counts_are_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = small_model();
    let max = u64::MAX.to_string();
    for args in [
        vec!["sample", "--model", &m, "--count", &max, "--out-dir", "o"],
        vec!["sample", "--model", &m, "--count", "1000000000", "--out-dir", "o"],
        vec!["sample", "--model", &m, "--count", "1", "--crowd", "0", "--out-dir", "o"],
        vec!["generate", "--model", &m, "--seed", "0", "--count", "1000000001", "--out", "o.npy"],
        vec!["interpolate", "--model", &m, "--from", "1", "--steps", &max, "--out-dir", "o"],
        vec!["stats", "--model", &m, "--sample", "1000000000"],
        vec!["bench", "--batches", "1000000000"],
    ] {
        let flag = args.iter().rev().find(|a| ["--count", "--crowd", "--steps", "--sample", "--batches"].contains(a)).unwrap();
        expect_refused(d, &args, flag, "is not in", &[]);
    }
}

#[test]
fn bvh_with_a_huge_frame_count_is_refused_without_allocating_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let huge = TWO_JOINT_BVH.replacen("Frames: 2", "Frames: 1000000000", 1);
    std::fs::write(d.join("huge.bvh"), huge).unwrap();
    expect_refused(
        d,
        &["export", "--input", "huge.bvh", "--format", "glb", "--out", "o.glb"],
        "huge.bvh",
        "'Frames: 1000000000' but 2 frame rows",
        &["huge.bvh"],
    );
}

#[cfg(unix)]
#[test]
fn devices_and_folders_as_inputs_are_refused_without_reading() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = small_model();
    expect_refused(d, &["info", "/dev/zero"], "/dev/zero", "not a regular file", &[]);
    expect_refused(d, &["generate", "--model", "/dev/zero", "--seed", "0", "--out", "o.npy"], "/dev/zero", "not a regular file", &[]);
    expect_refused(d, &["generate", "--model", &m, "--backend", "cpu", "--z", "/dev/zero", "--out", "o.npy"], "/dev/zero", "not a regular file", &[]);
    expect_refused(
        d,
        &["export", "--input", "/dev/zero", "--format", "bvh", "--model", &m, "--out", "o.bvh"],
        "/dev/zero",
        "not a regular file",
        &[],
    );
    std::fs::create_dir(d.join("folder.bvh")).unwrap();
    expect_refused(d, &["export", "--input", "folder.bvh", "--format", "glb", "--out", "o.glb"], "folder.bvh", "folder", &["folder.bvh"]);
}

#[test]
fn model_metadata_with_absurd_sizes_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bytes = std::fs::read(small_model()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
    // metadata is JSON inside the safetensors header's JSON: keys appear as \"key\": value
    for (key, value, problem) in
        [("mapping_layers", "1000000000", "mapping_layers is 1000000000, at most 64"), ("fps", "1e-45", "is outside 1 ..= 1000 frames per second")]
    {
        let at = header.find(&format!("\\\"{key}\\\": ")).unwrap_or_else(|| panic!("the golden model's header has no {key}"));
        let start = at + key.len() + 6;
        let end = start + header[start..].find([',', '}']).unwrap();
        let mut changed = format!("{}{value}{}", &header[..start], &header[end..]);
        changed.push_str(&" ".repeat((8 - changed.len() % 8) % 8)); // keep the 8-byte alignment writers use
        let mut out = (changed.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(changed.as_bytes());
        out.extend_from_slice(&bytes[8 + n..]);
        std::fs::write(d.join("bad.safetensors"), out).unwrap();
        expect_refused(d, &["info", "bad.safetensors"], "bad.safetensors", problem, &["bad.safetensors"]);
    }
}

#[test]
fn multi_file_outputs_are_all_or_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = small_model();
    // OUT.w.npy cannot be written (a folder is in its place): OUT.npy must not appear either
    std::fs::create_dir(d.join("o.w.npy")).unwrap();
    expect_refused(
        d,
        &["generate", "--model", &m, "--backend", "cpu", "--seed", "0", "--count", "2", "--out", "o.npy"],
        "o.w.npy",
        "folder",
        &["o.w.npy"],
    );
    // several BVH files from one export: the second cannot be written, so the first is not left behind
    let (code, err) = modi_in(d, &["generate", "--model", &m, "--backend", "cpu", "--seed", "0", "--count", "2", "--out", "two.npy"]);
    assert_eq!(code, 0, "{err}");
    std::fs::create_dir(d.join("x_1.bvh")).unwrap();
    expect_refused(
        d,
        &["export", "--input", "two.npy", "--model", &m, "--format", "bvh", "--out", "x.bvh"],
        "x_1.bvh",
        "folder",
        &["o.w.npy", "two.npy", "two.w.npy", "x_1.bvh"],
    );
}

#[cfg(unix)]
#[test]
fn special_files_and_inputs_are_never_replaced_by_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = small_model();
    let (code, err) = modi_in(d, &["generate", "--model", &m, "--backend", "cpu", "--seed", "0", "--count", "1", "--out", "z.npy"]);
    assert_eq!(code, 0, "{err}");
    let before = std::fs::read(d.join("z.w.npy")).unwrap();
    let inputs = ["z.npy", "z.w.npy"];
    // the W+ input named as the output's sibling / the output itself
    expect_refused(
        d,
        &["generate", "--model", &m, "--backend", "cpu", "--wplus", "z.w.npy", "--out", "z.npy"],
        "z.w.npy",
        "both an input and an output",
        &inputs,
    );
    expect_refused(
        d,
        &["generate", "--model", &m, "--backend", "cpu", "--wplus", "z.w.npy", "--out", "z.w.npy"],
        "z.w.npy",
        "both an input and an output",
        &inputs,
    );
    assert_eq!(std::fs::read(d.join("z.w.npy")).unwrap(), before);
    // a BVH converted onto itself
    let (code, err) = modi_in(d, &["export", "--input", "z.npy", "--model", &m, "--format", "bvh", "--out", "a.bvh"]);
    assert_eq!(code, 0, "{err}");
    let bvh = std::fs::read(d.join("a.bvh")).unwrap();
    let inputs = ["z.npy", "z.w.npy", "a.bvh"];
    expect_refused(d, &["export", "--input", "a.bvh", "--format", "bvh", "--out", "a.bvh"], "a.bvh", "both an input and an output", &inputs);
    assert_eq!(std::fs::read(d.join("a.bvh")).unwrap(), bvh);
    // a FIFO as the output stays a FIFO
    assert!(Command::new("mkfifo").arg(d.join("pipe.npy")).status().unwrap().success());
    let inputs = ["z.npy", "z.w.npy", "a.bvh", "pipe.npy"];
    expect_refused(d, &["export", "--input", "a.bvh", "--format", "positions", "--out", "pipe.npy"], "pipe.npy", "not a regular file", &inputs);
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::symlink_metadata(d.join("pipe.npy")).unwrap().file_type().is_fifo());
}

#[test]
fn seeds_past_the_last_one_are_refused_not_wrapped() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = small_model();
    let max = u64::MAX.to_string();
    expect_refused(
        d,
        &["generate", "--model", &m, "--backend", "cpu", "--seed", &max, "--count", "2", "--out", "o.npy"],
        "--seed",
        "runs past the last seed",
        &[],
    );
    expect_refused(
        d,
        &["sample", "--model", &m, "--backend", "cpu", "--seed", &max, "--count", "2", "--format", "npy", "--out-dir", "o"],
        "--seed",
        "runs past the last seed",
        &[],
    );
    // the last seed itself is fine
    let (code, err) = modi_in(d, &["generate", "--model", &m, "--backend", "cpu", "--seed", &max, "--count", "1", "--out", "o.npy"]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn conversion_errors_name_the_input_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = TWO_JOINT_BVH.split("Frames: 2").next().unwrap().to_string() + "Frames: 0\nFrame Time: 0.5\n";
    std::fs::write(d.join("empty.bvh"), text).unwrap();
    // used to print only "a motion needs at least one frame"
    expect_refused(d, &["export", "--input", "empty.bvh", "--format", "glb", "--out", "o.glb"], "empty.bvh", "at least one frame", &["empty.bvh"]);
    expect_refused(
        d,
        &["export", "--input", "empty.bvh", "--feet", "nope", "--format", "glb", "--out", "o.glb"],
        "empty.bvh",
        "nope",
        &["empty.bvh"],
    );
}

/// Ctrl-C during a many-file export: the process exits with 130, removes its staged temporary files and leaves no
/// output (the batch renames only when every file is written).
#[test]
fn interrupted_export_leaves_no_temporary_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = small_model();
    let (code, err) = modi_in(d, &["generate", "--model", &m, "--backend", "cpu", "--count", "3000", "--seed", "1", "--out", "raw.npy"]);
    assert_eq!(code, 0, "{err}");
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_modi"))
        .current_dir(d)
        .args(["export", "--model", &m, "--input", "raw.npy", "--format", "bvh", "--out", "out/clip.bvh"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // wait until the export is staging files, then interrupt it
    let t0 = std::time::Instant::now();
    let staging = loop {
        let n = std::fs::read_dir(&out).unwrap().count();
        if n >= 5 {
            break n;
        }
        if child.try_wait().unwrap().is_some() || t0.elapsed() > std::time::Duration::from_secs(120) {
            panic!("the export ended before it could be interrupted");
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    let ok = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success();
    assert!(ok, "kill -INT");
    let result = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    let left: Vec<String> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
    println!("interrupted with {staging}+ files staged: exit {:?}, {stderr}", result.status.code());
    assert_eq!(result.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted: removed"), "{stderr}");
    assert!(left.is_empty(), "left behind: {:?}", &left[..left.len().min(5)]);
}
