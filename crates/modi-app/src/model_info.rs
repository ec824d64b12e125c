//! What the app knows about the loaded model: its metadata, the [`modi_motion`] skeleton and codec built from it
//! (offsets converted to metres), and the model card / architecture text shown in the UI.

use modi::ModelMeta;
use modi_motion::{MotionCodec, Skeleton};

/// The loaded model, as the UI needs it.
#[derive(Clone, Debug)]
pub struct ModelInfo {
    pub meta: ModelMeta,
    /// Finest-level skeleton, metres, y up.
    pub skeleton: Skeleton,
    /// Normalisation of the model's `(B, 4, J, T)` output.
    pub codec: MotionCodec,
    /// Where the model came from ("embedded default", a path, "random model (seed 1)").
    pub source: String,
    /// Number of f32 parameters.
    pub parameters: usize,
}

impl ModelInfo {
    /// Builds the skeleton and codec; fails with a message naming the bad field.
    pub fn new(meta: ModelMeta, source: String, parameters: usize) -> Result<Self, String> {
        if !meta.skeleton.up_axis.eq_ignore_ascii_case("y") {
            return Err(format!("{source}: skeleton.up_axis {:?}: the app draws y-up skeletons only", meta.skeleton.up_axis));
        }
        let skeleton = modi::motion::skeleton_of(&meta).map_err(|e| format!("{source}: {e}"))?;
        let codec = modi::motion::codec_of(&meta, &skeleton).map_err(|e| format!("{source}: {e}"))?;
        Ok(ModelInfo { meta, skeleton, codec, source, parameters })
    }

    /// Frames of a generated motion.
    pub fn frames(&self) -> usize {
        self.meta.motion_shape()[2]
    }

    /// `(key, value)` lines of the model card.
    pub fn card(&self) -> Vec<(String, String)> {
        let m = &self.meta;
        let [k, j, t] = m.motion_shape();
        let mut rows = vec![
            ("name".to_string(), if m.name.is_empty() { "(unnamed)".to_string() } else { m.name.clone() }),
            ("source".into(), self.source.clone()),
            ("format".into(), format!("{} v{}", m.format, m.version)),
            ("parameters".into(), format!("{} ({:.1} MB f32)", self.parameters, self.parameters as f64 * 4e-6)),
            ("latent".into(), format!("{} (mapping: {} layers), W+ rows: {}", m.latent_dim, m.mapping_layers, m.n_latent)),
            ("time padding".into(), m.time_padding().name().to_string()),
            ("output".into(), format!("({k}, {j}, {t}): {t} frames at {} fps = {:.2} s", m.skeleton.fps, t as f32 / m.skeleton.fps)),
            (
                "skeleton".into(),
                format!("{} joints, feet {:?}, offsets in {}", m.skeleton.joint_names.len(), m.skeleton.foot_joints, m.skeleton.offset_unit),
            ),
        ];
        for (key, v) in &m.provenance {
            rows.push((key.clone(), v.as_str().map(str::to_string).unwrap_or_else(|| v.to_string().replace(',', ", "))));
        }
        rows
    }

    /// One line per level and per layer.
    pub fn architecture(&self) -> Vec<String> {
        let m = &self.meta;
        let mut out = Vec::new();
        for (l, lv) in m.levels.iter().enumerate() {
            out.push(format!("level {l}: {} ch, {} frames, {} entities", lv.channels, lv.frames, lv.topology.entities));
        }
        for s in m.layer_specs() {
            out.push(format!("{:<12} {:?} L{} {}->{} U={} row {}", s.name, s.kind, s.level, s.in_channels, s.out_channels, s.kernel, s.latent_row));
        }
        out
    }

    /// For each W+ row, the names of the layers that read it (empty for rows never read, e.g. 3, 6, 9, 12).
    pub fn row_layers(&self) -> Vec<Vec<String>> {
        let mut rows = vec![Vec::new(); self.meta.n_latent];
        for s in self.meta.layer_specs() {
            if let Some(r) = rows.get_mut(s.latent_row) {
                r.push(s.name.clone());
            }
        }
        rows
    }
}

/// The development model: random weights on the Jasper skeleton, channels `[64, 32, 32, 16, 16]` (or `channels`),
/// 4 coarsest frames (64 output frames), latent 512.
pub fn random_model(seed: u64, channels: &[usize]) -> Result<modi::Model, String> {
    let meta = modi::builder::meta_for(modi::builder::jasper_skeleton(), channels, 4, 512)?;
    let mut model = modi::builder::random_model(meta, seed);
    model.meta.name = format!("random-{seed}");
    Ok(model)
}

/// Default channels of [`random_model`].
pub const DEV_CHANNELS: [usize; 5] = [64, 32, 32, 16, 16];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_model_info_is_consistent() {
        let model = random_model(1, &DEV_CHANNELS).unwrap();
        let info = ModelInfo::new(model.meta.clone(), "random".into(), model.parameter_count()).unwrap();
        assert_eq!(info.skeleton.len(), 20);
        assert_eq!(info.frames(), 64);
        assert_eq!(info.skeleton.foot_joints, vec![16, 19]);
        // Jasper offsets are cm: LeftLeg is 34.73 cm below LeftUpLeg (hand-read from builder::jasper_skeleton).
        assert!((info.skeleton.offsets_m[15].y + 0.34732).abs() < 1e-6);
        let rows = info.row_layers();
        assert_eq!(rows.len(), 14);
        assert!(rows[3].is_empty() && rows[6].is_empty(), "rows 3 and 6 are never read");
        assert_eq!(rows[0], vec!["conv1".to_string()]);
        assert!(info.card().iter().any(|(k, v)| k == "latent" && v.contains("512")));
    }

    #[test]
    fn bad_unit_is_named() {
        let mut meta = random_model(1, &DEV_CHANNELS).unwrap().meta;
        meta.skeleton.offset_unit = "inch".into();
        let e = ModelInfo::new(meta, "m.safetensors".into(), 0).unwrap_err();
        assert!(e.contains("m.safetensors") && e.contains("inch"), "{e}");
    }
}
