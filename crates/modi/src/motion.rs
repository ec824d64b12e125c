//! Bridge from a model's metadata to the motion crate: the model's [`Skeleton`] (metres), its [`MotionCodec`]
//! (normalisation), decoding of generator output `(B, 4, J, T)` into [`Motion`]s, and the official "no idle" filter.

pub use modi_motion::*;

use crate::ModelMeta;

/// The model's skeleton with offsets converted to metres.
pub fn skeleton_of(meta: &ModelMeta) -> Result<Skeleton> {
    let sk = &meta.skeleton;
    let unit = sk.metres_per_unit().ok_or_else(|| MotionError::Invalid(format!("unknown offset unit {:?}", sk.offset_unit)))?;
    let feet = sk
        .foot_joints
        .iter()
        .map(|f| sk.joint_names.iter().position(|n| n == f).ok_or_else(|| MotionError::Invalid(format!("foot joint {f:?} not in the skeleton"))))
        .collect::<Result<Vec<_>>>()?;
    Skeleton::new(sk.joint_names.clone(), sk.parents.clone(), sk.offsets.iter().map(|o| glam::Vec3::from_array(*o) * unit).collect(), sk.fps, feet)
}

/// The model's normalisation as a codec for its skeleton.
pub fn codec_of(meta: &ModelMeta, skeleton: &Skeleton) -> Result<MotionCodec> {
    let unit = meta.skeleton.metres_per_unit().unwrap_or(1.0);
    MotionCodec::new(skeleton, meta.normalisation.mean.clone(), meta.normalisation.std.clone(), unit)
}

/// Decodes normalised generator output `(B, 4, J, T)` into `B` motions on the model's skeleton.
pub fn decode(meta: &ModelMeta, tensor: &[f32], batch: usize) -> Result<(Skeleton, Vec<Motion>)> {
    let skeleton = skeleton_of(meta)?;
    let codec = codec_of(meta, &skeleton)?;
    let frames = meta.motion_shape()[2];
    let motions = codec.decode(tensor, batch, frames)?;
    Ok((skeleton, motions))
}

/// The official `--no_idle` test on one normalised motion `(4, J, T)`: the std over frames of the root-velocity
/// norm (normalised units, channels 0..3 of the global-position entity) exceeds `threshold` (official 0.7).
pub fn is_active(meta: &ModelMeta, motion: &[f32], threshold: f32) -> bool {
    let [_, j, t] = meta.motion_shape();
    let g = meta.finest().topology.global_position_entity;
    let norms: Vec<f64> = (0..t).map(|f| (0..3).map(|k| (motion[(k * j + g) * t + f] as f64).powi(2)).sum::<f64>().sqrt()).collect();
    let mean = norms.iter().sum::<f64>() / t as f64;
    let var = norms.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / t as f64;
    var.sqrt() > threshold as f64
}
