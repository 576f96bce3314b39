//! `colmap-io`: everything COLMAP writes or reads, as plain Rust structs.
//!
//! Owns: camera models (ids, parameters, projection with distortion), the sparse model in text and binary
//! (COLMAP 3.8 through 4.x, with `rigs` and `frames`), `database.db` in both schemas, PLY meshes, image files
//! (with the photographs' metadata carried from input to output) and the sRGB transfer, and the discovery of a
//! workspace's layout.
//!
//! Crates for the containers: `image` and `exr` for pixels; `img-parts` for the metadata of JPEG (APPn segments)
//! and PNG (chunks), because it reads and writes them as the bytes they are without decoding anything, is
//! maintained and small, and needs no system library; `tiff` (the one `image` builds on) for TIFF tags.
//!
//! Never does: any of the highlight-removal maths (that is `hlr-solver`), any command-line handling (that is
//! `hlr-stage`), or any write into a folder the caller did not name.

pub mod camera;
pub mod database;
pub mod error;
mod exr_rle;
pub mod image_file;
pub mod image_integrity;
pub mod mesh;
pub mod metadata;
#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap
mod mutation;
pub mod pose;
pub mod sparse;
pub mod srgb;
pub mod workspace;

pub use camera::{Camera, CameraModel};
pub use database::{
    image_ids_from_pair_id, pair_id_from_image_ids, Database, DatabaseSchema, DatabaseWriter,
    DbFrame, DbFrameData, DbImage, DbImagePrior, DbRig, DbRigSensor, Descriptors, Keypoints,
    PairMatches, PosePrior, TwoViewGeometry,
};
pub use error::{Error, Result};
pub use image_file::{
    check_dimensions, check_size, image_dimensions, read_image, read_image_header,
    read_image_stored, write_exr, write_grey8_png, write_image, Encoding, FileFormat, ImageInfo,
    RgbImage, StoredImage,
};
pub use image_integrity::check_image_integrity;
pub use mesh::{read_ply, write_ply, Mesh, MeshDefects};
pub use metadata::{read_metadata, write_image_with_metadata, ImageMetadata};
pub use pose::Rigid3;
pub use sparse::{
    detect_format, detect_text_dialect, read_binary, read_reconstruction, read_text, write_binary,
    write_text, write_text_dialect, DataId, Frame, Image, Point2D, Point3D, Reconstruction, Rig,
    RigSensor, SensorId, SensorType, SparseFormat, TextDialect, TrackElement,
};
pub use srgb::{linear_from_srgb, srgb_from_linear};
pub use workspace::{Layout, Workspace, WorkspaceOverrides};
