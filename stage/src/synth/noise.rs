//! Deterministic solid noise on a hashed integer lattice: gradient noise, its fractal sum, and cellular
//! spots. Textures and mesh perturbations are functions of the 3-D point in the head frame (metres), so
//! they need no UV map and look the same from every view.

use super::rng::{hash3, mix64, unit_from_hash};

/// The 12 edge directions of a cube: Perlin's improved-noise gradient set.
const GRADIENTS: [[f64; 3]; 12] = [
    [1.0, 1.0, 0.0],
    [-1.0, 1.0, 0.0],
    [1.0, -1.0, 0.0],
    [-1.0, -1.0, 0.0],
    [1.0, 0.0, 1.0],
    [-1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0],
    [-1.0, 0.0, -1.0],
    [0.0, 1.0, 1.0],
    [0.0, -1.0, 1.0],
    [0.0, 1.0, -1.0],
    [0.0, -1.0, -1.0],
];

/// Perlin's quintic fade `6t⁵ − 15t⁴ + 10t³` (C² continuous, so shading from it has no creases).
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Gradient noise at `p` (lattice spacing 1), roughly in [−1, 1], zero at lattice points, mean ≈ 0.
pub fn gradient_noise(seed: u64, p: [f64; 3]) -> f64 {
    let cell = [p[0].floor(), p[1].floor(), p[2].floor()];
    let f = [p[0] - cell[0], p[1] - cell[1], p[2] - cell[2]];
    let c = [cell[0] as i64, cell[1] as i64, cell[2] as i64];
    let mut corner = [0.0f64; 8];
    for (i, v) in corner.iter_mut().enumerate() {
        let (dx, dy, dz) = ((i & 1) as i64, ((i >> 1) & 1) as i64, ((i >> 2) & 1) as i64);
        let g = GRADIENTS[(hash3(seed, c[0] + dx, c[1] + dy, c[2] + dz) % 12) as usize];
        *v = g[0] * (f[0] - dx as f64) + g[1] * (f[1] - dy as f64) + g[2] * (f[2] - dz as f64);
    }
    let (u, v, w) = (fade(f[0]), fade(f[1]), fade(f[2]));
    let lx = |a: f64, b: f64| a + u * (b - a);
    let x00 = lx(corner[0], corner[1]);
    let x10 = lx(corner[2], corner[3]);
    let x01 = lx(corner[4], corner[5]);
    let x11 = lx(corner[6], corner[7]);
    let y0 = x00 + v * (x10 - x00);
    let y1 = x01 + v * (x11 - x01);
    y0 + w * (y1 - y0)
}

/// RMS of a three-octave [`fbm`] over space (measured 0.184 over 20k points), to scale it to unit RMS.
pub const FBM3_RMS: f64 = 0.184;

/// Fractal sum of `octaves` gradient-noise layers at feature size `scale` (metres), each twice as fine and
/// half as strong, normalised so the result stays roughly in [−1, 1].
pub fn fbm(seed: u64, p: [f64; 3], scale: f64, octaves: u32) -> f64 {
    let mut sum = 0.0;
    let mut amp = 1.0;
    let mut total = 0.0;
    let mut freq = 1.0 / scale;
    for o in 0..octaves {
        let s = mix64(seed ^ u64::from(o).wrapping_mul(0xA24B_AED4_963E_E407));
        sum += amp * gradient_noise(s, [p[0] * freq, p[1] * freq, p[2] * freq]);
        total += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / total
}

/// Cellular spots: each lattice cell of size `cell` (metres) holds, with probability `density`, one round
/// spot at a random place with a radius in `[r_min, r_max]`; the value is the strongest spot's coverage
/// at `p` (1 at its centre, a smooth falloff to 0 at its rim). For freckles and pores.
pub fn spots(seed: u64, p: [f64; 3], cell: f64, density: f64, r_min: f64, r_max: f64) -> f64 {
    let q = [p[0] / cell, p[1] / cell, p[2] / cell];
    let base = [
        q[0].floor() as i64,
        q[1].floor() as i64,
        q[2].floor() as i64,
    ];
    let mut best = 0.0f64;
    for dz in -1..=1 {
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (cx, cy, cz) = (base[0] + dx, base[1] + dy, base[2] + dz);
                let h = hash3(seed, cx, cy, cz);
                if unit_from_hash(h) >= density {
                    continue;
                }
                let h1 = mix64(h ^ 1);
                let h2 = mix64(h ^ 2);
                let h3 = mix64(h ^ 3);
                let h4 = mix64(h ^ 4);
                let centre = [
                    (cx as f64 + unit_from_hash(h1)) * cell,
                    (cy as f64 + unit_from_hash(h2)) * cell,
                    (cz as f64 + unit_from_hash(h3)) * cell,
                ];
                let r = r_min + (r_max - r_min) * unit_from_hash(h4);
                let d2 = (p[0] - centre[0]).powi(2)
                    + (p[1] - centre[1]).powi(2)
                    + (p[2] - centre[2]).powi(2);
                let t = 1.0 - d2.sqrt() / r;
                if t > 0.0 {
                    // Smoothstep of the radial coverage.
                    best = best.max(t * t * (3.0 - 2.0 * t));
                }
            }
        }
    }
    best
}

/// Hermite smoothstep of `x` between `e0` and `e1`, clamped to [0, 1].
pub fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn gradient_noise_is_bounded_continuous_and_zero_mean() {
        let mut sum = 0.0;
        let n = 4000;
        for i in 0..n {
            let p = [i as f64 * 0.173, i as f64 * 0.071, i as f64 * 0.031];
            let v = gradient_noise(5, p);
            assert!(v.abs() <= 1.5, "{v}");
            let w = gradient_noise(5, [p[0] + 1e-6, p[1], p[2]]);
            assert!((v - w).abs() < 1e-4);
            sum += v;
        }
        assert!((sum / n as f64).abs() < 0.05);
        assert_eq!(gradient_noise(5, [2.0, 3.0, -1.0]), 0.0);
        assert_ne!(
            gradient_noise(5, [0.5, 0.5, 0.5]),
            gradient_noise(6, [0.5, 0.5, 0.5])
        );
    }

    #[test]
    fn fbm3_rms_is_as_documented() {
        let n = 20000;
        let ms = (0..n)
            .map(|i| {
                fbm(
                    11,
                    [i as f64 * 0.0071, (i % 37) as f64 * 0.013, 0.2],
                    0.03,
                    3,
                )
                .powi(2)
            })
            .sum::<f64>()
            / n as f64;
        assert!((ms.sqrt() / FBM3_RMS - 1.0).abs() < 0.15, "{}", ms.sqrt());
    }

    #[test]
    fn spots_cover_about_the_expected_share() {
        // density 0.5, radius 0.2..0.3 of a cell: expected coverage of the 3-D volume is small but nonzero.
        let mut hit = 0;
        let n = 20000;
        for i in 0..n {
            let p = [
                i as f64 * 0.0137,
                (i % 97) as f64 * 0.0291,
                (i % 13) as f64 * 0.051,
            ];
            let s = spots(9, p, 0.1, 0.5, 0.02, 0.03);
            assert!((0.0..=1.0).contains(&s));
            if s > 0.0 {
                hit += 1;
            }
        }
        let share = hit as f64 / n as f64;
        assert!(share > 0.01 && share < 0.2, "{share}");
    }
}
