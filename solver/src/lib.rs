//! `hlr-solver`: the multi-view highlight-removal method of the paper, on plain structs from `colmap-io`.
//!
//! Owns: spherical harmonics, the rasterizer, reflection models, energies and their gradients, optimisers,
//! the two-stage pipeline, the single-image baselines and the evaluation metrics.
//!
//! Never does: file access of any kind. Cameras, meshes and images come in and go out as structs.

/// Why a separation cannot run.
pub mod error;
/// Per-view rasterizer: visible triangle, perspective-correct barycentric weights and depth per pixel.
pub mod raster;
/// Deterministic parallel sums and the ordered per-vertex scatter of per-pixel contributions.
pub mod reduce;
/// The usable pixels of every view (Ω_j) with triangles, weights and colours; saturation; mirror directions.
pub mod samples;
/// Real spherical harmonics of order 2: lighting radiance, Lambertian shading, sphere directions.
pub mod sh;


pub use error::SolverError;
pub use samples::ImageRef;
