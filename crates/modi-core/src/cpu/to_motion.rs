//! To-motion layer (`to_xyz*`; GPU twin `shaders/to_motion.wgsl`): U = 1 modulated conv to the 4 motion channels,
//! bias, plus the coarser level's output upsampled ×2 in time and unpooled.

use super::CpuGenerator;
use super::act::{Act, Finish};
use super::kernels::PackedLayer;
use crate::meta::{MOTION_CHANNELS, TimePadding};
use crate::model::LayerWeights;

impl CpuGenerator {
    /// To-motion: U = 1 modulated conv to 4 channels + bias + unpool(upsample(skip)).
    pub(crate) fn to_motion(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32], skip: Option<&Act>) -> Act {
        let mut out = self.keep_conv(layer, packed, x.clone(), s, Finish::No); // x feeds the next level's up conv too
        let (t, batch, r) = (out.frames, out.batch, out.row());
        let up = skip.map(|s| upsample_time(s, self.model.meta.time_padding()));
        let unpool = if skip.is_some() { self.model.meta.unpool(layer.spec.level) } else { Vec::new() };
        for j in 0..out.entities {
            for k in 0..MOTION_CHANNELS {
                let bias = layer.bias[k];
                let row = (j * MOTION_CHANNELS + k) * r;
                for b in 0..batch {
                    let at = row + out.at(b, 0);
                    out.data[at..at + t].iter_mut().for_each(|v| *v += bias);
                }
            }
        }
        if let Some(up) = up {
            for (f, c, wgt) in unpool {
                for k in 0..MOTION_CHANNELS {
                    let src = &up[(c * MOTION_CHANNELS + k) * r..(c * MOTION_CHANNELS + k + 1) * r];
                    let dst = &mut out.data[(f * MOTION_CHANNELS + k) * r..(f * MOTION_CHANNELS + k + 1) * r];
                    dst.iter_mut().zip(src).for_each(|(d, &v)| *d += wgt * v);
                }
            }
        }
        out
    }
}

/// Temporal FIR ×2 upsampling of a skip into the finer level's padded rows:
/// `u[2t] = .25 x[t−1] + .75 x[t]`, `u[2t+1] = .75 x[t] + .25 x[t+1]` (x outside: 0, or the edge frame for
/// [`TimePadding::Replicate`]).
pub(crate) fn upsample_time(x: &Act, padding: TimePadding) -> Vec<f32> {
    let (t, batch) = (x.frames, x.batch);
    let (rc, rf) = (x.row(), Act::row_len(batch, 2 * t));
    let rows = x.entities * x.channels;
    let mut out = vec![0.0f32; rows * rf];
    for r in 0..rows {
        for b in 0..batch {
            // The padded input already has zeros at t = −1 and t = T.
            let s = &x.data[r * rc + 1 + b * (t + 2)..r * rc + 1 + b * (t + 2) + t + 2];
            let d = &mut out[r * rf + 2 + b * (2 * t + 2)..r * rf + 2 + b * (2 * t + 2) + 2 * t];
            for i in 0..t {
                d[2 * i] = 0.25 * s[i] + 0.75 * s[i + 1];
                d[2 * i + 1] = 0.75 * s[i + 1] + 0.25 * s[i + 2];
            }
            if padding == TimePadding::Replicate {
                // The edge frames' quarter weights instead of the pads' zeros.
                d[0] += 0.25 * s[1];
                d[2 * t - 1] += 0.25 * s[t];
            }
        }
    }
    out
}
