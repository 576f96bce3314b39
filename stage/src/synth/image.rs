//! One view of the synthetic capture, rendered: the true head rasterized for visibility, every pixel that
//! sees it shaded at the exact surface point its ray hits, a dark studio backdrop elsewhere, then sensor
//! noise and the 8-bit sRGB encode of the input image.
//!
//! Decisions:
//! - Geometry per pixel: the rasterizer says which triangle a pixel sees; the surface point is where the
//!   pixel's ray (the camera model's `unproject` of the pixel centre, distortion included) meets that
//!   triangle's plane. So a SIMPLE_RADIAL image is the exact distorted image of the mesh, not the
//!   rasterizer's straight-edged approximation, and a 3D point projects (through `Camera::project`) to the
//!   pixel that shows it.
//! - One sample per pixel at its centre (no anti-aliasing): the ground truth is then exactly the noiseless
//!   render, pixel by pixel, and pores about a pixel wide alias into the fine grain real sensors show too.
//! - Ground truth: `diffuse` and `specular` are the two terms of `render::shade_skin`; outside the head the
//!   backdrop counts as diffuse. Their sum is the noiseless render; the input is that sum plus noise
//!   (`render::add_sensor_noise`, seeded per view), encoded to 8-bit sRGB (clipping the brightest
//!   highlights, as a real camera does).
//! - The camera's gain of the view (exposure and white balance, `SceneRef::gains`) multiplies the radiance
//!   before the noise, and the ground truth with it: the truth a view is scored against is its own diffuse
//!   as photographed, since a highlight remover should not change the exposure.
//! - Matte props (`SceneRef::face_prop`) are shaded Lambertian without specular.
//! - Everything is a pure function of the seed and the view: rows are shaded in parallel, and the noise
//!   runs sequentially over the image, so the bytes do not depend on the thread count.

use colmap_io::srgb::srgb8_from_linear;
use colmap_io::Camera;
use hlr_solver::raster::{raster_from_mesh, Raster, RasterError, RasterOptions, NO_HIT};
use rayon::prelude::*;

use super::capture::CaptureView;
use super::head::TriMesh;
use super::lighting::Lighting;
use super::noise::{fbm, FBM3_RMS};
use super::props::MatteProp;
use super::render::{add_sensor_noise, shade_matte, shade_skin};
use super::rng::derive_seed;
use super::skin::Skin;
use super::vec3::{add, cross, dot, from_f32, normalize_or, scale, sub};

/// Read noise of the input images (standard deviation, linear units of full scale): mild, about half an
/// 8-bit code in the mid-tones.
pub const READ_NOISE_SIGMA: f64 = 0.002;
/// Shot-noise gain of the input images (variance per unit of linear signal).
pub const SHOT_NOISE_GAIN: f64 = 1e-4;
/// Linear brightness of the backdrop at mid height (times the light's chromaticity scaled to a maximum of 1):
/// a dark studio grey, about sRGB code 45.
pub const BACKDROP_LEVEL: f64 = 0.026;
/// 8-bit code at or above which a channel counts as saturated (0.98 of full scale, DESIGN.md's default).
pub const SATURATED_CODE: u8 = 250;

/// What the renderer needs about the scene; shared by every view.
#[derive(Debug, Clone)]
pub struct SceneRef<'a> {
    /// The true head mesh (head frame = world frame).
    pub mesh: &'a TriMesh,
    /// Its skin.
    pub skin: &'a Skin,
    /// The lighting.
    pub lighting: &'a Lighting,
    /// The shared camera.
    pub camera: &'a Camera,
    /// `pixel_rays(camera)`.
    pub rays: &'a [[f64; 3]],
    /// The capture's seed.
    pub seed: u64,
    /// The sensor noise's standard deviation relative to a native pixel's ([`READ_NOISE_SIGMA`],
    /// [`SHOT_NOISE_GAIN`]): `1/F` for a capture resized `F` times down, which averages `F²` pixels.
    pub noise_scale: f64,
    /// Per view, the camera's RGB gain (exposure times white balance) on the radiance before the noise;
    /// empty: 1 for every view.
    pub gains: &'a [[f64; 3]],
    /// Per face of `mesh`, 0 for skin or `k + 1` for `props[k]`; empty: all skin.
    pub face_prop: &'a [u8],
    /// The matte props `face_prop` points to.
    pub props: &'a [MatteProp],
}

/// One rendered view, linear RGB interleaved, row-major, top row first.
#[derive(Debug, Clone)]
pub struct ViewRender {
    /// The true head's visibility in this view.
    pub raster: Raster,
    /// Noiseless diffuse radiance (the backdrop included).
    pub diffuse: Vec<f32>,
    /// Noiseless specular radiance (zero off the head).
    pub specular: Vec<f32>,
    /// The input image before encoding: diffuse + specular + sensor noise.
    pub input: Vec<f32>,
    /// The input's 8-bit sRGB codes, as the PNG holds them.
    pub input8: Vec<u8>,
    /// A perfect removal that keeps the camera's noise, linear: the input before encoding minus the true
    /// specular, and the true diffuse where the input is saturated (its clipped value holds nothing to
    /// subtract from).
    pub perfect: Vec<f32>,
}

impl ViewRender {
    /// Whether pixel `i` sees the head.
    pub fn covered(&self, i: usize) -> bool {
        self.raster.tri[i] != NO_HIT
    }

    /// The noiseless render, diffuse + specular.
    pub fn noiseless(&self) -> Vec<f32> {
        self.diffuse
            .iter()
            .zip(&self.specular)
            .map(|(d, s)| d + s)
            .collect()
    }

    /// Pixels that see the head and have a channel at or above [`SATURATED_CODE`].
    pub fn saturated_pixels(&self) -> usize {
        self.input8
            .chunks_exact(3)
            .enumerate()
            .filter(|(i, c)| self.covered(*i) && c.iter().any(|&v| v >= SATURATED_CODE))
            .count()
    }
}

/// The ray through every pixel centre `(i + 0.5, j + 0.5)` of `camera`, in camera coordinates on the plane
/// z = 1 (row-major). Through the model's own inverse, so distortion is exact.
pub fn pixel_rays(camera: &Camera) -> Vec<[f64; 3]> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let (f, c) = (
        camera.focal_lengths().unwrap_or([1.0, 1.0]),
        camera.principal_point().unwrap_or([0.0, 0.0]),
    );
    (0..w * h)
        .into_par_iter()
        .map(|k| {
            let px = [(k % w) as f64 + 0.5, (k / w) as f64 + 0.5];
            camera
                .unproject(px)
                .unwrap_or([(px[0] - c[0]) / f[0], (px[1] - c[1]) / f[1], 1.0])
        })
        .collect()
}

/// The rasterizer's input for `mesh` seen from `view`.
pub fn raster_view(
    camera: &Camera,
    view: &CaptureView,
    mesh: &TriMesh,
) -> Result<Raster, RasterError> {
    raster_from_mesh(
        camera,
        &view.rotation,
        &view.translation,
        &mesh.vertices,
        &mesh.faces,
        &RasterOptions::default(),
    )
}

/// Barycentric weights of the point where the ray `origin + t dir` meets the plane of triangle `(a, b, c)`
/// (Möller-Trumbore), clamped into the triangle; `None` for a ray parallel to the plane.
fn ray_triangle_weights(
    origin: [f64; 3],
    dir: [f64; 3],
    a: [f64; 3],
    b: [f64; 3],
    c: [f64; 3],
) -> Option<[f64; 3]> {
    let (e1, e2) = (sub(b, a), sub(c, a));
    let pvec = cross(dir, e2);
    let det = dot(e1, pvec);
    if det.abs() < 1e-18 {
        return None;
    }
    let tvec = sub(origin, a);
    let u = dot(tvec, pvec) / det;
    let v = dot(dir, cross(tvec, e1)) / det;
    Some(clamped_weights([1.0 - u - v, u, v]))
}

/// Weights made non-negative and summing to one (a pixel on a shared edge may miss its triangle by a hair).
fn clamped_weights(w: [f64; 3]) -> [f64; 3] {
    let w = w.map(|x| x.max(0.0));
    let s = w[0] + w[1] + w[2];
    if s > 0.0 {
        w.map(|x| x / s)
    } else {
        [1.0 / 3.0; 3]
    }
}

/// The studio backdrop at pixel `(i, j)`: dark grey in the light's colour, a little brighter at the top,
/// with a soft low-frequency mottle (a painted or cloth backdrop, out of focus).
fn backdrop(seed: u64, chroma: [f64; 3], i: usize, j: usize, w: usize, h: usize) -> [f64; 3] {
    let top = chroma[0].max(chroma[1]).max(chroma[2]).max(1e-12);
    let (x, y) = (i as f64 / w as f64, j as f64 / h as f64);
    let mottle = fbm(seed, [x * w as f64 / h as f64, y, 0.5], 0.35, 3) / FBM3_RMS;
    let level = BACKDROP_LEVEL * (1.2 - 0.4 * y) * (1.0 + 0.06 * mottle);
    scale(chroma, level / top)
}

/// Renders view `index` of the capture; see the module doc.
pub fn render_view(
    scene: &SceneRef<'_>,
    view: &CaptureView,
    index: usize,
) -> Result<ViewRender, RasterError> {
    let camera = scene.camera;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let raster = raster_view(camera, view, scene.mesh)?;
    let mesh = scene.mesh;
    let r = &view.rotation;
    let backdrop_seed = derive_seed(scene.seed, 0x4241_434B ^ index as u64);
    let gain = scene.gains.get(index).copied().unwrap_or([1.0; 3]);
    let mut diffuse = vec![0.0f32; 3 * w * h];
    let mut specular = vec![0.0f32; 3 * w * h];
    diffuse
        .par_chunks_mut(3 * w)
        .zip(specular.par_chunks_mut(3 * w))
        .enumerate()
        .for_each(|(j, (drow, srow))| {
            for i in 0..w {
                let k = j * w + i;
                let tri = raster.tri[k];
                let (d, s) = if tri == NO_HIT {
                    (
                        backdrop(backdrop_seed, scene.lighting.chroma, i, j, w, h),
                        [0.0; 3],
                    )
                } else {
                    let face = mesh.faces[tri as usize];
                    let v = face.map(|f| from_f32(mesh.vertices[f as usize]));
                    let ray = scene.rays[k];
                    // World direction of the ray: Rᵀ ray.
                    let dir =
                        [0, 1, 2].map(|c| r[0][c] * ray[0] + r[1][c] * ray[1] + r[2][c] * ray[2]);
                    let wts = ray_triangle_weights(view.center, dir, v[0], v[1], v[2])
                        .unwrap_or_else(|| {
                            let [w1, w2] = raster.bary[k];
                            clamped_weights([
                                1.0 - f64::from(w1) - f64::from(w2),
                                f64::from(w1),
                                f64::from(w2),
                            ])
                        });
                    let mut p = [0.0; 3];
                    let mut n = [0.0; 3];
                    for c in 0..3 {
                        p = add(p, scale(v[c], wts[c]));
                        n = add(n, scale(from_f32(mesh.normals[face[c] as usize]), wts[c]));
                    }
                    let n = normalize_or(n, normalize_or(p, [0.0, 0.0, 1.0]));
                    let prop = match scene.face_prop.get(tri as usize) {
                        Some(&k) if k > 0 => scene.props.get(usize::from(k) - 1),
                        _ => None,
                    };
                    let sh = match prop {
                        Some(prop) => shade_matte(prop.albedo(p), n, scene.lighting),
                        None => {
                            let to_camera = normalize_or(sub(view.center, p), n);
                            shade_skin(p, n, to_camera, scene.skin, scene.lighting)
                        }
                    };
                    (sh.diffuse, sh.specular)
                };
                for c in 0..3 {
                    drow[3 * i + c] = (d[c] * gain[c]) as f32;
                    srow[3 * i + c] = (s[c] * gain[c]) as f32;
                }
            }
        });
    let mut input: Vec<f32> = diffuse.iter().zip(&specular).map(|(d, s)| d + s).collect();
    add_sensor_noise(
        &mut input,
        READ_NOISE_SIGMA * scene.noise_scale,
        SHOT_NOISE_GAIN * scene.noise_scale * scene.noise_scale,
        derive_seed(scene.seed, 0x4E4F_4953_0000 ^ index as u64),
    );
    let input8: Vec<u8> = input.par_iter().map(|&v| srgb8_from_linear(v)).collect();
    let perfect = input8
        .par_chunks_exact(3)
        .zip(input.par_chunks_exact(3))
        .zip(
            specular
                .par_chunks_exact(3)
                .zip(diffuse.par_chunks_exact(3)),
        )
        .flat_map_iter(|((codes, x), (s, d))| {
            let saturated = codes.iter().any(|&c| c >= SATURATED_CODE);
            (0..3).map(move |c| if saturated { d[c] } else { x[c] - s[c] })
        })
        .collect();
    Ok(ViewRender {
        raster,
        diffuse,
        specular,
        input,
        input8,
        perfect,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn ray_weights_reproduce_the_hit_point() {
        let (a, b, c) = ([0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]);
        let w = ray_triangle_weights([0.0; 3], [0.25, 0.5, 1.0], a, b, c).unwrap();
        assert!((w[1] - 0.25).abs() < 1e-12 && (w[2] - 0.5).abs() < 1e-12);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // Outside the triangle: clamped back onto it.
        let w = ray_triangle_weights([0.0; 3], [1.0, 1.0, 1.0], a, b, c).unwrap();
        assert!(w.iter().all(|x| *x >= 0.0) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(ray_triangle_weights([0.0; 3], [1.0, 0.0, 0.0], a, b, c).is_none());
    }
}
