//! The hand-written conv microkernels shared by the keep, up and to-motion convs: the register-tiled direct kernel
//! (many columns) and the small-batch kernel vectorised over output channels, each in AVX-512, AVX2+FMA and portable
//! form (chosen by [`Isa`]), and the weight packing they read.

use super::f16_weights::to_f16;
use super::{Isa, WeightPrecision};
use crate::meta::LayerKind;
use crate::model::LayerWeights;

/// Width (frames) of one output tile of the direct convolution kernel.
pub(crate) const NB: usize = 32;
/// Output channels of one tile of the portable and AVX2 direct kernels (AVX-512: [`direct_tile_rows`]).
pub(crate) const OB: usize = 4;
/// Below this many padded columns (B·(T+2)) a conv with small-batch tiles runs the small-batch kernel instead of
/// the direct one (40, 64, 70 and 100 measured within 5 % of each other at B = 1).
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
    /// For the direct kernel: the rows of `w` tiled as `[rows/ob][K][ob]`, `ob = direct_tile_rows` (the ob weights
    /// of one column contiguous; empty when no tile fits).
    pub(crate) w_tiles: Vec<f32>,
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
        let mut w_tiles = Vec::new();
        let tile = direct_tile_rows(isa, rows);
        if let Some(tiles) = rows.checked_div(tile) {
            w_tiles = vec![0.0f32; rows * k];
            for ob in 0..tiles {
                for kk in 0..k {
                    for oo in 0..tile {
                        w_tiles[(ob * k + kk) * tile + oo] = w[(ob * tile + oo) * k + kk];
                    }
                }
            }
        }
        let small_to = isa.small_tile(rows);
        let mut w_small = Vec::new();
        if let Some(tiles) = rows.checked_div(small_to) {
            w_small = vec![0.0f32; rows * k];
            for ob in 0..tiles {
                for kk in 0..k {
                    for oo in 0..small_to {
                        w_small[(ob * k + kk) * small_to + oo] = w[(ob * small_to + oo) * k + kk];
                    }
                }
            }
        }
        // One copy in the precision the kernel reads (the f32 tiles are not kept beside the f16 ones).
        let (w_small, w_small_f16) = match precision {
            WeightPrecision::F16 => (Vec::new(), to_f16(&w_small)),
            WeightPrecision::F32 => (w_small, Vec::new()),
        };
        per_entity.push(PackedEntity { inputs, w, w_tiles, w_small, w_small_f16, small_to });
    }
    PackedLayer { per_entity }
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
/// one-vector tiles for the remaining columns. Sizes (register budget): AVX-512 8 × 2 zmm = 16 accumulators of
/// 32 (4 × 2 when O is not a multiple of 8); AVX2 4 × 2 ymm = 8 of 16 (measured faster than 4 × 3 here).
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
            /// Every tile of one output entity (see [`super::direct_conv`]).
            ///
            /// # Safety
            /// The CPU has the features and the extents were checked by [`super::direct_conv`].
            #[target_feature(enable = $features)]
            #[allow(clippy::too_many_arguments)]
            pub(super) unsafe fn $name<const OB: usize>(
                w_tiles: &[f32],
                offs: &[usize],
                x: &[f32],
                o_n: usize,
                y: &mut [f32],
                r: usize,
                n_cols: usize,
            ) {
                let k = offs.len();
                let (wp, xp, yp) = (w_tiles.as_ptr(), x.as_ptr(), y.as_mut_ptr());
                let mut p0 = 0;
                // SAFETY (every call below): the caller checked the extents of the rounded-up column range.
                while p0 + $nv * $lanes <= n_cols {
                    for ob in 0..o_n / OB {
                        unsafe { $tile::<OB, $nv>(wp.add(ob * k * OB), offs, xp.add(p0), yp.add(ob * OB * r + 1 + p0), r) };
                    }
                    p0 += $nv * $lanes;
                }
                while p0 < n_cols {
                    for ob in 0..o_n / OB {
                        unsafe { $tile::<OB, 1>(wp.add(ob * k * OB), offs, xp.add(p0), yp.add(ob * OB * r + 1 + p0), r) };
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

/// Output channels per register tile of the direct kernel of `isa` for `o_n` output rows (0: not available).
pub(crate) fn direct_tile_rows(isa: Isa, o_n: usize) -> usize {
    let rows: &[usize] = match isa {
        Isa::Avx512 => &[8, 4],
        Isa::Avx2 | Isa::Portable => &[OB],
    };
    rows.iter().copied().find(|&ob| o_n.is_multiple_of(ob)).unwrap_or(0)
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
/// caller zeroes), `o < o_n`. `w_tiles` is `[O/ob][K][ob]` with `ob = direct_tile_rows(isa, o_n)` (as `pack` wrote it).
#[allow(clippy::too_many_arguments)]
pub(crate) fn direct_conv(isa: Isa, w_tiles: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, n_cols: usize) {
    let ob = direct_tile_rows(isa, o_n);
    let cols = direct_columns(isa, n_cols);
    // Real checks (the x86 kernels read and write through raw pointers): once per entity, nil next to the kernel.
    let max_off = offs.iter().copied().max().unwrap_or(0);
    assert!(ob > 0 && w_tiles.len() == o_n * offs.len(), "direct_conv: weights are not {o_n} x {} tiles of {ob}", offs.len());
    assert!(max_off + cols <= x.len(), "direct_conv: input shorter than offset {max_off} + {cols} columns");
    assert!(cols < r && o_n * r <= y.len(), "direct_conv: output rows of {r} cannot hold {cols} columns x {o_n} channels");
    match (isa, ob) {
        // SAFETY: a CpuGenerator only holds an `isa` whose `is_supported()` was true (checked in `with_isa`); the
        // extents were checked above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 8) => unsafe { x86::direct_avx512::<8>(w_tiles, offs, x, o_n, y, r, cols) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, _) => unsafe { x86::direct_avx512::<4>(w_tiles, offs, x, o_n, y, r, cols) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, _) => unsafe { x86::direct_avx2::<OB>(w_tiles, offs, x, o_n, y, r, cols) },
        _ => direct_conv_portable(w_tiles, offs, x, o_n, y, r, cols),
    }
}

/// Frames per tile of the small-batch kernel.
pub(crate) const TP: usize = 4;

/// Small-batch convolution of one output entity, vectorised over output channels: for the sample-frame row indices
/// `frames` (a multiple of TP long), `y[o][idx] = Σ_k w[o][k] · x[offs[k] + idx − 1]`. `w_small` is `[O/TO][K][TO]`.
macro_rules! small_conv_body {
    ($to:expr, $w_small:ident, $offs:ident, $x:ident, $o_n:ident, $y:ident, $r:ident, $frames:ident, $fma:expr) => {{
        const TO: usize = $to;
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
pub(crate) fn small_conv_portable(to: usize, w: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, frames: &[usize]) {
    match to {
        64 => small_conv_body!(64, w, offs, x, o_n, y, r, frames, |a: f32, b: f32, c: f32| c + a * b),
        32 => small_conv_body!(32, w, offs, x, o_n, y, r, frames, |a: f32, b: f32, c: f32| c + a * b),
        _ => small_conv_body!(16, w, offs, x, o_n, y, r, frames, |a: f32, b: f32, c: f32| c + a * b),
    }
}

/// The small-batch kernel's weights, `[rows/TO][K][TO]`: f32, or f16 bits (the opt-in [`super::WeightPrecision::F16`]).
#[derive(Clone, Copy)]
pub(crate) enum SmallWeights<'a> {
    F32(&'a [f32]),
    F16(&'a [u16]),
}

impl SmallWeights<'_> {
    fn len(&self) -> usize {
        match self {
            SmallWeights::F32(w) => w.len(),
            SmallWeights::F16(w) => w.len(),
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
    assert!(frames.len().is_multiple_of(TP) && frames.iter().all(|&q| q >= 1 && q < r), "small_conv: frame indices outside rows of {r}");
    assert!(max_off + max_q <= x.len() && o_n * r <= y.len(), "small_conv: input or output shorter than its rows");
    match (isa, to, w) {
        // SAFETY: a CpuGenerator only holds an `isa` whose `is_supported()` was true (checked in `with_isa`), and
        // f16 weights only where `WeightPrecision::F16.is_supported(isa)` (F16C with AVX2); the extents were
        // checked above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 64, SmallWeights::F32(w)) => unsafe { x86::small_avx512::<4, 4>(w, offs, x, o_n, y, r, frames) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 32, SmallWeights::F32(w)) => unsafe { x86::small_avx512::<2, 4>(w, offs, x, o_n, y, r, frames) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, 16, SmallWeights::F32(w)) => unsafe { x86::small_avx2::<2, 4>(w, offs, x, o_n, y, r, frames) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 64, SmallWeights::F16(w)) => unsafe { x86::small_avx512_f16::<4, 4>(w, offs, x, o_n, y, r, frames) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 32, SmallWeights::F16(w)) => unsafe { x86::small_avx512_f16::<2, 4>(w, offs, x, o_n, y, r, frames) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, 16, SmallWeights::F16(w)) => unsafe { x86::small_avx2_f16::<2, 4>(w, offs, x, o_n, y, r, frames) },
        (_, _, SmallWeights::F32(w)) => small_conv_portable(to, w, offs, x, o_n, y, r, frames),
        // Not reached through the API (`WeightPrecision::F16` is refused for the portable kernels); correct, so
        // the match is total on every target.
        (_, _, SmallWeights::F16(w)) => {
            let wf: Vec<f32> = w.iter().map(|&h| half::f16::from_bits(h).to_f32()).collect();
            small_conv_portable(to, &wf, offs, x, o_n, y, r, frames)
        }
    }
}

/// Row indices of every sample frame, padded to a multiple of TP by repeating the last one.
pub(crate) fn frame_indices(batch: usize, t: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..batch).flat_map(|b| (0..t).map(move |f| 2 + b * (t + 2) + f)).collect();
    let last = *v.last().expect("at least one frame");
    while !v.len().is_multiple_of(TP) {
        v.push(last);
    }
    v
}
