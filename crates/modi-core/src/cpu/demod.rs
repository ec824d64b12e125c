//! The conv epilogue (GPU twin `shaders/demod.wgsl`): for up layers the overlap-add of the tap products and the
//! [1,3,3,1]/4 blur ([`overlap_add_blur`]), then data demodulation + bias + leaky ReLU ([`demod_bias_lrelu`]; in the
//! forward from per-entity statistics the convs gather while each entity's rows are in cache, [`EntityStats`]).

use super::SQRT2;
use super::act::{Act, Finish, SERIAL_FLOATS, for_each_chunk};
use crate::meta::TimePadding;

/// Data demodulation (divide each (b, o) map by its unbiased std over (J, T), no epsilon), then
/// `lrelu_0.2(y + bias) · √2`, in place on the sample frames (pads stay zero).
pub(crate) fn demod_bias_lrelu(a: &mut Act, bias: &[f32]) {
    let (o_n, t, batch, r) = (a.channels, a.frames, a.batch, a.row());
    let serial = a.data.len() < SERIAL_FLOATS;
    let mut stats = vec![EntityStats::default(); a.entities];
    {
        let data = &a.data;
        for_each_chunk(&mut stats, 1, serial, |(j, st)| st[0] = EntityStats::of(&data[j * o_n * r..(j + 1) * o_n * r], o_n, batch, t));
    }
    demod_bias_lrelu_with(a, bias, &stats);
}

/// The statistics one entity contributes to the data demodulation: per `(o, b)` (index `o·B + b`) the mean and the
/// sum of squared deviations (M2) of its T pre-demod frames, in f64. The convs compute them per entity while its
/// rows are in cache, and [`demod_bias_lrelu_with`] merges them (Chan et al.'s pairwise update, equal counts).
#[derive(Clone, Default)]
pub(crate) struct EntityStats {
    mean_m2: Vec<[f64; 2]>,
}

impl EntityStats {
    /// Of one entity's `o_n` rows (`Act` row layout, `B` samples of `t` frames). On x86-64 with AVX2 the same code
    /// compiled for 256-bit vectors (4 f64 lanes instead of SSE2's 2; each lane sums in the same order, so the
    /// results are identical).
    pub(crate) fn of(rows: &[f32], o_n: usize, batch: usize, t: usize) -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            return unsafe { Self::of_avx2(rows, o_n, batch, t) };
        }
        Self::of_any(rows, o_n, batch, t)
    }

    /// [`Self::of`] when `finish` needs the statistics, else none.
    pub(crate) fn unless_no(finish: Finish, rows: &[f32], o_n: usize, batch: usize, t: usize) -> Self {
        if finish == Finish::No { Self::default() } else { Self::of(rows, o_n, batch, t) }
    }

    /// [`Self::of`] for AVX2.
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn of_avx2(rows: &[f32], o_n: usize, batch: usize, t: usize) -> Self {
        Self::of_any(rows, o_n, batch, t)
    }

    #[inline(always)]
    fn of_any(rows: &[f32], o_n: usize, batch: usize, t: usize) -> Self {
        let r = rows.len() / o_n;
        let mut mean_m2 = Vec::with_capacity(o_n * batch);
        for o in 0..o_n {
            for b in 0..batch {
                let at = o * r + 2 + b * (t + 2);
                let seg = &rows[at..at + t];
                let mean = lane_sum(seg, |v| v) / t as f64;
                mean_m2.push([mean, lane_sum(seg, |v| (v - mean) * (v - mean))]);
            }
        }
        EntityStats { mean_m2 }
    }
}

/// [`demod_bias_lrelu`] from the entities' statistics (`stats[j]` of entity j, as [`EntityStats::of`] gives them).
pub(crate) fn demod_bias_lrelu_with(a: &mut Act, bias: &[f32], stats: &[EntityStats]) {
    let inv_std = inverse_std(a, stats);
    let (o_n, t, batch, r) = (a.channels, a.frames, a.batch, a.row());
    let serial = a.data.len() < SERIAL_FLOATS;
    for_each_chunk(&mut a.data, r, serial, |(jo, row)| {
        let o = jo % o_n;
        for b in 0..batch {
            let inv = inv_std[o * batch + b];
            let at = 2 + b * (t + 2);
            row[at..at + t].iter_mut().for_each(|v| *v = bias_lrelu(*v * inv, bias[o]));
        }
    });
}

/// Per `(o, b)` (index `o·B + b`) the inverse unbiased std over (J, T) of `a`'s pre-demod maps, from the entities'
/// statistics (`stats[j]` of entity j, as [`EntityStats::of`] gives them).
pub(crate) fn inverse_std(a: &Act, stats: &[EntityStats]) -> Vec<f32> {
    let (o_n, j_n, t, batch) = (a.channels, a.entities, a.frames, a.batch);
    assert!(
        stats.len() == j_n && stats.iter().all(|s| s.mean_m2.len() == o_n * batch),
        "demod: statistics of {j_n} entities x {o_n} x {batch} expected"
    );
    let (count, per) = ((j_n * t) as f64, t as f64);
    let mut inv_std = vec![0.0f32; o_n * batch];
    for_each_chunk(&mut inv_std, 1, a.data.len() < SERIAL_FLOATS, |(ob, inv)| {
        // Equal counts: the overall mean is the mean of the means, M2 = Σ M2_j + t · Σ (mean_j − mean)².
        let mean = stats.iter().map(|s| s.mean_m2[ob][0]).sum::<f64>() / j_n as f64;
        let m2: f64 = stats.iter().map(|s| s.mean_m2[ob][1] + per * (s.mean_m2[ob][0] - mean).powi(2)).sum();
        inv[0] = (1.0 / (m2 / (count - 1.0)).sqrt()) as f32;
    });
    inv_std
}

/// `lrelu_0.2(y + bias) · √2` of a demodulated value `y`.
#[inline]
pub(crate) fn bias_lrelu(y: f32, bias: f32) -> f32 {
    let x = y + bias;
    if x < 0.0 { 0.2 * SQRT2 * x } else { SQRT2 * x }
}

/// `Σ f(x[i])` in f64 over 8 independent lanes (vectorises; one running sum is latency-bound at a quarter element
/// per cycle, which made the statistics cost as much as a keep conv's kernel at B = 16).
#[inline(always)]
fn lane_sum(x: &[f32], f: impl Fn(f64) -> f64) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let tail: f64 = chunks.remainder().iter().map(|&v| f(v as f64)).sum();
    for c in chunks {
        for l in 0..8 {
            acc[l] += f(c[l] as f64);
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// The epilogue's first half for one fine entity of an up layer: from the tap products `p` (`U·O` coarse padded
/// rows, row `u·O + o`, U = 3) forms the transposed conv's output `z[2t + u] += p[u][o][b, t]` (length 2T + 1; with
/// [`TimePadding::Replicate`] also t = −1 and T with the edge frames' taps, which fills z[−1] and z[2T + 1]) and
/// writes the blur `y[n] = Σ_k K[k] z[n + k − 1]`, K = [1,3,3,1]/4, into the entity's fine rows `yf` (`O` rows).
///
/// Computed in closed form per output pair, with `P_u[−1]` and `P_u[T]` the padding's values (0, or the edge frame):
/// `y[2m] = ¼P₁[m−1] + ¾(P₀[m] + P₂[m−1]) + ¾P₁[m] + ¼(P₀[m+1] + P₂[m])` and
/// `y[2m+1] = ¼(P₀[m] + P₂[m−1]) + ¾P₁[m] + ¾(P₀[m+1] + P₂[m]) + ¼P₁[m+1]` (no scatter, so it vectorises).
pub(crate) fn overlap_add_blur(p: &[f32], (o_n, u_n): (usize, usize), padding: TimePadding, batch: usize, tc: usize, yf: &mut [f32]) {
    assert_eq!(u_n, 3, "the up conv's transposed kernel has 3 taps");
    let (rc, tf) = (Act::row_len(batch, tc), 2 * tc);
    let rf = Act::row_len(batch, tf);
    // P_u[−1 ..= T] at index 0 ..= T + 1.
    let mut pad = [vec![0.0f32; tc + 2], vec![0.0f32; tc + 2], vec![0.0f32; tc + 2]];
    for o in 0..o_n {
        for b in 0..batch {
            for (u, pu) in pad.iter_mut().enumerate() {
                let at = (u * o_n + o) * rc + 2 + b * (tc + 2);
                pu[1..=tc].copy_from_slice(&p[at..at + tc]);
                let (lo, hi) = match padding {
                    TimePadding::Zeros => (0.0, 0.0),
                    TimePadding::Replicate => (p[at], p[at + tc - 1]),
                };
                pu[0] = lo;
                pu[tc + 1] = hi;
            }
            let [p0, p1, p2] = &pad;
            let at = o * rf + 2 + b * (tf + 2);
            for (m, pair) in yf[at..at + tf].chunks_exact_mut(2).enumerate() {
                // P_u[m + d] is pu[m + 1 + d].
                let a = p0[m + 1] + p2[m]; // z[2m + 1]
                let c = p0[m + 2] + p2[m + 1]; // z[2m + 3]
                pair[0] = 0.25 * p1[m] + 0.75 * a + 0.75 * p1[m + 1] + 0.25 * c;
                pair[1] = 0.25 * a + 0.75 * p1[m + 1] + 0.75 * c + 0.25 * p1[m + 2];
            }
        }
    }
}
