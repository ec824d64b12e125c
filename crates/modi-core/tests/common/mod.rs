//! Helpers shared by modi-core's test binaries: the golden folder and reading its safetensors files.
#![allow(dead_code)]

use std::collections::HashMap;

/// The repository's `tests/golden` folder (PyTorch goldens, `python/modi_py/make_goldens.py`).
pub fn golden_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden")
}

/// Every tensor of a golden file: name → (shape, float32 values).
pub fn load_golden(name: &str) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let p = golden_dir().join(name);
    let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("golden {} missing: {e}", p.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(n, v)| (n, (v.shape().to_vec(), v.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect())))
        .collect()
}

/// The values only: name → float32 values.
pub fn load_values(name: &str) -> HashMap<String, Vec<f32>> {
    load_golden(name).into_iter().map(|(n, (_, v))| (n, v)).collect()
}
