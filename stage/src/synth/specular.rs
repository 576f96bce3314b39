//! The renderer's specular reflection: a Cook-Torrance microfacet lobe with the GGX (Trowbridge-Reitz)
//! distribution, the separable Smith masking-shadowing term and Schlick's Fresnel, in the form of Walter
//! et al. 2007, "Microfacet models for refraction through rough surfaces".
//!
//! It is deliberately NOT the solver's model (a mirror lookup of the SH environment, or one free scalar per
//! pixel): the lobe has a width, varies with roughness and strength over the face, and brightens at
//! grazing angles, so a test on these images shows whether the method copes with real reflection.
//! Its colour is the light's (dichromatic: the interface reflects the illuminant's spectrum unchanged).

use super::skin::SpecularParams;
use super::vec3::{add, dot, normalize_or};

/// GGX normal distribution D(h) for `n_dot_h` = cos θ_h and roughness α:
/// `α² / (π ((n·h)² (α² − 1) + 1)²)`; zero for back-facing microfacets. ∫ D (n·h) dω = 1.
pub fn ggx_ndf(n_dot_h: f64, alpha: f64) -> f64 {
    if n_dot_h <= 0.0 {
        return 0.0;
    }
    let a2 = alpha * alpha;
    let d = n_dot_h * n_dot_h * (a2 - 1.0) + 1.0;
    a2 / (std::f64::consts::PI * d * d)
}

/// Smith's masking term for GGX, one direction: `2 (n·x) / ((n·x) + √(α² + (1 − α²)(n·x)²))`.
pub fn smith_g1(n_dot_x: f64, alpha: f64) -> f64 {
    if n_dot_x <= 0.0 {
        return 0.0;
    }
    let a2 = alpha * alpha;
    2.0 * n_dot_x / (n_dot_x + (a2 + (1.0 - a2) * n_dot_x * n_dot_x).sqrt())
}

/// Schlick's Fresnel approximation `F0 + (1 − F0)(1 − v·h)⁵`.
pub fn schlick_fresnel(f0: f64, v_dot_h: f64) -> f64 {
    let m = (1.0 - v_dot_h.clamp(0.0, 1.0)).powi(5);
    f0 + (1.0 - f0) * m
}

/// Roughness of a lobe widened by a light of angular radius `angular_radius` (radians): the half vector
/// wanders by up to half the source's radius, so `α' = √(α² + (r/2)²)`. A GGX lobe of α' stays
/// normalised, so the reflected energy is unchanged, only spread (a "roughness widening" area-light
/// approximation, good for small sources).
pub fn widened_alpha(alpha: f64, angular_radius: f64) -> f64 {
    (alpha * alpha + 0.25 * angular_radius * angular_radius)
        .sqrt()
        .min(1.0)
}

/// Specular BRDF value `strength · D G F / (4 (n·l)(n·v))` for unit normal `n`, unit direction to the
/// viewer `v` and to the light `l`; zero when either lies below the surface.
pub fn specular_brdf(n: [f64; 3], v: [f64; 3], l: [f64; 3], p: &SpecularParams, alpha: f64) -> f64 {
    let n_dot_l = dot(n, l);
    let n_dot_v = dot(n, v);
    if n_dot_l <= 0.0 || n_dot_v <= 0.0 {
        return 0.0;
    }
    let h = normalize_or(add(v, l), n);
    let d = ggx_ndf(dot(n, h), alpha);
    let g = smith_g1(n_dot_l, alpha) * smith_g1(n_dot_v, alpha);
    let f = schlick_fresnel(p.f0, dot(v, h));
    p.strength * d * g * f / (4.0 * n_dot_l * n_dot_v)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;

    /// ∫ over the hemisphere of D(h) cos θ_h dω, by the midpoint rule in (cos θ, φ) — D is isotropic, so
    /// dω = d(cos θ) dφ gives 2π ∫₀¹ D(μ) μ dμ; a fine grid near μ = 1 where sharp lobes live.
    fn ndf_integral(alpha: f64) -> f64 {
        let n = 400_000;
        let mut sum = 0.0;
        for i in 0..n {
            // Substitution μ = 1 − t², dense near μ = 1.
            let t = (i as f64 + 0.5) / n as f64;
            let mu = 1.0 - t * t;
            sum += ggx_ndf(mu, alpha) * mu * 2.0 * t / n as f64;
        }
        2.0 * std::f64::consts::PI * sum
    }

    #[test]
    fn ggx_is_normalised() {
        for alpha in [0.05, 0.13, 0.3, 0.6, 1.0] {
            let i = ndf_integral(alpha);
            assert!((i - 1.0).abs() < 1e-3, "alpha {alpha}: {i}");
        }
    }

    #[test]
    fn ggx_is_normalised_by_direction_sampling() {
        // The same integral over explicit directions of the hemisphere (θ, φ grid, dω = sin θ dθ dφ).
        let alpha = 0.3;
        let (nt, np) = (2000, 64);
        let mut sum = 0.0;
        for i in 0..nt {
            let theta = (i as f64 + 0.5) / nt as f64 * std::f64::consts::FRAC_PI_2;
            for j in 0..np {
                let phi = (j as f64 + 0.5) / np as f64 * std::f64::consts::TAU;
                let h = [
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                ];
                let d_omega = theta.sin()
                    * (std::f64::consts::FRAC_PI_2 / nt as f64)
                    * (std::f64::consts::TAU / np as f64);
                sum += ggx_ndf(h[2], alpha) * h[2] * d_omega;
            }
        }
        assert!((sum - 1.0).abs() < 2e-3, "{sum}");
    }

    #[test]
    fn smith_and_fresnel_limits() {
        assert!((smith_g1(1.0, 0.5) - 1.0).abs() < 1e-12);
        assert!(smith_g1(0.1, 0.5) < smith_g1(0.5, 0.5));
        assert_eq!(smith_g1(-0.2, 0.5), 0.0);
        assert!((schlick_fresnel(0.028, 1.0) - 0.028).abs() < 1e-12);
        assert!((schlick_fresnel(0.028, 0.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn brdf_peaks_at_the_mirror_direction_and_is_reciprocal() {
        let p = SpecularParams {
            alpha: 0.2,
            strength: 1.0,
            f0: 0.028,
        };
        let n = [0.0, 0.0, 1.0];
        let l = normalize_or([0.5, 0.0, 1.0], n);
        let mirror = [-l[0], -l[1], l[2]];
        let off = normalize_or([-0.1, 0.2, 1.0], n);
        let peak = specular_brdf(n, mirror, l, &p, p.alpha);
        assert!(peak > specular_brdf(n, off, l, &p, p.alpha));
        assert!(
            (specular_brdf(n, off, l, &p, p.alpha) - specular_brdf(n, l, off, &p, p.alpha)).abs()
                < 1e-12
        );
        assert_eq!(specular_brdf(n, [0.0, 0.0, -1.0], l, &p, p.alpha), 0.0);
        // A wider source lowers and spreads the peak.
        let wide = widened_alpha(p.alpha, 0.2);
        assert!(wide > p.alpha && specular_brdf(n, mirror, l, &p, wide) < peak);
    }
}
