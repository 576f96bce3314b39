//! What can make the separation impossible, said in terms a photogrammetry user can act on.

use crate::raster::RasterError;

/// Why [`crate::pipeline::separate`] (or the sample extraction under it) could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolverError {
    /// No views were given.
    #[error("no views were given: the separation needs at least one image that sees the mesh")]
    NoViews,
    /// The mesh has no vertices or no triangles.
    #[error("the mesh is empty ({vertices} vertices, {faces} faces)")]
    EmptyMesh {
        /// Vertex count.
        vertices: usize,
        /// Face count.
        faces: usize,
    },
    /// The mesh's faces or size are unusable.
    #[error("the mesh: {0}")]
    Mesh(String),
    /// A per-vertex attribute list does not have one entry per vertex.
    #[error("the mesh has {vertices} vertices but {what} has {len} entries")]
    AttributeLength {
        /// Which attribute (`"normals"`, `"colors"`).
        what: &'static str,
        /// Vertex count.
        vertices: usize,
        /// The attribute's length.
        len: usize,
    },
    /// A view's image, mask or camera does not fit together.
    #[error("view {view} ({name}): {message}")]
    View {
        /// The view's index in the input.
        view: usize,
        /// The view's name (the image's name in the model).
        name: String,
        /// What is wrong.
        message: String,
    },
    /// The rasterizer refused a view.
    #[error("view {view} ({name}): {cause}")]
    Raster {
        /// The view's index in the input.
        view: usize,
        /// The view's name.
        name: String,
        /// The rasterizer's error.
        cause: RasterError,
    },
    /// No pixel of any view sees the mesh.
    #[error("the mesh is not seen by any camera: check it is in the model's coordinate frame")]
    NotSeen,
    /// Every pixel that sees the mesh is saturated (or not finite).
    #[error(
        "all {covered} pixels that see the mesh are saturated (a channel at or above {threshold} linear) or not finite: \
         nothing is left to fit; lower the exposure, or raise the saturation level"
    )]
    AllSaturated {
        /// Pixels that see the mesh, over all views.
        covered: usize,
        /// The linear saturation threshold used.
        threshold: f32,
    },
    /// The objective became NaN or infinite.
    #[error("stage {stage}: the objective is not finite at iteration {iteration} (the optimisation diverged)")]
    Diverged {
        /// The stage (`"mirror"` or `"dichromatic"`).
        stage: &'static str,
        /// The iteration at which it happened.
        iteration: usize,
    },
    /// A setting is out of range.
    #[error("invalid setting: {0}")]
    Settings(String),
}
