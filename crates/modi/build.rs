//! Embeds the default model (cfg `modi_default_model`): the file named by `MODI_DEFAULT_MODEL_PATH` when set (it
//! must exist), else the repository's `assets/default.modi.safetensors` when this crate is built inside the
//! repository. A packaged crate (crates.io limits a package to 10 MB; the model is ~48 MB) builds without one unless
//! the variable points at a model file, and then `modi::default_model()` reports that it has none.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(modi_default_model)");
    println!("cargo::rerun-if-env-changed=MODI_DEFAULT_MODEL_PATH");
    let path = match std::env::var_os("MODI_DEFAULT_MODEL_PATH") {
        Some(p) => {
            let p = std::path::PathBuf::from(p);
            if !p.is_file() {
                panic!("MODI_DEFAULT_MODEL_PATH={} is not a file", p.display());
            }
            p
        }
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/default.modi.safetensors"),
    };
    println!("cargo::rerun-if-changed={}", path.display());
    if path.is_file() {
        println!("cargo::rustc-cfg=modi_default_model");
        println!("cargo::rustc-env=MODI_DEFAULT_MODEL={}", path.canonicalize().expect("model path").display());
    }
}
