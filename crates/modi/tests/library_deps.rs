//! The library crate that game tooling embeds carries no CLI dependencies (issue 10): they belong to `modi-cli`.
//! Checked on `cargo metadata`'s resolved dependency list of this package, not on the manifest's text.

#[test]
fn the_library_has_no_cli_dependencies() {
    let out = std::process::Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline", "--manifest-path"])
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"))
        .output()
        .expect("cargo metadata runs");
    assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let package = meta["packages"].as_array().unwrap().iter().find(|p| p["name"] == "modi").expect("package modi in the metadata");
    let normal: Vec<&str> =
        package["dependencies"].as_array().unwrap().iter().filter(|d| d["kind"].is_null()).map(|d| d["name"].as_str().unwrap()).collect();
    assert!(normal.contains(&"modi-core"), "the dependency list was read: {normal:?}");
    let cli: Vec<&&str> = normal.iter().filter(|n| ["clap", "anyhow", "indicatif", "ctrlc", "tempfile"].contains(n)).collect();
    assert!(cli.is_empty(), "the modi library depends on CLI crates {cli:?} (they belong to modi-cli)");
}
