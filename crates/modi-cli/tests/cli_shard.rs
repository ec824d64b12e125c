//! Generation beyond one machine (docs/scaling.md): `generate --seeds A..B --shard I/N` and `modi merge`.
//!
//! - the example job files (deploy/slurm/*.sbatch, deploy/k8s/*.yaml) are read, their `modi` command lines and shard
//!   counts extracted, every shard run here with the small test model, the shards merged with the example's merge
//!   command, and the result compared byte for byte with one big run over the same range;
//! - the split is the same for 1, 3 and 7 shards of an uneven range (whose last batch has 4 seeds, the size where
//!   the CPU backend's mapping network changes code path);
//! - merge refuses gaps, overlaps, other models or settings, edited records and truncated shards (exit 2, the file
//!   named, nothing written), and bad `--seeds` / `--shard` values are refused;
//! - `sample --seeds --shard` writes exactly one run's files; merge's memory stays bounded for large shards.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{repo, small_model};

/// Runs `modi` in `dir`; returns (exit code, stdout, stderr).
fn modi_in<S: AsRef<std::ffi::OsStr>>(dir: &Path, args: &[S]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_modi")).current_dir(dir).args(args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn modi_ok<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(dir: &Path, args: &[S]) -> String {
    let (code, out, err) = modi_in(dir, args);
    assert_eq!(code, 0, "modi {args:?} failed: {err}");
    out
}

/// Splits a shell command line into words: whitespace outside quotes separates, quotes are removed (enough for
/// the example files, which use plain words and double-quoted variables).
fn shell_words(line: &str) -> Vec<String> {
    let (mut words, mut cur, mut quote, mut any) = (Vec::new(), String::new(), None::<char>, false);
    for c in line.chars() {
        match (quote, c) {
            (None, '"' | '\'') => {
                quote = Some(c);
                any = true;
            }
            (Some(q), c) if c == q => quote = None,
            (None, c) if c.is_whitespace() => {
                if any {
                    words.push(std::mem::take(&mut cur));
                    any = false;
                }
            }
            (_, c) => {
                cur.push(c);
                any = true;
            }
        }
    }
    assert!(quote.is_none(), "unbalanced quote in {line:?}");
    if any {
        words.push(cur);
    }
    words
}

/// The `modi <sub> ...` command of a job file: from `modi <sub>` to the end of its line (line continuations joined,
/// a trailing `&& ...` or `; ...` cut), as words.
fn extract_command(text: &str, sub: &str) -> Vec<String> {
    let joined = text.replace("\\\n", " ");
    let needle = format!("modi {sub} ");
    let hits: Vec<&str> = joined.lines().filter(|l| l.contains(&needle) && !l.trim_start().starts_with('#')).collect();
    assert_eq!(hits.len(), 1, "expected one `modi {sub}` command line, found {hits:?}");
    let cmd = &hits[0][hits[0].find(&needle).unwrap()..];
    let cmd = cmd.split("&&").next().unwrap().split(';').next().unwrap();
    let words = shell_words(cmd);
    assert_eq!(words[..2], ["modi", sub]);
    words[1..].to_vec()
}

/// Replaces `$NAME` and `${NAME}` in every word.
fn substitute(words: &[String], vars: &[(&str, String)]) -> Vec<String> {
    words
        .iter()
        .map(|w| {
            let mut w = w.clone();
            for (k, v) in vars {
                w = w.replace(&format!("${{{k}}}"), v).replace(&format!("${k}"), v);
            }
            assert!(!w.contains('$'), "unsubstituted variable in {w:?}");
            w
        })
        .collect()
}

/// Sets `--flag value` in a command (replacing the example's value, or appending).
fn set_opt(words: &mut Vec<String>, flag: &str, value: &str) {
    match words.iter().position(|w| w == flag) {
        Some(i) => words[i + 1] = value.to_string(),
        None => words.extend([flag.to_string(), value.to_string()]),
    }
}

fn opt<'a>(words: &'a [String], flag: &str) -> &'a str {
    let i = words.iter().position(|w| w == flag).unwrap_or_else(|| panic!("no {flag} in {words:?}"));
    &words[i + 1]
}

/// The value of a `key: value` line of a YAML file (the first one at any indentation).
fn yaml_value(text: &str, key: &str) -> String {
    let prefix = format!("{key}:");
    let line = text.lines().map(str::trim).find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("no `{key}:` in the YAML"));
    line[prefix.len()..].split('#').next().unwrap().trim().to_string()
}

/// Max |a - b| over two equal-shaped .npy files.
fn max_abs_diff(a: &Path, b: &Path) -> f32 {
    let (x, y) = (modi::npy::read(a).unwrap(), modi::npy::read(b).unwrap());
    assert_eq!(x.shape, y.shape, "{} vs {}", a.display(), b.display());
    x.data.iter().zip(&y.data).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max)
}

/// One big run over `range`: OUT.npy, .w.npy, .seeds.json in `dir`.
fn big_run(dir: &Path, range: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let out = dir.join("big.npy");
    modi_ok(dir, &["generate", "--model", &small_model(), "--backend", "cpu", "--seeds", range, "--out", out.to_str().unwrap()]);
    out
}

/// The merged output equals the big run: motions and W+ byte for byte, and the same seed record.
fn assert_same_as_big(merged: &Path, big: &Path, what: &str) {
    let sib = |p: &Path, suffix: &str| p.with_file_name(format!("{}{suffix}", p.file_stem().unwrap().to_string_lossy()));
    for suffix in [".npy", ".w.npy", ".seeds.json"] {
        let (m, b) = (sib(merged, suffix), sib(big, suffix));
        let (mb, bb) = (std::fs::read(&m).unwrap(), std::fs::read(&b).unwrap());
        if suffix.ends_with(".npy") {
            println!("{what}: {} vs one run: max abs difference {:e}, {} bytes", m.display(), max_abs_diff(&m, &b), mb.len());
        }
        assert!(mb == bb, "{what}: {} differs from {}", m.display(), b.display());
    }
}

#[test]
fn deploy_examples_shard_and_merge_into_one_big_run() {
    let root = repo();
    let tmp = tempfile::tempdir().unwrap();
    // the test range replaces the example's (10^6 seeds would take hours in a debug build): 2050 seeds are 9
    // blocks of 256, the last one 2 seeds long, dealt over the examples' 8 shards
    let range = "100..2150";
    let big = big_run(&tmp.path().join("big"), range);
    let slurm = std::fs::read_to_string(root.join("deploy/slurm/generate.sbatch")).unwrap();
    let slurm_merge = std::fs::read_to_string(root.join("deploy/slurm/merge.sbatch")).unwrap();
    let k8s = std::fs::read_to_string(root.join("deploy/k8s/generate-indexed-job.yaml")).unwrap();
    let k8s_merge = std::fs::read_to_string(root.join("deploy/k8s/merge-job.yaml")).unwrap();

    // Slurm: `#SBATCH --array=0-N` (optionally with a %throttle) gives N+1 tasks
    let array = slurm.lines().find_map(|l| l.strip_prefix("#SBATCH --array=")).expect("#SBATCH --array= line");
    let (lo, hi) = array.split('%').next().unwrap().split_once('-').expect("--array=0-N");
    assert_eq!(lo.trim(), "0", "task ids must start at 0 (they are the shard index)");
    let slurm_n: u64 = hi.trim().parse::<u64>().unwrap() + 1;
    // Kubernetes: an Indexed Job with `completions` pods (parallelism at most that)
    assert_eq!(yaml_value(&k8s, "completionMode"), "Indexed");
    let k8s_n: u64 = yaml_value(&k8s, "completions").parse().unwrap();
    let parallelism: u64 = yaml_value(&k8s, "parallelism").parse().unwrap();
    assert!(parallelism >= 1 && parallelism <= k8s_n, "parallelism {parallelism} for {k8s_n} completions");

    let cases = [
        ("slurm", &slurm, &slurm_merge, slurm_n, "SLURM_ARRAY_TASK_ID", Some("SLURM_ARRAY_TASK_COUNT")),
        ("k8s", &k8s, &k8s_merge, k8s_n, "JOB_COMPLETION_INDEX", None),
    ];
    for (name, job, merge_job, n, index_var, count_var) in cases {
        let cwd = tmp.path().join(name);
        std::fs::create_dir_all(&cwd).unwrap();
        let template = extract_command(job, "generate");
        // the shard spec is the index variable over the shard count (the K8s example writes the count literally:
        // it must equal `completions`)
        let spec = opt(&template, "--shard").to_string();
        assert!(spec.contains(&format!("${index_var}")), "{name}: --shard {spec} does not use ${index_var}");
        if count_var.is_none() {
            assert_eq!(spec.split('/').nth(1), Some(n.to_string().as_str()), "{name}: --shard {spec} vs completions: {n}");
        }
        let out = opt(&template, "--out").to_string();
        std::fs::create_dir_all(cwd.join(Path::new(&out).parent().unwrap())).unwrap();
        for i in 0..n {
            let mut vars = vec![(index_var, i.to_string())];
            if let Some(c) = count_var {
                vars.push((c, n.to_string()));
            }
            let mut args = substitute(&template, &vars);
            set_opt(&mut args, "--seeds", range);
            set_opt(&mut args, "--model", &small_model());
            set_opt(&mut args, "--backend", "cpu");
            let printed = modi_ok(&cwd, &args);
            assert!(printed.lines().any(|l| l.ends_with(".seeds.json")), "{name} shard {i}/{n} did not list its record: {printed}");
        }
        // the shards' file names never collide: 3 files per shard
        let parts = cwd.join(Path::new(&out).parent().unwrap());
        assert_eq!(std::fs::read_dir(&parts).unwrap().count() as u64, 3 * n, "{name}: files in {}", parts.display());
        let merge = extract_command(merge_job, "merge");
        let merged = opt(&merge, "--out").to_string();
        std::fs::create_dir_all(cwd.join(Path::new(&merged).parent().unwrap())).unwrap();
        modi_ok(&cwd, &merge);
        assert_same_as_big(&cwd.join(&merged), &big, &format!("{name} example ({n} shards)"));
    }
}

/// Records of the shards in `dir`, sorted by first seed: (first, end).
fn shard_seeds(dir: &Path) -> Vec<(u64, u64)> {
    let mut v: Vec<(u64, u64)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".seeds.json"))
        .map(|p| {
            let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            (v["seeds"]["first"].as_u64().unwrap(), v["seeds"]["end"].as_u64().unwrap())
        })
        .collect();
    v.sort();
    v
}

#[test]
fn shard_split_is_identical_for_1_3_and_7_shards() {
    let tmp = tempfile::tempdir().unwrap();
    // 1284 seeds: 5 blocks of 256 and a last batch of 4 (the CPU mapping network's matrix-vector path)
    let (first, end) = (5u64, 1289u64);
    let range = format!("{first}..{end}");
    let big = big_run(&tmp.path().join("big"), &range);
    for n in [1u64, 3, 7] {
        let parts = tmp.path().join(format!("parts{n}"));
        std::fs::create_dir_all(&parts).unwrap();
        for i in 0..n {
            let shard = format!("{i}/{n}");
            modi_ok(&parts, &["generate", "--model", &small_model(), "--backend", "cpu", "--seeds", &range, "--shard", &shard, "--out", "g.npy"]);
        }
        // the union of the slices is exactly the range, in order, cut on 256-seed blocks
        let slices = shard_seeds(&parts);
        assert_eq!(slices.len() as u64, n);
        let mut at = first;
        for &(a, b) in &slices {
            assert_eq!(a, at, "{n} shards: {slices:?}");
            assert!(b == end || (b - first) % 256 == 0, "{n} shards: {slices:?} not cut on blocks");
            at = b;
        }
        assert_eq!(at, end, "{n} shards: {slices:?}");
        if n == 7 {
            // 6 blocks for 7 shards: one shard is empty and says so with empty arrays
            assert!(slices.iter().any(|(a, b)| a == b), "{slices:?}");
        }
        let merged = tmp.path().join(format!("merged{n}.npy"));
        modi_ok(tmp.path(), &["merge".as_ref(), "--out".as_ref(), merged.as_os_str(), parts.as_os_str()]);
        assert_same_as_big(&merged, &big, &format!("{n} shard(s)"));
    }
    // Why the blocks: the same seeds in other batches (here 1 and 3 seeds instead of one batch of 256) give other
    // last bits on the CPU backend. Reported, not asserted (a batch-invariant backend would make it 0).
    let d = tmp.path();
    modi_ok(d, &["generate", "--model", &small_model(), "--backend", "cpu", "--seed", "5", "--count", "1", "--out", "one.npy"]);
    let (one, all) = (modi::npy::read(&d.join("one.npy")).unwrap(), modi::npy::read(&big).unwrap());
    let diff = one.data.iter().zip(&all.data).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    println!("seed 5 computed alone vs in its 256-seed batch: max abs difference {diff:e} (why shards are cut on blocks)");
}

/// Files in `dir` (sorted names).
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// `modi args` must exit 2 with a message containing every one of `needles`, without a panic.
fn expect_refused(dir: &Path, args: &[&str], needles: &[&str]) {
    let (code, _, err) = modi_in(dir, args);
    assert_eq!(code, 2, "modi {args:?}: exit {code}: {err}");
    assert!(!err.contains("panicked"), "modi {args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "modi {args:?}: message lacks {n:?}: {err}");
    }
    println!("refused as expected: modi {}\n  {}", args.join(" "), err.lines().find(|l| l.contains("error")).unwrap_or(""));
}

#[test]
fn merge_refuses_gaps_overlaps_other_models_and_bad_specs() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let m = small_model();
    let run_gen = |dir: &str, extra: &[&str]| {
        std::fs::create_dir_all(d.join(dir)).unwrap();
        let mut args = vec!["generate", "--model", &m, "--backend", "cpu"];
        args.extend_from_slice(extra);
        modi_ok(&d.join(dir), &args);
    };
    // 0..600 is 3 blocks: shard 0/3 = 0..256, 1/3 = 256..512, 2/3 = 512..600
    run_gen("gap", &["--seeds", "0..600", "--shard", "0/3", "--out", "g.npy"]);
    run_gen("gap", &["--seeds", "0..600", "--shard", "2/3", "--out", "g.npy"]);
    expect_refused(d, &["merge", "--out", "o.npy", "gap"], &["missing", "256..512", "gap/g.0-256.npy", "gap/g.512-600.npy"]);
    // all shards there but the middle: the same range is incomplete at its end too when only 0/3 and 1/3 exist
    run_gen("tail", &["--seeds", "0..600", "--shard", "0/3", "--out", "g.npy"]);
    run_gen("tail", &["--seeds", "0..600", "--shard", "1/3", "--out", "g.npy"]);
    expect_refused(d, &["merge", "--out", "o.npy", "tail"], &["missing shard(s) 2/3 (seeds 512..600)"]);
    // separate ranges that leave a gap, and ranges that overlap
    run_gen("sep", &["--seeds", "0..256", "--out", "a.npy"]);
    run_gen("sep", &["--seeds", "300..400", "--out", "b.npy"]);
    expect_refused(d, &["merge", "--out", "o.npy", "sep"], &["seeds 256..300 are missing", "sep/a.npy", "sep/b.npy"]);
    run_gen("over", &["--seeds", "0..300", "--out", "a.npy"]);
    run_gen("over", &["--seeds", "256..400", "--out", "b.npy"]);
    expect_refused(d, &["merge", "--out", "o.npy", "over"], &["overlap at seeds 256..300", "over/a.npy", "over/b.npy"]);
    expect_refused(d, &["merge", "--out", "o.npy", "sep/a.npy", "sep/a.npy"], &["overlap", "sep/a.npy"]);
    // contiguous separate ranges are fine
    run_gen("ok", &["--seeds", "0..256", "--out", "a.npy"]);
    run_gen("ok", &["--seeds", "256..300", "--out", "b.npy"]);
    modi_ok(d, &["merge", "--out", "ok.npy", "ok/b.npy", "ok/a.npy"]);
    assert_eq!(modi::npy::read(&d.join("ok.npy")).unwrap().shape[0], 300);
    // another model (one weight's lowest bit flipped: the same shapes, other numbers), and another architecture
    let mut bytes = std::fs::read(&m).unwrap();
    let last = bytes.len() - 1;
    bytes[last - 3] ^= 1;
    std::fs::write(d.join("other.safetensors"), &bytes).unwrap();
    let other = d.join("other.safetensors").to_str().unwrap().to_string();
    run_gen("models", &["--seeds", "0..300", "--shard", "0/2", "--out", "g.npy"]);
    std::fs::create_dir_all(d.join("models")).unwrap();
    modi_ok(&d.join("models"), &["generate", "--model", &other, "--backend", "cpu", "--seeds", "0..300", "--shard", "1/2", "--out", "g.npy"]);
    expect_refused(d, &["merge", "--out", "o.npy", "models"], &["cannot be merged", "models/g.256-300.npy", "model"]);
    let tiny = repo().join("tests/golden/model_bandai_tiny.safetensors");
    run_gen("arch", &["--seeds", "0..300", "--shard", "0/2", "--out", "g.npy"]);
    modi_ok(
        &d.join("arch"),
        &["generate", "--model", tiny.to_str().unwrap(), "--backend", "cpu", "--seeds", "0..300", "--shard", "1/2", "--out", "g.npy"],
    );
    expect_refused(d, &["merge", "--out", "o.npy", "arch"], &["cannot be merged", "model"]);
    // other settings
    run_gen("trunc", &["--seeds", "0..300", "--shard", "0/2", "--out", "g.npy"]);
    run_gen("trunc", &["--seeds", "0..300", "--shard", "1/2", "--truncation", "0.7", "--out", "g.npy"]);
    expect_refused(d, &["merge", "--out", "o.npy", "trunc"], &["cannot be merged", "truncation"]);
    // a shard without its record, an edited record, a broken record, a truncated shard
    std::fs::create_dir_all(d.join("bare")).unwrap();
    std::fs::copy(d.join("ok/a.npy"), d.join("bare/a.npy")).unwrap();
    expect_refused(d, &["merge", "--out", "o.npy", "bare/a.npy"], &["bare/a.npy", "no seed record"]);
    expect_refused(d, &["merge", "--out", "o.npy", "bare"], &["bare", "no NAME.seeds.json"]);
    run_gen("edit", &["--seeds", "0..600", "--shard", "1/3", "--out", "g.npy"]);
    let rec = d.join("edit/g.256-512.seeds.json");
    let text = std::fs::read_to_string(&rec).unwrap();
    std::fs::write(&rec, text.replacen("\"first\": 256", "\"first\": 200", 1).replacen("\"count\": 256", "\"count\": 312", 1)).unwrap();
    expect_refused(d, &["merge", "--out", "o.npy", "edit"], &["edit/g.256-512.seeds.json", "not shard 1/3"]);
    std::fs::write(&rec, "{\"format\": \"modi-seeds\"").unwrap();
    expect_refused(d, &["merge", "--out", "o.npy", "edit"], &["edit/g.256-512.seeds.json", "invalid JSON"]);
    run_gen("cut", &["--seeds", "0..300", "--out", "a.npy"]);
    let f = std::fs::OpenOptions::new().write(true).open(d.join("cut/a.w.npy")).unwrap();
    f.set_len(f.metadata().unwrap().len() - 4).unwrap();
    expect_refused(d, &["merge", "--out", "o.npy", "cut"], &["cut/a.w.npy", "truncated or extended"]);
    // the output may not be one of the inputs
    expect_refused(d, &["merge", "--out", "ok/a.npy", "ok"], &["both an input and an output"]);
    expect_refused(d, &["merge", "--out", "o.txt", "ok"], &["--out o.txt", "NAME.npy"]);
    // nothing was written by any refused merge
    assert_eq!(names(d).iter().filter(|n| n.starts_with("o.") || n.contains(".tmp-")).count(), 0, "{:?}", names(d));
    assert_eq!(names(&d.join("ok")), ["a.npy", "a.seeds.json", "a.w.npy", "b.npy", "b.seeds.json", "b.w.npy"]);

    // bad ranges and shard specs: exit 2 naming the option
    for (args, needles) in [
        (vec!["--seeds", "5..5"], vec!["--seeds", "empty"]),
        (vec!["--seeds", "9..3"], vec!["--seeds", "empty"]),
        (vec!["--seeds", "1..=5"], vec!["--seeds", "inclusive"]),
        (vec!["--seeds", "0..18446744073709551616"], vec!["--seeds", "is not a seed"]),
        (vec!["--seeds", "7"], vec!["--seeds", "not a seed range"]),
        (vec!["--seeds", "0..1000000001"], vec!["--seeds 0..1000000001", "more than"]),
        (vec!["--seeds", "0..10", "--shard", "3/3"], vec!["--shard", "0-based"]),
        (vec!["--seeds", "0..10", "--shard", "0/0"], vec!["--shard", "shard count"]),
        (vec!["--seeds", "0..10", "--shard", "2"], vec!["--shard", "not a shard"]),
        (vec!["--seeds", "0..10", "--shard", "a/b"], vec!["--shard", "not a number"]),
        (vec!["--shard", "0/2"], vec!["--seeds"]),
        (vec!["--seeds", "0..10", "--count", "5"], vec!["--count", "--seeds"]),
        (vec!["--seeds", "0..10", "--seed", "5"], vec!["--seed", "--seeds"]),
    ] {
        let mut full = vec!["generate", "--model", &m, "--backend", "cpu", "--out", "o.npy"];
        full.extend(args);
        expect_refused(d, &full, &needles);
    }
    expect_refused(d, &["generate", "--model", &m, "--backend", "cpu", "--seeds", "0..10", "--out", "o.bin"], &["--out o.bin", "NAME.npy"]);
    assert_eq!(names(d).iter().filter(|n| n.starts_with("o.") || n.contains(".tmp-")).count(), 0, "{:?}", names(d));
}

#[test]
fn sample_shards_write_the_files_of_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let m = small_model();
    // 3..600: 3 blocks (256, 256, 85), one per shard
    modi_ok(d, &["sample", "--model", &m, "--backend", "cpu", "--format", "bvh", "--seeds", "3..600", "--out-dir", "whole"]);
    for i in 0..3 {
        let shard = format!("{i}/3");
        modi_ok(d, &["sample", "--model", &m, "--backend", "cpu", "--format", "bvh", "--seeds", "3..600", "--shard", &shard, "--out-dir", "shards"]);
    }
    let whole = names(&d.join("whole"));
    let mut want: Vec<String> = (3..600).map(|s| format!("modi_{s}.bvh")).collect();
    want.sort();
    assert_eq!(whole, want, "one file per seed, named by the seed");
    assert_eq!(names(&d.join("shards")), whole);
    for n in &whole {
        assert!(std::fs::read(d.join("whole").join(n)).unwrap() == std::fs::read(d.join("shards").join(n)).unwrap(), "{n} differs");
    }
    println!("sample --seeds 3..600 in 3 shards: {} BVH files, identical to one run", whole.len());
    for (extra, needles) in [
        (vec!["--count", "3"], vec!["--count", "--seeds"]),
        (vec!["--crowd", "3"], vec!["--crowd", "--seeds"]),
        (vec!["--one-file"], vec!["--one-file", "--seeds"]),
        (vec!["--format", "npy"], vec!["--format npy", "modi generate --seeds"]),
    ] {
        let mut args = vec!["sample", "--model", &m, "--backend", "cpu", "--seeds", "0..10", "--out-dir", "refused"];
        args.extend(extra);
        expect_refused(d, &args, &needles);
    }
    assert!(!d.join("refused").exists() || names(&d.join("refused")).is_empty());
}

/// Runs `modi args` and returns (exit code, peak resident set of that process in bytes), from `wait4`.
#[allow(clippy::zombie_processes)] // reaped by wait4 below (std's wait would not return the child's rusage)
fn run_measured(dir: &Path, args: &[&str]) -> (i32, u64, String) {
    let err_path = dir.join("stderr.txt");
    let child = Command::new(env!("CARGO_BIN_EXE_modi"))
        .current_dir(dir)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let (mut status, mut usage): (libc::c_int, libc::rusage) = (0, unsafe { std::mem::zeroed() });
    // SAFETY: waits for this child only, writing one status and one rusage.
    let pid = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as libc::pid_t);
    let code = if libc::WIFEXITED(status) { libc::WEXITSTATUS(status) } else { -1 };
    (code, usage.ru_maxrss as u64 * 1024, std::fs::read_to_string(err_path).unwrap())
}

#[test]
fn merge_memory_stays_bounded_for_large_shards() {
    // Two shards of 4352 motions each (205 MB of motions and W+ in all), written directly in the documented
    // format (docs/scaling.md), merged: the peak RSS must stay far below the data's size.
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (k, j, t, rows, dim) = (4usize, 23usize, 64usize, 14usize, 128usize);
    let range = (0u64, 8704u64);
    let mut total = 0u64;
    for (i, (a, b)) in [(0u64, 4352u64), (4352, 8704)].into_iter().enumerate() {
        let n = (b - a) as usize;
        for (suffix, shape) in [(".npy", vec![k, j, t]), (".w.npy", vec![rows, dim])] {
            use std::io::Write as _;
            let mut full = vec![n];
            full.extend(&shape);
            let mut f = std::io::BufWriter::new(std::fs::File::create(d.join(format!("s{i}{suffix}"))).unwrap());
            f.write_all(&modi::npy::header_bytes(&full)).unwrap();
            let per: usize = shape.iter().product();
            let row: Vec<u8> = (0..per).flat_map(|x| (x as f32 * 1e-3).to_le_bytes()).collect();
            for _ in 0..n {
                f.write_all(&row).unwrap();
            }
            total += (n * per * 4) as u64;
        }
        let record = serde_json::json!({
            "format": "modi-seeds", "version": 1,
            "model": {"name": "synthetic", "fingerprint": "fnv1a64:0000000000000001"},
            "seeds": {"first": a, "end": b, "count": b - a},
            "range": {"first": range.0, "end": range.1},
            "shard": {"index": i, "count": 2},
            "arrays": [{"suffix": ".npy", "shape": [k, j, t]}, {"suffix": ".w.npy", "shape": [rows, dim]}],
            "truncation": null, "mix": null, "backend": "cpu",
        });
        std::fs::write(d.join(format!("s{i}.seeds.json")), record.to_string()).unwrap();
    }
    let (code, peak, err) = run_measured(d, &["merge", "--out", "all.npy", "s1.npy", "s0.npy"]);
    assert_eq!(code, 0, "{err}");
    println!("merge of 2 shards ({:.0} MB of data): peak RSS {:.1} MB", total as f64 / 1e6, peak as f64 / 1e6);
    assert!(peak < 64 << 20, "merge peak RSS {peak} bytes for {total} bytes of shards");
    let all = modi::npy::read(&d.join("all.w.npy")).unwrap();
    assert_eq!(all.shape, [8704, rows, dim]);
    assert_eq!(
        std::fs::metadata(d.join("all.npy")).unwrap().len(),
        modi::npy::header_bytes(&[8704, k, j, t]).len() as u64 + (8704 * k * j * t * 4) as u64
    );
}
