//! The latent the app edits ([`LatentSpec`]) and how it becomes one W+ `(n_latent, latent_dim)`.
//!
//! Two latents A and B (each a project-RNG seed, a loaded z `(latent_dim)` or a loaded W+ `(n_latent, latent_dim)`)
//! are mapped to per-row W+ form (z → w by the mapping network, broadcast to every row), then blended row by row:
//! `W+[r] = A[r] + t_r · (B[r] − A[r])`. The row weights `t_r` are:
//! - **W space**: one slider `t` for every row (interpolation in w);
//! - **W+ space**: one slider per W+ row (per-layer blending);
//! - **style mixing** (either space): `t_r = 0` for `r < inject_index` (coarse rows from A), `1` from it on (fine
//!   rows from B), the official style mixing.
//!
//! Truncation `ψ` toward the mean latent is applied afterwards, row-wise, by the generator.

/// Where one latent comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum LatentSource {
    /// z of the project RNG for this seed (docs/MODEL_FORMAT.md §5).
    Seed(u64),
    /// A loaded z `(latent_dim)`.
    Z(Vec<f32>),
    /// A loaded W+ `(n_latent, latent_dim)`, used as is.
    WPlus(Vec<f32>),
}

impl LatentSource {
    /// Short description for the UI.
    pub fn describe(&self) -> String {
        match self {
            LatentSource::Seed(s) => format!("seed {s}"),
            LatentSource::Z(_) => "loaded z".into(),
            LatentSource::WPlus(_) => "loaded W+".into(),
        }
    }

    /// The seed, if this is one.
    pub fn seed(&self) -> Option<u64> {
        match self {
            LatentSource::Seed(s) => Some(*s),
            _ => None,
        }
    }
}

/// Blending space of A and B.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Space {
    /// One interpolation weight for all rows.
    W,
    /// One weight per W+ row.
    WPlus,
}

/// Everything that decides the current motion (the unit of undo).
#[derive(Clone, Debug, PartialEq)]
pub struct LatentSpec {
    pub a: LatentSource,
    pub b: LatentSource,
    /// Truncation ψ (1 = none).
    pub psi: f32,
    pub space: Space,
    /// W-space interpolation weight A → B, `[0, 1]`.
    pub blend: f32,
    /// W+-space weights, one per row `(n_latent)`.
    pub row_blend: Vec<f32>,
    /// Style mixing on: coarse rows from A, fine rows from B.
    pub mixing: bool,
    /// First W+ row taken from B when mixing, `1..n_latent`.
    pub inject_index: usize,
}

impl LatentSpec {
    /// Seed `seed` for A, `seed + 1` for B, no blending, no truncation.
    pub fn new(seed: u64, n_latent: usize) -> Self {
        LatentSpec {
            a: LatentSource::Seed(seed),
            b: LatentSource::Seed(seed.wrapping_add(1)),
            psi: 1.0,
            space: Space::W,
            blend: 0.0,
            row_blend: vec![0.0; n_latent],
            mixing: false,
            inject_index: (n_latent / 2).max(1),
        }
    }

    /// Row weights `t_r` `(n_latent)` (see the module doc).
    pub fn row_weights(&self, n_latent: usize) -> Vec<f32> {
        if self.mixing {
            return (0..n_latent).map(|r| if r >= self.inject_index { 1.0 } else { 0.0 }).collect();
        }
        match self.space {
            Space::W => vec![self.blend.clamp(0.0, 1.0); n_latent],
            Space::WPlus => (0..n_latent).map(|r| self.row_blend.get(r).copied().unwrap_or(0.0).clamp(0.0, 1.0)).collect(),
        }
    }

    /// Whether latent B contributes.
    pub fn uses_b(&self, n_latent: usize) -> bool {
        self.row_weights(n_latent).iter().any(|&t| t > 0.0)
    }

    /// Checks sizes against a model; returns a message naming what is wrong.
    pub fn validate(&self, latent_dim: usize, n_latent: usize) -> Result<(), String> {
        for (name, s) in [("A", &self.a), ("B", &self.b)] {
            match s {
                LatentSource::Seed(_) => {}
                LatentSource::Z(z) if z.len() != latent_dim => {
                    return Err(format!("latent {name}: z has {} values, the model needs {latent_dim}", z.len()));
                }
                LatentSource::WPlus(w) if w.len() != n_latent * latent_dim => {
                    return Err(format!("latent {name}: W+ has {} values, the model needs {n_latent} x {latent_dim}", w.len()));
                }
                _ => {}
            }
        }
        if !self.psi.is_finite() {
            return Err("truncation psi is not finite".into());
        }
        if self.mixing && (self.inject_index == 0 || self.inject_index >= n_latent) {
            return Err(format!("inject index {} outside 1..{}", self.inject_index, n_latent));
        }
        Ok(())
    }

    /// The spec adapted to another model: loaded latents of the wrong size fall back to their default seeds, the
    /// row table and inject index are resized.
    pub fn adapted(&self, latent_dim: usize, n_latent: usize, seed: u64) -> LatentSpec {
        let fix = |s: &LatentSource, fallback: u64| match s {
            LatentSource::Z(z) if z.len() != latent_dim => LatentSource::Seed(fallback),
            LatentSource::WPlus(w) if w.len() != n_latent * latent_dim => LatentSource::Seed(fallback),
            other => other.clone(),
        };
        let mut out = self.clone();
        out.a = fix(&self.a, seed);
        out.b = fix(&self.b, seed.wrapping_add(1));
        out.row_blend.resize(n_latent, 0.0);
        out.inject_index = self.inject_index.clamp(1, n_latent.saturating_sub(1).max(1));
        out
    }
}

/// Broadcasts one w `(d)` to `n` rows `(n, d)`.
pub fn broadcast(w: &[f32], n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * w.len());
    for _ in 0..n {
        out.extend_from_slice(w);
    }
    out
}

/// Row-wise blend of two W+ `(n, d)`: `out[r] = a[r] + t[r] (b[r] − a[r])`.
pub fn blend_rows(a: &[f32], b: &[f32], weights: &[f32], d: usize) -> Vec<f32> {
    debug_assert_eq!(a.len(), b.len());
    debug_assert_eq!(a.len(), weights.len() * d);
    let mut out = Vec::with_capacity(a.len());
    for (r, &t) in weights.iter().enumerate() {
        let (ra, rb) = (&a[r * d..(r + 1) * d], &b[r * d..(r + 1) * d]);
        if t == 0.0 {
            out.extend_from_slice(ra);
        } else if t == 1.0 {
            out.extend_from_slice(rb);
        } else {
            out.extend(ra.iter().zip(rb).map(|(&x, &y)| x + t * (y - x)));
        }
    }
    out
}

/// Minimal xorshift for the "random seed" button (seeded from the clock by the caller; no crypto needed).
pub fn next_random_seed(state: &mut u64) -> u64 {
    let mut x = *state | 1;
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    *state = x;
    x % 1_000_000
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_weights_follow_space_and_mixing() {
        let mut s = LatentSpec::new(3, 6);
        assert_eq!(s.row_weights(6), vec![0.0; 6]);
        assert!(!s.uses_b(6));
        s.blend = 0.25;
        assert_eq!(s.row_weights(6), vec![0.25; 6]);
        s.space = Space::WPlus;
        s.row_blend = vec![0.0, 1.0, 0.5, 2.0, -1.0, 0.1];
        assert_eq!(s.row_weights(6), vec![0.0, 1.0, 0.5, 1.0, 0.0, 0.1]);
        s.mixing = true;
        s.inject_index = 4;
        assert_eq!(s.row_weights(6), vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
        assert!(s.uses_b(6));
    }

    #[test]
    fn blend_rows_matches_hand_values() {
        // 3 rows of d = 2: weights 0, 0.5, 1.
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [11.0, 12.0, 13.0, 14.0, 15.0, 16.0];
        assert_eq!(blend_rows(&a, &b, &[0.0, 0.5, 1.0], 2), vec![1.0, 2.0, 8.0, 9.0, 15.0, 16.0]);
        assert_eq!(broadcast(&[1.0, 2.0], 2), vec![1.0, 2.0, 1.0, 2.0]);
    }

    #[test]
    fn validate_and_adapt_name_the_problem() {
        let mut s = LatentSpec::new(0, 14);
        s.a = LatentSource::Z(vec![0.0; 10]);
        let e = s.validate(512, 14).unwrap_err();
        assert!(e.contains("latent A") && e.contains("10") && e.contains("512"), "{e}");
        let fixed = s.adapted(512, 14, 7);
        assert_eq!(fixed.a, LatentSource::Seed(7));
        assert!(fixed.validate(512, 14).is_ok());
        s.a = LatentSource::Seed(1);
        s.mixing = true;
        s.inject_index = 14;
        assert!(s.validate(512, 14).unwrap_err().contains("inject"));
        assert_eq!(s.adapted(512, 8, 0).inject_index, 7);
    }
}
