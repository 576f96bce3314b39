//! `colmap-io`: everything COLMAP writes or reads, as plain Rust structs.
//!
//! Owns: camera models (ids, parameters, projection with distortion), the sparse model in text and binary
//! (COLMAP 3.8 through 4.x, with `rigs` and `frames`), `database.db` in both schemas, PLY meshes, image files
//! and the sRGB transfer, and the discovery of a workspace's layout.
//!
//! Never does: any of the highlight-removal maths (that is `hlr-solver`), any command-line handling (that is
//! `hlr-stage`), or any write into a folder the caller did not name.

pub mod camera;
pub mod database;
pub mod error;

pub use camera::{Camera, CameraModel};
pub use database::{
    image_ids_from_pair_id, pair_id_from_image_ids, Database, DatabaseSchema, DatabaseWriter,
    DbFrame, DbFrameData, DbImage, DbImagePrior, DbRig, DbRigSensor, Descriptors, Keypoints,
    PairMatches, PosePrior, TwoViewGeometry,
};
pub use error::{Error, Result};
