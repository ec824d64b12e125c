//! The CPU backend: plain Rust, f32, threads over entities (rayon), every convolution as one GEMM per output entity
//! over the sparse neighbour structure (no dense masked weights).
//!
//! Internal activations are entity-major rows `[j][c]` holding every sample's frames with a zero frame of padding
//! on both sides, so a temporal tap is a plain offset: convolutions with many columns run a register-tiled direct
//! kernel (AVX-512 / AVX2+FMA when the CPU has them) that reads the shifted rows in place — no im2col, no packing;
//! small ones (B = 1 at coarse levels) go through im2col + `matrixmultiply`. The public API is `(B, C, J, T)`.
//!
//! The instruction set of the hand-written kernels is an explicit [`Isa`]: detected once by [`CpuGenerator::new`],
//! or chosen with [`CpuGenerator::with_isa`] (so every path the machine supports can be tested and benchmarked, not
//! only the one it prefers).

pub mod encoder;

use std::cell::RefCell;

use rayon::prelude::*;

use crate::encoder::FrameMask;
use crate::latent::{
    Backend, GenerateError, Latents, Request, Synthesis, compose_wplus, truncate_wplus, validate_encode, validate_request,
};
use crate::meta::{LayerKind, MOTION_CHANNELS};
use crate::model::{LayerWeights, Model};

pub(crate) const SQRT2: f32 = std::f32::consts::SQRT_2;
/// Largest batch processed at once; larger requests are split (bounds memory to a few hundred MiB).
pub const MAX_CHUNK: usize = 32;

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Instruction set of the hand-written CPU kernels (the GEMMs of `matrixmultiply` choose their own).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Isa {
    /// x86-64 AVX-512F + FMA: 16-float vectors, 32 registers (direct kernel and 64/32-channel small-batch tiles).
    Avx512,
    /// x86-64 AVX2 + FMA: 8-float vectors, 16 registers (direct kernel and 16-channel small-batch tiles).
    Avx2,
    /// Plain Rust (whatever the compiler vectorises for the target's baseline, no FMA on x86-64).
    Portable,
}

impl Isa {
    /// Every variant, fastest first.
    pub const ALL: [Isa; 3] = [Isa::Avx512, Isa::Avx2, Isa::Portable];

    /// Whether this CPU can run the kernels of `self`.
    pub fn is_supported(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx512 | Isa::Avx2 => false,
            Isa::Portable => true,
        }
    }

    /// The fastest variant this CPU supports.
    pub fn detect() -> Isa {
        Isa::ALL.into_iter().find(|i| i.is_supported()).unwrap_or(Isa::Portable)
    }

    /// Every variant this CPU supports, fastest first (always ends with `Portable`).
    pub fn supported() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|i| i.is_supported()).collect()
    }

    /// Lower-case name: `avx512`, `avx2`, `portable` (what [`Isa::from_name`] reads).
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Portable => "portable",
        }
    }

    /// Parses [`Isa::name`]'s form.
    pub fn from_name(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name)
    }

    /// Output channels per tile of the small-batch kernel for `rows` output rows (0: that kernel does not apply).
    fn small_tile(self, rows: usize) -> usize {
        let widths: &[usize] = match self {
            Isa::Avx2 => &[16],
            Isa::Avx512 | Isa::Portable => &[64, 32],
        };
        widths.iter().copied().find(|&w| rows % w == 0).unwrap_or(0)
    }
}

/// `c = a · b` for row-major `a (m, k)`, `b (k, n)`, `c (m, n)`; `beta` 0 overwrites, 1 accumulates.
#[allow(clippy::too_many_arguments)]
pub fn gemm(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], b_row_stride: usize, c: &mut [f32], beta: f32) {
    // Real checks, not debug-only: this safe function hands raw pointers to sgemm (the cost is nil next to a gemm).
    let extent = |x: usize, y: usize| x.checked_mul(y).expect("gemm: matrix extent overflows usize");
    assert!(a.len() >= extent(m, k) && c.len() >= extent(m, n), "gemm: a or c shorter than ({m}, {k}) / ({m}, {n})");
    assert!(
        m == 0 || n == 0 || k == 0 || (b_row_stride >= n && b.len() >= extent(k - 1, b_row_stride) + n),
        "gemm: b shorter than {k} rows of stride {b_row_stride}"
    );
    // SAFETY: the slices cover the strided extents checked above; matrixmultiply reads a, b and writes c only there.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            b_row_stride as isize,
            1,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// `y (B, out) = lrelu(x (B, in) · wᵀ + bias) · √2` for `w (out, in)`; `activate` false skips the activation.
pub(crate) fn linear(x: &[f32], w: &[f32], bias: &[f32], batch: usize, inp: usize, out: usize, activate: bool) -> Vec<f32> {
    let mut y = vec![0.0f32; batch * out];
    if batch <= 4 {
        // Matrix-vector: GEMM packing of the whole weight would cost more than the product. Output rows are split
        // over the threads when the weight is large (a 512 x 512 mapping layer is 1 MiB: memory-bound on one core).
        const ROWS_PER_TASK: usize = 64;
        let row = |xb: &[f32], o: usize| -> f32 {
            let t = dot(xb, &w[o * inp..(o + 1) * inp]) + bias[o];
            if activate { if t < 0.0 { 0.2 * t * SQRT2 } else { t * SQRT2 } } else { t }
        };
        for b in 0..batch {
            let xb = &x[b * inp..(b + 1) * inp];
            let yb = &mut y[b * out..(b + 1) * out];
            if out * inp >= 1 << 16 {
                yb.par_chunks_mut(ROWS_PER_TASK).enumerate().for_each(|(c, ys)| {
                    for (i, v) in ys.iter_mut().enumerate() {
                        *v = row(xb, c * ROWS_PER_TASK + i);
                    }
                });
            } else {
                for (o, v) in yb.iter_mut().enumerate() {
                    *v = row(xb, o);
                }
            }
        }
        return y;
    }
    // SAFETY: x is (batch, inp), w is (out, inp) read transposed, y is (batch, out).
    unsafe {
        matrixmultiply::sgemm(
            batch,
            inp,
            out,
            1.0,
            x.as_ptr(),
            inp as isize,
            1,
            w.as_ptr(),
            1,
            inp as isize,
            0.0,
            y.as_mut_ptr(),
            out as isize,
            1,
        );
    }
    for row in y.chunks_exact_mut(out) {
        for (v, &b) in row.iter_mut().zip(bias) {
            let t = *v + b;
            *v = if activate { if t < 0.0 { 0.2 * t * SQRT2 } else { t * SQRT2 } } else { t };
        }
    }
    y
}

/// Width (frames) of one output tile of the direct convolution kernel.
const NB: usize = 32;
/// Output channels of one tile of the direct convolution kernel.
const OB: usize = 4;
/// Below this many padded columns (B·(T+2)) a conv goes through im2col + GEMM instead of the direct kernel.
const DIRECT_MIN_COLUMNS: usize = 64;

/// Dot product with 16 independent lanes (vectorises without reassociating a single sum).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..16 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// A layer repacked for the CPU kernels.
struct PackedLayer {
    /// Per output entity: its input entities and the packed weights.
    per_entity: Vec<PackedEntity>,
}

struct PackedEntity {
    inputs: Vec<usize>,
    /// Keep / to-motion: `(O, E_j·U·C)` row-major, column `(e·U + u)·C + c`. Up: `(U·O, E_f·C)`, row `u·O + o`.
    w: Vec<f32>,
    /// Keep / to-motion, for the direct kernel: `[O/OB][K][OB]` (the OB weights of one column contiguous).
    w_tiles: Vec<f32>,
    /// For the small-batch kernel: the rows of `w` tiled as `[rows/TO][K][TO]`, `TO = small_to` (0 = not available).
    w_small: Vec<f32>,
    small_to: usize,
}

fn pack(layer: &LayerWeights, entities: usize, isa: Isa) -> PackedLayer {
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
        if !up && o_n % OB == 0 {
            w_tiles = vec![0.0f32; o_n * k];
            for ob in 0..o_n / OB {
                for kk in 0..k {
                    for oo in 0..OB {
                        w_tiles[(ob * k + kk) * OB + oo] = w[(ob * OB + oo) * k + kk];
                    }
                }
            }
        }
        let small_to = isa.small_tile(rows);
        let mut w_small = Vec::new();
        if small_to > 0 {
            w_small = vec![0.0f32; rows * k];
            for ob in 0..rows / small_to {
                for kk in 0..k {
                    for oo in 0..small_to {
                        w_small[(ob * k + kk) * small_to + oo] = w[(ob * small_to + oo) * k + kk];
                    }
                }
            }
        }
        per_entity.push(PackedEntity { inputs, w, w_tiles, w_small, small_to });
    }
    PackedLayer { per_entity }
}

/// Activations of one level, entity-major rows `[j][c]`, each row holding the B samples' frames with one zero frame
/// of padding on both sides of every sample (so temporal shifts are plain offsets), plus guards:
/// row index `1 + p` is padded position `p = b·(T+2) + f` (f = 0 and T+1 are pads); frame t of sample b is at
/// `2 + b·(T+2) + t`. Rows are `round_up(B·(T+2), NB) + 2` long; pads and tails are always zero on input.
struct Act {
    data: Vec<f32>,
    channels: usize,
    entities: usize,
    frames: usize,
    batch: usize,
}

impl Act {
    fn padded_columns(batch: usize, frames: usize) -> usize {
        batch * (frames + 2)
    }

    fn row_len(batch: usize, frames: usize) -> usize {
        Self::padded_columns(batch, frames).div_ceil(NB) * NB + 2
    }

    fn zeros(channels: usize, entities: usize, frames: usize, batch: usize) -> Self {
        let data = vec![0.0; entities * channels * Self::row_len(batch, frames)];
        Act { data, channels, entities, frames, batch }
    }

    fn row(&self) -> usize {
        Self::row_len(self.batch, self.frames)
    }

    /// Index of frame `t` of sample `b` within a row.
    fn at(&self, b: usize, t: usize) -> usize {
        2 + b * (self.frames + 2) + t
    }
}

fn zero_row_pads(row: &mut [f32], batch: usize, t: usize) {
    row[0] = 0.0;
    for b in 0..batch {
        row[1 + b * (t + 2)] = 0.0;
        row[1 + b * (t + 2) + t + 1] = 0.0;
    }
    row[1 + batch * (t + 2)..].fill(0.0);
}

/// Direct convolution of one output entity: `y[o][1 + p] = Σ_k w[o][k] · x[offs[k] + p]` for padded positions
/// `p < n_cols` (rounded up to NB), `o < o_n` (a multiple of OB). `w_tiles` is `[O/OB][K][OB]`.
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn direct_conv_avx512(w_tiles: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, n_cols: usize) {
    direct_conv_body!(w_tiles, offs, x, o_n, y, r, n_cols, |a: f32, b: f32, c: f32| a.mul_add(b, c))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn direct_conv_avx2(w_tiles: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, n_cols: usize) {
    direct_conv_body!(w_tiles, offs, x, o_n, y, r, n_cols, |a: f32, b: f32, c: f32| a.mul_add(b, c))
}

fn direct_conv_portable(w_tiles: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, n_cols: usize) {
    direct_conv_body!(w_tiles, offs, x, o_n, y, r, n_cols, |a: f32, b: f32, c: f32| c + a * b)
}

#[allow(clippy::too_many_arguments)]
fn direct_conv(isa: Isa, w_tiles: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, n_cols: usize) {
    match isa {
        // SAFETY: a CpuGenerator only holds an `isa` whose `is_supported()` was true (checked in `with_isa`).
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { direct_conv_avx512(w_tiles, offs, x, o_n, y, r, n_cols) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { direct_conv_avx2(w_tiles, offs, x, o_n, y, r, n_cols) },
        _ => direct_conv_portable(w_tiles, offs, x, o_n, y, r, n_cols),
    }
}

/// Frames per tile of the small-batch kernel.
const TP: usize = 4;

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

macro_rules! small_conv_fns {
    ($name:ident, $to:expr, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        fn $name(w: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, frames: &[usize]) {
            small_conv_body!($to, w, offs, x, o_n, y, r, frames, |a: f32, b: f32, c: f32| a.mul_add(b, c))
        }
    };
}
small_conv_fns!(small_conv_avx512_64, 64, "avx512f,fma");
small_conv_fns!(small_conv_avx512_32, 32, "avx512f,fma");
// 16 channels x TP frames = 8 ymm accumulators: fits AVX2's 16 registers with the weights and the broadcast.
small_conv_fns!(small_conv_avx2_16, 16, "avx2,fma");

#[allow(clippy::too_many_arguments)]
fn small_conv_portable(to: usize, w: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, frames: &[usize]) {
    match to {
        64 => small_conv_body!(64, w, offs, x, o_n, y, r, frames, |a: f32, b: f32, c: f32| c + a * b),
        32 => small_conv_body!(32, w, offs, x, o_n, y, r, frames, |a: f32, b: f32, c: f32| c + a * b),
        _ => small_conv_body!(16, w, offs, x, o_n, y, r, frames, |a: f32, b: f32, c: f32| c + a * b),
    }
}

/// Runs the small-batch kernel for tiles of `to` channels, as packed by `pack` for the same `isa`.
#[allow(clippy::too_many_arguments)]
fn small_conv(isa: Isa, to: usize, w: &[f32], offs: &[usize], x: &[f32], o_n: usize, y: &mut [f32], r: usize, frames: &[usize]) {
    match (isa, to) {
        // SAFETY: a CpuGenerator only holds an `isa` whose `is_supported()` was true (checked in `with_isa`).
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 64) => unsafe { small_conv_avx512_64(w, offs, x, o_n, y, r, frames) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, 32) => unsafe { small_conv_avx512_32(w, offs, x, o_n, y, r, frames) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, 16) => unsafe { small_conv_avx2_16(w, offs, x, o_n, y, r, frames) },
        _ => small_conv_portable(to, w, offs, x, o_n, y, r, frames),
    }
}

/// Row indices of every sample frame, padded to a multiple of TP by repeating the last one.
fn frame_indices(batch: usize, t: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..batch).flat_map(|b| (0..t).map(move |f| 2 + b * (t + 2) + f)).collect();
    let last = *v.last().expect("at least one frame");
    while v.len() % TP != 0 {
        v.push(last);
    }
    v
}

/// The CPU generator for one model.
pub struct CpuGenerator {
    model: Model,
    packed: Vec<PackedLayer>,
    /// The first layer only ever sees the learned constant, so its modulated conv is a linear map of the style:
    /// `pre_demod[b] = s[b] · const_response`, with `const_response` `(C0, J0·O0·T0)` (entity, channel, frame order).
    const_response: Vec<f32>,
    /// The encoder, repacked, when the model has one.
    encoder: Option<encoder::CpuEncoder>,
    /// Instruction set of the hand-written kernels (supported by this CPU).
    isa: Isa,
}

impl CpuGenerator {
    /// Repacks the model's weights for the CPU kernels of the fastest instruction set this CPU has.
    pub fn new(model: Model) -> Self {
        Self::build(model, Isa::detect())
    }

    /// Like [`CpuGenerator::new`] with the kernels of `isa`; an error if this CPU cannot run them.
    pub fn with_isa(model: Model, isa: Isa) -> Result<Self, GenerateError> {
        if !isa.is_supported() {
            return Err(GenerateError::Unsupported(format!(
                "this CPU cannot run the {} kernels (it supports: {})",
                isa.name(),
                Isa::supported().iter().map(|i| i.name()).collect::<Vec<_>>().join(", ")
            )));
        }
        Ok(Self::build(model, isa))
    }

    fn build(model: Model, isa: Isa) -> Self {
        let packed = model
            .layers
            .iter()
            .map(|l| pack(l, model.meta.levels[l.spec.level].topology.entities, isa))
            .collect();
        let const_response = Self::constant_response(&model);
        let encoder = model.encoder.as_ref().map(|e| encoder::CpuEncoder::new(&model.meta, e));
        Self { model, packed, const_response, encoder, isa }
    }

    /// The instruction set the kernels run with.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// `K[c][(j, o, t)] = Σ_{e=(j,i), u} W[e,u,o,c] · const[c][i][t+u−1]` for the first layer (a keep conv on the
    /// constant input), so that its pre-demod output is `s · K` (spec §3.2: the style scales input channels).
    fn constant_response(model: &Model) -> Vec<f32> {
        let layer = &model.layers[0];
        let spec = &layer.spec;
        let l0 = &model.meta.levels[0];
        let (c_n, o_n, u_n, j_n, t_n) = (spec.in_channels, spec.out_channels, spec.kernel, l0.topology.entities, l0.frames);
        debug_assert_eq!(spec.kind, LayerKind::Keep);
        let half = (u_n / 2) as isize;
        let mut k = vec![0.0f32; c_n * j_n * o_n * t_n];
        for (e, &(j, i)) in layer.edges.iter().enumerate() {
            for u in 0..u_n {
                for c in 0..c_n {
                    let cst = &model.constant[(c * j_n + i) * t_n..(c * j_n + i + 1) * t_n];
                    for o in 0..o_n {
                        let w = layer.weight[((e * u_n + u) * o_n + o) * c_n + c];
                        let dst = &mut k[((c * j_n + j) * o_n + o) * t_n..((c * j_n + j) * o_n + o + 1) * t_n];
                        for (t, d) in dst.iter_mut().enumerate() {
                            let src = t as isize + u as isize - half;
                            if src >= 0 && (src as usize) < t_n {
                                *d += w * cst[src as usize];
                            }
                        }
                    }
                }
            }
        }
        k
    }

    /// The first layer on the constant input: `s (B, C0) · K`, then demod + bias + lrelu.
    fn first_layer(&self, s: &[f32], batch: usize) -> Act {
        let layer = &self.model.layers[0];
        let l0 = &self.model.meta.levels[0];
        let (c_n, o_n, j_n, t_n) = (layer.spec.in_channels, layer.spec.out_channels, l0.topology.entities, l0.frames);
        let n = j_n * o_n * t_n;
        let mut pre = vec![0.0f32; batch * n];
        if batch <= 4 {
            // Vector-matrix: streaming K once per sample beats packing it for a GEMM.
            for b in 0..batch {
                let row = &mut pre[b * n..(b + 1) * n];
                for c in 0..c_n {
                    let sv = s[b * c_n + c];
                    row.iter_mut().zip(&self.const_response[c * n..(c + 1) * n]).for_each(|(y, &k)| *y += sv * k);
                }
            }
        } else {
            gemm(batch, c_n, n, s, &self.const_response, n, &mut pre, 0.0);
        }
        let mut y = Act::zeros(o_n, j_n, t_n, batch);
        let r = y.row();
        for b in 0..batch {
            for jo in 0..j_n * o_n {
                let at = jo * r + y.at(b, 0);
                y.data[at..at + t_n].copy_from_slice(&pre[b * n + jo * t_n..b * n + (jo + 1) * t_n]);
            }
        }
        demod_bias_lrelu(&mut y, &layer.bias);
        y
    }

    /// Mapping network on z `(B, d)` → w `(B, d)`: PixelNorm, then the EqualLinear layers.
    pub fn mapping(&self, z: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        crate::latent::check_latent("z", z, batch.saturating_mul(self.model.meta.latent_dim))?;
        Ok(self.mapping_unchecked(z, batch))
    }

    fn mapping_unchecked(&self, z: &[f32], batch: usize) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let mut x: Vec<f32> = z.to_vec();
        for row in x.chunks_exact_mut(d) {
            let ms = row.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>() / d as f64;
            let inv = (1.0 / (ms + 1e-8).sqrt()) as f32;
            row.iter_mut().for_each(|v| *v *= inv);
        }
        for m in &self.model.mapping {
            x = linear(&x, &m.weight, &m.bias, batch, d, d, true);
        }
        x
    }

    /// Mean of `n` mapped latents drawn from the project RNG starting at `seed` (the official code uses n = 4096).
    pub fn mean_latent(&self, n: usize, seed: u64) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let z = crate::rng::z_for_seeds(seed, n, d);
        let w = self.mapping_unchecked(&z, n);
        let mut mean = vec![0.0f64; d];
        for row in w.chunks_exact(d) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += v as f64;
            }
        }
        mean.into_iter().map(|m| (m / n as f64) as f32).collect()
    }

    /// Style of a layer: `s (B, C) = w_row (B, d) · modulationᵀ + bias`.
    fn style(&self, layer: &LayerWeights, wplus: &[f32], batch: usize) -> Vec<f32> {
        let d = self.model.meta.latent_dim;
        let n_latent = self.model.meta.n_latent;
        let row = layer.spec.latent_row;
        let w: Vec<f32> = (0..batch).flat_map(|b| wplus[(b * n_latent + row) * d..(b * n_latent + row + 1) * d].iter().copied()).collect();
        linear(&w, &layer.modulation_weight, &layer.modulation_bias, batch, d, layer.spec.in_channels, false)
    }

    /// Synthesis network on W+ `(B, n_latent, d)`; returns per level the to-motion outputs `(B, 4, J_l, T_l)`.
    pub fn synthesize(&self, wplus: &[f32], batch: usize) -> Result<Vec<Vec<f32>>, GenerateError> {
        let meta = &self.model.meta;
        let expected = batch.saturating_mul(meta.n_latent * meta.latent_dim);
        crate::latent::check_latent("W+", wplus, expected)?;
        Ok(self.synthesize_unchecked(wplus, batch, None))
    }

    /// Wall time of every layer (style + convolution, index = `model.layers`) of one synthesis of `batch` W+
    /// `(B, n_latent, latent_dim)` (B ≤ [`MAX_CHUNK`], one chunk), for profiling; the motions are discarded.
    pub fn profile_layers(&self, wplus: &[f32], batch: usize) -> Result<Vec<std::time::Duration>, GenerateError> {
        let meta = &self.model.meta;
        if batch == 0 || batch > MAX_CHUNK {
            return Err(GenerateError::Shape { what: "profiled batch (1..=MAX_CHUNK)".into(), expected: MAX_CHUNK, found: batch });
        }
        crate::latent::check_latent("W+", wplus, batch * meta.n_latent * meta.latent_dim)?;
        let mut times = Vec::with_capacity(self.model.layers.len());
        self.synthesize_unchecked(wplus, batch, Some(&mut times));
        Ok(times)
    }

    fn synthesize_unchecked(&self, wplus: &[f32], batch: usize, mut times: Option<&mut Vec<std::time::Duration>>) -> Vec<Vec<f32>> {
        let meta = &self.model.meta;
        let mut levels_out: Vec<Vec<f32>> = Vec::new();
        let l0 = &meta.levels[0];
        let (c0, j0, t0) = (l0.channels, l0.topology.entities, l0.frames);
        // The constant, repeated over the batch.
        let mut x = Act::zeros(c0, j0, t0, batch);
        let r = x.row();
        for j in 0..j0 {
            for c in 0..c0 {
                for b in 0..batch {
                    let dst = (j * c0 + c) * r + x.at(b, 0);
                    let src = (c * j0 + j) * t0;
                    x.data[dst..dst + t0].copy_from_slice(&self.model.constant[src..src + t0]);
                }
            }
        }
        let mut skip: Option<Act> = None;
        for (index, (layer, packed)) in self.model.layers.iter().zip(&self.packed).enumerate() {
            let started = std::time::Instant::now();
            let s = self.style(layer, wplus, batch);
            match layer.spec.kind {
                LayerKind::Keep if index == 0 => x = self.first_layer(&s, batch),
                LayerKind::Keep => x = self.keep_conv(layer, packed, &x, &s, true),
                LayerKind::Up => x = self.up_conv(layer, packed, &x, &s, true),
                LayerKind::ToMotion => {
                    let out = self.to_motion(layer, packed, &x, &s, skip.as_ref());
                    levels_out.push(to_bcjt(&out));
                    skip = Some(out);
                }
            }
            if let Some(t) = times.as_deref_mut() {
                t.push(started.elapsed());
            }
        }
        levels_out
    }

    /// Scales the input channels by the style: `xs[j][c][b, ·] = s[b, c] · x[j][c][b, ·]` (pads stay zero).
    fn modulate(x: &Act, s: &[f32]) -> Act {
        let (c_n, t, batch, r) = (x.channels, x.frames, x.batch, x.row());
        let mut xs = Act { data: x.data.clone(), ..*x };
        xs.data.par_chunks_mut(r).enumerate().for_each(|(jc, row)| {
            let c = jc % c_n;
            for b in 0..batch {
                let sv = s[b * c_n + c];
                let at = 2 + b * (t + 2);
                row[at..at + t].iter_mut().for_each(|v| *v *= sv);
            }
        });
        xs
    }

    /// Keep conv (U = 3, or U = 1 for to-motion), zero padding in time: pre-demod output, then demod + bias + lrelu
    /// when `finish`. Large column counts run the direct tiled kernel, small ones im2col + GEMM.
    fn keep_conv(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32], finish: bool) -> Act {
        let spec = &layer.spec;
        let (c_n, o_n, u_n) = (spec.in_channels, spec.out_channels, spec.kernel);
        let xs = Self::modulate(x, s);
        let r = x.row();
        let n_cols = Act::padded_columns(x.batch, x.frames).div_ceil(NB) * NB;
        let half = u_n / 2;
        let mut y = Act::zeros(o_n, x.entities, x.frames, x.batch);
        let frames = frame_indices(x.batch, x.frames);
        y.data.par_chunks_mut(o_n * r).enumerate().for_each(|(j, yj)| {
            let pe = &packed.per_entity[j];
            // Row offsets: input entity i, channel c, tap u reads padded position p + u − half at 1 + p + u − half.
            let mut offs = Vec::with_capacity(pe.inputs.len() * u_n * c_n);
            for &i in &pe.inputs {
                for u in 0..u_n {
                    for c in 0..c_n {
                        offs.push((i * c_n + c) * r + 1 + u - half);
                    }
                }
            }
            if n_cols >= DIRECT_MIN_COLUMNS && !pe.w_tiles.is_empty() {
                direct_conv(self.isa, &pe.w_tiles, &offs, &xs.data, o_n, yj, r, n_cols);
            } else if pe.small_to > 0 {
                small_conv(self.isa, pe.small_to, &pe.w_small, &offs, &xs.data, o_n, yj, r, &frames);
            } else {
                let k = offs.len();
                SCRATCH.with(|cell| {
                    let mut col = cell.borrow_mut();
                    if col.len() < k * n_cols {
                        col.resize(k * n_cols, 0.0);
                    }
                    for (kk, &off) in offs.iter().enumerate() {
                        col[kk * n_cols..(kk + 1) * n_cols].copy_from_slice(&xs.data[off..off + n_cols]);
                    }
                    // Output rows start at index 1 of each y row: write through a strided view.
                    let mut tmp = vec![0.0f32; o_n * n_cols];
                    gemm(o_n, k, n_cols, &pe.w, &col[..k * n_cols], n_cols, &mut tmp, 0.0);
                    for o in 0..o_n {
                        yj[o * r + 1..o * r + 1 + n_cols].copy_from_slice(&tmp[o * n_cols..(o + 1) * n_cols]);
                    }
                });
            }
            let t = x.frames;
            yj.chunks_mut(r).for_each(|row| zero_row_pads(row, x.batch, t));
        });
        if finish {
            demod_bias_lrelu(&mut y, &layer.bias);
        }
        y
    }

    /// Up conv: transposed stride-2 conv (U = 3) into the finer level, [1,3,3,1]/4 blur, then demod + bias + lrelu.
    fn up_conv(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32], finish: bool) -> Act {
        let spec = &layer.spec;
        let fine = &self.model.meta.levels[spec.level];
        let (c_n, o_n, u_n, tc, batch) = (spec.in_channels, spec.out_channels, spec.kernel, x.frames, x.batch);
        let (jf, tf) = (fine.topology.entities, fine.frames);
        debug_assert_eq!(tf, 2 * tc);
        let xs = Self::modulate(x, s);
        let rc = x.row();
        let mut y = Act::zeros(o_n, jf, tf, batch);
        let rf = y.row();
        let frames = frame_indices(batch, tc);
        y.data.par_chunks_mut(o_n * rf).enumerate().for_each(|(f, yf)| {
            let pe = &packed.per_entity[f];
            if pe.inputs.is_empty() {
                return;
            }
            let k = pe.inputs.len() * c_n;
            SCRATCH.with(|cell| {
                let mut buf = cell.borrow_mut();
                let p_len = u_n * o_n * rc;
                let col_len = if pe.inputs.len() == 1 { 0 } else { k * rc };
                if buf.len() < p_len + col_len {
                    buf.resize(p_len + col_len, 0.0);
                }
                let (p, rest) = buf.split_at_mut(p_len);
                let col = &mut rest[..col_len];
                if pe.small_to > 0 && Act::padded_columns(batch, tc) < DIRECT_MIN_COLUMNS {
                    let offs: Vec<usize> = pe.inputs.iter().flat_map(|&i| (0..c_n).map(move |c| (i * c_n + c) * rc + 1)).collect();
                    small_conv(self.isa, pe.small_to, &pe.w_small, &offs, &xs.data, u_n * o_n, p, rc, &frames);
                } else if pe.inputs.len() == 1 {
                    let i = pe.inputs[0];
                    gemm(u_n * o_n, k, rc, &pe.w, &xs.data[i * c_n * rc..(i + 1) * c_n * rc], rc, p, 0.0);
                } else {
                    for (el, &i) in pe.inputs.iter().enumerate() {
                        col[el * c_n * rc..(el + 1) * c_n * rc].copy_from_slice(&xs.data[i * c_n * rc..(i + 1) * c_n * rc]);
                    }
                    gemm(u_n * o_n, k, rc, &pe.w, col, rc, p, 0.0);
                }
                // z[2t + u] += p[u][o][b, t] (length 2T + 1), then y[n] = Σ_k K[k] z[n + k − 1].
                let zlen = 2 * tc + 1;
                let mut z = vec![0.0f32; zlen + 3];
                for o in 0..o_n {
                    for b in 0..batch {
                        z.fill(0.0);
                        for u in 0..u_n {
                            let at = (u * o_n + o) * rc + 2 + b * (tc + 2);
                            for (tt, &v) in p[at..at + tc].iter().enumerate() {
                                z[1 + 2 * tt + u] += v;
                            }
                        }
                        let at = o * rf + 2 + b * (tf + 2);
                        // z is shifted by one (z[0] is the zero before the sequence).
                        for (nn, d) in yf[at..at + tf].iter_mut().enumerate() {
                            *d = 0.25 * z[nn] + 0.75 * z[nn + 1] + 0.75 * z[nn + 2] + 0.25 * z[nn + 3];
                        }
                    }
                }
            });
        });
        if finish {
            demod_bias_lrelu(&mut y, &layer.bias);
        }
        y
    }

    /// To-motion: U = 1 modulated conv to 4 channels + bias + unpool(upsample(skip)).
    fn to_motion(&self, layer: &LayerWeights, packed: &PackedLayer, x: &Act, s: &[f32], skip: Option<&Act>) -> Act {
        let mut out = self.keep_conv(layer, packed, x, s, false);
        let (t, batch, r) = (out.frames, out.batch, out.row());
        let up = skip.map(upsample_time);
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
/// `u[2t] = .25 x[t−1] + .75 x[t]`, `u[2t+1] = .75 x[t] + .25 x[t+1]` (x = 0 outside).
fn upsample_time(x: &Act) -> Vec<f32> {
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
        }
    }
    out
}

/// Data demodulation (divide each (b, o) map by its unbiased std over (J, T), no epsilon), then
/// `lrelu_0.2(y + bias) · √2`, in place on the sample frames (pads stay zero).
fn demod_bias_lrelu(a: &mut Act, bias: &[f32]) {
    let (o_n, j_n, t, batch, r) = (a.channels, a.entities, a.frames, a.batch, a.row());
    let count = (j_n * t) as f64;
    let mut inv_std = vec![0.0f32; o_n * batch];
    {
        let data = &a.data;
        inv_std.par_iter_mut().enumerate().for_each(|(ob, inv)| {
            let (o, b) = (ob / batch, ob % batch);
            let seg = |j: usize| {
                let at = (j * o_n + o) * r + 2 + b * (t + 2);
                &data[at..at + t]
            };
            let sum: f64 = (0..j_n).map(|j| seg(j).iter().map(|&v| v as f64).sum::<f64>()).sum();
            let mean = sum / count;
            let ss: f64 = (0..j_n).map(|j| seg(j).iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>()).sum();
            *inv = (1.0 / (ss / (count - 1.0)).sqrt()) as f32;
        });
    }
    a.data.par_chunks_mut(r).enumerate().for_each(|(jo, row)| {
        let o = jo % o_n;
        for b in 0..batch {
            let inv = inv_std[o * batch + b];
            let at = 2 + b * (t + 2);
            for v in &mut row[at..at + t] {
                let x = *v * inv + bias[o];
                *v = if x < 0.0 { 0.2 * SQRT2 * x } else { SQRT2 * x };
            }
        }
    });
}

/// Internal padded layout → public `(B, C, J, T)`.
fn to_bcjt(a: &Act) -> Vec<f32> {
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
fn from_bcjt(x: &[f32], batch: usize, c_n: usize, j_n: usize, t: usize) -> Act {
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

/// Single-op entry points on public `(B, C, J, T)` tensors, for parity tests against goldens and the GPU backend.
pub mod ops {
    use super::*;

    /// The layer named `name` of the generator's model.
    fn layer<'a>(g: &'a CpuGenerator, name: &str) -> Option<(&'a LayerWeights, &'a PackedLayer)> {
        let i = g.model.layers.iter().position(|l| l.spec.name == name)?;
        Some((&g.model.layers[i], &g.packed[i]))
    }

    /// Style `(B, C)` of layer `name` for W+ `(B, n_latent, d)`.
    pub fn style(g: &CpuGenerator, name: &str, wplus: &[f32], batch: usize) -> Option<Vec<f32>> {
        let (l, _) = layer(g, name)?;
        Some(g.style(l, wplus, batch))
    }

    /// Keep or up conv `name` on input `(B, C, J_in, T_in)` with style `(B, C)`: returns (pre-demod, output),
    /// both `(B, O, J_out, T_out)`.
    pub fn conv(g: &CpuGenerator, name: &str, input: &[f32], style: &[f32], batch: usize) -> Option<(Vec<f32>, Vec<f32>)> {
        let (l, p) = layer(g, name)?;
        let meta = &g.model.meta;
        let in_level = if l.spec.kind == LayerKind::Up { l.spec.level - 1 } else { l.spec.level };
        let lv = &meta.levels[in_level];
        let x = from_bcjt(input, batch, l.spec.in_channels, lv.topology.entities, lv.frames);
        let run = |finish| match l.spec.kind {
            LayerKind::Up => g.up_conv(l, p, &x, style, finish),
            _ => g.keep_conv(l, p, &x, style, finish),
        };
        Some((to_bcjt(&run(false)), to_bcjt(&run(true))))
    }

    /// To-motion `name` on input `(B, C, J, T)`, style `(B, C)` and the coarser skip `(B, 4, J_c, T/2)`.
    pub fn to_motion(g: &CpuGenerator, name: &str, input: &[f32], style: &[f32], skip: Option<&[f32]>, batch: usize) -> Option<Vec<f32>> {
        let (l, p) = layer(g, name)?;
        let meta = &g.model.meta;
        let lv = &meta.levels[l.spec.level];
        let x = from_bcjt(input, batch, l.spec.in_channels, lv.topology.entities, lv.frames);
        let skip = match (skip, l.spec.level) {
            (Some(s), lvl) if lvl > 0 => {
                let c = &meta.levels[lvl - 1];
                Some(from_bcjt(s, batch, MOTION_CHANNELS, c.topology.entities, c.frames))
            }
            _ => None,
        };
        Some(to_bcjt(&g.to_motion(l, p, &x, style, skip.as_ref())))
    }
}

impl CpuGenerator {
    /// Like [`Backend::encode`], also returning every intermediate of the encoder in `(B, C, J, T)` layout by name
    /// (see `encoder::CpuEncoder::encode`), for op-level parity tests.
    pub fn encode_trace(&self, motion: &[f32], batch: usize, mask: FrameMask) -> Result<(Vec<f32>, encoder::Trace), GenerateError> {
        validate_encode(&self.model.meta, motion, batch, mask)?;
        let mut trace = Vec::new();
        let wp = self.encoder.as_ref().expect("validated").encode(motion, batch, mask, Some(&mut trace));
        Ok((wp, trace))
    }
}

impl Backend for CpuGenerator {
    fn name(&self) -> String {
        format!("cpu ({}, {} threads)", self.isa.name(), rayon::current_num_threads())
    }

    fn map(&mut self, z: &[f32], batch: usize) -> Result<Vec<f32>, GenerateError> {
        self.mapping(z, batch)
    }

    fn generate(&mut self, req: &Request) -> Result<Synthesis, GenerateError> {
        let meta = &self.model.meta;
        let (d, n_latent) = (meta.latent_dim, meta.n_latent);
        validate_request(req, d, n_latent)?;
        let b = req.batch;
        let wplus = match &req.latents {
            Latents::WPlus(wp) => truncate_wplus(wp, req.truncation.as_ref(), d),
            Latents::Z { z, mix } => {
                let w = self.mapping_unchecked(z, b); // validate_request checked the shapes
                let w2 = mix.as_ref().map(|m| (self.mapping_unchecked(&m.other, b), m.inject_index));
                compose_wplus(&w, w2.as_ref().map(|(o, i)| (o.as_slice(), *i)), req.truncation.as_ref(), b, n_latent, d)
            }
            Latents::W { w, mix } => compose_wplus(
                w,
                mix.as_ref().map(|m| (m.other.as_slice(), m.inject_index)),
                req.truncation.as_ref(),
                b,
                n_latent,
                d,
            ),
        };
        let n_levels = meta.levels.len();
        let mut levels: Vec<Vec<f32>> = vec![Vec::new(); n_levels];
        let row = n_latent * d;
        for start in (0..b).step_by(MAX_CHUNK) {
            let end = (start + MAX_CHUNK).min(b);
            let outs = self.synthesize_unchecked(&wplus[start * row..end * row], end - start, None);
            for (acc, o) in levels.iter_mut().zip(outs) {
                acc.extend_from_slice(&o);
            }
        }
        let motion = levels.pop().expect("at least one level");
        if let Some(index) = motion.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite { what: "generated motion (a constant feature map makes the data demodulation divide by zero)".into(), index });
        }
        let sub_motions = if req.sub_motions {
            levels.push(motion.clone());
            levels
        } else {
            Vec::new()
        };
        Ok(Synthesis { motion, wplus, sub_motions })
    }

    fn encode(&mut self, motion: &[f32], batch: usize, mask: FrameMask) -> Result<Vec<f32>, GenerateError> {
        validate_encode(&self.model.meta, motion, batch, mask)?;
        let wp = self.encoder.as_ref().expect("validated: the model has an encoder").encode(motion, batch, mask, None);
        if let Some(index) = wp.iter().position(|v| !v.is_finite()) {
            return Err(GenerateError::NonFinite { what: "encoded W+ (the motion's values overflow the encoder)".into(), index });
        }
        Ok(wp)
    }
}
