//! Project tasks: `cargo xtask test` runs every test suite (Rust workspace, then Python) and fails if any fails.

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

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    match args.first().map(String::as_str) {
        Some("test") => {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let rust = run("rust tests", Command::new(&cargo).current_dir(&root).args(["test", "--workspace", "--exclude", "xtask"]));
            let python = run("python tests", Command::new("python3").current_dir(&root).args(["-m", "pytest", "-q", "python/tests"]));
            if rust && python {
                eprintln!("xtask: all test suites passed");
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        _ => {
            eprintln!("usage: cargo xtask test    (Rust workspace tests, then Python tests)");
            ExitCode::from(2)
        }
    }
}
