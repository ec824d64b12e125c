//! The project's documented latent RNG (docs/MODEL_FORMAT.md §5): SplitMix64 plus Box–Muller, reproducible in
//! Python (`python/modi_py/rng.py`). PyTorch's CUDA Philox stream, which the official seeds refer to, cannot be
//! reproduced on a CPU.

/// A SplitMix64 stream.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// One standard normal: two outputs a, b; u1 = ((a >> 11) + 1)·2⁻⁵³, u2 = (b >> 11)·2⁻⁵³,
    /// n = √(−2 ln u1)·cos(2π u2), in f64.
    pub fn next_normal(&mut self) -> f64 {
        let a = self.next_u64();
        let b = self.next_u64();
        let u1 = ((a >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64);
        let u2 = (b >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// z for one seed: `dim` standard normals, as f32.
pub fn normal_z(seed: u64, dim: usize) -> Vec<f32> {
    let mut rng = SplitMix64::new(seed);
    (0..dim).map(|_| rng.next_normal() as f32).collect()
}

/// z rows for seeds `seed .. seed + count`, `(count, dim)` row-major.
pub fn z_for_seeds(seed: u64, count: usize, dim: usize) -> Vec<f32> {
    (0..count as u64).flat_map(|k| normal_z(seed.wrapping_add(k), dim)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_reference_values() {
        // First outputs of SplitMix64 seeded with 0 (published reference values of the algorithm).
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
    }

    #[test]
    fn normals_have_unit_moments() {
        let z = normal_z(7, 200_000);
        let mean = z.iter().map(|&v| v as f64).sum::<f64>() / z.len() as f64;
        let var = z.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / z.len() as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
    }
}
