//! Real spherical harmonics of order 2: the lighting model of the paper's eq. (2) and the Lambertian shading
//! of eq. (7).
//!
//! Nine coefficients, flat index `l*l + l + m` (so `[Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22]`), with
//! the standard real normalisation (orthonormal on the unit sphere: ∫ Y_i Y_j dω = δ_ij). The shading uses
//! the clamped-cosine factors of Ramamoorthi & Hanrahan (2001, "An efficient representation for irradiance
//! environment maps", the paper's ref. \[51\]): by the Funk–Hecke theorem ∫ max(0, n·ω) Y_lm(ω) dω = Â_l Y_lm(n)
//! with Â_0 = π, Â_1 = 2π/3, Â_2 = π/4, so for a lighting of order ≤ 2 the shading below is the exact
//! irradiance, not an approximation.

use std::f64::consts::PI;

/// Number of real SH coefficients of order ≤ 2.
pub const SH_COUNT: usize = 9;

/// Normalisation of Y00: 1 / (2√π).
const K00: f64 = 0.282_094_791_773_878_14;
/// Normalisation of the order-1 functions: √3 / (2√π).
const K1: f64 = 0.488_602_511_902_919_9;
/// Normalisation of Y2-2, Y2-1, Y21: √15 / (2√π).
const K2: f64 = 1.092_548_430_592_079_2;
/// Normalisation of Y20: √5 / (4√π).
const K20: f64 = 0.315_391_565_252_520_05;
/// Normalisation of Y22: √15 / (4√π).
const K22: f64 = 0.546_274_215_296_039_6;

/// The clamped-cosine convolution factors per band, Â_0 = π, Â_1 = 2π/3, Â_2 = π/4.
pub const CLAMPED_COSINE: [f64; 3] = [PI, 2.0 * PI / 3.0, PI / 4.0];

/// The band `l` of each flat coefficient index.
pub const BAND_OF_INDEX: [usize; SH_COUNT] = [0, 1, 1, 1, 2, 2, 2, 2, 2];

/// The nine real SH basis values at a direction; `dir` is expected to be unit length (not renormalised, so
/// callers that differentiate through it see the plain polynomial).
pub fn sh_basis(dir: [f64; 3]) -> [f64; SH_COUNT] {
    let [x, y, z] = dir;
    [
        K00,
        K1 * y,
        K1 * z,
        K1 * x,
        K2 * x * y,
        K2 * y * z,
        K20 * (3.0 * z * z - 1.0),
        K2 * x * z,
        K22 * (x * x - y * y),
    ]
}

/// The clamped-cosine factor Â_l of each flat coefficient index, so `shading = Σ_i factor[i] L_i Y_i(n)`.
pub fn shading_factors() -> [f64; SH_COUNT] {
    BAND_OF_INDEX.map(|l| CLAMPED_COSINE[l])
}

/// Incoming radiance from direction `dir`: L(ω) = Σ L_lm Y_lm(ω) (paper eq. 2).
pub fn radiance(l: &[f64; SH_COUNT], dir: [f64; 3]) -> f64 {
    let y = sh_basis(dir);
    l.iter().zip(y.iter()).map(|(a, b)| a * b).sum()
}

/// Lambertian shading of a surface with unit normal `n`: s(n) = Σ Â_l L_lm Y_lm(n) (paper eq. 7), equal to
/// ∫ max(0, n·ω) L(ω) dω for a lighting of order ≤ 2.
///
/// A constant environment of radiance 1 (L_00 = 1/Y_00) shades every normal by π, the cosine's integral:
/// ```
/// use hlr_solver::sh::{sh_basis, shading};
/// let mut l = [0.0; 9];
/// l[0] = 1.0 / sh_basis([0.0, 0.0, 1.0])[0];
/// assert!((shading(&l, [0.6, 0.0, 0.8]) - std::f64::consts::PI).abs() < 1e-12);
/// ```
pub fn shading(l: &[f64; SH_COUNT], n: [f64; 3]) -> f64 {
    let y = sh_basis(n);
    let a = shading_factors();
    (0..SH_COUNT).map(|i| a[i] * l[i] * y[i]).sum()
}

/// `n` unit directions spread evenly over the whole sphere (Fibonacci lattice: equal-area bands in z, golden
/// angle in azimuth). Each stands for the solid angle 4π/n, so a mean over them is a sphere integral / 4π; the
/// non-negativity terms evaluate L and s on them (all directions, not only the mesh's normals, per DESIGN.md).
pub fn fibonacci_sphere(n: usize) -> Vec<[f64; 3]> {
    let golden_angle = PI * (3.0 - 5.0_f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden_angle * i as f64;
            [r * phi.cos(), r * phi.sin(), z]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    fn normalised(v: [f64; 3]) -> [f64; 3] {
        let n = dot(v, v).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    }

    #[test]
    fn constants_match_the_usual_tables() {
        let y = sh_basis([0.0, 0.0, 1.0]);
        assert!((y[0] - 0.282095).abs() < 1e-6);
        assert!((y[2] - 0.488603).abs() < 1e-6);
        assert!((y[6] - 2.0 * 0.315392).abs() < 1e-6);
        let y = sh_basis([1.0, 0.0, 0.0]);
        assert!((y[3] - 0.488603).abs() < 1e-6);
        assert!((y[8] - 0.546274).abs() < 1e-6);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let y = sh_basis([s, s, 0.0]);
        assert!((y[4] - 1.092548 * 0.5).abs() < 1e-6);
        assert!((y[1] - 0.488603 * s).abs() < 1e-6);
    }

    #[test]
    fn fibonacci_directions_are_unit_and_cover_the_sphere() {
        let d = fibonacci_sphere(1000);
        assert_eq!(d.len(), 1000);
        let mut mean = [0.0; 3];
        for v in &d {
            assert!((dot(*v, *v) - 1.0).abs() < 1e-12);
            for k in 0..3 {
                mean[k] += v[k] / 1000.0;
            }
        }
        // Evenly spread: the centroid sits near the origin, and both poles are reached.
        assert!(dot(mean, mean).sqrt() < 1e-2, "centroid {mean:?}");
        assert!(d.iter().any(|v| v[2] > 0.99) && d.iter().any(|v| v[2] < -0.99));
        assert!(fibonacci_sphere(0).is_empty());
        assert_eq!(fibonacci_sphere(1), vec![[1.0, 0.0, 0.0]]);
    }

    #[test]
    fn basis_is_orthonormal_by_quadrature() {
        let n = 20_000;
        let w = 4.0 * PI / n as f64;
        let mut gram = [[0.0; SH_COUNT]; SH_COUNT];
        for d in fibonacci_sphere(n) {
            let y = sh_basis(d);
            for i in 0..SH_COUNT {
                for j in 0..SH_COUNT {
                    gram[i][j] += w * y[i] * y[j];
                }
            }
        }
        for (i, row) in gram.iter().enumerate() {
            for (j, g) in row.iter().enumerate() {
                let expect = if i == j { 1.0 } else { 0.0 };
                assert!((g - expect).abs() < 1e-3, "<Y{i},Y{j}> = {g}");
            }
        }
    }

    #[test]
    fn constant_environment_shades_to_pi_y00() {
        let mut l = [0.0; SH_COUNT];
        l[0] = 1.0;
        for n in fibonacci_sphere(50) {
            assert!((shading(&l, n) - PI * K00).abs() < 1e-12);
            assert!((radiance(&l, n) - K00).abs() < 1e-12);
        }
        // A uniform radiance of 1 (L00 = 1/Y00) gives the classic irradiance π.
        l[0] = 1.0 / K00;
        assert!((shading(&l, [0.0, 0.0, 1.0]) - PI).abs() < 1e-12);
    }

    /// ∫ max(0, n·ω) L(ω) dω by Fibonacci quadrature.
    fn numeric_shading(l: &[f64; SH_COUNT], n: [f64; 3], dirs: &[[f64; 3]]) -> f64 {
        let w = 4.0 * PI / dirs.len() as f64;
        dirs.iter()
            .map(|&d| w * dot(n, d).max(0.0) * radiance(l, d))
            .sum()
    }

    #[test]
    fn each_basis_function_obeys_funk_hecke() {
        let dirs = fibonacci_sphere(40_000);
        let n = normalised([0.3, -0.5, 0.8]);
        for i in 0..SH_COUNT {
            let mut l = [0.0; SH_COUNT];
            l[i] = 1.0;
            let got = shading(&l, n);
            let num = numeric_shading(&l, n, &dirs);
            assert!(
                (got - num).abs() < 2e-4,
                "Y{i}: closed form {got}, numeric {num}"
            );
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Ramamoorthi–Hanrahan: for lighting of order ≤ 2 the 9-term shading is the exact irradiance. The
        /// only error left is the quadrature's (the kink of max(0, cos) on a 40k-point lattice: ~1e-4 per unit
        /// coefficient), so the tolerance scales with the coefficients' size.
        #[test]
        fn shading_equals_the_clamped_cosine_integral(
            l in proptest::array::uniform9(-1.0f64..1.0),
            n in proptest::array::uniform3(-1.0f64..1.0),
        ) {
            prop_assume!(dot(n, n) > 1e-3);
            let n = normalised(n);
            let dirs = fibonacci_sphere(40_000);
            let scale: f64 = l.iter().map(|c| c.abs()).sum();
            let got = shading(&l, n);
            let num = numeric_shading(&l, n, &dirs);
            prop_assert!((got - num).abs() < 2e-4 * scale.max(1.0), "closed {got} numeric {num}");
        }
    }

    #[test]
    fn band_four_lighting_is_outside_the_model() {
        // The clamped cosine's own expansion does not stop at band 2: Â_3 = 0 but Â_4 = -π/24. A band-4
        // lighting therefore has a non-zero true irradiance that the 9-term model cannot represent, which is
        // why the exactness above holds only for lighting of order ≤ 2 (the test checks Â_4 numerically).
        let dirs = fibonacci_sphere(40_000);
        // Zonal Y40 up to normalisation: (35 z^4 - 30 z^2 + 3) / 8.
        let w = 4.0 * PI / dirs.len() as f64;
        let n = [0.0, 0.0, 1.0];
        let irr: f64 = dirs
            .iter()
            .map(|&d| {
                let z = d[2];
                w * dot(n, d).max(0.0) * (35.0 * z.powi(4) - 30.0 * z * z + 3.0) / 8.0
            })
            .sum();
        // Funk–Hecke: Â_4 · P4(1) with Â_4 = 2π · (-1/48) = -π/24.
        assert!((irr + PI / 24.0).abs() < 1e-3, "band-4 irradiance {irr}");
    }
}
