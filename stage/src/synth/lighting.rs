//! Studio lighting of the synthetic capture: an order-2 spherical-harmonic environment times one RGB
//! chromaticity (the solver's model of the ambient light), plus 1-3 directional "area" lights of the same
//! chromaticity that make the highlights. Diffuse irradiance is the SH shading of Ramamoorthi and
//! Hanrahan 2001 (`s(n) = Σ Â_l L_lm Y_lm(n)`, Â = π, 2π/3, π/4) plus `E_i max(0, n·l_i)` per light;
//! no shadows (the lights are broad and in front, and the face is mostly convex).
//!
//! SH basis (real, orthonormal over the sphere), order `l² + l + m`:
//! `Y00 = 0.282095`, `Y1,-1 = 0.488603 y`, `Y10 = 0.488603 z`, `Y11 = 0.488603 x`,
//! `Y2,-2 = 1.092548 xy`, `Y2,-1 = 1.092548 yz`, `Y20 = 0.315392 (3z² − 1)`, `Y21 = 1.092548 xz`,
//! `Y22 = 0.546274 (x² − y²)`, with (x, y, z) in the head frame (y up, z out of the face).

use super::rng::{derive_seed, SplitMix64};
use super::vec3::{dot, normalize_or};

/// Â_l of the clamped-cosine kernel for bands 0, 1, 2 (Ramamoorthi and Hanrahan 2001), and the band of each of the
/// 9 coefficients: the solver's, so that the synthetic SH environment means what the solver's lighting means.
pub use hlr_solver::sh::{BAND_OF_INDEX as SH_BAND, CLAMPED_COSINE as SH_BAND_FACTORS};

/// The 9 real SH basis functions of bands 0-2 at unit direction `d` (order in the module doc).
pub fn sh9(d: [f64; 3]) -> [f64; 9] {
    // The same real basis, order and normalisation the solver uses (the synthetic environment is an SH
    // environment; the renderer's specular lobe, not the lighting, is what differs from the solver's model).
    hlr_solver::sh::sh_basis(d)
}

/// Scale `c` to unit length; an error for a negative, non-finite or zero colour.
pub fn normalized_chromaticity(c: [f64; 3]) -> Result<[f64; 3], String> {
    if c.iter().any(|v| !v.is_finite() || *v < 0.0) {
        return Err(format!(
            "chromaticity {c:?} must be finite and non-negative"
        ));
    }
    let n = dot(c, c).sqrt();
    if n <= 0.0 {
        return Err("chromaticity (0, 0, 0) has no colour".to_string());
    }
    Ok([c[0] / n, c[1] / n, c[2] / n])
}

/// A named chromaticity — `warm` (tungsten-like, about 3200 K), `cool` (overcast daylight, about
/// 7500 K), `white` — or `R,G,B` in linear units; normalised to ‖C‖ = 1.
pub fn chromaticity_from_name(name: &str) -> Result<[f64; 3], String> {
    match name.trim().to_ascii_lowercase().as_str() {
        "warm" => normalized_chromaticity([1.0, 0.78, 0.56]),
        "cool" => normalized_chromaticity([0.80, 0.90, 1.0]),
        "white" => normalized_chromaticity([1.0, 1.0, 1.0]),
        other => {
            let parts: Vec<&str> = other.split(',').map(str::trim).collect();
            if parts.len() != 3 {
                return Err(format!(
                    "chromaticity '{name}' is neither warm, cool, white nor R,G,B"
                ));
            }
            let mut c = [0.0; 3];
            for (v, s) in c.iter_mut().zip(&parts) {
                *v = s
                    .parse::<f64>()
                    .map_err(|e| format!("chromaticity '{name}': '{s}' is not a number ({e})"))?;
            }
            normalized_chromaticity(c)
        }
    }
}

/// A distant light seen as a small disc: it lights every point from one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectionalLight {
    /// Unit direction from the surface towards the light, head frame.
    pub direction: [f64; 3],
    /// Irradiance on a surface facing it (scalar; the colour is the scene's chromaticity).
    pub irradiance: f64,
    /// Angular radius of the source (radians), which widens the highlight (softbox ≈ 0.1-0.2).
    pub angular_radius: f64,
}

/// The whole lighting of a capture.
#[derive(Debug, Clone, PartialEq)]
pub struct Lighting {
    /// Environment radiance SH coefficients L_lm (scalar; times `chroma`).
    pub sh: [f64; 9],
    /// Unit RGB chromaticity C shared by the environment and the lights.
    pub chroma: [f64; 3],
    /// The lights that cause the highlights.
    pub lights: Vec<DirectionalLight>,
}

/// Unit direction at `yaw` (about +y, from +z towards +x) and `elevation` (towards +y), degrees.
pub fn direction_from_angles(yaw_deg: f64, elevation_deg: f64) -> [f64; 3] {
    let (y, e) = (yaw_deg.to_radians(), elevation_deg.to_radians());
    [y.sin() * e.cos(), e.sin(), y.cos() * e.cos()]
}

impl Lighting {
    /// A studio set-up for `seed`: a soft ambient environment brighter above and in front, a key light
    /// (softbox, 15-35° to one side, 30-45° up, so its mirror points fall on the forehead and nose), and
    /// `lights − 1` (0-2 more) weaker ones: a fill on the other side, a top light. Irradiances are chosen
    /// so the diffuse peaks around 0.6-0.7 (linear, brightest channel) and the oily T-zone's highlights
    /// clip in 8 bits (a few tenths of a per cent of the face's surface samples over all views).
    pub fn studio(seed: u64, chroma: [f64; 3], lights: usize) -> Self {
        let mut rng = SplitMix64::new(derive_seed(seed, 0x4C49_4748));
        let mut j = |a: f64, b: f64| rng.uniform(a, b);
        // Environment: positive everywhere (checked in tests), ambient with a vertical and a frontal slope.
        let sh = [
            1.00 * j(0.9, 1.1),
            0.20 * j(0.8, 1.2),
            0.15 * j(0.8, 1.2),
            0.04 * j(-1.0, 1.0),
            0.02 * j(-1.0, 1.0),
            0.03 * j(-1.0, 1.0),
            -0.03 * j(0.5, 1.5),
            0.02 * j(-1.0, 1.0),
            0.02 * j(-1.0, 1.0),
        ];
        let side = if j(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        let mut list = vec![DirectionalLight {
            direction: direction_from_angles(side * j(15.0, 35.0), j(30.0, 45.0)),
            irradiance: 2.6 * j(0.9, 1.1),
            angular_radius: j(0.06, 0.12),
        }];
        if lights >= 2 {
            list.push(DirectionalLight {
                direction: direction_from_angles(-side * j(35.0, 60.0), j(0.0, 15.0)),
                irradiance: 1.2 * j(0.8, 1.2),
                angular_radius: j(0.15, 0.25),
            });
        }
        if lights >= 3 {
            list.push(DirectionalLight {
                direction: direction_from_angles(j(-10.0, 10.0), j(55.0, 75.0)),
                irradiance: 0.9 * j(0.8, 1.2),
                angular_radius: j(0.1, 0.2),
            });
        }
        for l in &mut list {
            l.direction = normalize_or(l.direction, [0.0, 0.0, 1.0]);
        }
        Self {
            sh,
            chroma,
            lights: list,
        }
    }

    /// Environment radiance L(ω) = Σ L_lm Y_lm(ω) (scalar; times `chroma` for RGB).
    #[allow(dead_code)] // used by the tests, kept as part of the generator's vocabulary
    pub fn sh_radiance(&self, dir: [f64; 3]) -> f64 {
        sh9(dir).iter().zip(&self.sh).map(|(y, l)| y * l).sum()
    }

    /// Environment irradiance s(n) = Σ Â_l L_lm Y_lm(n) (the solver's shading, scalar).
    pub fn sh_irradiance(&self, n: [f64; 3]) -> f64 {
        sh9(n)
            .iter()
            .zip(&self.sh)
            .zip(SH_BAND)
            .map(|((y, l), b)| SH_BAND_FACTORS[b] * l * y)
            .sum()
    }

    /// Total irradiance at normal `n`: the environment's plus each light's `E_i max(0, n·l_i)` (scalar).
    pub fn irradiance(&self, n: [f64; 3]) -> f64 {
        self.sh_irradiance(n)
            + self
                .lights
                .iter()
                .map(|l| l.irradiance * dot(n, l.direction).max(0.0))
                .sum::<f64>()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn fibonacci(n: usize) -> Vec<[f64; 3]> {
        let golden = std::f64::consts::PI * (3.0 - 5.0f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let a = golden * i as f64;
                [r * a.cos(), z, r * a.sin()]
            })
            .collect()
    }

    #[test]
    fn chromaticities_are_unit_and_parsed() {
        for name in ["warm", "cool", "white", "1,0.5,0.25", " 3, 4 ,0 "] {
            let c = chromaticity_from_name(name).unwrap();
            assert!((dot(c, c) - 1.0).abs() < 1e-12, "{name}");
            assert!(c.iter().all(|v| *v >= 0.0));
        }
        assert_eq!(chromaticity_from_name("3,4,0").unwrap(), [0.6, 0.8, 0.0]);
        let warm = chromaticity_from_name("warm").unwrap();
        assert!(warm[0] > warm[2]);
        let cool = chromaticity_from_name("cool").unwrap();
        assert!(cool[2] > cool[0]);
        for bad in ["", "red", "1,2", "1,-1,1", "0,0,0", "1,x,1", "nan,1,1"] {
            assert!(chromaticity_from_name(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn sh9_is_orthonormal() {
        let dirs = fibonacci(20000);
        let w = 4.0 * std::f64::consts::PI / dirs.len() as f64;
        let mut gram = [[0.0; 9]; 9];
        for d in &dirs {
            let y = sh9(*d);
            for i in 0..9 {
                for j in 0..9 {
                    gram[i][j] += w * y[i] * y[j];
                }
            }
        }
        for (i, row) in gram.iter().enumerate() {
            for (j, g) in row.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((g - want).abs() < 2e-3, "{i} {j} {g}");
            }
        }
    }

    #[test]
    fn sh_irradiance_is_the_clamped_cosine_integral() {
        // s(n) should equal ∫ L(ω) max(0, n·ω) dω for a band-limited L.
        let light = Lighting::studio(3, [1.0, 0.0, 0.0], 1);
        let dirs = fibonacci(40000);
        let w = 4.0 * std::f64::consts::PI / dirs.len() as f64;
        for n in [[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, -1.0, 0.0]] {
            let num: f64 = dirs
                .iter()
                .map(|d| w * light.sh_radiance(*d) * dot(n, *d).max(0.0))
                .sum();
            let s = light.sh_irradiance(n);
            assert!((num - s).abs() < 2e-3 * s.abs().max(1.0), "{num} vs {s}");
        }
    }

    #[test]
    fn studio_environment_is_positive_and_lights_are_unit() {
        for seed in 0..20 {
            let l = Lighting::studio(seed, chromaticity_from_name("warm").unwrap(), 3);
            assert_eq!(l.lights.len(), 3);
            for d in fibonacci(2000) {
                assert!(l.sh_radiance(d) > 0.0, "seed {seed} {d:?}");
                assert!(l.sh_irradiance(d) > 0.0);
            }
            for light in &l.lights {
                assert!((dot(light.direction, light.direction) - 1.0).abs() < 1e-12);
                assert!(light.direction[2] > 0.0, "lights are in front of the face");
            }
            assert_eq!(l, Lighting::studio(seed, l.chroma, 3));
        }
        assert_eq!(Lighting::studio(1, [1.0, 0.0, 0.0], 1).lights.len(), 1);
    }
}
