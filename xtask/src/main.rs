//! Project tasks: `cargo xtask test` runs every test suite (Rust workspace, then Python) and fails if any fails.
//!
//! The suites need tools beyond Rust: lavapipe (software Vulkan) for the GPU tests, Xvfb for the app screenshot,
//! node with the Khronos glTF validator, Blender for the import check, python3 with torch. `cargo xtask test` checks for them first and, when one
//! is missing, fails at once with the list (install them with `bash scripts/install-deps.sh`), so a test can never
//! pass by skipping silently; it then runs the suites with `CI=1`, the tests' own "tool required" mode.
//! `cargo xtask test --allow-skips` runs without the missing tools (their tests skip loudly) and says which.
//! The real-data tests run only when `MODI_DATA_DIR` points at the shared data (licensed, not in the repository).
//! `cargo xtask fuzz --minutes N [TARGET]` runs the coverage-guided fuzz targets of `fuzz/` (nightly + cargo-fuzz).
//! `cargo xtask faults [--cases N] [--seed S]` runs the full fault campaign (`crates/modi-cli/tests/fault_campaign.rs`)
//! and prints its category table.
//! `cargo xtask lint` checks formatting, clippy (warnings denied) and module docs; `cargo xtask test` runs it too.
//! `cargo xtask codegen [--check]` writes (or checks) the generated conv shaders of `shaders/generated/` ([`codegen`]);
//! `cargo xtask test` runs the check first and fails when they are stale.

mod codegen;

use std::path::Path;
use std::process::{Command, ExitCode};

fn run(what: &str, cmd: &mut Command) -> bool {
    eprintln!("xtask: {what}: {cmd:?}");
    match cmd.status() {
        Ok(s) if s.success() => true,
        Ok(s) => {
            eprintln!("xtask: {what} FAILED ({s})");
            false
        }
        Err(e) => {
            eprintln!("xtask: {what} could not start: {e}");
            false
        }
    }
}

/// True when `program args` starts and exits successfully (output discarded).
fn succeeds(program: &str, args: &[&str], dir: &Path) -> bool {
    Command::new(program)
        .args(args)
        .current_dir(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// One tool the suites need: what it is for, and whether it is here.
struct Tool {
    name: &'static str,
    needed_by: &'static str,
    present: bool,
}

fn tools(root: &Path) -> Vec<Tool> {
    let lavapipe = ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"]
        .iter()
        .any(|d| std::fs::read_dir(d).is_ok_and(|entries| entries.flatten().any(|e| e.file_name().to_string_lossy().starts_with("lvp_icd"))));
    vec![
        Tool { name: "lavapipe (mesa-vulkan-drivers)", needed_by: "modi-gpu and modi-app GPU tests", present: lavapipe },
        Tool {
            name: "Xvfb + xvfb-run",
            needed_by: "modi-app screenshot test",
            present: succeeds("sh", &["-c", "command -v Xvfb && command -v xvfb-run"], root),
        },
        Tool {
            name: "node + Khronos glTF validator + three.js (tests/gltf-validator)",
            needed_by: "glTF export validation and three.js playback",
            present: succeeds("node", &["--version"], root)
                && root.join("tests/gltf-validator/node_modules/gltf-validator").is_dir()
                && root.join("tests/gltf-validator/node_modules/three").is_dir(),
        },
        Tool {
            name: "blender (glTF and BVH importers)",
            needed_by: "Blender import check of the exports and their bind pose",
            present: succeeds("blender", &["-b", "--factory-startup", "--version"], root)
                && succeeds("sh", &["-c", "dpkg -s python3-numpy || test -d /usr/lib/python3/dist-packages/numpy"], root),
        },
        Tool {
            name: "python3 with torch, numpy, safetensors, pytest",
            needed_by: "Python suites, importer and trainer cross-checks",
            present: succeeds("python3", &["-c", "import torch, numpy, safetensors, pytest"], root),
        },
    ]
}

/// The `.rs` files of the workspace crates, `xtask/` and `fuzz/` (tracked or new), relative to `root`.
fn rust_sources(root: &Path) -> Vec<std::path::PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if p.is_dir() && !p.is_symlink() && name != "target" && !name.starts_with('.') {
                walk(&p, out);
            } else if name.ends_with(".rs") {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    for d in ["crates", "xtask", "fuzz"] {
        walk(&root.join(d), &mut out);
    }
    out.sort();
    out
}

/// Rust files that do not open with a `//!` module doc. Fragments pulled in with `include!("…")` cannot carry one
/// (an inner doc comment in the middle of the including file is an error) and are exempt.
fn files_without_module_doc(root: &Path) -> Vec<String> {
    let files = rust_sources(root);
    let texts: Vec<String> = files.iter().map(|f| std::fs::read_to_string(f).unwrap_or_default()).collect();
    let included = |name: &str| texts.iter().any(|t| t.contains(&format!("include!(\"{name}\")")));
    files
        .iter()
        .zip(&texts)
        .filter(|(f, text)| {
            let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            !text.trim_start().starts_with("//!") && !included(&name)
        })
        .map(|(f, _)| f.strip_prefix(root).unwrap_or(f).display().to_string())
        .collect()
}

/// The library crates, which must package (`cargo package --list`) with everything they embed.
const LIBRARY_CRATES: [&str; 4] = ["modi-core", "modi-gpu", "modi-motion", "modi"];

/// Lexically resolves `rel` (with `..`) against `base`.
fn normalize(base: &Path, rel: &str) -> std::path::PathBuf {
    let mut out = base.to_path_buf();
    for part in rel.split('/') {
        match part {
            "" | "." => {}
            ".." => {
                out.pop();
            }
            p => out.push(p),
        }
    }
    out
}

/// Packaging problems of the library crates: `cargo package --list` fails, an `include_str!` / `include_bytes!`
/// literal reaches outside its crate (it would not be in the package), or a shader of `shaders/` is missing from
/// modi-gpu's package.
fn packaging_problems(root: &Path) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut problems = Vec::new();
    for krate in LIBRARY_CRATES {
        let dir = root.join("crates").join(krate);
        let listed = Command::new(&cargo).current_dir(root).args(["package", "--list", "--allow-dirty", "-p", krate]).output();
        let list: Vec<String> = match listed {
            Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).lines().map(str::to_string).collect(),
            Ok(o) => {
                problems.push(format!("{krate}: cargo package --list failed: {}", String::from_utf8_lossy(&o.stderr).trim()));
                continue;
            }
            Err(e) => {
                problems.push(format!("{krate}: cargo package --list could not start: {e}"));
                continue;
            }
        };
        for src in rust_sources(root).into_iter().filter(|f| f.starts_with(dir.join("src"))) {
            let text = std::fs::read_to_string(&src).unwrap_or_default();
            for mac in ["include_str!(\"", "include_bytes!(\"", "concat!(\""] {
                for (at, _) in text.match_indices(mac) {
                    let rest = &text[at + mac.len()..];
                    let Some(end) = rest.find('"') else { continue };
                    let target = normalize(src.parent().unwrap_or(&dir), &rest[..end]);
                    if !target.starts_with(&dir) {
                        problems.push(format!(
                            "{}: {}\"{}\") reaches outside the crate",
                            src.strip_prefix(root).unwrap_or(&src).display(),
                            mac,
                            &rest[..end]
                        ));
                    }
                }
            }
        }
        if krate == "modi-gpu" {
            let mut shaders = Vec::new();
            fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) {
                for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
                    let name = e.file_name().to_string_lossy().into_owned();
                    if e.path().is_dir() {
                        walk(&e.path(), &format!("{prefix}{name}/"), out);
                    } else if name.ends_with(".wgsl") {
                        out.push(format!("{prefix}{name}"));
                    }
                }
            }
            walk(&root.join("shaders"), "shaders/", &mut shaders);
            for s in shaders.iter().filter(|s| !list.contains(s)) {
                problems.push(format!("modi-gpu: {s} is not in the package"));
            }
            if shaders.is_empty() {
                problems.push("modi-gpu: no shaders found under shaders/".into());
            }
        }
    }
    problems
}

/// `cargo xtask lint`: rustfmt (the repository's `rustfmt.toml`), clippy on every target of the workspace with its
/// `[workspace.lints]` and warnings denied, a `//!` doc on every module file, and packaging of the library crates
/// ([`packaging_problems`]). Fails when any of them fails.
fn lint(root: &Path) -> ExitCode {
    if lint_passes(root) { ExitCode::SUCCESS } else { ExitCode::FAILURE }
}

fn lint_passes(root: &Path) -> bool {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let fmt = run("rustfmt check", Command::new(&cargo).current_dir(root).args(["fmt", "--all", "--check"]));
    let clippy = run("clippy", Command::new(&cargo).current_dir(root).args(["clippy", "--workspace", "--all-targets", "--", "-D", "warnings"]));
    let packaging = packaging_problems(root);
    for p in &packaging {
        eprintln!("xtask: packaging: {p}");
    }
    let packages = packaging.is_empty();
    let undocumented = files_without_module_doc(root);
    for f in &undocumented {
        eprintln!("xtask: {f}: no `//!` module doc at the top");
    }
    let docs = undocumented.is_empty();
    eprintln!("xtask: lint summary");
    eprintln!("  rustfmt:        {}", if fmt { "clean" } else { "FAILED (run `cargo fmt --all`)" });
    eprintln!("  clippy:         {}", if clippy { "clean" } else { "FAILED" });
    eprintln!(
        "  packaging:      {}",
        if packages {
            format!("{} library crates list every file they embed", LIBRARY_CRATES.len())
        } else {
            format!("{} problem(s)", packaging.len())
        }
    );
    eprintln!(
        "  module docs:    {}",
        if docs { format!("every file of {} has one", rust_sources(root).len()) } else { format!("{} file(s) without", undocumented.len()) }
    );
    fmt && clippy && docs && packages
}

/// `cargo xtask codegen`: rewrites `shaders/generated/`; with `check`, only reports files that differ and fails.
fn codegen_cmd(root: &Path, check: bool) -> ExitCode {
    if check {
        let problems = codegen::stale(root);
        if problems.is_empty() {
            eprintln!("xtask: {} is up to date ({} generated shaders)", codegen::GENERATED_DIR, codegen::VARIANTS.len());
            return ExitCode::SUCCESS;
        }
        for (file, what) in &problems {
            eprintln!("xtask: {}/{file} {what}", codegen::GENERATED_DIR);
        }
        eprintln!("xtask: generated shaders are stale: run `cargo xtask codegen`");
        return ExitCode::FAILURE;
    }
    match codegen::write(root) {
        Ok(n) => {
            eprintln!("xtask: wrote {n} files to {}", codegen::GENERATED_DIR);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("xtask: writing {} failed: {e}", codegen::GENERATED_DIR);
            ExitCode::FAILURE
        }
    }
}

fn test(root: &Path, allow_skips: bool) -> ExitCode {
    let generated_ok = codegen::stale(root).is_empty();
    if !generated_ok {
        codegen_cmd(root, true);
    }
    let tools = tools(root);
    eprintln!("xtask: tools the suites need:");
    for t in &tools {
        eprintln!("  [{}] {:<52} for {}", if t.present { "found" } else { "MISSING" }, t.name, t.needed_by);
    }
    let missing: Vec<&Tool> = tools.iter().filter(|t| !t.present).collect();
    let data = std::env::var_os("MODI_DATA_DIR").filter(|d| Path::new(d).is_dir());
    match &data {
        Some(d) => eprintln!("  [found] real-data tests: MODI_DATA_DIR={}", Path::new(d).display()),
        None => eprintln!("  [off]   real-data tests: MODI_DATA_DIR is not set to a folder (they skip and say so)"),
    }
    if !missing.is_empty() && !allow_skips {
        eprintln!(
            "xtask: {} tool(s) missing, so their tests could not run; install them with `bash scripts/install-deps.sh`, or run `cargo xtask test --allow-skips` to skip those tests knowingly",
            missing.len()
        );
        return ExitCode::FAILURE;
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut rust_cmd = Command::new(&cargo);
    // --no-fail-fast: one failing test binary must not hide the results of the others
    rust_cmd.current_dir(root).args(["test", "--workspace", "--exclude", "xtask", "--no-fail-fast"]);
    let mut py_cmd = Command::new("python3");
    py_cmd.current_dir(root).args(["-m", "pytest", "-q", "python/tests"]);
    if missing.is_empty() {
        // every tool is here: the tests' strict mode turns any skip into a failure
        rust_cmd.env("CI", "1");
        py_cmd.env("CI", "1");
    }
    let linted = lint_passes(root);
    let rust = run("rust tests", &mut rust_cmd);
    let xtask_cmd = run("xtask unit tests", Command::new(&cargo).current_dir(root).args(["test", "-p", "xtask"]));
    let python = run("python tests", &mut py_cmd);
    eprintln!("xtask: summary");
    eprintln!("  generated shaders:    {}", if generated_ok { "up to date" } else { "STALE (run `cargo xtask codegen`)" });
    eprintln!("  xtask unit tests:     {}", if xtask_cmd { "passed" } else { "FAILED" });
    eprintln!("  lint (fmt, clippy, module docs): {}", if linted { "clean" } else { "FAILED (see `cargo xtask lint`)" });
    eprintln!("  rust workspace tests: {}", if rust { "passed" } else { "FAILED" });
    eprintln!("  python tests:         {}", if python { "passed" } else { "FAILED" });
    for t in &missing {
        eprintln!("  skipped (tool missing, --allow-skips): {}", t.needed_by);
    }
    if data.is_none() {
        eprintln!("  skipped: real-data tests (MODI_DATA_DIR unset)");
    }
    if rust && python && generated_ok && xtask_cmd && linted {
        eprintln!("xtask: all test suites passed");
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// The fuzz targets of `fuzz/` and the longest input each gets (the model seed is a 230 kB model).
const FUZZ_TARGETS: [(&str, usize); 4] = [("model_file", 262_144), ("npy_file", 4096), ("bvh_file", 16_384), ("rig_file", 16_384)];

/// `cargo xtask fuzz --minutes N [TARGET]`: runs each fuzz target (or one) for N minutes with cargo-fuzz on nightly,
/// growing `fuzz/corpus/<target>` (kept in the repository; `crates/modi/tests/fuzz_corpus.rs` replays it in the
/// normal test run). A crash leaves its input in `fuzz/artifacts/<target>/` and fails the command.
fn fuzz(root: &Path, minutes: u64, only: Option<&str>) -> ExitCode {
    if !succeeds("cargo", &["+nightly", "fuzz", "--version"], root) {
        eprintln!("xtask: fuzzing needs nightly Rust and cargo-fuzz: `rustup toolchain install nightly && cargo install cargo-fuzz`");
        return ExitCode::FAILURE;
    }
    let mut results = Vec::new();
    for (target, max_len) in FUZZ_TARGETS {
        if only.is_some_and(|t| t != target) {
            continue;
        }
        let corpus = root.join("fuzz/corpus").join(target);
        let ok = run(
            &format!("fuzz {target} for {minutes} min"),
            Command::new("cargo").current_dir(root.join("fuzz")).args(["+nightly", "fuzz", "run", target]).arg(&corpus).args([
                "--",
                &format!("-max_total_time={}", minutes * 60),
                &format!("-max_len={max_len}"),
                "-rss_limit_mb=4096",
                "-print_final_stats=1",
            ]),
        );
        results.push((target, ok));
    }
    if results.is_empty() {
        eprintln!("xtask: unknown fuzz target {only:?}; targets: {:?}", FUZZ_TARGETS.map(|t| t.0));
        return ExitCode::from(2);
    }
    eprintln!("xtask: fuzz summary ({minutes} min each)");
    for (t, ok) in &results {
        eprintln!("  {t:<12} {}", if *ok { "no crash" } else { "CRASH or failure: see fuzz/artifacts" });
    }
    if results.iter().all(|r| r.1) { ExitCode::SUCCESS } else { ExitCode::FAILURE }
}

/// `cargo xtask faults [--cases N] [--seed S]`: the fault campaign with N generated cases (default 2 300) from seed
/// S (default 14), through the same test the normal run samples 280 cases of.
fn faults(root: &Path, cases: u64, seed: u64) -> ExitCode {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let ok = run(
        &format!("fault campaign, {cases} cases, seed {seed}"),
        Command::new(&cargo)
            .current_dir(root)
            .args(["test", "-p", "modi-cli", "--test", "fault_campaign", "--", "--nocapture"])
            .env("MODI_FAULT_CASES", cases.to_string())
            .env("MODI_FAULT_SEED", seed.to_string()),
    );
    if ok { ExitCode::SUCCESS } else { ExitCode::FAILURE }
}

/// Parses `[--cases N] [--seed S]` in any order.
fn fault_options(rest: &[&str]) -> Option<(u64, u64)> {
    let (mut cases, mut seed) = (2300, 14);
    let mut it = rest.iter();
    while let Some(flag) = it.next() {
        let v: u64 = it.next()?.parse().ok()?;
        match *flag {
            "--cases" => cases = v,
            "--seed" => seed = v,
            _ => return None,
        }
    }
    Some((cases, seed))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    match args.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
        ["test"] => test(&root, false),
        ["test", "--allow-skips"] => test(&root, true),
        ["lint"] => lint(&root),
        ["codegen"] => codegen_cmd(&root, false),
        ["codegen", "--check"] => codegen_cmd(&root, true),
        ["fuzz", "--minutes", m, rest @ ..] if m.parse::<u64>().is_ok() && rest.len() <= 1 => {
            fuzz(&root, m.parse().unwrap_or(10), rest.first().copied())
        }
        ["faults", rest @ ..] if fault_options(rest).is_some() => {
            let (cases, seed) = fault_options(rest).unwrap_or((2300, 14));
            faults(&root, cases, seed)
        }
        _ => {
            eprintln!("usage: cargo xtask test [--allow-skips]    (Rust workspace tests, then Python tests)");
            eprintln!("       cargo xtask lint             (rustfmt check, clippy -D warnings with the workspace lints, //! on every module)");
            eprintln!("       cargo xtask codegen [--check]  (write / check the generated shaders of shaders/generated/)");
            eprintln!("       cargo xtask faults [--cases N] [--seed S]  (the full fault campaign, default 2300 cases, seed 14)");
            eprintln!("       cargo xtask fuzz --minutes N [TARGET]  (coverage-guided fuzzing, nightly + cargo-fuzz)");
            ExitCode::from(2)
        }
    }
}
