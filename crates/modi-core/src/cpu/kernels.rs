//! The hand-written conv microkernels shared by the keep, up and to-motion convs: the register-tiled direct kernel
//! (many columns) and the small-batch kernel vectorised over output channels, each in AVX-512, AVX2+FMA and portable
//! form (chosen by [`Isa`]), and the weight packing they read.

use super::f16_weights::to_f16;
use super::{Isa, WeightPrecision};
use crate::meta::LayerKind;
use crate::model::LayerWeights;

/// Width (frames) of one output tile of the direct convolution kernel.
pub(crate) const NB: usize = 32;
/// Output channels of one tile of the portable direct kernel, and of the narrow tiles of the others ([`DirectTiling`]).
pub(crate) const OB: usize = 4;
/// How the direct kernel of an instruction set cuts `O` output rows into register tiles: tiles of `wide` rows over
/// rows `0..wide_rows`, then tiles of [`OB`] rows. AVX-512: 8 rows × 2 zmm (16 accumulators); AVX2: 6 rows × 2 ymm
/// (12 accumulators; with the two input vectors and the broadcast weight 15 of the 16 registers); portable: [`OB`].
/// Weights of the tile of rows `s..s + n` are stored at `s·K` as `[K][n]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct DirectTiling {
    pub(crate) wide: usize,
    pub(crate) wide_rows: usize,
}

impl DirectTiling {
    /// The tiling of `o_n` rows for `isa`: as many wide tiles as leave a multiple of [`OB`] rows. `None` when `o_n`
    /// is not a positive multiple of [`OB`] (such layers take the other kernels).
    pub(crate) fn new(isa: Isa, o_n: usize) -> Option<Self> {
        if o_n == 0 || !o_n.is_multiple_of(OB) {
            return None;
        }
        let wide = match isa {
            Isa::Avx512 => 8,
            Isa::Avx2 => 6,
            Isa::Portable => OB,
        };
        let mut n = o_n / wide;
        while !(o_n - n * wide).is_multiple_of(OB) {
            n -= 1; // ends at n = 0 at the latest: o_n is a multiple of OB
        }
        Some(DirectTiling { wide, wide_rows: n * wide })
    }

    /// `(first row, rows)` of every tile of `o_n` rows, in storage order.
    pub(crate) fn tiles(self, o_n: usize) -> impl Iterator<Item = (usize, usize)> {
        let wide = (0..self.wide_rows).step_by(self.wide).map(move |s| (s, self.wide));
        wide.chain((self.wide_rows..o_n).step_by(OB).map(|s| (s, OB)))
    }
}

/// Below this many padded columns (B·(T+2)) a conv with small-batch tiles runs the small-batch kernel instead of
/// the direct one (40, 64, 70 and 100 measured within 5 % of each other at B = 1 on a Xeon; on an AMD EPYC Zen 3
/// with the 6-row / 6-frame AVX2 tiles, 140 within noise of 64 in construction-order-balanced runs).
pub(crate) const DIRECT_MIN_COLUMNS: usize = 64;

/// Whether a conv of `n_cols` padded columns runs the direct kernel (else the small-batch one, else im2col + GEMM).
/// A layer with no small-batch tiling (the 4 rows of a to-motion conv) takes the direct kernel at any width: its
/// wasted columns cost less than im2col + GEMM packing (measured: B = 1 2.1 → 1.7 ms at official size).
pub(crate) fn use_direct(pe: &PackedEntity, n_cols: usize) -> bool {
    !pe.w_tiles.is_empty() && (pe.small_to == 0 || n_cols >= DIRECT_MIN_COLUMNS)
}

/// A layer repacked for the CPU kernels.
pub(crate) struct PackedLayer {
    /// Per output entity: its input entities and the packed weights.
    pub(crate) per_entity: Vec<PackedEntity>,
}

pub(crate) struct PackedEntity {
    pub(crate) inputs: Vec<usize>,
    /// Keep / to-motion: `(O, E_j·U·C)` row-major, column `(e·U + u)·C + c`. Up: `(U·O, E_f·C)`, row `u·O + o`.
    pub(crate) w: Vec<f32>,
    /// For the direct kernel: the rows of `w` in the tiles of [`DirectTiling`], the tile of rows `s..s + n` at
    /// `s·K` as `[K][n]` (the n weights of one column contiguous; empty when no tiling fits).
    pub(crate) w_tiles: Vec<f32>,
    /// The tiles of `w_tiles` (`None` with `w_tiles` empty).
    pub(crate) tiling: Option<DirectTiling>,
    /// For the small-batch kernel: the rows of `w` tiled as `[rows/TO][K][TO]`, `TO = small_to` (0 = not available).
    pub(crate) w_small: Vec<f32>,
    /// With [`WeightPrecision::F16`] the small-batch tiles rounded to f16 (bits), and `w_small` is empty; else empty.
    pub(crate) w_small_f16: Vec<u16>,
    pub(crate) small_to: usize,
}

pub(crate) fn pack(layer: &LayerWeights, entities: usize, isa: Isa, precision: WeightPrecision) -> PackedLayer {
    let s = &layer.spec;
    let (u_n, o_n, c_n) = (s.kernel, s.out_channels, s.in_channels);
    let block = u_n * o_n * c_n;
    let mut per_entity = Vec::with_capacity(entities);
    for j in 0..entities {
        let edge_ids: Vec<usize> = (0..layer.edges.len()).filter(|&e| layer.edges[e].0 == j).collect();
        let inputs: Vec<usize> = edge_ids.iter().map(|&e| layer.edges[e].1).collect();
        let up = s.kind == LayerKind::Up;
        let k = edge_ids.len() * if up { 1 } else { u_n } * c_n;
        let rows = if up { u_n * o_n } else { o_n };
        let mut w = vec![0.0f32; rows * k];
        for (el, &e) in edge_ids.iter().enumerate() {
            for u in 0..u_n {
                for o in 0..o_n {
                    for c in 0..c_n {
                        let v = layer.weight[e * block + (u * o_n + o) * c_n + c];
                        if up {
                            w[(u * o_n + o) * k + el * c_n + c] = v;
                        } else {
                            w[o * k + (el * u_n + u) * c_n + c] = v;
                        }
                    }
                }
            }
        }
        let tiling = DirectTiling::new(isa, rows);
        let w_tiles = tiling.map_or_else(Vec::new, |t| direct_tiles(&w, rows, k, t));
        let small_to = isa.small_tile(rows);
        let w_small = if small_to > 0 { small_tiles(&w, rows, k, small_to) } else { Vec::new() };
        // One copy in the precision the kernel reads (the f32 tiles are not kept beside the f16 ones).
        let (w_small, w_small_f16) = match precision {
            WeightPrecision::F16 => (Vec::new(), to_f16(&w_small)),
            WeightPrecision::F32 => (w_small, Vec::new()),
        };
        per_entity.push(PackedEntity { inputs, w, w_tiles, tiling, w_small, w_small_f16, small_to });
    }
    PackedLayer { per_entity }
}

/// `w` (`rows × k`, row-major) as the direct kernel's tiles of `tiling` (see [`PackedEntity::w_tiles`]).
fn direct_tiles(w: &[f32], rows: usize, k: usize, tiling: DirectTiling) -> Vec<f32> {
    let mut out = vec![0.0f32; rows * k];
    for (start, size) in tiling.tiles(rows) {
        for kk in 0..k {
            for oo in 0..size {
                out[start * k + kk * size + oo] = w[(start + oo) * k + kk];
            }
        }
    }
    out
}

/// `w` (`rows × k`, row-major, rows a multiple of `to`) as the small-batch kernel's `[rows/to][K][to]` tiles.
pub(crate) fn small_tiles(w: &[f32], rows: usize, k: usize, to: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; rows * k];
    for ob in 0..rows / to {
        for kk in 0..k {
            for oo in 0..to {
                out[(ob * k + kk) * to + oo] = w[(ob * to + oo) * k + kk];
            }
        }
    }
    out
}

/// Direct convolution of one output entity: `y[o][1 + p] = Σ_k w[o][k] · x[offs[k] + p]` for padded positions
/// `p < n_cols` (rounded up to NB), `o < o_n` (a multiple of OB). `w_tiles` is `[O/OB][K][OB]`. The portable form.
macro_rules! direct_conv_body {
    ($w_tiles:ident, $offs:ident, $x:ident, $o_n:ident, $y:ident, $r:ident, $n_cols:ident, $fma:expr) => {{
        let k = $offs.len();
        for p0 in (0..$n_cols).step_by(NB) {
            for ob in 0..$o_n / OB {
                let mut acc = [[0.0f32; NB]; OB];
                let wt = &$w_tiles[ob * k * OB..(ob + 1) * k * OB];
                for (kk, &off) in $offs.iter().enumerate() {
                    let xb: &[f32; NB] = $x[off + p0..off + p0 + NB].try_into().expect("tile in bounds");
                    let wv: &[f32; OB] = wt[kk * OB..(kk + 1) * OB].try_into().expect("weights in bounds");
                    for oo in 0..OB {
                        let w = wv[oo];
                        for t in 0..NB {
                            acc[oo][t] = $fma(w, xb[t], acc[oo][t]);
                        }
                    }
                }
                for oo in 0..OB {
                    let o = ob * OB + oo;
                    $y[o * $r + 1 + p0..o * $r + 1 + p0 + NB].copy_from_slice(&acc[oo]);
                }
            }
        }
    }};
}

pub(crate) fn direct_conv_portable(w_tiles: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, n_cols: usize) {
    let n_cols = n_cols.div_ceil(NB) * NB;
    direct_conv_body!(w_tiles, offs, x, o_n, y, r, n_cols, |a: f32, b: f32, c: f32| c + a * b)
}

/// The x86-64 direct kernels in intrinsics: a register tile of `OB` output channels × `NV` vectors of frames,
/// accumulated over every (input row, tap) `k` with one broadcast weight per channel; full tiles first, then
/// one-vector tiles for the remaining columns. Sizes (register budget, [`DirectTiling`]): AVX-512 8 × 2 zmm = 16
/// accumulators of 32 registers; AVX2 6 × 2 ymm = 12 of 16 (4 × 3 spills, measured 40 % slower); 4-row tiles for
/// the rest.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    macro_rules! direct_tile {
        ($name:ident, $features:literal, $vec:ty, $lanes:expr, $zero:ident, $load:ident, $set1:ident, $fmadd:ident, $store:ident) => {
            /// One tile: `y[o·r + 16·v…]` for `o < OB`, `v < NV` from `wt` (`[K][OB]`) and `x + offs[k]`.
            ///
            /// # Safety
            /// The CPU has the features; `wt` holds `offs.len() · OB` floats; every `x + offs[k]` has `NV · lanes`
            /// readable floats; `y + o·r` has `NV · lanes` writable floats for `o < OB`.
            #[target_feature(enable = $features)]
            #[inline]
            unsafe fn $name<const OB: usize, const NV: usize>(wt: *const f32, offs: &[usize], x: *const f32, y: *mut f32, r: usize) {
                let mut acc: [[$vec; NV]; OB] = [[$zero(); NV]; OB];
                for (kk, &off) in offs.iter().enumerate() {
                    // SAFETY: within the extents the caller guarantees.
                    unsafe {
                        let xp = x.add(off);
                        let mut xv: [$vec; NV] = [$zero(); NV];
                        for (v, xv) in xv.iter_mut().enumerate() {
                            *xv = $load(xp.add($lanes * v));
                        }
                        let wp = wt.add(kk * OB);
                        for (o, acc) in acc.iter_mut().enumerate() {
                            let w = $set1(*wp.add(o));
                            for (a, &xv) in acc.iter_mut().zip(&xv) {
                                *a = $fmadd(w, xv, *a);
                            }
                        }
                    }
                }
                for (o, acc) in acc.iter().enumerate() {
                    for (v, &a) in acc.iter().enumerate() {
                        // SAFETY: as above.
                        unsafe { $store(y.add(o * r + $lanes * v), a) };
                    }
                }
            }
        };
    }
    direct_tile!(tile_avx512, "avx512f,fma", __m512, 16, _mm512_setzero_ps, _mm512_loadu_ps, _mm512_set1_ps, _mm512_fmadd_ps, _mm512_storeu_ps);
    direct_tile!(tile_avx2, "avx2,fma", __m256, 8, _mm256_setzero_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_fmadd_ps, _mm256_storeu_ps);

    macro_rules! direct_driver {
        ($name:ident, $features:literal, $tile:ident, $lanes:expr, $nv:expr) => {
            /// Every tile of one output entity (see [`super::direct_conv`]): per column block, `WIDE`-row tiles over
            /// rows `0..wide_rows`, then 4-row tiles.
            ///
            /// # Safety
            /// The CPU has the features and the extents were checked by [`super::direct_conv`].
            #[target_feature(enable = $features)]
            #[allow(clippy::too_many_arguments)]
            pub(super) unsafe fn $name<const WIDE: usize>(
                w_tiles: &[f32],
                offs: &[usize],
                x: &[f32],
                o_n: usize,
                wide_rows: usize,
                y: &mut [f32],
                r: usize,
                n_cols: usize,
            ) {
                let k = offs.len();
                let (wp, xp, yp) = (w_tiles.as_ptr(), x.as_ptr(), y.as_mut_ptr());
                let mut p0 = 0;
                // SAFETY (every call below): the caller checked the extents of the rounded-up column range; the
                // tile of rows o.. starts at o·K.
                while p0 + $nv * $lanes <= n_cols {
                    for o in (0..wide_rows).step_by(WIDE) {
                        unsafe { $tile::<WIDE, $nv>(wp.add(o * k), offs, xp.add(p0), yp.add(o * r + 1 + p0), r) };
                    }
                    for o in (wide_rows..o_n).step_by(4) {
                        unsafe { $tile::<4, $nv>(wp.add(o * k), offs, xp.add(p0), yp.add(o * r + 1 + p0), r) };
                    }
                    p0 += $nv * $lanes;
                }
                while p0 < n_cols {
                    for o in (0..wide_rows).step_by(WIDE) {
                        unsafe { $tile::<WIDE, 1>(wp.add(o * k), offs, xp.add(p0), yp.add(o * r + 1 + p0), r) };
                    }
                    for o in (wide_rows..o_n).step_by(4) {
                        unsafe { $tile::<4, 1>(wp.add(o * k), offs, xp.add(p0), yp.add(o * r + 1 + p0), r) };
                    }
                    p0 += $lanes;
                }
            }
        };
    }
    direct_driver!(direct_avx512, "avx512f,fma", tile_avx512, 16, 2);
    direct_driver!(direct_avx2, "avx2,fma", tile_avx2, 8, 2);

    macro_rules! small_kernel {
        ($name:ident, $features:literal, $vec:ty, $lanes:expr, $wty:ty, $loadw:ident, $zero:ident, $set1:ident, $fmadd:ident, $store:ident) => {
            /// The small-batch kernel (see [`super::small_conv`]) with `TV` vectors of output channels per tile and
            /// `TP` frames: one weight tile (`[K][TV·lanes]`) at a time over every frame group, the accumulators in
            /// registers.
            ///
            /// # Safety
            /// The CPU has the features and [`super::small_conv`] checked the extents.
            #[target_feature(enable = $features)]
            #[allow(clippy::too_many_arguments)]
            pub(super) unsafe fn $name<const TV: usize, const TP: usize>(
                w: &[$wty],
                offs: &[usize],
                x: &[f32],
                o_n: usize,
                y: &mut [f32],
                r: usize,
                frames: &[usize],
            ) {
                let (k, to) = (offs.len(), TV * $lanes);
                let (xp, yp) = (x.as_ptr(), y.as_mut_ptr());
                for ob in 0..o_n / to {
                    let wt = w[ob * k * to..(ob + 1) * k * to].as_ptr();
                    for q in frames.chunks_exact(TP) {
                        // Frame index − 1 (≥ 0: checked), so an offset of 0 never underflows.
                        let qm: [usize; TP] = std::array::from_fn(|tp| q[tp] - 1);
                        let mut acc: [[$vec; TV]; TP] = [[$zero(); TV]; TP];
                        for (kk, &off) in offs.iter().enumerate() {
                            // SAFETY: `wt` holds k tiles of `to`; `off + q[tp] − 1` was checked against x.
                            unsafe {
                                let mut wv: [$vec; TV] = [$zero(); TV];
                                for (v, wv) in wv.iter_mut().enumerate() {
                                    *wv = $loadw!(wt.add(kk * to + $lanes * v));
                                }
                                let xo = xp.add(off);
                                for (tp, acc) in acc.iter_mut().enumerate() {
                                    let xb = $set1(*xo.add(qm[tp]));
                                    for (a, &wv) in acc.iter_mut().zip(&wv) {
                                        *a = $fmadd(wv, xb, *a);
                                    }
                                }
                            }
                        }
                        let mut lane = [0.0f32; 64];
                        for (tp, acc) in acc.iter().enumerate() {
                            for (v, &a) in acc.iter().enumerate() {
                                // SAFETY: `lane` holds 64 ≥ TV · lanes floats.
                                unsafe { $store(lane.as_mut_ptr().add($lanes * v), a) };
                            }
                            for (oo, &val) in lane[..to].iter().enumerate() {
                                // SAFETY: `(o_n − 1)·r + q[tp]` was checked against y.
                                unsafe { *yp.add((ob * to + oo) * r + q[tp]) = val };
                            }
                        }
                    }
                }
            }
        };
    }
    // Weight loaders (`f16_weights`): f32 as is (`load_f32_512` / `load_f32_256`); f16 (IEEE half, `u16` bits)
    // widened on load (`load_f16_512` / `load_f16_256`, AVX-512F / F16C).
    #[rustfmt::skip]
    small_kernel!(small_avx512, "avx512f,fma", __m512, 16, f32, load_f32_512, _mm512_setzero_ps, _mm512_set1_ps, _mm512_fmadd_ps, _mm512_storeu_ps);
    #[rustfmt::skip]
    small_kernel!(small_avx2, "avx2,fma", __m256, 8, f32, load_f32_256, _mm256_setzero_ps, _mm256_set1_ps, _mm256_fmadd_ps, _mm256_storeu_ps);
    #[rustfmt::skip]
    small_kernel!(small_avx512_f16, "avx512f,fma", __m512, 16, u16, load_f16_512, _mm512_setzero_ps, _mm512_set1_ps, _mm512_fmadd_ps, _mm512_storeu_ps);
    #[rustfmt::skip]
    small_kernel!(small_avx2_f16, "avx2,fma,f16c", __m256, 8, u16, load_f16_256, _mm256_setzero_ps, _mm256_set1_ps, _mm256_fmadd_ps, _mm256_storeu_ps);
}

/// Columns the direct kernel of `isa` computes for `n_cols` padded positions (its vector width, or NB, rounded up).
fn direct_columns(isa: Isa, n_cols: usize) -> usize {
    let step = match isa {
        Isa::Avx512 => 16,
        Isa::Avx2 => 8,
        Isa::Portable => NB,
    };
    n_cols.div_ceil(step) * step
}

/// Direct convolution of one output entity: `y[o·r + 1 + p] = Σ_k w[o][k] · x[offs[k] + p]` for padded positions
/// `p < n_cols` (computed rounded up to the kernel's width; the extra columns land in the row's tail, which the
/// caller zeroes), `o < o_n`, with the weight tiles of `pe` (as `pack` wrote them for the same `isa`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn direct_conv(isa: Isa, pe: &PackedEntity, offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, n_cols: usize) {
    let (w_tiles, tiling) = (&pe.w_tiles[..], pe.tiling.expect("direct_conv: the entity has direct-kernel tiles"));
    let cols = direct_columns(isa, n_cols);
    // Real checks (the x86 kernels read and write through raw pointers): once per entity, nil next to the kernel.
    let max_off = offs.iter().copied().max().unwrap_or(0);
    let tiles_fit = Some(tiling) == DirectTiling::new(isa, o_n);
    assert!(tiles_fit && w_tiles.len() == o_n * offs.len(), "direct_conv: weights are not {o_n} x {} tiles of {tiling:?}", offs.len());
    assert!(max_off + cols <= x.len(), "direct_conv: input shorter than offset {max_off} + {cols} columns");
    assert!(cols < r && o_n * r <= y.len(), "direct_conv: output rows of {r} cannot hold {cols} columns x {o_n} channels");
    let wide_rows = tiling.wide_rows;
    match (isa, tiling.wide) {
        // SAFETY: a CpuGenerator only holds an `isa` whose `is_supported()` was true (checked in `with_isa`); the
        // extents and the tiling were checked above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 8) => unsafe { x86::direct_avx512::<8>(w_tiles, offs, x, o_n, wide_rows, y, r, cols) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, 6) => unsafe { x86::direct_avx2::<6>(w_tiles, offs, x, o_n, wide_rows, y, r, cols) },
        _ => direct_conv_portable(w_tiles, offs, x, o_n, y, r, cols),
    }
}

/// The sample-frame lists of the small-batch kernels are a multiple of this long ([`frame_indices`]).
pub(crate) const FRAME_STEP: usize = 2;
/// How the small-batch kernel of `isa` cuts `n` frames (a multiple of [`FRAME_STEP`]): the first `wide` frames in
/// tiles of `wide_tp` frames, the rest in tiles of 4 and a last one of 2. AVX2 (16 channels per tile): 6-frame tiles
/// (12 accumulators) and the rest in as few 4-frame tiles as make it divide (n = 6a + 4b, b ≤ 2: 32 = 24 + 8),
/// measured 2–15 % faster per frame than 4-frame tiles alone (8 accumulators, exactly the FMA latency × throughput,
/// no slack); a 6 + 2 split of 8 frames is slower than 4 + 4, as the 2-frame tile is latency-bound. AVX-512 (32 or
/// 64 channels, 8 or 16 accumulators): 4-frame tiles.
fn small_frame_split(isa: Isa, n: usize) -> (usize, usize) {
    match isa {
        Isa::Avx2 => {
            let wide = match n % 6 {
                0 => n,
                4 => n - 4,
                _ => n.saturating_sub(8), // n % 6 == 2 (n even): 8 frames as 4 + 4, or n = 2
            };
            (6, wide)
        }
        Isa::Avx512 | Isa::Portable => (4, n / 4 * 4),
    }
}

/// Small-batch convolution of one output entity, vectorised over output channels: for the sample-frame row indices
/// `frames` (a multiple of TP long), `y[o][idx] = Σ_k w[o][k] · x[offs[k] + idx − 1]`. `w_small` is `[O/TO][K][TO]`.
macro_rules! small_conv_body {
    ($to:expr, $tp:expr, $w_small:ident, $offs:ident, $x:ident, $o_n:ident, $y:ident, $r:ident, $frames:ident, $fma:expr) => {{
        const TO: usize = $to;
        const TP: usize = $tp;
        let k = $offs.len();
        for q in $frames.chunks_exact(TP) {
            for ob in 0..$o_n / TO {
                let mut acc = [[0.0f32; TO]; TP];
                let wt = &$w_small[ob * k * TO..(ob + 1) * k * TO];
                for (kk, &off) in $offs.iter().enumerate() {
                    let wv: &[f32; TO] = wt[kk * TO..(kk + 1) * TO].try_into().expect("weights in bounds");
                    for tp in 0..TP {
                        let xv = $x[off + q[tp] - 1];
                        for oo in 0..TO {
                            acc[tp][oo] = $fma(wv[oo], xv, acc[tp][oo]);
                        }
                    }
                }
                for tp in 0..TP {
                    for oo in 0..TO {
                        $y[(ob * TO + oo) * $r + q[tp]] = acc[tp][oo];
                    }
                }
            }
        }
    }};
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn small_conv_portable(to: usize, tp: usize, w: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, frames: &[usize]) {
    let fma = |a: f32, b: f32, c: f32| c + a * b;
    match (to, tp) {
        (64, 4) => small_conv_body!(64, 4, w, offs, x, o_n, y, r, frames, fma),
        (64, _) => small_conv_body!(64, 2, w, offs, x, o_n, y, r, frames, fma),
        (32, 4) => small_conv_body!(32, 4, w, offs, x, o_n, y, r, frames, fma),
        (32, _) => small_conv_body!(32, 2, w, offs, x, o_n, y, r, frames, fma),
        (_, 4) => small_conv_body!(16, 4, w, offs, x, o_n, y, r, frames, fma),
        _ => small_conv_body!(16, 2, w, offs, x, o_n, y, r, frames, fma),
    }
}

/// The small-batch kernel's weights, `[rows/TO][K][TO]`: f32, or f16 bits (the opt-in [`super::WeightPrecision::F16`]).
#[derive(Clone, Copy)]
pub(crate) enum SmallWeights<'a> {
    F32(&'a [f32]),
    F16(&'a [u16]),
}

impl<'a> SmallWeights<'a> {
    fn len(&self) -> usize {
        match self {
            SmallWeights::F32(w) => w.len(),
            SmallWeights::F16(w) => w.len(),
        }
    }

    /// The tiles of output rows `rows` (whole tiles) of weights with `k` columns.
    pub(crate) fn rows(self, rows: std::ops::Range<usize>, k: usize) -> SmallWeights<'a> {
        let at = rows.start * k..rows.end * k;
        match self {
            SmallWeights::F32(w) => SmallWeights::F32(&w[at]),
            SmallWeights::F16(w) => SmallWeights::F16(&w[at]),
        }
    }
}

impl PackedEntity {
    /// The small-batch kernel's weights in the precision they were packed with.
    pub(crate) fn small_weights(&self) -> SmallWeights<'_> {
        if self.w_small_f16.is_empty() { SmallWeights::F32(&self.w_small) } else { SmallWeights::F16(&self.w_small_f16) }
    }
}

/// Runs the small-batch kernel for tiles of `to` channels, as packed by `pack` for the same `isa`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn small_conv(isa: Isa, to: usize, w: SmallWeights, offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, frames: &[usize]) {
    // Real checks (the x86 kernels index through raw pointers): once per entity, nil next to the kernel.
    let (max_off, max_q) = (offs.iter().copied().max().unwrap_or(0), frames.iter().copied().max().unwrap_or(0));
    assert!(to > 0 && o_n.is_multiple_of(to) && w.len() == o_n * offs.len(), "small_conv: weights are not {o_n} x {} tiles of {to}", offs.len());
    assert!(frames.len().is_multiple_of(FRAME_STEP) && frames.iter().all(|&q| q >= 1 && q < r), "small_conv: frame indices outside rows of {r}");
    assert!(max_off + max_q <= x.len() && o_n * r <= y.len(), "small_conv: input or output shorter than its rows");
    let (tp, wide) = small_frame_split(isa, frames.len());
    let (head, tail) = frames.split_at(wide);
    let (fours, two) = tail.split_at(tail.len() / 4 * 4);
    // One tile height per call: `tp` frames over the head, 4 over `fours`, 2 over the last two.
    for (part, part_tp) in [(head, tp), (fours, 4), (two, 2)] {
        if !part.is_empty() {
            small_conv_frames(isa, to, w, offs, x, o_n, y, r, part, part_tp);
        }
    }
}

/// [`small_conv`] over `frames` in tiles of `tp` frames (`frames.len()` a multiple of `tp`; 6 only for AVX2).
#[allow(clippy::too_many_arguments)]
fn small_conv_frames(
    isa: Isa,
    to: usize,
    w: SmallWeights,
    offs: &[usize],
    x: &[f32],
    o_n: usize,
    y: &mut [f32],
    r: usize,
    frames: &[usize],
    tp: usize,
) {
    debug_assert!(frames.len().is_multiple_of(tp));
    // The x86 kernels of one weight precision by (isa, channels per tile, frames per tile); `$other` otherwise.
    macro_rules! tiles {
        ($w:ident, $avx512:ident, $avx2:ident, $other:expr) => {
            // SAFETY (every arm): a CpuGenerator only holds an `isa` whose `is_supported()` was true (checked in
            // `with_isa`), and f16 weights only where `WeightPrecision::F16.is_supported(isa)` (F16C with AVX2);
            // [`small_conv`] checked the extents.
            match (isa, to, tp) {
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, 64, 4) => unsafe { x86::$avx512::<4, 4>($w, offs, x, o_n, y, r, frames) },
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, 64, _) => unsafe { x86::$avx512::<4, 2>($w, offs, x, o_n, y, r, frames) },
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, 32, 4) => unsafe { x86::$avx512::<2, 4>($w, offs, x, o_n, y, r, frames) },
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, 32, _) => unsafe { x86::$avx512::<2, 2>($w, offs, x, o_n, y, r, frames) },
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx2, 16, 6) => unsafe { x86::$avx2::<2, 6>($w, offs, x, o_n, y, r, frames) },
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx2, 16, 4) => unsafe { x86::$avx2::<2, 4>($w, offs, x, o_n, y, r, frames) },
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx2, 16, _) => unsafe { x86::$avx2::<2, 2>($w, offs, x, o_n, y, r, frames) },
                _ => $other,
            }
        };
    }
    match w {
        SmallWeights::F32(w) => tiles!(w, small_avx512, small_avx2, small_conv_portable(to, tp, w, offs, x, o_n, y, r, frames)),
        // The portable arm is not reached through the API (`WeightPrecision::F16` is refused for the portable
        // kernels); correct, so the match is total on every target.
        SmallWeights::F16(w) => tiles!(w, small_avx512_f16, small_avx2_f16, {
            let wf: Vec<f32> = w.iter().map(|&h| half::f16::from_bits(h).to_f32()).collect();
            small_conv_portable(to, tp, &wf, offs, x, o_n, y, r, frames)
        }),
    }
}

/// Row indices of every sample frame, padded to a multiple of [`FRAME_STEP`] by repeating the last one.
pub(crate) fn frame_indices(batch: usize, t: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..batch).flat_map(|b| (0..t).map(move |f| 2 + b * (t + 2) + f)).collect();
    let last = *v.last().expect("at least one frame");
    while !v.len().is_multiple_of(FRAME_STEP) {
        v.push(last);
    }
    v
}

#[cfg(test)]
mod tests {
    //! The kernels against a plain f64 sum over the same offsets, on every instruction set this CPU runs, for every
    //! tile shape: each row count's wide and 4-row tiles, each frame count's 6-, 4- and 2-frame tiles.
    use super::*;

    /// Deterministic values in [−1, 1).
    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n).map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.5) - 1.0).collect()
    }

    /// An entity with `rows × k` weights packed for `isa` as `pack` does.
    fn entity(isa: Isa, rows: usize, k: usize) -> PackedEntity {
        let w = values(rows * k, rows + k);
        let tiling = DirectTiling::new(isa, rows);
        let w_tiles = tiling.map_or_else(Vec::new, |t| direct_tiles(&w, rows, k, t));
        let small_to = isa.small_tile(rows);
        let w_small = if small_to > 0 { small_tiles(&w, rows, k, small_to) } else { Vec::new() };
        PackedEntity { inputs: Vec::new(), w, w_tiles, tiling, w_small, w_small_f16: Vec::new(), small_to }
    }

    /// Row offsets of `k` inputs into rows of `r` floats, taps −1..=1 over 5 input rows, in a scattered order.
    fn offsets(k: usize, r: usize) -> Vec<usize> {
        (0..k).map(|kk| ((kk * 3) % 5) * r + 1 + kk % 3 - 1 + 1).collect()
    }

    fn max_rel(got: f32, want: f64, scale: f64) -> f64 {
        (got as f64 - want).abs() / scale.max(1.0)
    }

    #[test]
    fn the_direct_tiling_covers_every_row_once_with_the_most_wide_tiles() {
        for isa in Isa::ALL {
            for o_n in (4..=260).step_by(4) {
                let t = DirectTiling::new(isa, o_n).expect("multiples of 4 tile");
                let mut next = 0;
                for (start, size) in t.tiles(o_n) {
                    assert_eq!(start, next, "{isa:?} O = {o_n}: tiles not contiguous");
                    assert!(size == t.wide || size == OB, "{isa:?} O = {o_n}: tile of {size}");
                    next += size;
                }
                assert_eq!(next, o_n, "{isa:?} O = {o_n}: rows covered");
                // One more wide tile would leave no multiple of 4.
                let more = t.wide_rows + t.wide;
                assert!(more > o_n || !(o_n - more).is_multiple_of(OB), "{isa:?} O = {o_n}: {t:?} not the most wide tiles");
            }
            assert_eq!(DirectTiling::new(isa, 6), None);
            assert_eq!(DirectTiling::new(isa, 0), None);
        }
        assert_eq!(DirectTiling::new(Isa::Avx2, 32), Some(DirectTiling { wide: 6, wide_rows: 24 }));
        assert_eq!(DirectTiling::new(Isa::Avx2, 64), Some(DirectTiling { wide: 6, wide_rows: 60 }));
        assert_eq!(DirectTiling::new(Isa::Avx512, 36), Some(DirectTiling { wide: 8, wide_rows: 32 }));
    }

    #[test]
    fn the_small_frame_split_uses_at_most_two_four_frame_tiles_on_avx2() {
        for n in (2..=400).step_by(2) {
            for isa in Isa::ALL {
                let (tp, wide) = small_frame_split(isa, n);
                assert!(wide <= n && wide.is_multiple_of(tp), "{isa:?} n = {n}: head {wide} in tiles of {tp}");
            }
            let (_, wide) = small_frame_split(Isa::Avx2, n);
            let rest = n - wide;
            assert!(rest <= 8 && (rest.is_multiple_of(4) || n == 2), "AVX2 n = {n}: {rest} frames left to 4-frame tiles");
        }
    }

    #[test]
    fn the_direct_kernel_matches_a_plain_sum_for_every_tile_shape() {
        let k = 37;
        let mut worst = 0.0f64;
        for isa in Isa::supported() {
            for o_n in [4, 8, 12, 16, 20, 28, 32, 64, 128] {
                let pe = entity(isa, o_n, k);
                for n_cols in [1, 8, 15, 16, 17, 40, 66] {
                    let r = n_cols + 40;
                    let x = values(6 * r, n_cols);
                    let offs = offsets(k, r);
                    let mut y = vec![0.0f32; o_n * r];
                    direct_conv(isa, &pe, &offs, &x, o_n, &mut y, r, n_cols);
                    for o in 0..o_n {
                        for p in 0..n_cols {
                            let want: f64 = (0..k).map(|kk| pe.w[o * k + kk] as f64 * x[offs[kk] + p] as f64).sum();
                            let e = max_rel(y[o * r + 1 + p], want, want.abs());
                            assert!(e < 1e-5, "{isa:?} O = {o_n}, {n_cols} columns: y[{o}][{p}] = {} vs {want}", y[o * r + 1 + p]);
                            worst = worst.max(e);
                        }
                    }
                }
            }
        }
        println!("direct kernel: max relative error {worst:.2e} on {:?}", Isa::supported());
    }

    #[test]
    fn the_small_batch_kernel_matches_a_plain_sum_for_every_frame_split() {
        let k = 29;
        let mut worst = 0.0f64;
        for isa in Isa::supported() {
            // Every ISA tiles 32, 64 and 128 channels; AVX2 also 16.
            let tiled: Vec<usize> = [16, 32, 64, 128].into_iter().filter(|&o_n| isa.small_tile(o_n) > 0).collect();
            assert!(tiled.len() >= 3, "{isa:?}: small-batch tiles for only {tiled:?} channels");
            for o_n in tiled {
                let pe = entity(isa, o_n, k);
                for n in [1, 2, 3, 4, 6, 8, 10, 12, 14, 16, 20, 22, 32, 64] {
                    let r = n + 8;
                    let x = values(6 * r, n);
                    let offs = offsets(k, r);
                    // One sample of n frames at rows 2.., padded to FRAME_STEP as frame_indices does.
                    let frames = frame_indices(1, n);
                    let mut y = vec![0.0f32; o_n * r];
                    small_conv(isa, pe.small_to, pe.small_weights(), &offs, &x, o_n, &mut y, r, &frames);
                    for o in 0..o_n {
                        for &q in &frames[..n] {
                            let want: f64 = (0..k).map(|kk| pe.w[o * k + kk] as f64 * x[offs[kk] + q - 1] as f64).sum();
                            let e = max_rel(y[o * r + q], want, want.abs());
                            assert!(e < 1e-5, "{isa:?} O = {o_n}, {n} frames: y[{o}][{q}] = {} vs {want}", y[o * r + q]);
                            worst = worst.max(e);
                        }
                    }
                }
            }
        }
        println!("small-batch kernel: max relative error {worst:.2e} on {:?}", Isa::supported());
    }
}
