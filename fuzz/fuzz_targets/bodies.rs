// What each fuzz target does with its input, shared (by `include!`) with the corpus regression test
// `crates/modi/tests/fuzz_corpus.rs`, which runs every saved corpus and crash file through the same code.
// Each body must return normally for any input: an error is fine, a panic or abort is a bug.

/// The model loader: safetensors header, versioned metadata, tensor table (`Model::from_bytes`).
#[allow(dead_code)]
pub fn model_file(data: &[u8]) {
    let _ = modi::Model::from_bytes(data, "fuzz.safetensors");
}

/// The .npy reader (`modi::npy::from_bytes`).
#[allow(dead_code)]
pub fn npy_file(data: &[u8]) {
    let _ = modi::npy::from_bytes(data, "fuzz.npy");
}

/// The BVH parser and the conversion of what it accepts (`Bvh::parse`, `bvh_to_motion`).
#[allow(dead_code)]
pub fn bvh_file(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(bvh) = modi::motion::bvh::Bvh::parse(&text, "fuzz.bvh") {
        let _ = modi::motion::bvh::bvh_to_motion(&bvh, &Default::default());
    }
}

/// The glTF reader of `export --rig` and the retarget of a short Jasper motion onto what it accepts.
#[allow(dead_code)]
pub fn rig_file(data: &[u8]) {
    use modi::motion::retarget::Retargeter;
    let skeleton = modi::motion::Skeleton::jasper();
    let Ok(rig) = Retargeter::new(data, "fuzz.glb", &skeleton, &Default::default()) else { return };
    let rotations = vec![glam::Quat::from_rotation_y(0.3); 4 * skeleton.len()];
    let roots = (0..4).map(|t| glam::Vec3::new(0.0, 0.9, 0.05 * t as f32)).collect();
    let Ok(motion) = modi::motion::Motion::new(rotations, roots, Vec::new(), skeleton.foot_joints.len()) else { return };
    let _ = rig.write_glb(&[modi::motion::Clip { name: "fuzz", motion: &motion }]);
}
