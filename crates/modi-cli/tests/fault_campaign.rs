//! The fault campaign of issue 14: bad inputs and faults, generated deterministically from a seed, each run through
//! the real `modi` binary and classified. Categories: mutated model files, mutated .npy files, mutated BVH files,
//! absurd arguments, full disks (RLIMIT_FSIZE on the child, SIGXFSZ ignored, so writes fail with EFBIG), special
//! files as inputs and outputs, and interrupts (SIGINT / SIGTERM / SIGHUP during multi-file writes).
//!
//! Every run must end as a **clear error** (exit 2, a message of < 2 kB naming the offending file or option; or
//! exit 130 with nothing left after an interrupt) or as a **success** whose every new file is a complete, valid
//! output (.npy read back, .glb parsed and its float data finite, .bvh parsed, .json parsed, .png complete). Panics,
//! aborts (any signal death), hangs (60 s), partial files (a temporary `.NAME.tmp-PID-N`, or any new or changed
//! file after a failure), changed inputs, unclear errors and invalid outputs fail the campaign; the table is printed.
//!
//! The normal test run executes a fast sample (`MODI_FAULT_CASES`, default 280, plus the regression cases);
//! `cargo xtask faults [--cases N] [--seed S]` runs the full campaign through this same test (same generator).
//! BVH seeds come from `$MODI_DATA_DIR/fixtures` when it is set (licensed data, read at run time) and from
//! hand-built files always; without it the campaign says so loudly (and fails under `CI`).

use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::ffi::{OsStr, OsString};
use std::io::Read;
use std::os::unix::ffi::{OsStrExt, OsStringExt};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::repo;

/// SplitMix64: the campaign's deterministic source of choices.
struct Rng(u64);

impl Rng {
    fn new(seed: u64, case: u64) -> Self {
        let mut r = Rng(seed ^ case.wrapping_mul(0xD1B5_4A32_D192_ED03));
        r.next();
        r
    }
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.below(v.len())]
    }
    fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 > 1.0 - p
    }
}

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum Cat {
    Model,
    Npy,
    Bvh,
    Args,
    FullDisk,
    Special,
    Interrupt,
    Regression,
}

const CATS: [Cat; 7] = [Cat::Model, Cat::Npy, Cat::Bvh, Cat::Args, Cat::FullDisk, Cat::Special, Cat::Interrupt];

impl Cat {
    fn name(self) -> &'static str {
        match self {
            Cat::Model => "model file mutations",
            Cat::Npy => ".npy mutations",
            Cat::Bvh => "BVH mutations",
            Cat::Args => "absurd arguments",
            Cat::FullDisk => "full disk (RLIMIT_FSIZE)",
            Cat::Special => "special files",
            Cat::Interrupt => "interrupts",
            Cat::Regression => "regression cases",
        }
    }
}

/// What a case creates in its working folder before the run.
#[derive(Clone)]
enum Setup {
    Bytes(Vec<u8>),
    Fifo,
    Dir,
    Symlink(PathBuf),
    /// A hard link to another entry of the folder (created earlier in the list).
    Hardlink(String),
    /// A character device node (major, minor), e.g. a private /dev/null (1, 3) or /dev/full (1, 7).
    Device(u32, u32),
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Stdout {
    Null,
    DevFull,
    ClosedPipe,
}

#[derive(Clone)]
struct Case {
    cat: Cat,
    label: String,
    /// Entries of the working folder: (relative path, what, protected). Protected entries (inputs, devices, FIFOs,
    /// folders) must be unchanged after any run; unprotected ones (e.g. a symlinked output target) only after a
    /// failed run.
    files: Vec<(String, Setup, bool)>,
    args: Vec<OsString>,
    /// A clear error names at least one of these (file names, options).
    names: Vec<String>,
    /// The run must fail (a success would be silent data loss).
    must_fail: bool,
    /// The command writes files on success.
    writes: bool,
    fsize: Option<u64>,
    /// (signal, milliseconds after the start).
    signal: Option<(i32, u64)>,
    stdout: Stdout,
}

impl Case {
    fn new(cat: Cat, label: impl Into<String>, args: Vec<OsString>, names: &[&str]) -> Self {
        Case {
            cat,
            label: label.into(),
            files: Vec::new(),
            args,
            names: names.iter().map(|s| s.to_string()).collect(),
            must_fail: false,
            writes: true,
            fsize: None,
            signal: None,
            stdout: Stdout::Null,
        }
    }
    fn input(mut self, name: &str, bytes: Vec<u8>) -> Self {
        self.files.push((name.into(), Setup::Bytes(bytes), true));
        self
    }
    fn entry(mut self, name: &str, s: Setup, protected: bool) -> Self {
        self.files.push((name.into(), s, protected));
        self
    }
    fn failing(mut self) -> Self {
        self.must_fail = true;
        self
    }
    fn no_files(mut self) -> Self {
        self.writes = false;
        self
    }
}

/// Splits a command line on spaces; `{}` is replaced by `value` (one argument, whatever it contains).
fn cmd(line: &str, value: &OsStr) -> Vec<OsString> {
    line.split(' ').filter(|s| !s.is_empty()).map(|t| if t == "{}" { value.to_os_string() } else { OsString::from(t) }).collect()
}

fn args(line: &str) -> Vec<OsString> {
    cmd(line, OsStr::new(""))
}

// ---------------------------------------------------------------------------------------------------------------
// Seeds of the mutations, built once per campaign.

struct Assets {
    _dir: tempfile::TempDir,
    /// Absolute paths of the golden models (read only; checked unchanged at the end).
    m: String,
    e: String,
    model: Vec<u8>,
    enc_model: Vec<u8>,
    /// (2, 4, J, T) motions of the small model, its W+ (2, 14, 128), z (2, 128), z for the encoder model (2, 64).
    motions: Vec<u8>,
    wplus: Vec<u8>,
    z: Vec<u8>,
    /// 300 motions, for interrupted multi-file writes (absolute path in `dir`).
    big: String,
    /// BVH seeds: (name, text).
    bvhs: Vec<(String, String)>,
    fixtures: usize,
}

const TWO_JOINT_BVH: &str = "HIERARCHY\nROOT r\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n  JOINT a\n  {\n    OFFSET 0 1 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n    {\n      OFFSET 0 1 0\n    }\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n0 0 0 0 0 0 1 2 3\n0 0 0 0 0 0 4 5 6\n";

/// A chain of `depth` joints (or `depth` siblings of the root when `wide`), `frames` frames of zeros.
fn built_bvh(depth: usize, wide: bool, frames: usize) -> String {
    let mut s = String::from("HIERARCHY\nROOT root\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n");
    for k in 0..depth {
        s.push_str(&format!("JOINT j{k}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"));
        if wide {
            s.push_str("}\n");
        }
    }
    if !wide {
        s.push_str("End Site\n{\nOFFSET 0 1 0\n}\n");
        s.push_str(&"}\n".repeat(depth));
    }
    s.push_str("}\nMOTION\n");
    s.push_str(&format!("Frames: {frames}\nFrame Time: 0.0333333\n"));
    let row = vec!["0"; 6 + 3 * depth].join(" ");
    for _ in 0..frames {
        s.push_str(&row);
        s.push('\n');
    }
    s
}

fn modi_bin() -> &'static str {
    env!("CARGO_BIN_EXE_modi")
}

fn run_ok(dir: &Path, a: &[&str]) {
    let out = Command::new(modi_bin()).current_dir(dir).args(a).output().unwrap();
    assert!(out.status.success(), "setup: modi {a:?}: {}", String::from_utf8_lossy(&out.stderr));
}

impl Assets {
    fn build() -> Assets {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let m = repo().join("tests/golden/model_small.safetensors").to_str().unwrap().to_string();
        let e = repo().join("tests/golden/model_small_encoder.safetensors").to_str().unwrap().to_string();
        run_ok(d, &["generate", "--model", &m, "--backend", "cpu", "--seed", "5", "--count", "2", "--out", "base.npy"]);
        run_ok(d, &["generate", "--model", &m, "--backend", "cpu", "--seed", "9", "--count", "300", "--out", "big.npy"]);
        run_ok(d, &["export", "--model", &m, "--input", "base.npy", "--format", "bvh", "--out", "gen.bvh"]);
        let z: Vec<f32> = (0..2 * 128).map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0).collect();
        modi::npy::write(&d.join("z.npy"), &[2, 128], &z).unwrap();
        let mut bvhs = vec![
            ("two_joint.bvh".to_string(), TWO_JOINT_BVH.to_string()),
            ("gen.bvh".to_string(), std::fs::read_to_string(d.join("gen_0.bvh")).unwrap()),
            ("chain.bvh".to_string(), built_bvh(12, false, 40)),
            ("wide.bvh".to_string(), built_bvh(30, true, 5)),
        ];
        let mut fixtures = 0;
        match std::env::var_os("MODI_DATA_DIR") {
            Some(data) => {
                let data = PathBuf::from(data);
                let data = if data.is_absolute() { data } else { repo().join(data) };
                let mut found: Vec<PathBuf> = std::fs::read_dir(data.join("fixtures"))
                    .unwrap_or_else(|e| panic!("MODI_DATA_DIR={}: no fixtures folder: {e}", data.display()))
                    .map(|e| e.unwrap().path())
                    .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
                    .collect();
                found.sort();
                for p in found {
                    bvhs.push((p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read_to_string(&p).unwrap()));
                    fixtures += 1;
                }
            }
            None => {
                assert!(std::env::var_os("CI").is_none(), "CI is set but MODI_DATA_DIR is not: the campaign needs the BVH fixtures");
                eprintln!("MODI_DATA_DIR not set: the BVH category uses ONLY the hand-built seeds (no real mocap fixtures)");
            }
        }
        Assets {
            model: std::fs::read(&m).unwrap(),
            enc_model: std::fs::read(&e).unwrap(),
            motions: std::fs::read(d.join("base.npy")).unwrap(),
            wplus: std::fs::read(d.join("base.w.npy")).unwrap(),
            z: std::fs::read(d.join("z.npy")).unwrap(),
            big: d.join("big.npy").to_str().unwrap().to_string(),
            m,
            e,
            bvhs,
            fixtures,
            _dir: dir,
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Mutations.

fn flip_bytes(r: &mut Rng, mut b: Vec<u8>, lo: usize, hi: usize) -> Vec<u8> {
    let hi = hi.min(b.len());
    if hi > lo {
        for _ in 0..1 + r.below(4) {
            let i = lo + r.below(hi - lo);
            b[i] ^= 1 << r.below(8);
            if r.chance(0.3) {
                b[i] = *r.pick(&[0u8, 0xff, b'"', b'{', b'}', b',', b'9', b'-', 0x80]);
            }
        }
    }
    b
}

fn truncate(r: &mut Rng, mut b: Vec<u8>, header_end: usize) -> Vec<u8> {
    let n = b.len();
    let at = match r.below(4) {
        0 => r.below(header_end.min(n).max(1)),
        1 => n - 1 - r.below(64.min(n)),
        2 => header_end + r.below(64).min(n.saturating_sub(header_end)),
        _ => r.below(n),
    };
    b.truncate(at.min(n));
    b
}

fn st_split(b: &[u8]) -> (serde_json::Map<String, Value>, Vec<u8>) {
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let h: Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    (h.as_object().unwrap().clone(), b[8 + n..].to_vec())
}

fn st_join(h: &serde_json::Map<String, Value>, data: &[u8]) -> Vec<u8> {
    let mut s = serde_json::to_string(h).unwrap();
    s.push_str(&" ".repeat((8 - s.len() % 8) % 8));
    let mut out = (s.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(s.as_bytes());
    out.extend_from_slice(data);
    out
}

/// JSON pointers of every number (or every array) inside `v`.
fn pointers(v: &Value, at: String, numbers: bool, out: &mut Vec<String>) {
    match v {
        Value::Number(_) if numbers => out.push(at),
        Value::Array(a) => {
            if !numbers {
                out.push(at.clone());
            }
            for (i, x) in a.iter().enumerate() {
                pointers(x, format!("{at}/{i}"), numbers, out);
            }
        }
        Value::Object(o) => {
            for (k, x) in o {
                pointers(x, format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")), numbers, out);
            }
        }
        _ => {}
    }
}

fn absurd_number(r: &mut Rng, old: &Value) -> Value {
    let x = old.as_f64().unwrap_or(1.0);
    match r.below(18) {
        0 => json!(0),
        1 => json!(-1),
        2 => json!(1),
        3 => json!(1e300),
        4 => json!(-1e300),
        5 => json!(u64::MAX),
        6 => json!(1e-45),
        7 => json!(0.5),
        8 => json!(1_000_000_000u64),
        9 => json!(4_294_967_296u64),
        10 => Value::Null,
        11 => json!("7"),
        12 => json!([]),
        13 => json!(x * 2.0),
        14 => json!(x + 1.0),
        15 => json!(x - 1.0),
        16 => json!(i64::MIN),
        _ => json!(65_536),
    }
}

/// A mutated model file (from the small model or its encoder variant) and what was done.
fn mutate_model(r: &mut Rng, base: &[u8]) -> (Vec<u8>, String) {
    let n = u64::from_le_bytes(base[..8].try_into().unwrap()) as usize;
    let (mut h, data) = st_split(base);
    let tensors: Vec<String> = h.keys().filter(|k| *k != "__metadata__").cloned().collect();
    let t = r.pick(&tensors).clone();
    match r.below(10) {
        0 => (flip_bytes(r, base.to_vec(), 8, 8 + n), "byte flips in the header".into()),
        1 => (flip_bytes(r, base.to_vec(), 8 + n, base.len()), "byte flips in the tensor data".into()),
        2 => {
            let b = truncate(r, base.to_vec(), 8 + n);
            let l = b.len();
            (b, format!("truncated to {l} bytes"))
        }
        3 => {
            let v: u64 = *r.pick(&[0, 1, 7, n as u64 - 1, n as u64 + 8, base.len() as u64, u64::MAX, 1 << 40, 100_000_001]);
            let mut b = base.to_vec();
            b[..8].copy_from_slice(&v.to_le_bytes());
            (b, format!("header length {v}"))
        }
        4 => {
            let shape: Vec<u64> = h[&t]["shape"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect();
            let new: Value = match r.below(9) {
                0 => json!([]),
                1 => json!([0]),
                2 => json!(shape.iter().map(|d| d * 2).collect::<Vec<_>>()),
                3 => json!(shape.iter().map(|d| d + 1).collect::<Vec<_>>()),
                4 => json!([u64::MAX]),
                5 => json!([4_294_967_296u64, 4_294_967_296u64]),
                6 => json!(shape.iter().rev().collect::<Vec<_>>()),
                7 => json!([shape.clone(), vec![1]].concat()),
                _ => json!([-1]),
            };
            let d = format!("shape of {t} {:?} -> {new}", shape);
            h.get_mut(&t).unwrap()["shape"] = new;
            (st_join(&h, &data), d)
        }
        5 => {
            let dt = *r.pick(&["F16", "F64", "I32", "BF16", "U8", "BOOL", "XYZ", "f32", ""]);
            h.get_mut(&t).unwrap()["dtype"] = json!(dt);
            (st_join(&h, &data), format!("dtype of {t} -> {dt}"))
        }
        6 => {
            let o: Vec<u64> = h[&t]["data_offsets"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect();
            let (a, b) = (o[0], o[1]);
            let len = data.len() as u64;
            let new = match r.below(8) {
                0 => json!([b, a]),
                1 => json!([a, b + 4]),
                2 => json!([a.saturating_sub(4), b]),
                3 => json!([0, u64::MAX]),
                4 => json!([len, len + (b - a)]),
                5 => json!([u64::MAX - 3, u64::MAX]),
                6 => json!([a]),
                _ => json!([len - (b - a) / 2, len + (b - a) / 2]),
            };
            let d = format!("data_offsets of {t} [{a}, {b}] -> {new}");
            h.get_mut(&t).unwrap()["data_offsets"] = new;
            (st_join(&h, &data), d)
        }
        7 | 8 => {
            let text = h["__metadata__"]["modi"].as_str().unwrap().to_string();
            let mut meta: Value = serde_json::from_str(&text).unwrap();
            let mut ptrs = Vec::new();
            let numbers = r.chance(0.7);
            pointers(&meta, String::new(), numbers, &mut ptrs);
            let p = r.pick(&ptrs).clone();
            let slot = meta.pointer_mut(&p).unwrap();
            let d = if numbers {
                let new = absurd_number(r, slot);
                let d = format!("metadata {p}: {slot} -> {new}");
                *slot = new;
                d
            } else {
                let a = slot.as_array_mut().unwrap();
                match r.below(3) {
                    0 => a.clear(),
                    1 if !a.is_empty() => {
                        let x = a[0].clone();
                        a.push(x)
                    }
                    _ => {
                        a.pop();
                    }
                }
                format!("metadata array {p} resized to {}", a.len())
            };
            h.get_mut("__metadata__").unwrap()["modi"] = json!(meta.to_string());
            (st_join(&h, &data), d)
        }
        _ => {
            let d = match r.below(4) {
                0 => {
                    h.remove(&t);
                    format!("tensor {t} removed")
                }
                1 => {
                    let x = h[&t].clone();
                    h.insert(format!("{t}.extra"), x);
                    format!("tensor {t} duplicated under another name")
                }
                2 => {
                    let text = h["__metadata__"]["modi"].as_str().unwrap().to_string();
                    let mut meta: Value = serde_json::from_str(&text).unwrap();
                    let keys: Vec<String> = meta.as_object().unwrap().keys().cloned().collect();
                    let k = r.pick(&keys).clone();
                    meta.as_object_mut().unwrap().remove(&k);
                    h.get_mut("__metadata__").unwrap()["modi"] = json!(meta.to_string());
                    format!("metadata key {k} removed")
                }
                _ => {
                    h.get_mut("__metadata__").unwrap()["modi"] = json!("{not json");
                    "metadata not JSON".into()
                }
            };
            (st_join(&h, &data), d)
        }
    }
}

/// Parts of a .npy file: (version byte, header text, data).
fn npy_split(b: &[u8]) -> (String, Vec<u8>) {
    let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
    (String::from_utf8(b[10..10 + hlen].to_vec()).unwrap(), b[10 + hlen..].to_vec())
}

fn npy_join(version: u8, header: &str, data: &[u8]) -> Vec<u8> {
    let mut b = vec![0x93, b'N', b'U', b'M', b'P', b'Y', version, 0];
    if version == 1 {
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
    } else {
        b.extend_from_slice(&(header.len() as u32).to_le_bytes());
    }
    b.extend_from_slice(header.as_bytes());
    b.extend_from_slice(data);
    b
}

fn mutate_npy(r: &mut Rng, base: &[u8]) -> (Vec<u8>, String) {
    let (header, data) = npy_split(base);
    let shape_at = header.find("'shape': ").unwrap() + 9;
    let shape_end = shape_at + header[shape_at..].find(')').unwrap() + 1;
    let shape = header[shape_at..shape_end].to_string();
    match r.below(11) {
        0 => {
            let d = *r.pick(&["'<f8'", "'>f4'", "'<i4'", "'|u1'", "'<f2'", "'<c8'", "'O'", "'garbage'", "''", "'<f4 '", "5"]);
            (npy_join(1, &header.replace("'<f4'", d), &data), format!("descr -> {d}"))
        }
        1 => {
            let f = *r.pick(&["True", "'yes'", "1", ""]);
            (npy_join(1, &header.replace("False", f), &data), format!("fortran_order -> {f}"))
        }
        2 | 3 => {
            let dims: Vec<u64> = shape.trim_matches(|c| c == '(' || c == ')').split(',').filter_map(|s| s.trim().parse().ok()).collect();
            let new = match r.below(16) {
                0 => "()".to_string(),
                1 => "(0,)".to_string(),
                2 => format!("(0, {})", dims[1..].iter().map(u64::to_string).collect::<Vec<_>>().join(", ")),
                3 => format!("({},)", dims.iter().product::<u64>()),
                4 => "(4611686018427387904, 512)".to_string(),
                5 => format!("({}, 1)", shape.trim_matches(|c| c == '(' || c == ')')),
                6 => format!("(-1, {})", dims[1..].iter().map(u64::to_string).collect::<Vec<_>>().join(", ")),
                7 => format!("({}, {})", dims[0], dims[1..].iter().map(|d| (d + 1).to_string()).collect::<Vec<_>>().join(", ")),
                8 => format!("(1, {})", dims[1..].iter().map(u64::to_string).collect::<Vec<_>>().join(", ")),
                9 => format!("({}, {})", dims[0] + 1, dims[1..].iter().map(u64::to_string).collect::<Vec<_>>().join(", ")),
                10 => "(18446744073709551616,)".to_string(),
                11 => "(1e3, 2)".to_string(),
                12 => "(a, b)".to_string(),
                13 => format!("[{}]", shape.trim_matches(|c| c == '(' || c == ')')),
                14 => format!("({}, {})", dims[0], dims[1..].iter().rev().map(u64::to_string).collect::<Vec<_>>().join(", ")),
                _ => format!("({})", dims.iter().map(|_| "18446744073709551615").collect::<Vec<_>>().join(", ")),
            };
            let h = format!("{}{new}{}", &header[..shape_at], &header[shape_end..]);
            (npy_join(1, &h, &data), format!("shape {shape} -> {new}"))
        }
        4 => {
            let v = *r.pick(&[0u8, 2, 3, 9, 255]);
            let mut b = if v == 2 || v == 3 { npy_join(v, &header, &data) } else { base.to_vec() };
            b[6] = v;
            (b, format!("format version {v}"))
        }
        5 => {
            let mut b = base.to_vec();
            let v: u16 = *r.pick(&[0, 1, header.len() as u16 - 1, header.len() as u16 + 1, u16::MAX]);
            b[8..10].copy_from_slice(&v.to_le_bytes());
            (b, format!("header length {v}"))
        }
        6 => {
            let b = truncate(r, base.to_vec(), 10 + header.len());
            let l = b.len();
            (b, format!("truncated to {l} bytes"))
        }
        7 => {
            let mut b = base.to_vec();
            let extra = *r.pick(&[1usize, 3, 4, 512, 100_000]);
            b.extend((0..extra).map(|i| i as u8));
            (b, format!("{extra} bytes appended"))
        }
        8 => {
            let mut b = base.to_vec();
            let vals = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 3.4e38, -3.4e38, 1e-45, 1e30];
            let n = (b.len() - 10 - header.len()) / 4;
            let mut what = Vec::new();
            for _ in 0..1 + r.below(3) {
                let i = r.below(n);
                let v = *r.pick(&vals);
                let at = 10 + header.len() + 4 * i;
                b[at..at + 4].copy_from_slice(&v.to_le_bytes());
                what.push(format!("[{i}]={v}"));
            }
            (b, format!("values {}", what.join(" ")))
        }
        9 => (flip_bytes(r, base.to_vec(), 0, 10 + header.len()), "byte flips in the header".into()),
        _ => {
            let h = match r.below(4) {
                0 => header.replace("'descr'", "'dtype'"),
                1 => header.replace("'shape': ", "'shape':"),
                2 => header.trim_end().to_string(),
                _ => header.replace('{', ""),
            };
            (npy_join(1, &h, &data), "header dictionary edited".into())
        }
    }
}

fn mutate_bvh(r: &mut Rng, text: &str) -> (Vec<u8>, String) {
    let lines: Vec<&str> = text.lines().collect();
    let motion_at = lines.iter().position(|l| l.trim() == "MOTION").unwrap_or(lines.len() / 2);
    let numbers = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e39", "-0", "99999999999999999999", "1.#QNAN", "x", "", "0x1p3", "1e-320"];
    let join = |v: Vec<String>| v.join("\n").into_bytes();
    match r.below(12) {
        0 | 1 => {
            // one number of the file replaced
            let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            let candidates: Vec<usize> = (0..v.len()).filter(|&i| v[i].split_whitespace().any(|t| t.parse::<f64>().is_ok())).collect();
            let li = *r.pick(&candidates);
            let mut toks: Vec<String> = v[li].split_whitespace().map(String::from).collect();
            let idx: Vec<usize> = (0..toks.len()).filter(|&k| toks[k].parse::<f64>().is_ok()).collect();
            let k = *r.pick(&idx);
            let new = r.pick(&numbers).to_string();
            let d = format!("line {}: {} -> {new:?}", li + 1, toks[k]);
            toks[k] = new;
            v[li] = toks.join(" ");
            (join(v), d)
        }
        2 => {
            let f = *r.pick(&["0", "-1", "1000000000", "18446744073709551616", "abc", "1.5", ""]);
            let fi = lines.iter().position(|l| l.trim_start().starts_with("Frames:")).unwrap_or(motion_at);
            let n: i64 = lines.get(fi).and_then(|l| l.split(':').nth(1)).and_then(|s| s.trim().parse().ok()).unwrap_or(1);
            let f = match r.below(3) {
                0 => (n + 1).to_string(),
                1 => (n - 1).to_string(),
                _ => f.to_string(),
            };
            let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            if fi < v.len() {
                v[fi] = format!("Frames: {f}");
            }
            (join(v), format!("Frames: {f}"))
        }
        3 => {
            let f = *r.pick(&["0", "-0.01", "nan", "1e-300", "1e300", "inf", "x", "0.0000001"]);
            let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            if let Some(i) = v.iter().position(|l| l.trim_start().starts_with("Frame Time:")) {
                v[i] = format!("Frame Time: {f}");
            }
            (join(v), format!("Frame Time: {f}"))
        }
        4 => {
            let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            let ch: Vec<usize> = (0..v.len()).filter(|&i| v[i].trim_start().starts_with("CHANNELS")).collect();
            let i = *r.pick(&ch);
            let new = match r.below(6) {
                0 => "CHANNELS 0".to_string(),
                1 => "CHANNELS 7 Xrotation Yrotation Zrotation Xrotation Yrotation Zrotation Xposition".to_string(),
                2 => "CHANNELS 100 Xrotation".to_string(),
                3 => "CHANNELS -1".to_string(),
                4 => "CHANNELS 3 Wrotation Xrotation Yrotation".to_string(),
                _ => "CHANNELS 4294967296 Xrotation Yrotation Zrotation".to_string(),
            };
            let d = format!("line {}: {new}", i + 1);
            v[i] = new;
            (join(v), d)
        }
        5 => {
            let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            let i = r.below(v.len());
            let d = match r.below(3) {
                0 => {
                    v.remove(i);
                    format!("line {} deleted", i + 1)
                }
                1 => {
                    let x = v[i].clone();
                    v.insert(i, x);
                    format!("line {} duplicated", i + 1)
                }
                _ => {
                    let j = r.below(v.len());
                    v.swap(i, j);
                    format!("lines {} and {} swapped", i + 1, j + 1)
                }
            };
            (join(v), d)
        }
        6 => {
            let b = truncate(r, text.as_bytes().to_vec(), text.find("MOTION").unwrap_or(0));
            let l = b.len();
            (b, format!("truncated to {l} bytes"))
        }
        7 => (flip_bytes(r, text.as_bytes().to_vec(), 0, text.len()), "byte flips".into()),
        8 => {
            let (depth, wide) = *r.pick(&[(200, false), (2000, false), (20_000, false), (100_000, false), (5000, true), (60_000, true)]);
            (built_bvh(depth, wide, 2).into_bytes(), format!("{} of {depth} joints", if wide { "fan" } else { "chain" }))
        }
        9 => {
            let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            let rows: Vec<usize> = (motion_at + 3..v.len()).collect();
            let d = if rows.is_empty() {
                "no frame rows".to_string()
            } else {
                let i = *r.pick(&rows);
                match r.below(3) {
                    0 => {
                        v[i].push_str(" 0");
                        format!("row {} one value too many", i + 1)
                    }
                    1 => {
                        let n = v[i].rfind(' ').unwrap_or(0);
                        v[i].truncate(n);
                        format!("row {} one value short", i + 1)
                    }
                    _ => {
                        v[i] = "9".repeat(200_000);
                        format!("row {} one 200 000-digit number", i + 1)
                    }
                }
            };
            (join(v), d)
        }
        10 => {
            let t = match r.below(5) {
                0 => text.replace('\n', "\r\n"),
                1 => text.replace(' ', "\t"),
                2 => text.replacen("JOINT", "JOINT \u{ff}\u{0}", 1),
                3 => text.replace("ROOT", "JOINT"),
                _ => text.replace("End Site", "JOINT x"),
            };
            (t.into_bytes(), "whitespace / keyword edits".into())
        }
        _ => {
            let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            let names: Vec<usize> = (0..motion_at).filter(|&i| v[i].trim_start().starts_with("JOINT")).collect();
            let d = if names.len() >= 2 {
                let (a, b) = (names[0], names[names.len() - 1]);
                v[b] = v[a].clone();
                "two joints share a name".into()
            } else {
                v.insert(0, "\u{feff}".into());
                "byte-order mark".into()
            };
            (join(v), d)
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Case generators, one per category.

fn model_case(a: &Assets, r: &mut Rng) -> Case {
    let commands: [(&str, bool, bool); 8] = [
        ("info bad.safetensors", false, false),
        ("generate --model bad.safetensors --backend cpu --seed 0 --count 2 --out o.npy", false, true),
        ("sample --model bad.safetensors --backend cpu --count 1 --format glb --out-dir out", false, true),
        ("export --input base.npy --model bad.safetensors --format bvh --out o.bvh", false, true),
        ("encode --model bad.safetensors --backend cpu --input base.npy --out o.wp.npy", true, true),
        ("invert --model bad.safetensors --backend cpu --input gen.bvh --out-dir inv", true, true),
        ("stats --model bad.safetensors --backend cpu --sample 2", false, false),
        ("render --model bad.safetensors --backend cpu --out o.png", false, true),
    ];
    let (line, needs_encoder, writes) = *r.pick(&commands);
    let base = if needs_encoder || r.chance(0.3) { &a.enc_model } else { &a.model };
    let (bytes, what) = mutate_model(r, base);
    let mut c = Case::new(Cat::Model, format!("{what}; {line}"), args(line), &["bad.safetensors"])
        .input("bad.safetensors", bytes)
        .input("base.npy", a.motions.clone())
        .input("gen.bvh", a.bvhs[1].1.as_bytes().to_vec());
    c.writes = writes;
    c
}

fn npy_case(a: &Assets, r: &mut Rng) -> Case {
    let (m, e) = (&a.m, &a.e);
    // (command, which seed file is mutated: 0 motions, 1 W+, 2 z, writes)
    let commands: Vec<(String, usize, bool)> = vec![
        (format!("generate --model {m} --backend cpu --z bad.npy --out o.npy"), 2, true),
        (format!("generate --model {m} --backend cpu --w bad.npy --out o.npy"), 2, true),
        (format!("generate --model {m} --backend cpu --wplus bad.npy --out o.npy"), 1, true),
        (format!("generate --model {m} --backend cpu --seed 0 --count 2 --mix-z bad.npy --out o.npy"), 2, true),
        (format!("generate --model {m} --backend cpu --seed 0 --count 2 --truncation 0.7 --mean-latent bad.npy --out o.npy"), 2, true),
        (format!("export --input bad.npy --model {m} --format glb --out o.glb"), 0, true),
        (format!("export --input bad.npy --model {m} --format gltf --out o.gltf"), 0, true),
        (format!("export --input bad.npy --model {m} --format bvh --out o.bvh"), 0, true),
        (format!("export --input bad.npy --model {m} --format positions --out o.npy"), 0, true),
        (format!("encode --model {e} --backend cpu --input bad.npy --out o.wp.npy"), 0, true),
        (format!("invert --model {e} --backend cpu --input bad.npy --out-dir inv --format npy"), 0, true),
        (format!("stats --model {m} bad.npy"), 0, false),
        (format!("render --model {m} --input bad.npy --out o.png"), 0, true),
        (format!("interpolate --model {m} --backend cpu --space wplus --from-wplus bad.npy --steps 3 --format npy --out-dir out"), 1, true),
    ];
    let (line, which, writes) = r.pick(&commands).clone();
    let base = [&a.motions, &a.wplus, &a.z][which];
    let (bytes, what) = mutate_npy(r, base);
    let mut c = Case::new(Cat::Npy, format!("{what}; {line}"), args(&line), &["bad.npy"]).input("bad.npy", bytes);
    c.writes = writes;
    c
}

fn bvh_case(a: &Assets, r: &mut Rng) -> Case {
    let e = &a.e;
    let commands: Vec<(String, bool)> = vec![
        ("export --input bad.bvh --format glb --out o.glb".into(), true),
        ("export --input bad.bvh --format gltf --out o.gltf".into(), true),
        ("export --input bad.bvh --format bvh --out o.bvh".into(), true),
        ("export --input bad.bvh --format positions --out o.npy".into(), true),
        ("stats bad.bvh".into(), false),
        (format!("invert --model {e} --backend cpu --input bad.bvh --out-dir inv --format bvh"), true),
        ("render --input bad.bvh --out o.png".into(), true),
    ];
    let (line, writes) = r.pick(&commands).clone();
    let (seed_name, text) = r.pick(&a.bvhs);
    let (bytes, what) = mutate_bvh(r, text);
    let mut c = Case::new(Cat::Bvh, format!("{seed_name}: {what}; {line}"), args(&line), &["bad.bvh"]).input("bad.bvh", bytes);
    c.writes = writes;
    c
}

fn args_case(a: &Assets, r: &mut Rng) -> Case {
    let (m, e) = (&a.m, &a.e);
    let ints: Vec<OsString> = [
        "0",
        "-1",
        "18446744073709551615",
        "18446744073709551616",
        "9223372036854775808",
        "-9223372036854775809",
        "4294967296",
        "1000000001",
        "100001",
        "1e3",
        "0x10",
        "1.5",
        "",
        " 1",
        "+1",
        "NaN",
        "inf",
        "\u{661}",
        "1_000",
        "--",
    ]
    .iter()
    .map(OsString::from)
    .chain([OsString::from("9".repeat(400))])
    .collect();
    let floats: Vec<OsString> =
        ["NaN", "nan", "inf", "-inf", "1e39", "-1e39", "3.4e38", "1e-45", "-0", "-5", "1e308", "", "0x1p3", "1,5", "infinity", "1e400"]
            .iter()
            .map(OsString::from)
            .collect();
    let mut paths: Vec<OsString> =
        ["", ".", "..", "../", "nodir/o.npy", "/proc/o.npy", "/sys/o.npy", "o.npy/", " ", "-", "o\nnl.npy"].iter().map(OsString::from).collect();
    paths.push(OsString::from("x".repeat(300) + ".npy"));
    paths.push(OsString::from(format!("{}/o.npy", "d".repeat(5000))));
    paths.push(OsString::from_vec(b"o\xff\xfe.npy".to_vec()));
    // (command with a {} slot, the option named, value kind: 0 int, 1 float, 2 path)
    let templates: Vec<(String, &str, usize)> = vec![
        (format!("generate --model {m} --backend cpu --seed {{}} --count 2 --out o.npy"), "--seed", 0),
        (format!("generate --model {m} --backend cpu --seed 0 --count {{}} --out o.npy"), "--count", 0),
        (format!("generate --model {m} --backend cpu --seed 0 --count 2 --truncation {{}} --out o.npy"), "--truncation", 1),
        (format!("generate --model {m} --backend cpu --seed 0 --count 2 --mix-seed {{}} --out o.npy"), "--mix-seed", 0),
        (format!("generate --model {m} --backend cpu --seed 0 --count 2 --mix-seed 3 --inject-index {{}} --out o.npy"), "--inject-index", 0),
        (format!("generate --model {m} --backend cpu --seed 0 --out {{}}"), "--out", 2),
        ("generate --model {} --backend cpu --seed 0 --out o.npy".into(), "--model", 2),
        (format!("sample --model {m} --backend cpu --count {{}} --format npy --out-dir out"), "--count", 0),
        (format!("sample --model {m} --backend cpu --count 1 --seed {{}} --format npy --out-dir out"), "--seed", 0),
        (format!("sample --model {m} --backend cpu --count 1 --truncation {{}} --format glb --out-dir out"), "--truncation", 1),
        (format!("sample --model {m} --backend cpu --count 1 --crowd {{}} --out-dir out"), "--crowd", 0),
        (format!("sample --model {m} --backend cpu --count 1 --format bvh --out-dir {{}}"), "--out-dir", 2),
        (format!("sample --model {m} --backend cpu --count 1 --format glb --prefix {{}} --out-dir out"), "--prefix", 2),
        (format!("interpolate --model {m} --backend cpu --from {{}} --to 2 --steps 2 --format npy --out-dir out"), "--from", 0),
        (format!("interpolate --model {m} --backend cpu --from 1 --to 2 --steps {{}} --format npy --out-dir out"), "--steps", 0),
        (format!("mix --model {m} --backend cpu --coarse 1 --fine 2 --inject-index {{}} --format npy --out-dir out"), "--inject-index", 0),
        (format!("mix --model {m} --backend cpu --coarse {{}} --fine 2 --format npy --out-dir out"), "--coarse", 0),
        (format!("mix --model {m} --backend cpu --coarse 1 --fine 2 --truncation {{}} --format bvh --out-dir out"), "--truncation", 1),
        (format!("render --model {m} --backend cpu --panels {{}} --out o.png"), "--panels", 0),
        (format!("render --model {m} --backend cpu --columns {{}} --out o.png"), "--columns", 0),
        (format!("render --model {m} --backend cpu --azimuth {{}} --out o.png"), "--azimuth", 1),
        (format!("render --model {m} --backend cpu --elevation {{}} --out o.png"), "--elevation", 1),
        (format!("render --model {m} --backend cpu --seed {{}} --out o.png"), "--seed", 0),
        (format!("stats --model {m} --backend cpu --sample {{}}"), "--sample", 0),
        (format!("encode --model {e} --backend cpu --input base.npy --prefix {{}} --out o.wp.npy"), "--prefix", 0),
        (format!("encode --model {e} --backend cpu --input base.npy --inbetween {{}} --out o.wp.npy"), "--inbetween", 0),
        (format!("invert --model {e} --backend cpu --input gen.bvh --fps {{}} --out-dir inv"), "--fps", 0),
        (format!("invert --model {e} --backend cpu --input gen.bvh --hop {{}} --out-dir inv"), "--hop", 0),
        ("export --input gen.bvh --format {} --out o.glb".to_string(), "--format", 2),
        ("export --input gen.bvh --format glb --out {}".into(), "--out", 2),
        (format!("export --input base.npy --model {m} --format bvh --out {{}}"), "--out", 2),
        ("export --input gen.bvh --format glb --feet {} --out o.glb".into(), "--feet", 2),
        ("export --input {} --format glb --out o.glb".into(), "--input", 2),
        ("bench --batches {} --backends nope".into(), "--batches", 0),
    ];
    let (line, opt, kind) = r.pick(&templates).clone();
    let value = match kind {
        0 => r.pick(&ints).clone(),
        1 => r.pick(&floats).clone(),
        _ => r.pick(&paths).clone(),
    };
    let line_s = line.replace("{}", &value.to_string_lossy());
    let v = value.to_string_lossy().into_owned();
    // the option, also as a message spells it ("--inject-index" -> "inject-index", "inject index")
    let stem = opt.trim_start_matches('-');
    let mut names = vec![opt.to_string(), stem.to_string(), stem.replace('-', " ")];
    if v.starts_with('-') {
        // clap takes a value that starts with '-' for an option and names it: "unexpected argument '-i' found"
        names.push("unexpected argument".into());
    }
    if line.starts_with("bench") {
        names.push("nope".into());
    }
    if !v.is_empty() && value.to_str().is_none() {
        // clap: "invalid UTF-8 was detected in one or more arguments" (it names the problem, not the option)
        names.push("invalid UTF-8".into());
    }
    if kind == 2 && !v.is_empty() {
        names.push(v.chars().take(60).collect());
    }
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut c = Case::new(Cat::Args, format!("{opt} {value:?}; {line_s}"), cmd(&line, &value), &names)
        .input("base.npy", a.motions.clone())
        .input("gen.bvh", a.bvhs[1].1.as_bytes().to_vec());
    c.writes = !line.starts_with("stats") && !line.starts_with("bench");
    // `bench` runs the official-size network: only values it refuses before running belong here
    if line.starts_with("bench") {
        c.must_fail = true;
    }
    c
}

/// Writing commands and formats with the names their errors must give.
fn writing_commands(a: &Assets) -> Vec<(String, Vec<&'static str>)> {
    let (m, e) = (&a.m, &a.e);
    let mut v: Vec<(String, Vec<&'static str>)> = vec![
        (format!("generate --model {m} --backend cpu --seed 0 --count 2 --out o.npy"), vec!["o.npy", "o.w.npy"]),
        (format!("generate --model {m} --backend cpu --seed 0 --count 600 --out o.npy"), vec!["o.npy", "o.w.npy"]),
        (format!("generate --model {m} --backend cpu --seed 0 --count 3 --sub-motions --out o.npy"), vec!["o.npy", "o.w.npy", "o.sub"]),
        (format!("encode --model {e} --backend cpu --input base.npy --out o.wp.npy"), vec!["o.wp.npy"]),
        (format!("render --model {m} --backend cpu --out o.png"), vec!["o.png"]),
        ("export --input gen.bvh --format glb --out o.glb".into(), vec!["o.glb"]),
    ];
    for f in ["glb", "gltf", "bvh", "npy"] {
        v.push((format!("sample --model {m} --backend cpu --count 3 --format {f} --out-dir out"), vec!["out/"]));
        v.push((format!("interpolate --model {m} --backend cpu --from 1 --to 2 --steps 3 --format {f} --out-dir out"), vec!["out/"]));
        v.push((format!("mix --model {m} --backend cpu --coarse 1 --fine 2 --format {f} --out-dir out"), vec!["out/"]));
    }
    v.push((format!("sample --model {m} --backend cpu --count 3 --format glb --one-file --out-dir out"), vec!["out/"]));
    v.push((format!("sample --model {m} --backend cpu --count 1 --crowd 3 --format bvh --out-dir out"), vec!["out/"]));
    for (f, ext) in [("glb", "glb"), ("gltf", "gltf"), ("bvh", "bvh"), ("positions", "npy")] {
        v.push((format!("export --input base.npy --model {m} --format {f} --out o.{ext}"), vec!["o.", "o_"]));
    }
    for f in ["glb", "bvh", "npy"] {
        v.push((format!("invert --model {e} --backend cpu --input gen.bvh --format {f} --out-dir inv"), vec!["inv/"]));
    }
    v
}

fn full_disk_case(a: &Assets, r: &mut Rng) -> Case {
    let cmds = writing_commands(a);
    let (line, names) = r.pick(&cmds).clone();
    let limit: u64 = match r.below(4) {
        0 => *r.pick(&[0, 1, 7, 128, 1000, 4096, 10_000, 65_536, 200_000]),
        1 => r.below(50_000) as u64,
        2 => r.below(1_000_000) as u64,
        _ => r.below(20_000_000) as u64,
    };
    let mut c = Case::new(Cat::FullDisk, format!("RLIMIT_FSIZE {limit}; {line}"), args(&line), &names)
        .input("base.npy", a.motions.clone())
        .input("gen.bvh", a.bvhs[1].1.as_bytes().to_vec());
    c.fsize = Some(limit);
    c
}

fn special_case(a: &Assets, r: &mut Rng) -> Case {
    let m = &a.m;
    let e = &a.e;
    let base = |c: Case| c.input("base.npy", a.motions.clone()).input("gen.bvh", a.bvhs[1].1.as_bytes().to_vec()).input("w.npy", a.wplus.clone());
    // outputs: (what is at the output path, setup, protected, must the run fail)
    let targets: Vec<(&str, Setup, bool, bool)> = vec![
        ("private /dev/null node", Setup::Device(1, 3), true, true),
        ("private /dev/full node", Setup::Device(1, 7), true, true),
        ("FIFO without a reader", Setup::Fifo, true, true),
        ("folder", Setup::Dir, true, true),
        ("symlink to /dev/full", Setup::Symlink("/dev/full".into()), true, true),
        ("symlink to /dev/null", Setup::Symlink("/dev/null".into()), true, true),
        ("dangling symlink", Setup::Symlink("missing/nowhere.x".into()), false, false),
        ("symlink loop", Setup::Symlink("T".into()), true, true),
        ("symlink to a folder", Setup::Symlink("adir".into()), true, true),
        ("symlink to a regular file", Setup::Symlink("victim.bin".into()), false, false),
        ("existing regular file", Setup::Bytes(b"old contents".to_vec()), false, false),
    ];
    // (command writing T, whether T is a folder option: there a folder, or a link to one, is the normal case)
    let writers: Vec<(String, bool)> = vec![
        (format!("generate --model {m} --backend cpu --seed 0 --count 2 --out T"), false),
        (format!("export --input base.npy --model {m} --format glb --out T"), false),
        ("export --input gen.bvh --format bvh --out T".into(), false),
        ("export --input gen.bvh --format positions --out T".into(), false),
        (format!("encode --model {e} --backend cpu --input base.npy --out T"), false),
        (format!("render --model {m} --backend cpu --out T"), false),
        (format!("sample --model {m} --backend cpu --count 2 --format bvh --out-dir T"), true),
        (format!("invert --model {e} --backend cpu --input gen.bvh --out-dir T"), true),
    ];
    // inputs: (flag slot kind, command with {} for the input, must fail)
    let input_paths: Vec<(&str, Option<Setup>, &str)> = vec![
        ("/dev/zero", None, "/dev/zero"),
        ("/dev/null", None, "/dev/null"),
        ("/dev/urandom", None, "/dev/urandom"),
        ("/dev/full", None, "/dev/full"),
        ("/proc/self/status", None, "/proc/self/status"),
        ("/proc/self/mem", None, "/proc/self/mem"),
        ("FIFO without a writer", Some(Setup::Fifo), "I"),
        ("folder", Some(Setup::Dir), "I"),
        ("dangling symlink", Some(Setup::Symlink("missing.x".into())), "I"),
        ("symlink loop", Some(Setup::Symlink("I".into())), "I"),
        ("symlink to /dev/zero", Some(Setup::Symlink("/dev/zero".into())), "I"),
        ("empty file", Some(Setup::Bytes(Vec::new())), "I"),
        ("missing file", None, "missing.input"),
    ];
    let readers: Vec<String> = vec![
        "info {}".into(),
        format!("generate --model {{}} --backend cpu --seed 0 --out o.npy"),
        format!("generate --model {m} --backend cpu --z {{}} --out o.npy"),
        format!("generate --model {m} --backend cpu --wplus {{}} --out o.npy"),
        format!("generate --model {m} --backend cpu --seed 0 --truncation 0.5 --mean-latent {{}} --out o.npy"),
        format!("export --input {{}} --model {m} --format glb --out o.glb"),
        "export --input gen.bvh --rig {} --format glb --out o.glb".into(),
        "export --input gen.bvh --rig gen.bvh --map {} --format glb --out o.glb".into(),
        format!("encode --model {e} --backend cpu --input {{}} --out o.wp.npy"),
        format!("invert --model {e} --backend cpu --input {{}} --out-dir inv"),
        format!("invert --model {e} --backend cpu --input gen.bvh --map {{}} --out-dir inv"),
        "stats {}".into(),
        "render --input {} --out o.png".into(),
    ];
    match r.below(10) {
        0..=3 => {
            let (what, setup, protected, must_fail) = r.pick(&targets).clone();
            let (line, folder_option) = r.pick(&writers).clone();
            let t = "T";
            let is_folder = matches!(setup, Setup::Dir) || matches!(setup, Setup::Symlink(ref p) if p == Path::new("adir"));
            let must_fail = must_fail && !(folder_option && is_folder);
            let mut c = base(Case::new(Cat::Special, format!("output is a {what}; {line}"), args(&line), &[t]))
                .entry("adir", Setup::Dir, true)
                .entry("victim.bin", Setup::Bytes(b"victim".to_vec()), !matches!(setup, Setup::Symlink(ref p) if p == Path::new("victim.bin")))
                .entry(t, setup, protected);
            c.must_fail = must_fail;
            c
        }
        4..=6 => {
            let (what, setup, path) = r.pick(&input_paths).clone();
            let line = r.pick(&readers).clone();
            let mut c = base(Case::new(Cat::Special, format!("input is {what}; {line}"), cmd(&line, OsStr::new(path)), &[path]));
            if let Some(s) = setup {
                c = c.entry(path, s, true);
            }
            c.must_fail = true;
            c.writes = !line.starts_with("info") && !line.starts_with("stats");
            c
        }
        7 | 8 => {
            // output == input, under several spellings: (command, the input, its bytes, an extra link to it)
            let bvh = a.bvhs[1].1.clone().into_bytes();
            // (command, the input, its bytes, an extra link to it)
            type SameFileCase<'a> = (String, &'a str, Vec<u8>, Option<(&'a str, Setup)>);
            let cases: Vec<SameFileCase> = vec![
                ("export --input in.bvh --format bvh --out in.bvh".into(), "in.bvh", bvh.clone(), None),
                ("export --input in.bvh --format bvh --out ./in.bvh".into(), "in.bvh", bvh.clone(), None),
                (
                    "export --input in.bvh --format bvh --out link.bvh".into(),
                    "in.bvh",
                    bvh.clone(),
                    Some(("link.bvh", Setup::Symlink("in.bvh".into()))),
                ),
                (
                    "export --input in.bvh --format bvh --out hard.bvh".into(),
                    "in.bvh",
                    bvh.clone(),
                    Some(("hard.bvh", Setup::Hardlink("in.bvh".into()))),
                ),
                (
                    "export --input link.bvh --format glb --out in.bvh".into(),
                    "in.bvh",
                    bvh.clone(),
                    Some(("link.bvh", Setup::Symlink("in.bvh".into()))),
                ),
                ("export --input in.joints.json --format positions --out in.npy".into(), "in.joints.json", bvh.clone(), None),
                (format!("export --input in.npy --model {m} --format positions --out in.npy"), "in.npy", a.motions.clone(), None),
                (format!("export --input in.npy --model {m} --format bvh --out in.bvh"), "in.npy", a.motions.clone(), None),
                (format!("generate --model {m} --backend cpu --wplus in.npy --out in.npy"), "in.npy", a.wplus.clone(), None),
                (format!("generate --model {m} --backend cpu --wplus in.w.npy --out in.npy"), "in.w.npy", a.wplus.clone(), None),
                (format!("generate --model {m} --backend cpu --z in.npy --out ../w/in.npy"), "in.npy", a.z.clone(), None),
                (format!("encode --model {e} --backend cpu --input in.npy --out in.npy"), "in.npy", a.motions.clone(), None),
                (
                    format!("invert --model {e} --backend cpu --input in.target.npy --format npy --out-dir ."),
                    "in.target.npy",
                    a.motions.clone(),
                    None,
                ),
            ];
            let (line, input, bytes, extra) = r.pick(&cases).clone();
            let mut c = Case::new(Cat::Special, format!("output is the input; {line}"), args(&line), &[input]).input(input, bytes);
            if let Some((n, s)) = extra {
                c = c.entry(n, s, false);
                c.names.push(n.to_string());
            }
            c
        }
        _ => {
            let (line, sink) = *r.pick(&[
                ("info {}", Stdout::DevFull),
                ("stats --model {} --backend cpu --sample 2", Stdout::DevFull),
                ("stats gen.bvh", Stdout::DevFull),
                ("info {}", Stdout::ClosedPipe),
                ("stats --model {} --backend cpu --sample 2", Stdout::ClosedPipe),
                ("export --input gen.bvh --format glb --out o.glb", Stdout::DevFull),
                ("export --input gen.bvh --format glb --out o.glb", Stdout::ClosedPipe),
            ]);
            let mut c = base(Case::new(
                Cat::Special,
                format!("stdout is {}; {line}", if sink == Stdout::DevFull { "/dev/full" } else { "a closed pipe" }),
                cmd(line, OsStr::new(m)),
                &["stdout"],
            ));
            c.stdout = sink;
            c.writes = line.starts_with("export");
            // a full stdout is a write error the user must hear of; a closed pipe (`| head`) ends quietly
            c.must_fail = sink == Stdout::DevFull && !line.starts_with("export");
            c
        }
    }
}

fn interrupt_case(a: &Assets, r: &mut Rng) -> Case {
    let (m, big) = (&a.m, &a.big);
    let lines = [
        (format!("export --input {big} --model {m} --format bvh --out out/clip.bvh"), 2500),
        (format!("export --input {big} --model {m} --format glb --out out/clip.glb"), 2500),
        (format!("export --input {big} --model {m} --format positions --out out/p.npy"), 1500),
        (format!("sample --model {m} --backend cpu --count 200 --format bvh --out-dir out"), 2500),
        (format!("sample --model {m} --backend cpu --count 100 --format glb --out-dir out"), 2500),
        (format!("generate --model {m} --backend cpu --seed 0 --count 6000 --out out/o.npy"), 2500),
        (format!("interpolate --model {m} --backend cpu --from 1 --to 2 --steps 150 --format bvh --out-dir out"), 2500),
    ];
    let (line, span) = r.pick(&lines).clone();
    let sig = *r.pick(&[libc::SIGINT, libc::SIGTERM, libc::SIGHUP]);
    let at = 40 + r.below(span) as u64;
    let mut c = Case::new(Cat::Interrupt, format!("signal {sig} at {at} ms; {line}"), args(&line), &["out"]).entry("out", Setup::Dir, false);
    c.signal = Some((sig, at));
    c
}

fn generate_case(a: &Assets, seed: u64, i: usize) -> Case {
    let mut r = Rng::new(seed, i as u64);
    match CATS[i % CATS.len()] {
        Cat::Model => model_case(a, &mut r),
        Cat::Npy => npy_case(a, &mut r),
        Cat::Bvh => bvh_case(a, &mut r),
        Cat::Args => args_case(a, &mut r),
        Cat::FullDisk => full_disk_case(a, &mut r),
        Cat::Special => special_case(a, &mut r),
        Cat::Interrupt | Cat::Regression => interrupt_case(a, &mut r),
    }
}

/// Cases of bugs the campaign found (each once a failure), always run.
fn regressions(a: &Assets) -> Vec<Case> {
    let m = &a.m;
    let reg = |label: &str, line: &str, names: &[&str]| Case::new(Cat::Regression, label, args(line), names);
    let mut v = vec![
        // `modi info > /dev/full` exited 0 with nothing written (stdout errors other than a closed pipe were ignored)
        reg("stdout /dev/full: info", &format!("info {m}"), &["stdout"]).failing().no_files(),
        reg("stdout /dev/full: stats", &format!("stats --model {m} --backend cpu --sample 2"), &["stdout"]).failing().no_files(),
        // a FIFO as an input blocked in open() forever (the regular-file check came after the open)
        reg("FIFO as the model", "info I", &["I"]).entry("I", Setup::Fifo, true).failing().no_files(),
        reg("FIFO as --z", &format!("generate --model {m} --backend cpu --z I --out o.npy"), &["I"]).entry("I", Setup::Fifo, true).failing(),
        reg("FIFO as a BVH input", "export --input I --format glb --out o.glb", &["I"]).entry("I", Setup::Fifo, true).failing(),
        // `export --out /` (or `.` or `dir/`) with several motions wrote /motion_K.bvh into that folder
        reg("export --out a folder", &format!("export --input base.npy --model {m} --format bvh --out ../"), &["--out"])
            .input("base.npy", a.motions.clone())
            .failing(),
        reg("export --out .", &format!("export --input base.npy --model {m} --format bvh --out ."), &["--out"])
            .input("base.npy", a.motions.clone())
            .failing(),
        reg("export --out d/ (a folder)", &format!("export --input base.npy --model {m} --format bvh --out d/"), &["--out"])
            .input("base.npy", a.motions.clone())
            .entry("d", Setup::Dir, true)
            .failing(),
        // negative numbers were taken for options ("unexpected argument '-3' found")
        reg("render --azimuth -30", &format!("render --model {m} --backend cpu --azimuth -30 --elevation -10 --out o.png"), &[]),
        reg("generate --truncation -0.5", &format!("generate --model {m} --backend cpu --seed 0 --truncation -0.5 --out o.npy"), &[]),
        // a chain of 100 000 joints kept the BVH importer busy for minutes
        reg("BVH chain of 100 000 joints", "export --input bad.bvh --format glb --out o.glb", &["bad.bvh"])
            .input("bad.bvh", built_bvh(100_000, false, 1).into_bytes())
            .failing(),
    ];
    v[0].stdout = Stdout::DevFull;
    v[1].stdout = Stdout::DevFull;
    // an export's list of written files on a full stdout: a warning, the complete output stays (exit 0)
    let mut c =
        reg("stdout /dev/full: export", "export --input gen.bvh --format glb --out o.glb", &[]).input("gen.bvh", a.bvhs[1].1.as_bytes().to_vec());
    c.stdout = Stdout::DevFull;
    v.push(c);
    // `sample --crowd` wrote crowd.glb after committing the clips: a full disk there left the clips behind
    let mut c = reg(
        "full disk while writing crowd.glb",
        &format!("sample --model {m} --backend cpu --count 1 --crowd 3 --format bvh --out-dir out"),
        &["out/"],
    )
    .failing();
    c.fsize = Some(67_696);
    v.push(c);
    // a psi of 3.4e38 failed late with "generated motion contains NaN or infinity", naming no option
    v.push(
        reg(
            "--truncation 3.4e38",
            &format!("mix --model {m} --backend cpu --coarse 1 --fine 2 --truncation 3.4e38 --format bvh --out-dir out"),
            &["--truncation"],
        )
        .failing(),
    );
    v.push(reg("--truncation 100", &format!("generate --model {m} --backend cpu --seed 0 --count 2 --truncation 100 --out o.npy"), &[]));
    // a normalisation std of 1.8e19 loaded, then decoding failed with an infinite quaternion norm, naming no file
    let (mut h, data) = st_split(&a.model);
    let mut meta: Value = serde_json::from_str(h["__metadata__"]["modi"].as_str().unwrap()).unwrap();
    *meta.pointer_mut("/normalisation/std/1/2").unwrap() = json!(u64::MAX);
    h.get_mut("__metadata__").unwrap()["modi"] = json!(meta.to_string());
    v.push(
        reg("normalisation std 1.8e19", "stats --model bad.safetensors --backend cpu --sample 2", &["bad.safetensors"])
            .input("bad.safetensors", st_join(&h, &data))
            .failing()
            .no_files(),
    );
    // latents of -3.4e38 in a --w / --wplus file were reported as a demodulation divide-by-zero, naming no file
    for (flag, base) in [("--w", &a.z), ("--wplus", &a.wplus), ("--z", &a.z)] {
        let (header, mut data) = npy_split(base);
        data[229 * 4..230 * 4].copy_from_slice(&(-3.4e38f32).to_le_bytes());
        let line = format!("generate --model {m} --backend cpu {flag} bad.npy --out o.npy");
        v.push(reg(&format!("{flag} value -3.4e38"), &line, &["bad.npy"]).input("bad.npy", npy_join(1, &header, &data)).failing());
    }
    // `--feet ""` was refused by a message naming neither the option nor the file
    v.push(
        reg("--feet \"\"", "export --input gen.bvh --format glb --feet= --out o.glb", &["feet"])
            .input("gen.bvh", a.bvhs[1].1.as_bytes().to_vec())
            .failing(),
    );
    // an interrupt between creating a temporary file and listing it (or during the renames) left a temporary file
    for (k, at) in [150u64, 400, 700, 1000].into_iter().enumerate() {
        let line = format!("interpolate --model {m} --backend cpu --from 1 --to 2 --steps 150 --format bvh --out-dir out");
        let mut c = reg(&format!("interrupt {at} ms"), &line, &["out"]).entry("out", Setup::Dir, false);
        c.signal = Some(([libc::SIGINT, libc::SIGTERM][k % 2], at));
        v.push(c);
    }
    v
}

// ---------------------------------------------------------------------------------------------------------------
// Running and classifying.

#[derive(Default, Clone)]
struct Outcome {
    clear: bool,
    ok: bool,
    panic: bool,
    abort: bool,
    partial: Vec<String>,
    unclear: Option<String>,
    bad_output: Vec<String>,
    code: Option<i32>,
    stderr: String,
    secs: f64,
}

/// What a folder entry is, for before / after comparisons (regular files by content).
#[derive(PartialEq, Eq, Clone, Debug)]
enum Entry {
    File(Vec<u8>),
    Dir,
    Link(PathBuf),
    Other(u32),
}

fn snapshot(dir: &Path, rel: &Path, out: &mut BTreeMap<PathBuf, Entry>) {
    let Ok(rd) = std::fs::read_dir(dir.join(rel)) else { return };
    for e in rd.flatten() {
        let p = rel.join(e.file_name());
        let Ok(meta) = std::fs::symlink_metadata(dir.join(&p)) else { continue };
        let ft = meta.file_type();
        if ft.is_symlink() {
            out.insert(p.clone(), Entry::Link(std::fs::read_link(dir.join(&p)).unwrap_or_default()));
        } else if ft.is_dir() {
            out.insert(p.clone(), Entry::Dir);
            snapshot(dir, &p, out);
        } else if ft.is_file() {
            out.insert(p.clone(), Entry::File(std::fs::read(dir.join(&p)).unwrap_or_default()));
        } else {
            use std::os::unix::fs::MetadataExt;
            out.insert(p, Entry::Other(meta.mode() & libc::S_IFMT));
        }
    }
}

fn finite_glb(bytes: &[u8]) -> Result<(), String> {
    let g = gltf::Gltf::from_slice(bytes).map_err(|e| format!("glTF does not parse: {e}"))?;
    let Some(blob) = g.blob.as_deref() else { return Ok(()) };
    for b in g.buffers() {
        if b.length() > blob.len() {
            return Err(format!("buffer of {} bytes, BIN chunk {}", b.length(), blob.len()));
        }
    }
    for acc in g.accessors() {
        let Some(view) = acc.view() else { continue };
        if acc.data_type() != gltf::accessor::DataType::F32 {
            continue;
        }
        let start = view.offset() + acc.offset();
        let stride = view.stride().unwrap_or(acc.size());
        for k in 0..acc.count() {
            for c in 0..acc.dimensions().multiplicity() {
                let at = start + k * stride + 4 * c;
                let v = blob.get(at..at + 4).ok_or("accessor past the buffer")?;
                if !f32::from_le_bytes(v.try_into().unwrap()).is_finite() {
                    return Err(format!("accessor {} holds a non-finite value", acc.index()));
                }
            }
        }
    }
    Ok(())
}

/// Checks that a file a successful command wrote is a complete output of its kind.
fn validate(path: &Path) -> Result<(), String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    // judged by the contents where they tell (`export --format glb --out x.npy` writes a .glb named x.npy), else
    // by the extension
    let sniffed = if bytes.starts_with(b"glTF") {
        Some("glb")
    } else if bytes.starts_with(b"\x93NUMPY") {
        Some("npy")
    } else if bytes.starts_with(b"HIERARCHY") {
        Some("bvh")
    } else if bytes.starts_with(b"\x89PNG") {
        Some("png")
    } else {
        None
    };
    let ext = path.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default();
    let ext = match (sniffed, ext.as_str()) {
        (Some(k), _) => k.to_string(),
        (None, "glb" | "npy" | "bvh" | "png") => return Err(format!("not a .{ext} file (first bytes {:?})", &bytes[..bytes.len().min(8)])),
        (None, e) => e.to_string(),
    };
    match ext.as_str() {
        "npy" => modi::npy::from_bytes(&bytes, "out").map(|_| ()).map_err(|e| e.to_string()),
        "json" => serde_json::from_slice::<Value>(&bytes).map(|_| ()).map_err(|e| e.to_string()),
        "glb" => finite_glb(&bytes),
        "gltf" => gltf::Gltf::from_slice(&bytes).map(|_| ()).map_err(|e| e.to_string()),
        "bvh" => {
            let text = std::str::from_utf8(&bytes).map_err(|_| "not UTF-8".to_string())?;
            let b = modi::motion::bvh::Bvh::parse(text, "out").map_err(|e| e.to_string())?;
            if b.values.iter().all(|v| v.is_finite()) { Ok(()) } else { Err("non-finite channel values".into()) }
        }
        "png" => {
            if bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() >= 12 && &bytes[bytes.len() - 8..bytes.len() - 4] == b"IEND" {
                Ok(())
            } else {
                Err("not a complete PNG".into())
            }
        }
        // JSON (a .gltf or a report) named otherwise, e.g. a symlinked target victim.bin
        _ if bytes.starts_with(b"{") => serde_json::from_slice::<Value>(&bytes).map(|_| ()).map_err(|e| e.to_string()),
        _ => Err("an output of an unexpected kind".into()),
    }
}

fn make_entries(w: &Path, files: &[(String, Setup, bool)]) {
    for (name, s, _) in files {
        let p = w.join(name);
        match s {
            Setup::Bytes(b) => std::fs::write(&p, b).unwrap(),
            Setup::Dir => std::fs::create_dir_all(&p).unwrap(),
            Setup::Fifo => {
                let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
                // SAFETY: a valid C string.
                assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0, "mkfifo {}", p.display());
            }
            Setup::Symlink(t) => std::os::unix::fs::symlink(t, &p).unwrap(),
            Setup::Hardlink(t) => std::fs::hard_link(w.join(t), &p).unwrap(),
            Setup::Device(major, minor) => {
                let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
                // SAFETY: a valid C string; the node is private to this folder.
                let rc = unsafe { libc::mknod(c.as_ptr(), libc::S_IFCHR | 0o666, libc::makedev(*major, *minor)) };
                if rc != 0 {
                    // no CAP_MKNOD: a symlink to the real device is refused the same way (and renaming over the
                    // link could never touch the device)
                    let dev = if *minor == 3 { "/dev/null" } else { "/dev/full" };
                    std::os::unix::fs::symlink(dev, &p).unwrap();
                }
            }
        }
    }
}

const TIMEOUT: Duration = Duration::from_secs(60);

fn run_case(c: &Case, root: &Path, index: usize) -> Outcome {
    let caseroot = root.join(format!("case{index:05}"));
    let w = caseroot.join("w");
    std::fs::create_dir_all(&w).unwrap();
    make_entries(&w, &c.files);
    // the whole case folder is compared, so a write beside the working folder (`--out ..`) is seen too
    let mut before = BTreeMap::new();
    snapshot(&caseroot, Path::new(""), &mut before);
    let mut command = Command::new(modi_bin());
    command.current_dir(&w).args(&c.args).stdin(Stdio::null()).stderr(Stdio::piped());
    match c.stdout {
        Stdout::Null => {
            command.stdout(Stdio::null());
        }
        Stdout::DevFull => {
            command.stdout(std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap());
        }
        Stdout::ClosedPipe => {
            let mut fds = [0i32; 2];
            // SAFETY: pipe writes two descriptors; the read end is closed at once, the write end handed over.
            assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
            unsafe { libc::close(fds[0]) };
            command.stdout(unsafe { <std::fs::File as std::os::fd::FromRawFd>::from_raw_fd(fds[1]) });
        }
    }
    if let Some(limit) = c.fsize {
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            command.pre_exec(move || {
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                let rl = libc::rlimit { rlim_cur: limit, rlim_max: limit };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &rl) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    let started = Instant::now();
    let mut child = command.spawn().unwrap();
    let mut pipe = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut buf = Vec::new();
        let _ = (&mut pipe).take(1 << 20).read_to_end(&mut buf);
        let _ = std::io::copy(&mut pipe, &mut std::io::sink());
        buf
    });
    let mut signalled = false;
    let mut hung = false;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if let Some((sig, ms)) = c.signal
            && !signalled
            && started.elapsed() >= Duration::from_millis(ms)
        {
            // SAFETY: the child is ours and not yet reaped.
            unsafe { libc::kill(child.id() as i32, sig) };
            signalled = true;
        }
        if started.elapsed() > TIMEOUT {
            hung = true;
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let secs = started.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&reader.join().unwrap()).into_owned();
    let mut after = BTreeMap::new();
    snapshot(&caseroot, Path::new(""), &mut after);
    let code = status.code();
    let mut o = Outcome { code, stderr: stderr.clone(), secs, ..Default::default() };
    let protected: Vec<PathBuf> = c.files.iter().filter(|f| f.2).map(|f| Path::new("w").join(&f.0)).collect();
    // entries that are new, changed or gone
    let mut changed: Vec<(PathBuf, Option<&Entry>)> = Vec::new();
    for (p, e) in &after {
        if before.get(p) != Some(e) {
            changed.push((p.clone(), Some(e)));
        }
    }
    for p in before.keys() {
        if !after.contains_key(p) {
            changed.push((p.clone(), None));
        }
    }
    // an interrupt that came after the last rename keeps complete outputs, and says so
    let kept = code == Some(130) && stderr.contains("already complete were kept");
    let success = (code == Some(0) || kept) && !hung;
    for (p, e) in &changed {
        let name = p.to_string_lossy().into_owned();
        if protected.contains(p) {
            o.partial.push(format!("input {name} changed"));
        } else if name.contains(".tmp-") {
            o.partial.push(format!("temporary {name}"));
        } else if !success {
            if !matches!(e, Some(Entry::Dir)) {
                o.partial.push(format!("{name} left after a failure"));
            }
        } else if let Some(Entry::File(_)) = e {
            if let Err(why) = validate(&caseroot.join(p)) {
                o.bad_output.push(format!("{name}: {why}"));
            }
        } else if e.is_none() {
            o.partial.push(format!("{name} removed"));
        }
    }
    let panicked = stderr.contains("panicked") || code == Some(101);
    let named = c.names.iter().any(|n| stderr.contains(n.as_str()));
    if hung {
        o.abort = true;
        o.unclear = Some(format!("no exit after {} s", TIMEOUT.as_secs()));
    } else if panicked {
        o.panic = true;
    } else if let Some(sig) = status.signal() {
        o.abort = true;
        o.unclear = Some(format!("killed by signal {sig}"));
    } else if code == Some(134) {
        o.abort = true;
    } else if code == Some(0) {
        if c.must_fail {
            o.unclear = Some("exit 0 where the run must fail".into());
        } else if c.writes && !changed.iter().any(|(_, e)| matches!(e, Some(Entry::File(_)))) {
            o.bad_output.push("exit 0 but no output written".into());
        } else {
            o.ok = true;
        }
    } else if code == Some(130) && c.signal.is_some() && signalled {
        if stderr.contains("interrupted") { o.clear = true } else { o.unclear = Some("exit 130 without the interrupt message".into()) }
    } else if code == Some(2) {
        // at most 2 kB of message, not counting the echo of long arguments (a 5 000-character path)
        let mut shown = stderr.clone();
        for arg in c.args.iter().map(|a| a.to_string_lossy()).filter(|a| a.len() > 100) {
            shown = shown.replace(arg.as_ref(), "<arg>");
            if let Some(parent) = Path::new(arg.as_ref()).parent().map(|p| p.to_string_lossy().into_owned()).filter(|p| p.len() > 100) {
                shown = shown.replace(&parent, "<arg>");
            }
        }
        if shown.len() >= 2000 {
            o.unclear = Some(format!("{} bytes of message", stderr.len()));
        } else if !named {
            o.unclear = Some(format!("message does not name any of {:?}", c.names));
        } else {
            o.clear = true;
        }
    } else {
        o.unclear = Some(format!("exit code {code:?}"));
    }
    let _ = std::fs::remove_dir_all(&caseroot);
    o
}

fn run_all(cases: &[Case], jobs: usize) -> Vec<Outcome> {
    let root = tempfile::tempdir().unwrap();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: std::sync::Mutex<Vec<Option<Outcome>>> = std::sync::Mutex::new(vec![None; cases.len()]);
    let started = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= cases.len() {
                        break;
                    }
                    let o = run_case(&cases[i], root.path(), i);
                    results.lock().unwrap()[i] = Some(o);
                    if (i + 1).is_multiple_of(250) {
                        eprintln!("fault campaign: {} of {} cases, {:.0} s", i + 1, cases.len(), started.elapsed().as_secs_f64());
                    }
                }
            });
        }
    });
    results.into_inner().unwrap().into_iter().map(Option::unwrap).collect()
}

fn env_num(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Ok(v) => v.parse().unwrap_or_else(|_| panic!("{name}={v:?} is not a number")),
        Err(_) => default,
    }
}

#[test]
fn fault_campaign() {
    let n = env_num("MODI_FAULT_CASES", 280) as usize;
    let seed = env_num("MODI_FAULT_SEED", 14);
    let jobs = env_num("MODI_FAULT_JOBS", 2).max(1) as usize;
    let t0 = Instant::now();
    let a = Assets::build();
    let mut cases = regressions(&a);
    cases.extend((0..n).map(|i| generate_case(&a, seed, i)));
    let results = run_all(&cases, jobs);
    let wall = t0.elapsed().as_secs_f64();
    // the shared inputs are untouched
    assert_eq!(std::fs::read(&a.m).unwrap(), a.model, "{} changed", a.m);
    assert_eq!(std::fs::read(&a.e).unwrap(), a.enc_model, "{} changed", a.e);
    let mut table: BTreeMap<Cat, [usize; 8]> = BTreeMap::new();
    for (c, o) in cases.iter().zip(&results) {
        let row = table.entry(c.cat).or_default();
        row[0] += 1;
        row[1] += o.clear as usize;
        row[2] += o.ok as usize;
        row[3] += o.panic as usize;
        row[4] += o.abort as usize;
        row[5] += !o.partial.is_empty() as usize;
        row[6] += (o.unclear.is_some() && !o.abort) as usize;
        row[7] += !o.bad_output.is_empty() as usize;
    }
    println!(
        "\nfault campaign: seed {seed}, {} cases ({} regression), {jobs} jobs, {wall:.0} s wall; BVH seeds: {} hand-built + {} fixtures{}",
        cases.len(),
        cases.iter().filter(|c| c.cat == Cat::Regression).count(),
        a.bvhs.len() - a.fixtures,
        a.fixtures,
        if a.fixtures == 0 { " (MODI_DATA_DIR unset: NO real mocap fixtures)" } else { "" }
    );
    println!("| category | cases | clear errors | ok | panics | aborts/hangs | partial files | unclear errors | invalid outputs |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut total = [0usize; 8];
    for (cat, row) in &table {
        println!("| {} | {} |", cat.name(), row.iter().map(usize::to_string).collect::<Vec<_>>().join(" | "));
        for k in 0..8 {
            total[k] += row[k];
        }
    }
    println!("| **all** | {} |", total.iter().map(|n| format!("**{n}**")).collect::<Vec<_>>().join(" | "));
    let slowest = results.iter().map(|o| o.secs).fold(0.0, f64::max);
    println!("slowest case {slowest:.1} s");
    let mut failures = 0;
    for (i, (c, o)) in cases.iter().zip(&results).enumerate() {
        if o.panic || o.abort || !o.partial.is_empty() || o.unclear.is_some() || !o.bad_output.is_empty() {
            failures += 1;
            if failures <= 40 {
                let short = |s: &str| if s.chars().count() > 160 { format!("{}...", s.chars().take(160).collect::<String>()) } else { s.to_string() };
                let argv: Vec<String> = c.args.iter().map(|s| short(&format!("{s:?}"))).collect();
                println!("\nFAILED case {i} [{}] {}", c.cat.name(), short(&c.label));
                println!("  argv: {}", argv.join(" "));
                println!(
                    "  exit {:?} in {:.1} s; panic {} abort {} partial {:?} unclear {:?} invalid {:?}",
                    o.code, o.secs, o.panic, o.abort, o.partial, o.unclear, o.bad_output
                );
                let tail: String =
                    o.stderr.lines().rev().take(4).collect::<Vec<_>>().into_iter().rev().map(short).collect::<Vec<_>>().join("\n          ");
                println!("  stderr (last lines): {tail}");
            }
        }
    }
    assert_eq!(failures, 0, "{failures} case(s) failed (details above)");
}
