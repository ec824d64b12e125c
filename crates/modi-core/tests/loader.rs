//! Model file loading: round trip and rejection cases (every problem reported, names the key, expected vs found).

use modi_core::builder::{jasper_skeleton, meta_for, random_model};
use modi_core::{Model, ModelError};

fn small() -> Model {
    random_model(meta_for(jasper_skeleton(), &[8, 8, 4, 4, 4], 4, 16).unwrap(), 1)
}

#[test]
fn round_trip_is_exact() {
    let m = small();
    let bytes = m.to_bytes();
    let back = Model::from_bytes(&bytes, "mem").unwrap();
    assert_eq!(back.meta, m.meta);
    assert_eq!(back.layers.len(), 18);
    for (a, b) in back.layers.iter().zip(&m.layers) {
        assert_eq!(a.weight, b.weight);
        assert_eq!(a.edges, b.edges);
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.safetensors");
    m.save(&p).unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), bytes);
}

#[test]
fn truncated_file_is_reported_as_corrupt() {
    let bytes = small().to_bytes();
    for cut in [0, 7, 100, bytes.len() / 2, bytes.len() - 1] {
        let err = Model::from_bytes(&bytes[..cut], "cut.safetensors").unwrap_err();
        assert!(matches!(err, ModelError::Corrupt { .. }), "cut at {cut}: {err}");
        assert!(err.to_string().contains("cut.safetensors"));
    }
}

/// Rewrites a model file with one tensor changed (None removes it) and/or extra tensors.
fn rewrite(m: &Model, edit: impl Fn(&str, Vec<usize>, Vec<f32>) -> Option<(Vec<usize>, Vec<f32>)>, extra: bool, meta: Option<String>) -> Vec<u8> {
    let bytes = m.to_bytes();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, view) in st.tensors() {
        let vals: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
        if let Some((shape, v)) = edit(&name, view.shape().to_vec(), vals) {
            owned.push((name, shape, v.iter().flat_map(|x| x.to_le_bytes()).collect()));
        }
    }
    if extra {
        owned.push(("bogus.weight".into(), vec![1], 1.0f32.to_le_bytes().to_vec()));
    }
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        owned.iter().map(|(n, s, b)| (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).unwrap())).collect();
    let mut md = std::collections::HashMap::new();
    md.insert("modi".to_string(), meta.unwrap_or_else(|| serde_json::to_string(&m.meta).unwrap()));
    safetensors::serialize(views, Some(md)).unwrap()
}

#[test]
fn reports_every_tensor_problem_at_once() {
    let m = small();
    let bytes = rewrite(
        &m,
        |name, shape, mut v| match name {
            "convs.4.weight" => None,
            "convs.1.bias" => Some((vec![shape[0] + 1], vec![0.0; shape[0] + 1])),
            "mapping.3.bias" => {
                v[5] = f32::NAN;
                Some((shape, v))
            }
            _ => Some((shape, v)),
        },
        true,
        None,
    );
    let err = Model::from_bytes(&bytes, "bad.safetensors").unwrap_err();
    let ModelError::Invalid { file, problems } = &err else { panic!("{err}") };
    assert_eq!(file, "bad.safetensors");
    let text = problems.join("\n");
    assert!(text.contains("tensor convs.4.weight: missing"), "{text}");
    assert!(text.contains("tensor convs.1.bias: shape [9], expected [8]"), "{text}");
    assert!(text.contains("tensor mapping.3.bias: 1 NaN"), "{text}");
    assert!(text.contains("tensor bogus.weight: unexpected"), "{text}");
    assert_eq!(problems.len(), 4, "{text}");
}

#[test]
fn metadata_that_contradicts_the_skeleton_is_rejected() {
    let m = small();
    let mut meta = m.meta.clone();
    meta.levels[2].topology.neighbours[0].pop();
    meta.normalisation.std[3][1] = 0.0;
    meta.n_latent = 13;
    let bytes = rewrite(&m, |_, s, v| Some((s, v)), false, Some(serde_json::to_string(&meta).unwrap()));
    let err = Model::from_bytes(&bytes, "meta.safetensors").unwrap_err();
    let text = err.to_string();
    assert!(text.contains("levels[2]: topology differs"), "{text}");
    assert!(text.contains("normalisation: std must be finite, > 0 and at most 1e6"), "{text}");
    assert!(text.contains("n_latent is 13, expected 3 * (levels - 1) + 2 = 14"), "{text}");
    let bytes = rewrite(&m, |_, s, v| Some((s, v)), false, Some("{\"format\": 3".into()));
    assert!(matches!(Model::from_bytes(&bytes, "x").unwrap_err(), ModelError::BadMetadata { .. }));
}

fn with_encoder() -> Model {
    let mut m = small();
    modi_core::builder::add_random_encoder(&mut m, vec![8, 6, 6, 4, 4], 1, 12, 7);
    m
}

#[test]
fn encoder_section_round_trips_and_old_files_still_load() {
    let m = with_encoder();
    let back = Model::from_bytes(&m.to_bytes(), "enc.safetensors").unwrap();
    assert_eq!(back.meta, m.meta);
    assert_eq!(back.meta.version, 2);
    let (a, b) = (back.encoder.as_ref().unwrap(), m.encoder.as_ref().unwrap());
    assert_eq!(a.convs.len(), 1 + 3 * 3, "from_motion + 3 blocks of keep, skip, down");
    for (x, y) in a.convs.iter().zip(&b.convs) {
        assert_eq!((&x.spec, &x.edges, &x.weight, &x.bias), (&y.spec, &y.edges, &y.weight, &y.bias));
    }
    assert_eq!(a.predictor[1].weight, b.predictor[1].weight);
    // A generator-only version-1 file (every model written before the encoder existed) loads.
    let mut old = small();
    old.meta.version = 1;
    assert!(Model::from_bytes(&old.to_bytes(), "v1.safetensors").unwrap().encoder.is_none());
    // ... but a version-1 file cannot carry an encoder.
    let mut bad = with_encoder();
    bad.meta.version = 1;
    let err = Model::from_bytes(&bad.to_bytes(), "v1enc.safetensors").unwrap_err().to_string();
    assert!(err.contains("v1enc.safetensors") && err.contains("version 1 cannot have an encoder"), "{err}");
}

#[test]
fn encoder_problems_are_reported_by_name() {
    let m = with_encoder();
    // A missing encoder tensor and a wrong shape, both named.
    let bytes = rewrite(
        &m,
        |name, shape, v| match name {
            "encoder.down.3.skip.weight" => None,
            "encoder.predictor.0.bias" => Some((vec![shape[0] + 1], vec![0.0; v.len() + 1])),
            _ => Some((shape, v)),
        },
        false,
        None,
    );
    let err = Model::from_bytes(&bytes, "e.safetensors").unwrap_err().to_string();
    assert!(err.contains("tensor encoder.down.3.skip.weight: missing (expected shape [10, 1, 6, 4])"), "{err}");
    assert!(err.contains("tensor encoder.predictor.0.bias: shape [13], expected [12]"), "{err}");
    // Metadata numbers are bounded before anything is sized from them.
    let mut meta = m.meta.clone();
    let enc = meta.encoder.as_mut().unwrap();
    enc.hidden = 1 << 40;
    enc.n_latent = 3;
    let bytes = rewrite(&m, |_, s, v| Some((s, v)), false, Some(serde_json::to_string(&meta).unwrap()));
    let err = Model::from_bytes(&bytes, "e.safetensors").unwrap_err().to_string();
    assert!(err.contains("encoder: hidden 1099511627776 must be in 1..=65536"), "{err}");
    assert!(err.contains("encoder: n_latent 3 differs from the generator's n_latent 14"), "{err}");
}

#[test]
fn time_padding_round_trips_and_needs_version_4() {
    use modi_core::meta::TimePadding;
    // Zeros (the official code) writes no key and keeps the old version, so every earlier file is unchanged.
    let m = small();
    let json = serde_json::to_string(&m.meta).unwrap();
    assert!(!json.contains("time_padding"), "{json}");
    assert_eq!(m.meta.version, 1);
    // Replicate writes the key and version 4, and reads back as replicate.
    let mut r = small();
    r.meta.set_time_padding(TimePadding::Replicate);
    assert_eq!(r.meta.version, 4);
    let json = serde_json::to_string(&r.meta).unwrap();
    assert!(json.contains(r#""time_padding":"replicate""#), "{json}");
    let back = Model::from_bytes(&r.to_bytes(), "rep.safetensors").unwrap();
    assert_eq!(back.meta.time_padding(), TimePadding::Replicate);
    assert_eq!(back.meta, r.meta);
    // With an encoder the file stays version 4 (4 reads every section).
    let mut re = with_encoder();
    re.meta.set_time_padding(TimePadding::Replicate);
    assert_eq!(re.meta.version, 4);
    assert!(Model::from_bytes(&re.to_bytes(), "rep_enc.safetensors").unwrap().encoder.is_some());
    // A version-3 file with the key (even "zeros") is refused, naming the file, the version and the value.
    for (padding, name) in [(TimePadding::Replicate, "replicate"), (TimePadding::Zeros, "zeros")] {
        let mut old = small();
        old.meta.time_padding_key = Some(padding);
        old.meta.version = 3;
        let err = Model::from_bytes(&old.to_bytes(), "v3pad.safetensors").unwrap_err().to_string();
        assert!(err.contains("v3pad.safetensors") && err.contains("version 3 cannot have time_padding") && err.contains(name), "{err}");
    }
    // An unknown value is a metadata error that names the key's expected values.
    let bad_meta = serde_json::to_string(&r.meta).unwrap().replace(r#""time_padding":"replicate""#, r#""time_padding":"reflect""#);
    let err = Model::from_bytes(&rewrite(&r, |_, s, v| Some((s, v)), false, Some(bad_meta)), "reflect.safetensors").unwrap_err();
    assert!(matches!(err, ModelError::BadMetadata { .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("reflect.safetensors") && msg.contains("reflect") && msg.contains("zeros") && msg.contains("replicate"), "{msg}");
}
