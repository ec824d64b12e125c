//! Embeds `assets/default.modi.safetensors` when it exists (cfg `modi_default_model`).
fn main() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/default.modi.safetensors");
    println!("cargo::rustc-check-cfg=cfg(modi_default_model)");
    println!("cargo::rerun-if-changed={}", path.display());
    if path.exists() {
        println!("cargo::rustc-cfg=modi_default_model");
        println!("cargo::rustc-env=MODI_DEFAULT_MODEL={}", path.canonicalize().expect("asset path").display());
    }
}
