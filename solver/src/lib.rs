//! `hlr-solver`: the multi-view highlight-removal method of the paper, on plain structs from `colmap-io`.
//!
//! Owns: spherical harmonics, the rasterizer, reflection models, energies and their gradients, optimisers,
//! the two-stage pipeline, the single-image baselines and the evaluation metrics.
//!
//! Never does: file access of any kind. Cameras, meshes and images come in and go out as structs.

/// The optimiser of section 4.4: Adam with the chromaticity projection and the stopping rule.
pub mod adam;
/// Single-image baselines: Yang 2010, Shen 2013, Souza 2018, with an inverse-intensity illuminant estimate.
pub mod baseline;
/// The fast optimiser of stage 1: exact block minimisation (Newton, block-preconditioned CG) on the moments.
pub mod block_descent;
/// Paper eq. (14)-(22): the energies E0, E_NN, E_OSP and their analytic gradients.
pub mod energy;
/// Why a separation cannot run.
pub mod error;
/// The unit icosphere the tests and benchmarks render.
pub mod icosphere;
/// A view's image the pipeline may release once sampled and have read again for the outputs.
pub mod image_slot;
/// Small dense solves (Cholesky) and the leading eigenvector of a 3×3 matrix, for the fast optimiser.
pub mod linalg;
/// Evaluation metrics: per-view RMSE and SSIM (Wang et al. 2004, as scikit-image), SD/RSD across views.
pub mod metrics;
/// Paper eq. (5)-(11): diffuse, mirror and dichromatic reflection models, and the rendering R_j.
pub mod model;
/// The mirror stage's data terms from per-view moments (G, b, S): cost per mesh edge, not per pixel.
pub mod moments;
/// Section 4.4: the two-stage separation from mesh, cameras and images to highlight-free images.
pub mod pipeline;
/// Oriented normals of a point cloud: k nearest neighbours (k-d tree), smallest principal axis, turned to the viewer.
pub mod point_normals;
/// Per-view rasterizer: visible triangle, perspective-correct barycentric weights and depth per pixel.
pub mod raster;
/// Deterministic parallel sums and the ordered per-vertex scatter of per-pixel contributions.
pub mod reduce;
/// The default variant's stage 2: L1 prior on the specular, diffuse at pixel resolution, alternating closed forms.
pub mod robust;
/// A view's samples as an image: bounding box, scatter and gather, blur and running maximum.
pub mod sample_image;
/// The usable pixels of every view (Ω_j) with triangles, weights and colours; saturation; mirror directions.
pub mod samples;
/// Real spherical harmonics of order 2: lighting radiance, Lambertian shading, sphere directions.
pub mod sh;
/// The specular cues of the robust variant (evidence, intensity ratio, common sheen) and their fusion.
pub mod specular;
/// Midpoint subdivision of the mesh to about one vertex per pixel.
pub mod subdivide;
/// The mirror stage's moments summed over the views at one lighting: objective, `(a, k)` Hessian, chroma sums.
pub mod summed;
#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod test_scene;
/// 3-vector arithmetic of the geometry: dot, cross and unit vectors.
pub mod vec3;

pub use error::SolverError;
pub use pipeline::{
    separate, separate_into, separate_with_progress, DiffuseResolution, Optimizer, SceneInput,
    Separation, Settings, Variant, ViewCounts, ViewInput, ViewSeparation, ViewSink,
};
pub use samples::ImageRef;
