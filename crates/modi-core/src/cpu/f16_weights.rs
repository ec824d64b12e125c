//! Opt-in f16 storage of the weights that small batches stream from memory ([`super::WeightPrecision::F16`]): at
//! B ≤ 4 a forward is bound by reading the weights once (mapping, styles, conv1's constant response, and the
//! small-batch conv kernel's tiles), so halving their bytes halves that traffic. Weights are rounded to IEEE half
//! once at load time and widened to f32 in registers (AVX-512F `vcvtph2ps`, F16C on AVX2); every sum and
//! activation stays f32. Larger batches (the direct kernel, GEMM) are compute-bound and keep reading f32.

use super::Isa;
use crate::model::Model;

/// 16 f16 values at `$p` (`*const u16`) widened to one `__m512` (AVX-512F); for the x86 kernels here and in `kernels`.
macro_rules! load_f16_512 {
    ($p:expr) => {
        std::arch::x86_64::_mm512_cvtph_ps(std::arch::x86_64::_mm256_loadu_si256($p.cast::<std::arch::x86_64::__m256i>()))
    };
}

/// 8 f16 values at `$p` (`*const u16`) widened to one `__m256` (F16C).
macro_rules! load_f16_256 {
    ($p:expr) => {
        std::arch::x86_64::_mm256_cvtph_ps(std::arch::x86_64::_mm_loadu_si128($p.cast::<std::arch::x86_64::__m128i>()))
    };
}

/// 16 f32 values at `$p` (`*const f32`) as one `__m512`: the f32 twin of `load_f16_512` for the same kernels.
macro_rules! load_f32_512 {
    ($p:expr) => {
        std::arch::x86_64::_mm512_loadu_ps($p)
    };
}

/// 8 f32 values at `$p` (`*const f32`) as one `__m256`.
macro_rules! load_f32_256 {
    ($p:expr) => {
        std::arch::x86_64::_mm256_loadu_ps($p)
    };
}

/// IEEE half bits of every value (round to nearest even).
pub(crate) fn to_f16(v: &[f32]) -> Vec<u16> {
    v.iter().map(|&x| half::f16::from_f32(x).to_bits()).collect()
}

/// The f16 copies of the generator's matrix-vector weights.
pub(crate) struct HalfWeights {
    /// Per mapping layer, `(d, d)` like `LinearWeights::weight`.
    pub(crate) mapping: Vec<Vec<u16>>,
    /// Per synthesis layer, `(C, d)` like `LayerWeights::modulation_weight`.
    pub(crate) modulation: Vec<Vec<u16>>,
    /// `CpuGenerator::const_response` `(C0, J0·O0·T0)`.
    pub(crate) const_response: Vec<u16>,
}

impl HalfWeights {
    pub(crate) fn new(model: &Model, const_response: &[f32]) -> Self {
        HalfWeights {
            mapping: model.mapping.iter().map(|m| to_f16(&m.weight)).collect(),
            modulation: model.layers.iter().map(|l| to_f16(&l.modulation_weight)).collect(),
            const_response: to_f16(const_response),
        }
    }
}

fn widen(h: u16) -> f32 {
    half::f16::from_bits(h).to_f32()
}

/// `Σ_i x[i] · w[i]` for f16 `w` (same length as `x`), f32 accumulation in 16 lanes.
pub(crate) fn dot_f16(isa: Isa, x: &[f32], w: &[u16]) -> f32 {
    assert_eq!(x.len(), w.len(), "dot_f16: operands of different lengths");
    match isa {
        // SAFETY: a CpuGenerator holds f16 weights only for an `isa` that `WeightPrecision::F16.is_supported`.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::dot_avx512(x, w) },
        // SAFETY: as above (AVX2 with F16C).
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { x86::dot_avx2(x, w) },
        // Software widening (the portable kernels refuse f16, so only a direct caller gets here).
        _ => {
            let mut acc = [0.0f32; 16];
            let (cx, cw) = (x.chunks_exact(16), w.chunks_exact(16));
            let tail: f32 = cx.remainder().iter().zip(cw.remainder()).map(|(&a, &h)| a * widen(h)).sum();
            for (a, h) in cx.zip(cw) {
                for l in 0..16 {
                    acc[l] += a[l] * widen(h[l]);
                }
            }
            acc.iter().sum::<f32>() + tail
        }
    }
}

/// `y[i] += a · w[i]` for f16 `w` (same length as `y`).
pub(crate) fn axpy_f16(isa: Isa, y: &mut [f32], a: f32, w: &[u16]) {
    assert_eq!(y.len(), w.len(), "axpy_f16: operands of different lengths");
    match isa {
        // SAFETY: as in `dot_f16`.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::axpy_avx512(y, a, w) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { x86::axpy_avx2(y, a, w) },
        _ => y.iter_mut().zip(w).for_each(|(v, &h)| *v += a * widen(h)),
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    use std::arch::x86_64::*;

    use super::widen;

    /// f32 weights' tail, as it is.
    fn same(v: f32) -> f32 {
        v
    }

    // The dot product and axpy of one instruction set for weights of type `$wty` (f16 bits widened by `$loadw` /
    // `$widen`, or f32).
    macro_rules! dot_axpy {
        ($dot:ident, $axpy:ident, $features:literal, $wty:ty, $widen:ident, $vec:ty, $lanes:expr, $zero:ident, $loadx:ident, $loadw:ident, $fmadd:ident, $add:ident, $set1:ident, $store:ident) => {
            /// # Safety
            /// The CPU has the features; `x` and `w` have the same length.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn $dot(x: &[f32], w: &[$wty]) -> f32 {
                let n = x.len();
                let mut acc: [$vec; 4] = [$zero(); 4];
                let mut i = 0;
                while i + 4 * $lanes <= n {
                    for (a, acc) in acc.iter_mut().enumerate() {
                        // SAFETY: i + (a + 1)·lanes ≤ n for both slices.
                        unsafe {
                            let xv = $loadx(x.as_ptr().add(i + $lanes * a));
                            let wv = $loadw!(w.as_ptr().add(i + $lanes * a));
                            *acc = $fmadd(xv, wv, *acc);
                        }
                    }
                    i += 4 * $lanes;
                }
                let mut lanes = [0.0f32; $lanes];
                // SAFETY: `lanes` holds one vector.
                unsafe { $store(lanes.as_mut_ptr(), $add($add(acc[0], acc[1]), $add(acc[2], acc[3]))) };
                lanes.iter().sum::<f32>() + x[i..].iter().zip(&w[i..]).map(|(&a, &h)| a * $widen(h)).sum::<f32>()
            }

            /// # Safety
            /// The CPU has the features; `y` and `w` have the same length.
            #[target_feature(enable = $features)]
            pub(crate) unsafe fn $axpy(y: &mut [f32], a: f32, w: &[$wty]) {
                let n = y.len();
                let av = $set1(a);
                let mut i = 0;
                while i + $lanes <= n {
                    // SAFETY: i + lanes ≤ n for both slices.
                    unsafe {
                        let p = y.as_mut_ptr().add(i);
                        $store(p, $fmadd(av, $loadw!(w.as_ptr().add(i)), $loadx(p)));
                    }
                    i += $lanes;
                }
                y[i..].iter_mut().zip(&w[i..]).for_each(|(v, &h)| *v += a * $widen(h));
            }
        };
    }
    #[rustfmt::skip]
    dot_axpy!(dot_avx512, axpy_avx512, "avx512f,fma", u16, widen, __m512, 16, _mm512_setzero_ps, _mm512_loadu_ps, load_f16_512,
        _mm512_fmadd_ps, _mm512_add_ps, _mm512_set1_ps, _mm512_storeu_ps);
    #[rustfmt::skip]
    dot_axpy!(dot_avx2, axpy_avx2, "avx2,fma,f16c", u16, widen, __m256, 8, _mm256_setzero_ps, _mm256_loadu_ps, load_f16_256,
        _mm256_fmadd_ps, _mm256_add_ps, _mm256_set1_ps, _mm256_storeu_ps);
    #[rustfmt::skip]
    dot_axpy!(dot_f32_avx512, axpy_f32_avx512, "avx512f,fma", f32, same, __m512, 16, _mm512_setzero_ps, _mm512_loadu_ps, load_f32_512,
        _mm512_fmadd_ps, _mm512_add_ps, _mm512_set1_ps, _mm512_storeu_ps);
    #[rustfmt::skip]
    dot_axpy!(dot_f32_avx2, axpy_f32_avx2, "avx2,fma", f32, same, __m256, 8, _mm256_setzero_ps, _mm256_loadu_ps, load_f32_256,
        _mm256_fmadd_ps, _mm256_add_ps, _mm256_set1_ps, _mm256_storeu_ps);
}
