//! Per-pixel shading of the synthetic capture, the sensor noise, and where the strongest highlights fall
//! (for the rough mesh's dents). The rasterizer that drives `shade` per pixel lives in the solver.
//!
//! Radiance is linear, on the scale the images are stored at (1 = full scale before the sRGB encode).
//! Diffuse: Lambertian `albedo/π ⊙ C · E(n)`, E the environment's SH irradiance plus the lights'.
//! Specular: `C · Σ_i E_i (n·l_i) f_s(n, v, l_i)`, f_s the GGX lobe of `specular`, widened per light by
//! its angular size. The ground truth's diffuse and specular images are exactly these two terms.

use super::head::Dent;
use super::lighting::Lighting;
use super::rng::SplitMix64;
use super::skin::{Skin, SurfaceMaterial};
use super::specular::{specular_brdf, widened_alpha};
use super::vec3::{dot, from_f32, normalize_or, scale, sub};

/// Diffuse and specular radiance of one surface point towards one camera (linear RGB).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    /// The view-independent part (what cross-polarisation keeps).
    pub diffuse: [f64; 3],
    /// The view-dependent part (what it removes).
    pub specular: [f64; 3],
}

/// Scalar specular radiance (before the chromaticity) at unit normal `n` seen from unit direction `v`
/// (surface to camera).
pub fn specular_scalar(n: [f64; 3], v: [f64; 3], m: &SurfaceMaterial, lighting: &Lighting) -> f64 {
    lighting
        .lights
        .iter()
        .map(|l| {
            let n_dot_l = dot(n, l.direction);
            if n_dot_l <= 0.0 {
                return 0.0;
            }
            let alpha = widened_alpha(m.specular.alpha, l.angular_radius);
            l.irradiance * n_dot_l * specular_brdf(n, v, l.direction, &m.specular, alpha)
        })
        .sum()
}

/// Shade a surface point with unit normal `normal`, seen along unit `view_dir` (from the point towards
/// the camera centre). Lights are distant, so the point's position enters only through `material`
/// (evaluate it with `Skin::material`); pass `Skin::bumped_normal` as `normal` for pore-scale speckle.
#[allow(dead_code)] // used by the tests, kept as part of the generator's vocabulary
pub fn shade(
    normal: [f64; 3],
    view_dir: [f64; 3],
    material: &SurfaceMaterial,
    lighting: &Lighting,
) -> Shading {
    let s = specular_scalar(normal, view_dir, material, lighting);
    shading_from(material, lighting, normal, s)
}

/// The diffuse of `material` under `lighting` at unit `normal` (Lambert: albedo × C × irradiance / π) and
/// the specular `specular` along the light's colour: what [`shade`] and [`shade_skin`] make of their parts.
fn shading_from(
    material: &SurfaceMaterial,
    lighting: &Lighting,
    normal: [f64; 3],
    specular: f64,
) -> Shading {
    let c = lighting.chroma;
    let e = lighting.irradiance(normal).max(0.0) / std::f64::consts::PI;
    Shading {
        diffuse: [
            material.albedo[0] * c[0] * e,
            material.albedo[1] * c[1] * e,
            material.albedo[2] * c[2] * e,
        ],
        specular: scale(c, specular),
    }
}

/// Shade a point of the skin at head-frame position `p` with unit smooth normal `normal`, seen along unit
/// `view_dir`: the diffuse from the smooth normal, the specular from [`Skin::bumped_normal`] (pore-scale
/// relief breaks highlights into speckle; the diffuse, which integrates over the whole hemisphere, hardly
/// sees it). What the renderer evaluates at every pixel that sees the head.
pub fn shade_skin(
    p: [f64; 3],
    normal: [f64; 3],
    view_dir: [f64; 3],
    skin: &Skin,
    lighting: &Lighting,
) -> Shading {
    let material = skin.material(p);
    let bumped = skin.bumped_normal(p, normal);
    let s = specular_scalar(bumped, view_dir, &material, lighting);
    shading_from(&material, lighting, normal, s)
}

/// Shade a matte point (no specular at all) of linear RGB `albedo` at unit `normal`: Lambert under the
/// whole lighting, as the skin's diffuse.
pub fn shade_matte(albedo: [f64; 3], normal: [f64; 3], lighting: &Lighting) -> Shading {
    let material = SurfaceMaterial {
        albedo,
        specular: super::skin::SpecularParams {
            alpha: 1.0,
            strength: 0.0,
            f0: 0.0,
        },
    };
    shading_from(&material, lighting, normal, 0.0)
}

/// Mild sensor noise on linear values, in place: Gaussian with variance `read_sigma² + shot_gain · v`
/// (read noise plus a shot-noise term growing with the signal). Deterministic for `seed`.
pub fn add_sensor_noise(data: &mut [f32], read_sigma: f64, shot_gain: f64, seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for v in data.iter_mut() {
        let signal = f64::from(*v).max(0.0);
        let sigma = (read_sigma * read_sigma + shot_gain * signal).sqrt();
        *v = (f64::from(*v) + sigma * rng.normal()) as f32;
    }
}

/// Where the highlights are strongest, for [`super::head::rough_mesh`]'s dents: the scalar specular
/// radiance of every vertex of the true mesh, its maximum over the camera centres that see its front
/// (occlusion ignored), then the `count` strongest vertices at least `min_separation` apart (greedy
/// non-maximum suppression), each turned into a dent of `radius` and `depth` scaled by its strength
/// relative to the strongest.
#[allow(clippy::too_many_arguments)]
pub fn highlight_dents(
    vertices: &[[f32; 3]],
    normals: &[[f32; 3]],
    camera_centers: &[[f64; 3]],
    skin: &Skin,
    lighting: &Lighting,
    count: usize,
    min_separation: f64,
    radius: f64,
    depth: f64,
) -> Vec<Dent> {
    let mut strength: Vec<(f64, usize)> = vertices
        .iter()
        .zip(normals)
        .enumerate()
        .map(|(i, (p, n))| {
            let (p, n) = (from_f32(*p), from_f32(*n));
            let m = skin.material(p);
            let best = camera_centers
                .iter()
                .map(|c| {
                    let v = normalize_or(sub(*c, p), n);
                    if dot(v, n) <= 0.0 {
                        0.0
                    } else {
                        specular_scalar(n, v, &m, lighting)
                    }
                })
                .fold(0.0, f64::max);
            (best, i)
        })
        .collect();
    strength.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let top = strength.first().map_or(0.0, |s| s.0);
    let mut dents: Vec<Dent> = Vec::new();
    for (s, i) in strength {
        if dents.len() >= count || s <= 0.0 {
            break;
        }
        let p = from_f32(vertices[i]);
        let far = dents.iter().all(|d| {
            let d = sub(d.centre, p);
            dot(d, d) >= min_separation * min_separation
        });
        if far {
            dents.push(Dent {
                centre: p,
                radius,
                depth: depth * s / top,
            });
        }
    }
    dents
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::super::capture::{rig_from_params, RigParams};
    use super::super::head::{head_mesh, HeadShape};
    use super::super::lighting::chromaticity_from_name;
    use super::super::skin::{SpecularParams, SKIN_F0};
    use super::*;

    fn srgb(v: f64) -> f64 {
        if v <= 0.003_130_8 {
            12.92 * v
        } else {
            1.055 * v.powf(1.0 / 2.4) - 0.055
        }
    }

    #[test]
    fn shading_is_dichromatic_and_view_dependent_only_in_specular() {
        let lighting = Lighting::studio(1, chromaticity_from_name("warm").unwrap(), 2);
        let m = SurfaceMaterial {
            albedo: [0.6, 0.35, 0.25],
            specular: SpecularParams {
                alpha: 0.2,
                strength: 1.0,
                f0: SKIN_F0,
            },
        };
        let n = [0.0, 0.0, 1.0];
        let a = shade(n, normalize_or([0.3, 0.0, 1.0], n), &m, &lighting);
        let b = shade(n, normalize_or([-0.5, 0.1, 1.0], n), &m, &lighting);
        assert_eq!(a.diffuse, b.diffuse);
        assert_ne!(a.specular, b.specular);
        // Specular colour = light colour.
        let c = lighting.chroma;
        let k = a.specular[0] / c[0];
        for i in 0..3 {
            assert!((a.specular[i] - k * c[i]).abs() < 1e-12);
            assert!(a.diffuse[i] > 0.0);
        }
    }

    #[test]
    fn t_zone_highlights_clip_in_8_bits_and_cheeks_do_not_everywhere() {
        // Mirror geometry for the key light on the forehead, frontal-ish camera.
        let shape = HeadShape::from_seed(1);
        let skin = Skin::new(1, &shape.layout);
        let lighting = Lighting::studio(1, chromaticity_from_name("white").unwrap(), 1);
        let l = lighting.lights[0].direction;
        let v = [0.0, 0.0, 1.0];
        let h = normalize_or([l[0] + v[0], l[1] + v[1], l[2] + v[2]], v);
        let mut t_zone = skin.material(shape.layout.forehead);
        t_zone.specular.strength = t_zone.specular.strength.max(2.0);
        let s = shade(h, v, &t_zone, &lighting);
        let peak = (0..3)
            .map(|i| srgb(s.diffuse[i] + s.specular[i]))
            .fold(0.0, f64::max);
        assert!(peak >= 0.98, "peak {peak}");
        // Off-highlight diffuse stays well inside the range.
        let d = shade(v, v, &skin.material(shape.layout.cheeks[0]), &lighting);
        assert!(d.diffuse.iter().all(|x| srgb(*x) < 0.95), "{:?}", d.diffuse);
    }

    #[test]
    fn some_but_few_surface_points_clip() {
        // Every vertex of the true head that faces a camera, shaded for that camera (occlusion ignored):
        // the share that clips in 8-bit sRGB, over all views, should be small but not zero.
        for seed in [1, 2, 3] {
            let shape = HeadShape::from_seed(seed);
            let mesh = head_mesh(&shape, 40_000);
            let skin = Skin::new(seed, &shape.layout);
            let lighting = Lighting::studio(seed, chromaticity_from_name("warm").unwrap(), 2);
            let rig = rig_from_params(&RigParams::default(), [0.0; 3]);
            let (mut seen, mut clipped, mut diffuse_max) = (0usize, 0usize, 0.0f64);
            for view in &rig.views {
                for (p, n) in mesh.vertices.iter().zip(&mesh.normals) {
                    let (p, n) = (from_f32(*p), from_f32(*n));
                    let v = normalize_or(sub(view.center, p), n);
                    if dot(v, n) <= 0.1 || p[2] < 0.0 {
                        continue;
                    }
                    let m = skin.material(p);
                    let s = shade(skin.bumped_normal(p, n), v, &m, &lighting);
                    seen += 1;
                    let top = (0..3)
                        .map(|i| srgb(s.diffuse[i] + s.specular[i]))
                        .fold(0.0, f64::max);
                    if top >= 0.98 {
                        clipped += 1;
                    }
                    diffuse_max = s.diffuse.iter().cloned().fold(diffuse_max, f64::max);
                }
            }
            let share = clipped as f64 / seen as f64;
            assert!(share > 0.0002 && share < 0.05, "seed {seed}: {share}");
            assert!(
                diffuse_max > 0.35 && diffuse_max < 0.95,
                "seed {seed}: {diffuse_max}"
            );
        }
    }

    #[test]
    fn noise_is_mild_and_deterministic() {
        let mut a = vec![0.5f32; 10000];
        let mut b = a.clone();
        add_sensor_noise(&mut a, 0.002, 1e-4, 7);
        add_sensor_noise(&mut b, 0.002, 1e-4, 7);
        assert_eq!(a, b);
        let var = a.iter().map(|v| (f64::from(*v) - 0.5).powi(2)).sum::<f64>() / a.len() as f64;
        let want = 0.002f64.powi(2) + 1e-4 * 0.5;
        assert!((var / want - 1.0).abs() < 0.1, "{var} vs {want}");
    }

    #[test]
    fn dents_sit_on_the_front_and_apart() {
        let shape = HeadShape::from_seed(1);
        let mesh = head_mesh(&shape, 8000);
        let skin = Skin::new(1, &shape.layout);
        let lighting = Lighting::studio(1, chromaticity_from_name("white").unwrap(), 2);
        let rig = rig_from_params(&RigParams::default(), [0.0; 3]);
        let centers: Vec<[f64; 3]> = rig.views.iter().map(|v| v.center).collect();
        let dents = highlight_dents(
            &mesh.vertices,
            &mesh.normals,
            &centers,
            &skin,
            &lighting,
            6,
            0.015,
            0.008,
            0.003,
        );
        assert_eq!(dents.len(), 6);
        assert!((dents[0].depth - 0.003).abs() < 1e-12);
        for (i, a) in dents.iter().enumerate() {
            assert!(a.centre[2] > 0.0, "{:?}", a.centre);
            assert!(a.depth > 0.0 && a.depth <= 0.003);
            for b in &dents[i + 1..] {
                let d = sub(a.centre, b.centre);
                assert!(dot(d, d).sqrt() >= 0.015);
            }
        }
    }
}
