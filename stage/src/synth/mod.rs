//! `hlr synth`: synthetic studio captures of a face with ground truth (what cross-polarisation gives in
//! the paper's lab set), built to reproduce the situation the design says the method meets: a mesh
//! coarser than the pixels and dented under the highlights, skin texture finer than the mesh, and a
//! specular lobe that is not the solver's model.
//!
//! Pure generation: `head` (true mesh, rough reconstruction-like mesh), `skin` (albedo and specular
//! maps), `lighting` (SH environment, chromaticity, lights), `specular` (GGX lobe), `capture` (camera arc,
//! COLMAP poses and intrinsics), `render` (shading, sensor noise, highlight sites), on a seeded `rng` and
//! solid `noise`. All in the head frame described in `head`. Then `image` renders a view through the
//! solver's rasterizer, and `workspace` writes the COLMAP workspace and its ground truth (`run`, the
//! subcommand).

pub mod capture;
pub mod head;
pub mod image;
pub mod lighting;
pub mod noise;
pub mod props;
pub mod render;
pub mod rng;
pub mod skin;
pub mod specular;
pub mod vec3;
pub mod workspace;

pub use workspace::run;
