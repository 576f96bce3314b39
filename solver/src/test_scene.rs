//! Small scenes built in the tests: an icosphere seen by a ring of pinhole cameras, with images that either
//! follow the solver's own model exactly (to check that the method recovers what it should) or are random
//! (for the gradient checks).

use std::collections::HashMap;

use colmap_io::{Camera, CameraModel, Rigid3};

use crate::energy::Problem;
use crate::raster::{raster_from_mesh, RasterOptions};
use crate::samples::{view_samples_from_raster, ImageRef};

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

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit(p: [f64; 3]) -> [f64; 3] {
    let n = dot(p, p).sqrt();
    p.map(|a| a / n)
}

/// A unit icosphere: the icosahedron with every triangle split in four `levels` times, faces CCW outward.
/// `levels` 4 gives 2562 vertices.
pub fn icosphere(levels: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let g = (1.0 + 5.0_f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = [
        [-1.0, g, 0.0],
        [1.0, g, 0.0],
        [-1.0, -g, 0.0],
        [1.0, -g, 0.0],
        [0.0, -1.0, g],
        [0.0, 1.0, g],
        [0.0, -1.0, -g],
        [0.0, 1.0, -g],
        [g, 0.0, -1.0],
        [g, 0.0, 1.0],
        [-g, 0.0, -1.0],
        [-g, 0.0, 1.0],
    ]
    .map(unit)
    .to_vec();
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(faces.len() * 4);
        for f in &faces {
            let mut m = [0u32; 3];
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                m[k] = *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let (pa, pb) = (v[a as usize], v[b as usize]);
                    v.push(unit([0, 1, 2].map(|i| pa[i] + pb[i])));
                    (v.len() - 1) as u32
                });
            }
            next.push([f[0], m[0], m[2]]);
            next.push([f[1], m[1], m[0]]);
            next.push([f[2], m[2], m[1]]);
            next.push([m[0], m[1], m[2]]);
        }
        faces = next;
    }
    for f in faces.iter_mut() {
        let p = f.map(|i| v[i as usize]);
        let n = cross(
            [0, 1, 2].map(|k| p[1][k] - p[0][k]),
            [0, 1, 2].map(|k| p[2][k] - p[0][k]),
        );
        if dot(n, p[0]) < 0.0 {
            f.swap(1, 2);
        }
    }
    (v.iter().map(|p| p.map(|a| a as f32)).collect(), faces)
}

/// The unit quaternion `(w, x, y, z)` of a rotation matrix (Shepperd's method).
pub fn quaternion_from_matrix(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][2] - r[2][0]) / s,
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[1][0] - r[0][1]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
        ]
    }
}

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
            let raster = raster_from_mesh(
                &cam,
                &pose.rotation_matrix(),
                &pose.translation,
                &positions,
                &faces,
                &RasterOptions::default(),
            )
            .unwrap();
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
