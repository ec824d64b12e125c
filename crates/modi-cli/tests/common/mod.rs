//! Helpers shared by the CLI test binaries: the repository root, running the `modi` binary, the small golden model.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root (canonical).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

/// Runs `modi` with `args`; returns (success, stdout, stderr).
pub fn modi(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_modi")).args(args).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

/// Path of the small golden model (`tests/golden/model_small.safetensors`), as a CLI argument.
pub fn small_model() -> String {
    repo().join("tests/golden/model_small.safetensors").to_str().unwrap().to_string()
}
