//! Dense products: `gemm` (through `matrixmultiply`), dot products and axpy (FMA kernels per [`Isa`], or portable).

use super::Isa;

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
        matrixmultiply::sgemm(m, k, n, 1.0, a.as_ptr(), k as isize, 1, b.as_ptr(), b_row_stride as isize, 1, beta, c.as_mut_ptr(), n as isize, 1);
    }
}

/// `Σ_i x[i] · w[i]` (same lengths) with the FMA kernels of `isa` (4 vector accumulators; the x86 kernels are
/// `f16_weights`' macro instantiated for f32 weights), else [`dot`]. The matrix-vector products of small batches
/// (mapping, styles, the predictors) run on it: without it they ran on the baseline target's SSE2 code.
pub(crate) fn dot_f32(isa: Isa, x: &[f32], w: &[f32]) -> f32 {
    assert_eq!(x.len(), w.len(), "dot_f32: operands of different lengths");
    match isa {
        // SAFETY: a CpuGenerator only holds an `isa` whose `is_supported()` was true (AVX-512F + FMA, AVX2 + FMA).
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { super::f16_weights::x86::dot_f32_avx512(x, w) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { super::f16_weights::x86::dot_f32_avx2(x, w) },
        _ => dot(x, w),
    }
}

/// `y[i] += a · w[i]` (same lengths) with the FMA kernels of `isa`, else plain code.
pub(crate) fn axpy_f32(isa: Isa, y: &mut [f32], a: f32, w: &[f32]) {
    assert_eq!(y.len(), w.len(), "axpy_f32: operands of different lengths");
    match isa {
        // SAFETY: as in `dot_f32`.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { super::f16_weights::x86::axpy_f32_avx512(y, a, w) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { super::f16_weights::x86::axpy_f32_avx2(y, a, w) },
        _ => y.iter_mut().zip(w).for_each(|(v, &k)| *v += a * k),
    }
}

/// Dot product with 16 independent lanes (vectorises without reassociating a single sum).
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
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
