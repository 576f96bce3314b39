//! Small scenes built in the tests: an icosphere seen by a ring of pinhole cameras, with images that either
//! follow the solver's own model exactly (to check that the method recovers what it should) or are random
//! (for the gradient checks).

use colmap_io::pose::quaternion_from_matrix;
use colmap_io::{Camera, CameraModel, Rigid3};

use crate::energy::{Params, Problem};
use crate::raster::{raster_from_mesh, Raster, RasterOptions};
use crate::samples::{view_samples_from_raster, ImageRef};
use crate::sh::{fibonacci_sphere, sh_basis, SH_COUNT};

/// SplitMix64: a small deterministic generator, enough for test data.
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_add(0x9e37_79b9_7f4a_7c15))
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

use crate::vec3::{cross, dot, unit};

pub use crate::icosphere::icosphere;

/// `cam_from_world` of a camera at `centre` looking at `target` (COLMAP frame: x right, y down, z forward),
/// with world +z as "up".
pub fn look_at(centre: [f64; 3], target: [f64; 3]) -> Rigid3 {
    let z = unit([0, 1, 2].map(|k| target[k] - centre[k]));
    let up = if z[2].abs() > 0.95 {
        [0.0, 1.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    let x = unit(cross(z, up));
    let y = cross(z, x);
    let r = [x, y, z];
    let t = [0, 1, 2].map(|i| -dot(r[i], centre));
    let pose = Rigid3 {
        rotation: quaternion_from_matrix(&r),
        translation: t,
    };
    debug_assert!({
        let m = pose.rotation_matrix();
        (0..3).all(|i| (0..3).all(|j| (m[i][j] - r[i][j]).abs() < 1e-9))
    });
    pose
}

/// The raster of `vertices`/`faces` in the view of `camera` at `pose`, default options (the test scenes'
/// meshes always rasterize).
pub fn raster_at(
    camera: &Camera,
    pose: &Rigid3,
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
) -> Raster {
    raster_from_mesh(
        camera,
        &pose.rotation_matrix(),
        &pose.translation,
        vertices,
        faces,
        &RasterOptions::default(),
    )
    .expect("a test scene rasterizes")
}

/// A square PINHOLE camera of `size` pixels and focal `f`, principal point at the centre.
pub fn pinhole(camera_id: u32, size: u64, f: f64) -> Camera {
    Camera {
        camera_id,
        model: CameraModel::Pinhole,
        width: size,
        height: size,
        params: vec![f, f, size as f64 / 2.0, size as f64 / 2.0],
    }
}

/// `count` camera centres around the unit sphere at distance `distance`, alternating above and below the
/// equator.
pub fn ring_centres(count: usize, distance: f64) -> Vec<[f64; 3]> {
    (0..count)
        .map(|i| {
            let phi = 2.0 * std::f64::consts::PI * i as f64 / count as f64;
            let elev: f64 = if i % 2 == 0 { 0.35 } else { -0.25 };
            let (c, s) = (elev.cos(), elev.sin());
            [
                distance * c * phi.cos(),
                distance * c * phi.sin(),
                distance * s,
            ]
        })
        .collect()
}

/// The SH coefficients of `f` by Fibonacci quadrature (exact up to quadrature error for a function of
/// order ≤ 2).
pub fn sh_project(f: impl Fn([f64; 3]) -> f64) -> [f64; SH_COUNT] {
    let n = 40_000;
    let w = 4.0 * std::f64::consts::PI / n as f64;
    let mut out = [0.0; SH_COUNT];
    for d in fibonacci_sphere(n) {
        let y = sh_basis(d);
        let v = f(d);
        for i in 0..SH_COUNT {
            out[i] += w * v * y[i];
        }
    }
    out
}

/// A problem for the gradient checks: an icosphere of 162 vertices seen by 3 views of 24×24 px, random
/// images (not following any model).
pub fn small_problem(seed: u64) -> Problem {
    problem_with_random_images(seed, 2, 3, 24)
}

/// An icosphere of `levels` subdivisions seen by `views` views of `size`² px with random images.
pub fn problem_with_random_images(seed: u64, levels: u32, views: usize, size: u64) -> Problem {
    let mut rng = Rng::new(seed);
    let (positions, faces) = icosphere(levels);
    let normals = positions.clone();
    let f = size as f64 * 1.3;
    let samples = ring_centres(views, 3.5)
        .into_iter()
        .enumerate()
        .map(|(i, c)| {
            let cam = pinhole(i as u32 + 1, size, f);
            let pose = look_at(c, [0.0; 3]);
            let raster = raster_at(&cam, &pose, &positions, &faces);
            let image: Vec<f32> = (0..3 * size * size)
                .map(|_| rng.range(0.0, 0.9) as f32)
                .collect();
            let img = ImageRef {
                width: size as u32,
                height: size as u32,
                data: &image,
            };
            view_samples_from_raster(&raster, &faces, positions.len(), img, None, 0.98, c).unwrap()
        })
        .collect();
    Problem::new(positions, normals, samples, 1024)
}

/// A scene whose images follow the solver's model exactly (diffuse `a ⊙ C s(n)` plus mirror specular
/// `k C L(ω)`), with the ground truth kept.
pub struct ModelScene {
    /// Mesh vertices (a unit icosphere).
    pub vertices: Vec<[f32; 3]>,
    /// Mesh faces.
    pub faces: Vec<[u32; 3]>,
    /// Unit normals (the positions).
    pub normals: Vec<[f32; 3]>,
    /// One camera per view.
    pub cameras: Vec<Camera>,
    /// `cam_from_world` per view.
    pub poses: Vec<Rigid3>,
    /// View names.
    pub names: Vec<String>,
    /// The observed linear RGB images.
    pub images: Vec<Vec<f32>>,
    /// The true diffuse images (0 outside the mesh).
    pub diffuse: Vec<Vec<f32>>,
    /// Whether each pixel sees the mesh.
    pub coverage: Vec<Vec<bool>>,
    /// True light chromaticity.
    pub chroma: [f64; 3],
    /// True SH light.
    pub light: [f64; SH_COUNT],
    /// True albedo.
    pub albedo: Vec<[f64; 3]>,
    /// True mirror coefficient.
    pub k: Vec<f64>,
    /// Image side.
    pub size: u32,
}

/// SH lighting with a unit constant term and the other coefficients uniform in `±spread`.
pub fn random_light(rng: &mut Rng, spread: f64) -> [f64; SH_COUNT] {
    let mut light = [0.0; SH_COUNT];
    light[0] = 1.0;
    for l in light.iter_mut().skip(1) {
        *l = rng.range(-spread, spread);
    }
    light
}

/// Mirror-stage parameters for `problem`: a [`random_light`] of `spread`, the chromaticity `chroma`, every albedo channel uniform in `albedo` and every `k`
/// in `k`.
pub fn random_mirror_params(
    problem: &Problem,
    rng: &mut Rng,
    spread: f64,
    chroma: [f64; 3],
    albedo: (f64, f64),
    k: (f64, f64),
) -> Params {
    let v = problem.vertex_count();
    Params {
        light: random_light(rng, spread),
        chroma,
        albedo: (0..v)
            .map(|_| [0, 1, 2].map(|_| rng.range(albedo.0, albedo.1)))
            .collect(),
        k: (0..v).map(|_| rng.range(k.0, k.1)).collect(),
        g: Vec::new(),
    }
}

/// An icosphere of `levels` subdivisions seen by `views` pinhole views of `size`² px, rendered with a smooth
/// random albedo, a warm light chromaticity, an SH light with a strong lobe and smooth mirror coefficients.
pub fn model_scene(levels: u32, views: usize, size: u64) -> ModelScene {
    let (vertices, faces) = icosphere(levels);
    let normals = vertices.clone();
    let chroma = unit([1.0, 0.78, 0.52]);
    let lobe = unit([0.35, -0.3, 0.88]);
    let light = sh_project(|w| {
        let t = dot(w, lobe);
        0.25 * (1.0 + 0.8 * t + 0.5 * (t * t - 1.0 / 3.0))
    });
    let albedo: Vec<[f64; 3]> = vertices
        .iter()
        .map(|p| {
            let p = p.map(f64::from);
            [0.0, 1.3, 2.1].map(|phase: f64| {
                0.55 + 0.25 * (3.0 * p[0] + 2.0 * p[1] + phase).sin() * (2.0 * p[2] - phase).cos()
            })
        })
        .collect();
    let k: Vec<f64> = vertices
        .iter()
        .map(|p| 0.6 + 0.3 * (2.5 * f64::from(p[0]) - 1.5 * f64::from(p[2])).sin())
        .collect();
    let f = size as f64 * 1.3;
    let mut scene = ModelScene {
        vertices,
        faces,
        normals,
        cameras: Vec::new(),
        poses: Vec::new(),
        names: Vec::new(),
        images: Vec::new(),
        diffuse: Vec::new(),
        coverage: Vec::new(),
        chroma,
        light,
        albedo,
        k,
        size: size as u32,
    };
    for (i, c) in ring_centres(views, 3.5).into_iter().enumerate() {
        let cam = pinhole(i as u32 + 1, size, f);
        let pose = look_at(c, [0.0; 3]);
        let raster = raster_at(&cam, &pose, &scene.vertices, &scene.faces);
        let pixels = (size * size) as usize;
        // A dark grey background that is not the mesh.
        let mut image = vec![0.05f32; 3 * pixels];
        let mut diffuse = vec![0.0f32; 3 * pixels];
        let mut coverage = vec![false; pixels];
        for p in 0..pixels {
            let Some((tri, w)) = raster.weights_at(p) else {
                continue;
            };
            coverage[p] = true;
            let face = scene.faces[tri as usize];
            let mut d = [0.0; 3];
            let mut sigma = 0.0;
            for t in 0..3 {
                let v = face[t] as usize;
                let n = scene.normals[v].map(f64::from);
                let s = crate::sh::shading(&scene.light, n);
                let omega =
                    crate::model::vertex_mirror_direction(scene.vertices[v], scene.normals[v], c);
                sigma += f64::from(w[t]) * scene.k[v] * crate::sh::radiance(&scene.light, omega);
                for ch in 0..3 {
                    d[ch] += f64::from(w[t]) * scene.albedo[v][ch] * chroma[ch] * s;
                }
            }
            for ch in 0..3 {
                diffuse[3 * p + ch] = d[ch] as f32;
                image[3 * p + ch] = (d[ch] + sigma * chroma[ch]) as f32;
            }
        }
        scene.cameras.push(cam);
        scene.poses.push(pose);
        scene.names.push(format!("view{i}.png"));
        scene.images.push(image);
        scene.diffuse.push(diffuse);
        scene.coverage.push(coverage);
    }
    scene
}

impl ModelScene {
    /// The solver's input for this scene (no mesh colours: the albedo starts from the observations).
    pub fn input(&self) -> crate::pipeline::SceneInput<'_> {
        crate::pipeline::SceneInput {
            vertices: &self.vertices,
            faces: &self.faces,
            normals: Some(&self.normals),
            colors: None,
            views: (0..self.cameras.len())
                .map(|j| crate::pipeline::ViewInput {
                    name: &self.names[j],
                    camera: &self.cameras[j],
                    cam_from_world: self.poses[j],
                    image: ImageRef {
                        width: self.size,
                        height: self.size,
                        data: &self.images[j],
                    }
                    .into(),
                    saturated: None,
                })
                .collect(),
        }
    }
}
