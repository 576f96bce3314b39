//! The scene the benches measure on, built here (the tests' `test_scene` is `cfg(test)` only): a unit
//! icosphere seen by a ring of square PINHOLE cameras of about 1 Mpixel each, with random images.
//!
//! The sphere fills about 70% of each frame, like a face in a studio capture; the images are random because
//! the cost of a pass does not depend on the colours.

// Each bench binary includes this module and uses a part of it.
#![allow(dead_code)]

use colmap_io::pose::quaternion_from_matrix;
use colmap_io::{Camera, CameraModel, Rigid3};
use hlr_solver::energy::Problem;
use hlr_solver::raster::{raster_from_mesh, Raster, RasterOptions};
use hlr_solver::samples::{view_samples_from_raster, ImageRef};

/// Side of every view in pixels: 1024² ≈ 1.05 Mpixel.
pub const SIDE: u64 = 1024;

/// Distance of the cameras from the sphere's centre (radius 1).
const DISTANCE: f64 = 3.5;

/// Focal length as a multiple of the side: the sphere's outline is 0.45 of the side in radius.
const FOCAL_PER_SIDE: f64 = 1.55;

/// Sphere directions of `E_NN`, as the pipeline's default.
const SPHERE_DIRECTIONS: usize = 4096;

/// The saturation threshold the pipeline uses for sRGB input (`linear_from_srgb(0.98)`).
const SATURATION: f32 = 0.955;

/// A mesh: vertex positions and CCW-outward triangles.
pub struct Mesh {
    /// Vertex positions (on the unit sphere: they are also the unit normals).
    pub vertices: Vec<[f32; 3]>,
    /// Triangles.
    pub faces: Vec<[u32; 3]>,
}

/// A view: camera and `cam_from_world` pose.
pub struct View {
    /// Square PINHOLE camera.
    pub camera: Camera,
    /// World-to-camera pose.
    pub pose: Rigid3,
    /// Camera centre in world coordinates.
    pub centre: [f64; 3],
}

use hlr_solver::vec3::{cross, dot, unit};

/// The unit icosphere of [`hlr_solver::icosphere::icosphere`]: `20 · 4^levels` triangles (level 6: 81,920;
/// 8: 1,310,720).
pub fn icosphere(levels: u32) -> Mesh {
    let (vertices, faces) = hlr_solver::icosphere::icosphere(levels);
    Mesh { vertices, faces }
}

/// `cam_from_world` of a camera at `centre` looking at the origin (COLMAP frame: x right, y down, z
/// forward), world +z up.
fn look_at_origin(centre: [f64; 3]) -> Rigid3 {
    let z = unit(centre.map(|c| -c));
    let x = unit(cross(z, [0.0, 0.0, 1.0]));
    let y = cross(z, x);
    let r = [x, y, z];
    Rigid3 {
        rotation: quaternion_from_matrix(&r),
        translation: [0, 1, 2].map(|i| -dot(r[i], centre)),
    }
}

/// `count` views of `SIDE`² pixels on a ring around the sphere, alternately above and below the equator.
pub fn ring(count: usize) -> Vec<View> {
    let f = SIDE as f64 * FOCAL_PER_SIDE;
    (0..count)
        .map(|i| {
            let phi = 2.0 * std::f64::consts::PI * i as f64 / count as f64;
            let elev: f64 = if i % 2 == 0 { 0.35 } else { -0.25 };
            let centre = [
                DISTANCE * elev.cos() * phi.cos(),
                DISTANCE * elev.cos() * phi.sin(),
                DISTANCE * elev.sin(),
            ];
            View {
                camera: Camera {
                    camera_id: i as u32 + 1,
                    model: CameraModel::Pinhole,
                    width: SIDE,
                    height: SIDE,
                    params: vec![f, f, SIDE as f64 / 2.0, SIDE as f64 / 2.0],
                },
                pose: look_at_origin(centre),
                centre,
            }
        })
        .collect()
}

/// Rasterizes `mesh` into `view`.
pub fn raster(mesh: &Mesh, view: &View) -> Raster {
    raster_from_mesh(
        &view.camera,
        &view.pose.rotation_matrix(),
        &view.pose.translation,
        &mesh.vertices,
        &mesh.faces,
        &RasterOptions::default(),
    )
    .expect("the bench scene's camera and faces are valid")
}

/// SplitMix64 in [0, 0.9): random but reproducible pixel values below the saturation threshold.
fn random_image(seed: u64, values: usize) -> Vec<f32> {
    let mut state = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    (0..values)
        .map(|_| {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            ((z >> 11) as f64 / (1u64 << 53) as f64 * 0.9) as f32
        })
        .collect()
}

/// The energies' problem: `mesh` seen by `views` ring views of `SIDE`² pixels with random images.
pub fn problem(mesh: &Mesh, views: usize) -> Problem {
    let samples = ring(views)
        .iter()
        .enumerate()
        .map(|(i, view)| {
            let raster = raster(mesh, view);
            let image = random_image(i as u64 + 1, (3 * SIDE * SIDE) as usize);
            let image = ImageRef {
                width: SIDE as u32,
                height: SIDE as u32,
                data: &image,
            };
            view_samples_from_raster(
                &raster,
                &mesh.faces,
                mesh.vertices.len(),
                image,
                None,
                SATURATION,
                view.centre,
            )
            .expect("the bench scene's image matches its raster")
        })
        .collect();
    Problem::new(
        mesh.vertices.clone(),
        mesh.vertices.clone(),
        samples,
        SPHERE_DIRECTIONS,
    )
}
