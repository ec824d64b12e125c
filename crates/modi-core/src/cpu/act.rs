//! The CPU backend's activation layout ([`Act`]: entity-major padded rows) and its conversion to and from the
//! public `(B, C, J, T)` layout.

use rayon::prelude::*;

use super::kernels::NB;

/// Below this many floats an elementwise pass over an activation (modulation, demodulation) runs on the calling
/// thread: waking the pool and joining cost more than the work. Measured on the AVX2 Zen 3 EPYC, one process
/// alternating both forms: default model at B = 1 0.95-0.97 -> 0.83-0.84 ms median, unchanged at B = 4 and 16 and
/// at official size (3.21 / 3.20 ms); the convs stay parallel (serial ones were 6-30 % slower).
pub(crate) const SERIAL_FLOATS: usize = 1 << 16;

/// `f((index, chunk))` on every chunk of `chunk` elements of `v`: on the calling thread when `serial`, else across
/// the pool.
pub(crate) fn for_each_chunk<T: Send>(v: &mut [T], chunk: usize, serial: bool, f: impl Fn((usize, &mut [T])) + Sync + Send) {
    if serial { v.chunks_mut(chunk).enumerate().for_each(f) } else { v.par_chunks_mut(chunk).enumerate().for_each(f) }
}

/// Activations of one level, entity-major rows `[j][c]`, each row holding the B samples' frames with one zero frame
/// of padding on both sides of every sample (so temporal shifts are plain offsets), plus guards:
/// row index `1 + p` is padded position `p = b·(T+2) + f` (f = 0 and T+1 are pads); frame t of sample b is at
/// `2 + b·(T+2) + t`. Rows are `round_up(B·(T+2), NB) + 2` long; pads and tails are always zero on input.
#[derive(Clone)]
pub(crate) struct Act {
    pub(crate) data: Vec<f32>,
    pub(crate) channels: usize,
    pub(crate) entities: usize,
    pub(crate) frames: usize,
    pub(crate) batch: usize,
    /// A conv's output whose demod + bias + lrelu is still to be applied: `data` holds the pre-demod values, and the
    /// next conv's modulation applies both in one pass ([`Finish::Deferred`]).
    pub(crate) pending: Option<Pending>,
}

/// The demodulation of a conv output left to its consumer: per `(o, b)` (index `o·B + b`) the inverse std, and the
/// layer's bias per channel.
#[derive(Clone)]
pub(crate) struct Pending {
    pub(crate) inv_std: Vec<f32>,
    pub(crate) bias: Vec<f32>,
}

/// What a conv does after its pre-demod output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Finish {
    /// Nothing: the output is the pre-demod values (to-motion layers, the op API's pre-demod output).
    No,
    /// Demod + bias + lrelu now.
    Now,
    /// The statistics now, the normalisation by the next conv's modulation (an output with a single consumer).
    Deferred,
}

impl Act {
    pub(crate) fn padded_columns(batch: usize, frames: usize) -> usize {
        batch * (frames + 2)
    }

    pub(crate) fn row_len(batch: usize, frames: usize) -> usize {
        Self::padded_columns(batch, frames).div_ceil(NB) * NB + 2
    }

    pub(crate) fn zeros(channels: usize, entities: usize, frames: usize, batch: usize) -> Self {
        let data = vec![0.0; entities * channels * Self::row_len(batch, frames)];
        Act { data, channels, entities, frames, batch, pending: None }
    }

    pub(crate) fn row(&self) -> usize {
        Self::row_len(self.batch, self.frames)
    }

    /// Index of frame `t` of sample `b` within a row.
    pub(crate) fn at(&self, b: usize, t: usize) -> usize {
        2 + b * (self.frames + 2) + t
    }
}

pub(crate) fn zero_row_pads(row: &mut [f32], batch: usize, t: usize) {
    row[0] = 0.0;
    for b in 0..batch {
        row[1 + b * (t + 2)] = 0.0;
        row[1 + b * (t + 2) + t + 1] = 0.0;
    }
    row[1 + batch * (t + 2)..].fill(0.0);
}

/// Internal padded layout → public `(B, C, J, T)`.
pub(crate) fn to_bcjt(a: &Act) -> Vec<f32> {
    assert!(a.pending.is_none(), "to_bcjt: an activation with a pending demodulation");
    let (c_n, j_n, t, batch, r) = (a.channels, a.entities, a.frames, a.batch, a.row());
    let mut out = vec![0.0f32; batch * c_n * j_n * t];
    for j in 0..j_n {
        for c in 0..c_n {
            for b in 0..batch {
                let src = (j * c_n + c) * r + a.at(b, 0);
                let dst = ((b * c_n + c) * j_n + j) * t;
                out[dst..dst + t].copy_from_slice(&a.data[src..src + t]);
            }
        }
    }
    out
}

/// Public `(B, C, J, T)` → internal padded layout.
pub(crate) fn from_bcjt(x: &[f32], batch: usize, c_n: usize, j_n: usize, t: usize) -> Act {
    let mut a = Act::zeros(c_n, j_n, t, batch);
    let r = a.row();
    for b in 0..batch {
        for c in 0..c_n {
            for j in 0..j_n {
                let src = ((b * c_n + c) * j_n + j) * t;
                let dst = (j * c_n + c) * r + a.at(b, 0);
                a.data[dst..dst + t].copy_from_slice(&x[src..src + t]);
            }
        }
    }
    a
}
