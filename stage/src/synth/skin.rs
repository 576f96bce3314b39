//! Skin appearance as solid textures over the head frame: albedo with detail at several scales (tone,
//! blotches, mottling, freckles, pores finer than the rough mesh), redder lips, darker brows, and the
//! specular parameters (oily, smooth T-zone; rougher cheeks). Deterministic for a seed.
//!
//! Scales, against a 600×800 view of the head (about 0.3 mm per pixel): blotches 25 mm, mottling 6 mm,
//! pigment spots in 5 mm cells (1.2-2.2 mm radius), freckles in 2 mm cells (0.5-1.3 mm radius, a few
//! pixels: what SIFT picks up), pores in 0.8 mm cells (0.12-0.25 mm radius, about a pixel) and a 0.4 mm
//! grain, all far finer than the rough mesh's 2.5-3 mm edges, as the design requires.
//!
//! The contrast is set for feature matching: COLMAP 3.8's CPU SIFT finds about 2400 features per
//! 600×800 view (1300 at 450×600; measured by `tests/test_synth.py`), where the milder first version of
//! this texture gave under 200 — too few for the photogrammetry a real face's pores and blemishes allow
//! at higher resolutions.

use super::head::FaceLayout;
use super::noise::{fbm, gradient_noise, spots, FBM3_RMS};
use super::rng::{derive_seed, SplitMix64};
use super::vec3::{lerp, normalize_or, scale, sub};

/// Microfacet parameters of one surface point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpecularParams {
    /// GGX roughness α (the NDF's width, α = perceptual roughness²).
    pub alpha: f64,
    /// Multiplier of the specular lobe (oil film, sweat).
    pub strength: f64,
    /// Fresnel reflectance at normal incidence (skin ≈ 0.028, refractive index ≈ 1.4).
    pub f0: f64,
}

/// Everything the shader needs about a surface point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceMaterial {
    /// Diffuse albedo, linear RGB in [0, 1].
    pub albedo: [f64; 3],
    /// Specular lobe parameters.
    pub specular: SpecularParams,
}

/// Fresnel reflectance of skin at normal incidence: ((n − 1)/(n + 1))² with n ≈ 1.4 (Donner and Jensen).
pub const SKIN_F0: f64 = 0.028;

/// The skin of one synthetic subject.
#[derive(Debug, Clone, PartialEq)]
pub struct Skin {
    seed: u64,
    layout: FaceLayout,
    /// Base skin tone, linear RGB.
    pub tone: [f64; 3],
    /// Share of freckle cells holding a freckle (before the low-frequency modulation).
    pub freckle_density: f64,
    /// How the specular lobe departs from the regional map (`hlr synth --specular-scale`, `--roughness`,
    /// `--f0`).
    pub lobe: LobeOverride,
}

/// `hlr synth`'s changes to the skin's specular lobe; the default changes nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LobeOverride {
    /// Multiplier of the strength everywhere (0: matte skin).
    pub strength_scale: f64,
    /// The roughness α as a range `[lo, hi]`: the regional map rescaled into it, `None` keeps the map.
    pub roughness: Option<[f64; 2]>,
    /// Fresnel reflectance at normal incidence.
    pub f0: f64,
}

impl Default for LobeOverride {
    fn default() -> Self {
        Self {
            strength_scale: 1.0,
            roughness: None,
            f0: SKIN_F0,
        }
    }
}

/// The regional map's roughness at the T-zone and at the cheeks: what `LobeOverride::roughness` maps to its
/// `lo` and `hi` (rougher points, the brows, clamp to `hi`).
const MAP_ALPHA_SMOOTH: f64 = 0.11;
const MAP_ALPHA_ROUGH: f64 = 0.40;

impl Skin {
    /// Skin for `seed` on a head with `layout`: a light-to-medium tone, seeded freckle density.
    pub fn new(seed: u64, layout: &FaceLayout) -> Self {
        let mut rng = SplitMix64::new(derive_seed(seed, 0x534B_494E));
        let light = rng.uniform(0.0, 1.0);
        // Linear albedo of skin between fair and medium (about sRGB (224,172,150) to (180,122,95)).
        let tone = lerp([0.75, 0.42, 0.31], [0.46, 0.20, 0.12], light);
        Self {
            seed,
            layout: layout.clone(),
            tone,
            freckle_density: rng.uniform(0.55, 0.8),
            lobe: LobeOverride::default(),
        }
    }

    /// The same skin with the specular lobe changed by `lobe`.
    pub fn with_lobe(mut self, lobe: LobeOverride) -> Self {
        self.lobe = lobe;
        self
    }

    fn layer(&self, k: u64) -> u64 {
        derive_seed(self.seed, k)
    }

    /// Diffuse albedo at head-frame point `p`, linear RGB.
    pub fn albedo(&self, p: [f64; 3]) -> [f64; 3] {
        let t = self.tone;
        // Blotches: redness varying slowly.
        let blotch = fbm(self.layer(1), p, 0.025, 3) / FBM3_RMS;
        let mut a = [
            t[0] * (1.0 + 0.04 * blotch),
            t[1] * (1.0 - 0.03 * blotch),
            t[2] * (1.0 - 0.04 * blotch),
        ];
        // Mottling: brightness.
        let mottle = fbm(self.layer(2), p, 0.006, 3) / FBM3_RMS;
        a = scale(a, (1.0 + 0.14 * mottle).max(0.5));
        // Freckles, denser where a low-frequency field says so (nose and cheeks in real faces; random here).
        let patch = 0.5 + 0.5 * gradient_noise(self.layer(3), scale(p, 1.0 / 0.04));
        let density = (self.freckle_density * (0.4 + 1.2 * patch)).clamp(0.0, 1.0);
        let freckle = spots(self.layer(4), p, 0.002, density, 0.0005, 0.0013);
        a = lerp(a, [a[0] * 0.45, a[1] * 0.33, a[2] * 0.28], 0.9 * freckle);
        // Larger, fainter pigment spots.
        let spot = spots(self.layer(9), p, 0.005, 0.5, 0.0012, 0.0022);
        a = lerp(a, [a[0] * 0.7, a[1] * 0.6, a[2] * 0.55], 0.6 * spot);
        // Pores: small darker pits, and a fine grain.
        let pore = spots(self.layer(5), p, 0.0008, 0.7, 0.00012, 0.00025);
        let grain = gradient_noise(self.layer(6), scale(p, 1.0 / 0.0004));
        a = scale(a, (1.0 - 0.22 * pore) * (1.0 + 0.05 * grain));
        // Lips: redder and a little darker.
        let lips = self.layout.lips_weight(p);
        if lips > 1e-4 {
            let lip = [t[0] * 0.85, t[1] * 0.38, t[2] * 0.42];
            a = lerp(a, lip, 0.9 * lips);
        }
        // Brows: dark hair in strands (noise stretched along x).
        let brow = self.layout.brow_weight(p);
        if brow > 1e-4 {
            let strands = 0.5
                + 0.5 * gradient_noise(self.layer(7), [p[0] / 0.004, p[1] / 0.0004, p[2] / 0.0004]);
            let hair = [0.05, 0.032, 0.022];
            a = lerp(a, hair, (brow * (0.55 + 0.45 * strands)).clamp(0.0, 1.0));
        }
        [
            a[0].clamp(0.0, 1.0),
            a[1].clamp(0.0, 1.0),
            a[2].clamp(0.0, 1.0),
        ]
    }

    /// Specular parameters at `p`: T-zone (forehead, nose) smooth and strong, cheeks rough, lips moist,
    /// brows nearly matte, with oily patches varying both.
    pub fn specular_params(&self, p: [f64; 3]) -> SpecularParams {
        let l = &self.layout;
        let oil = fbm(self.layer(8), p, 0.012, 2);
        let (t, c, lips, brow) = (
            l.t_zone_weight(p),
            l.cheek_weight(p),
            l.lips_weight(p),
            l.brow_weight(p),
        );
        let mut alpha = 0.30;
        let mut strength = 1.2;
        alpha += (MAP_ALPHA_ROUGH - alpha) * c;
        alpha += (MAP_ALPHA_SMOOTH - alpha) * t;
        strength += (3.0 - strength) * t;
        alpha += (0.20 - alpha) * lips;
        strength += (1.4 - strength) * lips;
        alpha += (0.60 - alpha) * brow;
        strength += (0.25 - strength) * brow;
        let alpha = (alpha * (1.0 - 0.2 * oil)).clamp(0.08, 0.9);
        let alpha = match self.lobe.roughness {
            None => alpha,
            Some([lo, hi]) => {
                let w = ((alpha - MAP_ALPHA_SMOOTH) / (MAP_ALPHA_ROUGH - MAP_ALPHA_SMOOTH))
                    .clamp(0.0, 1.0);
                lo + (hi - lo) * w
            }
        };
        SpecularParams {
            alpha,
            strength: (strength * (1.0 + 0.4 * oil)).max(0.0) * self.lobe.strength_scale,
            f0: self.lobe.f0,
        }
    }

    /// Albedo and specular parameters at `p`.
    pub fn material(&self, p: [f64; 3]) -> SurfaceMaterial {
        SurfaceMaterial {
            albedo: self.albedo(p),
            specular: self.specular_params(p),
        }
    }

    /// `n` tilted by the pore-scale relief (the pores' coverage read as a height map, depth about 0.03 mm),
    /// so highlights break up into speckle as on real skin. For the specular term: the smooth normal
    /// stays right for the diffuse.
    pub fn bumped_normal(&self, p: [f64; 3], n: [f64; 3]) -> [f64; 3] {
        let h = 2.0e-5;
        let height = |q: [f64; 3]| -> f64 {
            -3.0e-5 * spots(self.layer(5), q, 0.0008, 0.7, 0.00012, 0.00025)
                + 6.0e-6 * gradient_noise(self.layer(6), scale(q, 1.0 / 0.0004))
        };
        let h0 = height(p);
        let grad = [
            (height([p[0] + h, p[1], p[2]]) - h0) / h,
            (height([p[0], p[1] + h, p[2]]) - h0) / h,
            (height([p[0], p[1], p[2] + h]) - h0) / h,
        ];
        // Surface gradient: drop the part along n.
        let along = grad[0] * n[0] + grad[1] * n[1] + grad[2] * n[2];
        let surf = sub(grad, scale(n, along));
        normalize_or(sub(n, surf), n)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::super::head::HeadShape;
    use super::*;

    #[test]
    fn albedo_is_deterministic_valid_and_textured() {
        let shape = HeadShape::from_seed(5);
        let a = Skin::new(9, &shape.layout);
        let b = Skin::new(9, &shape.layout);
        let c = Skin::new(10, &shape.layout);
        let mut differs = false;
        let mut values = Vec::new();
        for i in 0..2000 {
            // A line across the cheek, 0.05 mm steps: crosses pores and freckles.
            let p = FaceLayout::front_point(shape.layout.radii, -0.05 + i as f64 * 5e-5, -0.02);
            let x = a.albedo(p);
            assert_eq!(x, b.albedo(p));
            differs |= x != c.albedo(p);
            assert!(x.iter().all(|v| (0.0..=1.0).contains(v)));
            values.push(x[1]);
        }
        assert!(differs);
        // Texture: sizeable variation along 0.1 m.
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let sd =
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
        assert!(sd / mean > 0.04, "{}", sd / mean);
    }

    #[test]
    fn lips_redder_brows_darker() {
        let shape = HeadShape::from_seed(5);
        let l = &shape.layout;
        let skin = Skin::new(2, l);
        let ratio = |p: [f64; 3]| {
            let a = skin.albedo(p);
            a[0] / a[1]
        };
        let cheek = l.cheeks[0];
        let lip = [l.mouth[0], l.mouth[1] + 0.0045, l.mouth[2]];
        assert!(ratio(lip) > 1.4 * ratio(cheek));
        let lum = |a: [f64; 3]| a[0] + a[1] + a[2];
        assert!(lum(skin.albedo(l.brows[1])) < 0.5 * lum(skin.albedo(cheek)));
    }

    #[test]
    fn t_zone_is_smoother_and_stronger_than_cheeks() {
        let shape = HeadShape::from_seed(5);
        let l = &shape.layout;
        let skin = Skin::new(2, l);
        let nose = skin.specular_params(l.nose_tip);
        let forehead = skin.specular_params(l.forehead);
        let cheek = skin.specular_params(l.cheeks[1]);
        for t in [nose, forehead] {
            assert!(t.alpha < cheek.alpha, "{t:?} {cheek:?}");
            assert!(t.strength > cheek.strength);
        }
    }

    #[test]
    fn lobe_override_rescales_roughness_strength_and_f0() {
        let shape = HeadShape::from_seed(5);
        let l = &shape.layout;
        let plain = Skin::new(2, l);
        let broad = plain.clone().with_lobe(LobeOverride {
            strength_scale: 0.5,
            roughness: Some([0.3, 0.5]),
            f0: 0.04,
        });
        let matte = plain.clone().with_lobe(LobeOverride {
            strength_scale: 0.0,
            ..LobeOverride::default()
        });
        for p in [l.nose_tip, l.forehead, l.cheeks[0], l.brows[1], l.mouth] {
            let (a, b, m) = (
                plain.specular_params(p),
                broad.specular_params(p),
                matte.specular_params(p),
            );
            assert!((0.3..=0.5).contains(&b.alpha), "{b:?}");
            assert!((b.strength - 0.5 * a.strength).abs() < 1e-12);
            assert_eq!(b.f0, 0.04);
            assert_eq!(m.strength, 0.0);
            assert_eq!((m.alpha, m.f0), (a.alpha, a.f0));
            assert_eq!(plain.albedo(p), broad.albedo(p));
        }
        // The map's order survives: the T-zone stays smoother than the cheeks.
        let nose = broad.specular_params(l.nose_tip).alpha;
        assert!(nose < broad.specular_params(l.cheeks[1]).alpha);
    }

    #[test]
    fn bumped_normal_is_unit_and_close() {
        let shape = HeadShape::from_seed(5);
        let skin = Skin::new(2, &shape.layout);
        let n = [0.0, 0.0, 1.0];
        let mut tilted = 0;
        for i in 0..500 {
            let p = [i as f64 * 1.3e-4, 0.01, 0.095];
            let b = skin.bumped_normal(p, n);
            let len = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
            assert!((len - 1.0).abs() < 1e-9);
            assert!(b[2] > 0.8);
            if b[2] < 0.9999 {
                tilted += 1;
            }
        }
        assert!(tilted > 50, "{tilted}");
    }
}
