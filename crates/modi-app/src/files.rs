//! File operations of the app: exporting the current motion (`.glb` / `.gltf` / `.bvh` / `.npy`), saving and
//! loading latents (`.npy`). Every write is atomic (temporary file in the same folder, then rename); every error is
//! a message naming the file, and nothing of the app's state changes on failure.

use std::path::Path;

use modi_motion::bvh::{BvhWriteOptions, write_bvh};
use modi_motion::{Clip, GltfOptions, Motion, write_gltf};

use crate::latent::LatentSource;
use crate::model_info::ModelInfo;

/// Export formats, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormat {
    /// glTF 2.0 with the skinned capsule preview mesh (`.glb` or `.gltf`).
    Gltf,
    Bvh,
    /// The normalised model output `(1, 4, J, T)` float32.
    Npy,
}

impl ExportFormat {
    pub fn from_path(path: &Path) -> Result<Self, String> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("glb") | Some("gltf") => Ok(ExportFormat::Gltf),
            Some("bvh") => Ok(ExportFormat::Bvh),
            Some("npy") => Ok(ExportFormat::Npy),
            _ => Err(format!("{}: unknown export format; use .glb, .gltf, .bvh or .npy", path.display())),
        }
    }
}

/// Writes the motion to `path` in the format of its extension. `tensor` is the normalised `(1, 4, J, T)` output.
pub fn export_motion(path: &Path, info: &ModelInfo, motion: &Motion, tensor: &[f32], name: &str) -> Result<(), String> {
    let fmt = ExportFormat::from_path(path)?;
    let with_path = |e: String| if e.contains(&path.display().to_string()) { e } else { format!("{}: {e}", path.display()) };
    match fmt {
        ExportFormat::Gltf => {
            write_gltf(path, &info.skeleton, &[Clip { name, motion }], &GltfOptions::default()).map_err(|e| with_path(e.to_string()))
        }
        ExportFormat::Bvh => write_bvh(path, &info.skeleton, motion, &BvhWriteOptions::default()).map_err(|e| with_path(e.to_string())),
        ExportFormat::Npy => {
            let [k, j, t] = info.meta.motion_shape();
            if tensor.len() != k * j * t {
                return Err(format!("{}: motion tensor has {} values, expected (1, {k}, {j}, {t})", path.display(), tensor.len()));
            }
            modi::npy::write(path, &[1, k, j, t], tensor).map_err(|e| e.to_string())
        }
    }
}

/// Saves a W+ `(n_latent, latent_dim)` as `(1, n_latent, latent_dim)` float32 `.npy` (loadable here and by
/// `modi generate --wplus`).
pub fn save_latent(path: &Path, wplus: &[f32], n_latent: usize, latent_dim: usize) -> Result<(), String> {
    if wplus.len() != n_latent * latent_dim {
        return Err(format!("W+ has {} values, expected {n_latent} x {latent_dim}", wplus.len()));
    }
    modi::npy::write(path, &[1, n_latent, latent_dim], wplus).map_err(|e| e.to_string())
}

/// Loads a latent `.npy`: `(d)` or `(1, d)` is a z, `(n_latent, d)` or `(1, n_latent, d)` a W+.
pub fn load_latent(path: &Path, latent_dim: usize, n_latent: usize) -> Result<LatentSource, String> {
    let arr = modi::npy::read(path).map_err(|e| e.to_string())?;
    let (d, n) = (latent_dim, n_latent);
    match arr.shape.as_slice() {
        [x] | [1, x] if *x == d => Ok(LatentSource::Z(arr.data)),
        [r, x] | [1, r, x] if *r == n && *x == d => Ok(LatentSource::WPlus(arr.data)),
        s => Err(format!("{}: latent shape {s:?}: expected a z ({d},) / (1, {d}) or a W+ ({n}, {d}) / (1, {n}, {d}) for this model", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model_info::{DEV_CHANNELS, random_model};

    #[test]
    fn latent_round_trip_and_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.npy");
        let wp: Vec<f32> = (0..14 * 512).map(|i| i as f32 * 1e-3).collect();
        save_latent(&p, &wp, 14, 512).unwrap();
        assert_eq!(load_latent(&p, 512, 14).unwrap(), LatentSource::WPlus(wp));
        let z = dir.path().join("z.npy");
        modi::npy::write(&z, &[512], &vec![0.5; 512]).unwrap();
        assert_eq!(load_latent(&z, 512, 14).unwrap(), LatentSource::Z(vec![0.5; 512]));
        let e = load_latent(&z, 256, 14).unwrap_err();
        assert!(e.contains("z.npy") && e.contains("[512]") && e.contains("256"), "{e}");
        let bad = dir.path().join("bad.npy");
        std::fs::write(&bad, b"not numpy at all").unwrap();
        assert!(load_latent(&bad, 512, 14).unwrap_err().contains("bad.npy"));
        assert!(load_latent(&dir.path().join("missing.npy"), 512, 14).unwrap_err().contains("missing.npy"));
    }

    #[test]
    fn export_formats_and_unwritable_paths() {
        let model = random_model(2, &DEV_CHANNELS).unwrap();
        let info = ModelInfo::new(model.meta.clone(), "random".into(), 0).unwrap();
        let mut g = modi::Generator::new(model, modi::BackendChoice::Cpu).unwrap();
        let out = g.sample_seeds(5, 1, None).unwrap();
        let motion = info.codec.decode(&out.motion, 1, info.frames()).unwrap().remove(0);
        let dir = tempfile::tempdir().unwrap();
        for ext in ["glb", "gltf", "bvh", "npy"] {
            let p = dir.path().join(format!("m.{ext}"));
            export_motion(&p, &info, &motion, &out.motion, "clip").unwrap();
            assert!(std::fs::metadata(&p).unwrap().len() > 100, "{ext}");
        }
        let back = modi::npy::read(&dir.path().join("m.npy")).unwrap();
        assert_eq!(back.shape, vec![1, 4, 23, 64]);
        assert_eq!(back.data, out.motion);
        assert!(std::fs::read_to_string(dir.path().join("m.bvh")).unwrap().starts_with("HIERARCHY"));
        let e = export_motion(&dir.path().join("no/such/dir/m.glb"), &info, &motion, &out.motion, "c").unwrap_err();
        assert!(e.contains("no/such/dir"), "{e}");
        assert!(export_motion(&dir.path().join("m.fbx"), &info, &motion, &out.motion, "c").unwrap_err().contains(".fbx"));
        // nothing half-written is left behind
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 4, "{names:?}");
    }
}
