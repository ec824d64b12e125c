//! The capsule mesh both the glTF export's skinned character and the app's viewport draw for every bone: one unit
//! template, placed per bone by the caller (the exporter on the CPU, the app in its vertex shader).

/// A unit capsule with `seg` segments around and `half` rings per hemisphere: vertices `(x, y, z, side)` where
/// `(x, y, z)` is the unit direction from the hemisphere's centre (z along the bone) and `side` is 0 for the
/// hemisphere at the bone's start and 1 at its end; triangles (counter-clockwise seen from outside) index them.
/// Ring order: the bottom pole, side 0 from just above the pole up to the equator, side 1 from the equator up to
/// just below the top pole, the top pole.
pub fn unit_capsule(seg: u32, half: u32) -> (Vec<[f32; 4]>, Vec<u32>) {
    use std::f32::consts::{FRAC_PI_2, TAU};
    let mut v = vec![[0.0, 0.0, -1.0, 0.0]];
    let mut rings = 0u32;
    for (side, ks) in [(0.0f32, 1..half + 1), (1.0f32, 0..half)] {
        for k in ks {
            let th = if side == 0.0 { -FRAC_PI_2 + k as f32 * FRAC_PI_2 / half as f32 } else { k as f32 * FRAC_PI_2 / half as f32 };
            for s in 0..seg {
                let ph = s as f32 * TAU / seg as f32;
                v.push([th.cos() * ph.cos(), th.cos() * ph.sin(), th.sin(), side]);
            }
            rings += 1;
        }
    }
    v.push([0.0, 0.0, 1.0, 1.0]);
    let ring = |i: u32, s: u32| 1 + i * seg + s % seg;
    let top = 1 + rings * seg;
    let mut idx = Vec::new();
    for s in 0..seg {
        idx.extend_from_slice(&[0, ring(0, s + 1), ring(0, s)]);
        idx.extend_from_slice(&[ring(rings - 1, s), ring(rings - 1, s + 1), top]);
    }
    for i in 0..rings - 1 {
        for s in 0..seg {
            idx.extend_from_slice(&[ring(i, s), ring(i, s + 1), ring(i + 1, s + 1)]);
            idx.extend_from_slice(&[ring(i, s), ring(i + 1, s + 1), ring(i + 1, s)]);
        }
    }
    (v, idx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_template_is_a_closed_unit_surface() {
        let (seg, half) = (10, 4);
        let (v, idx) = unit_capsule(seg, half);
        assert_eq!(v.len() as u32, 2 + 2 * half * seg, "two poles and 2·half rings");
        assert_eq!(idx.len() as u32, 3 * 2 * seg * 2 * half, "two triangles per quad, one per pole fan segment");
        for p in &v {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!((r - 1.0).abs() < 1e-6, "unit directions: {p:?}");
            assert!(p[3] == 0.0 || p[3] == 1.0);
        }
        // Closed: every edge is shared by exactly two triangles.
        let mut edges = std::collections::HashMap::new();
        for t in idx.chunks_exact(3) {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        assert!(edges.values().all(|&n| n == 2), "open or non-manifold edges");
    }
}
