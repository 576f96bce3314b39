//! The sparse model (`sparse/N/`): `cameras`, `images`, `points3D` and, since COLMAP 3.12, `rigs` and
//! `frames`, in COLMAP's binary (`.bin`) or text (`.txt`) form.
//!
//! Records are kept in file order and every number exactly as read, so reading a model and writing it back
//! in the same form gives the same bytes (for text: floats are formatted as C++ streams do at precision 17,
//! and [`TextDialect`] picks the COLMAP version's line ends). Layouts follow COLMAP's
//! `scene/reconstruction_io_binary.cc` and `scene/reconstruction_io_text.cc` (3.8: `base/reconstruction.cc`);
//! a model pycolmap 4.2.1 wrote (rigs, frames, OPENCV cameras) came back byte-identical in both forms.

pub(crate) mod binary;
mod rig;
pub(crate) mod text;

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap
pub(crate) mod tests;

use std::path::Path;

use serde::Serialize;

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::pose::Rigid3;

pub use binary::{read_binary, write_binary};
pub use rig::{DataId, Frame, Rig, RigSensor, SensorId, SensorType};
pub use text::{detect_text_dialect, read_text, write_text, write_text_dialect, TextDialect};

/// One keypoint of an image and the 3D point it observes, if any.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Point2D {
    /// Pixel coordinates (centre of the top-left pixel at (0.5, 0.5)).
    pub xy: [f64; 2],
    /// The observed 3D point; `None` is stored as 2^64-1 in binary and -1 in text.
    pub point3d_id: Option<u64>,
}

/// One registered image of `images.{bin,txt}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Image {
    /// COLMAP's image id (the database's).
    pub image_id: u32,
    /// World-to-camera pose: `x_cam = R x_world + t`.
    pub cam_from_world: Rigid3,
    /// The camera (intrinsics) it was taken with.
    pub camera_id: u32,
    /// Path relative to the image folder, `/`-separated (may contain `/`).
    pub name: String,
    /// Its keypoints, in keypoint order (a track's `point2d_idx` indexes this).
    pub points2d: Vec<Point2D>,
}

/// One observation of a 3D point: image and keypoint index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub struct TrackElement {
    /// The observing image.
    pub image_id: u32,
    /// Index into that image's `points2d`.
    pub point2d_idx: u32,
}

/// One point of `points3D.{bin,txt}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Point3D {
    /// COLMAP's point id.
    pub point3d_id: u64,
    /// World position.
    pub xyz: [f64; 3],
    /// sRGB colour.
    pub color: [u8; 3],
    /// Mean reprojection error in pixels (-1 where COLMAP has not computed it).
    pub error: f64,
    /// The observations.
    pub track: Vec<TrackElement>,
}

/// A whole sparse model, records in file order.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Reconstruction {
    /// `cameras.{bin,txt}`.
    pub cameras: Vec<Camera>,
    /// `images.{bin,txt}`.
    pub images: Vec<Image>,
    /// `points3D.{bin,txt}`.
    pub points3d: Vec<Point3D>,
    /// `rigs.{bin,txt}`, `None` where the model has none (written before COLMAP 3.12).
    pub rigs: Option<Vec<Rig>>,
    /// `frames.{bin,txt}`, `None` where the model has none (written before COLMAP 3.12).
    pub frames: Option<Vec<Frame>>,
}

impl Reconstruction {
    /// The camera with this id (a linear scan: build a map for many look-ups).
    pub fn camera(&self, camera_id: u32) -> Option<&Camera> {
        self.cameras.iter().find(|c| c.camera_id == camera_id)
    }
    /// The image with this id (a linear scan: build a map for many look-ups).
    pub fn image(&self, image_id: u32) -> Option<&Image> {
        self.images.iter().find(|i| i.image_id == image_id)
    }
    /// The image with this name (relative path, exact match).
    pub fn image_by_name(&self, name: &str) -> Option<&Image> {
        self.images.iter().find(|i| i.name == name)
    }
    /// The 3D point with this id (a linear scan: build a map for many look-ups).
    pub fn point3d(&self, point3d_id: u64) -> Option<&Point3D> {
        self.points3d.iter().find(|p| p.point3d_id == point3d_id)
    }
    /// How many keypoints observe a 3D point, over all images (COLMAP's `ComputeNumObservations`, which the
    /// text headers' means are computed from).
    pub fn num_observations(&self) -> usize {
        self.images
            .iter()
            .map(|i| i.points2d.iter().filter(|p| p.point3d_id.is_some()).count())
            .sum()
    }
}

/// Which of COLMAP's two encodings a sparse model folder holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum SparseFormat {
    /// `cameras.bin`, `images.bin`, `points3D.bin` (little-endian).
    Binary,
    /// `cameras.txt`, `images.txt`, `points3D.txt`.
    Text,
}

/// The three files every model has, without extension.
const REQUIRED: [&str; 3] = ["cameras", "images", "points3D"];

/// The encoding of the model in `dir`: `Binary` when all three `.bin` files are there (COLMAP's own reader
/// prefers them too), else `Text` when all three `.txt` files are, else `None`.
pub fn detect_format(dir: impl AsRef<Path>) -> Option<SparseFormat> {
    let dir = dir.as_ref();
    let has_all = |ext: &str| {
        REQUIRED
            .iter()
            .all(|n| dir.join(format!("{n}.{ext}")).is_file())
    };
    if has_all("bin") {
        Some(SparseFormat::Binary)
    } else if has_all("txt") {
        Some(SparseFormat::Text)
    } else {
        None
    }
}

/// Reads the model in `dir` in whichever encoding it holds (binary preferred), and says which.
pub fn read_reconstruction(dir: impl AsRef<Path>) -> Result<(Reconstruction, SparseFormat)> {
    let dir = dir.as_ref();
    match detect_format(dir) {
        Some(SparseFormat::Binary) => Ok((read_binary(dir)?, SparseFormat::Binary)),
        Some(SparseFormat::Text) => Ok((read_text(dir)?, SparseFormat::Text)),
        None => Err(Error::format(
            dir,
            "not a sparse model: needs cameras, images and points3D, all .bin or all .txt",
        )),
    }
}

/// Reads a whole file, naming it on failure.
fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Writes a whole file, naming it on failure.
fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// Checks what a writer cannot encode so that the reader could not read back: a camera whose parameter
/// count is not its model's, a rig with sensors but no reference sensor.
fn check_writable(dir: &Path, ext: &str, rec: &Reconstruction) -> Result<()> {
    for c in &rec.cameras {
        if c.params.len() != c.model.num_params() {
            return Err(Error::format(
                dir.join(format!("cameras.{ext}")),
                format!(
                    "camera {}: model {} takes {} parameters, the camera has {}",
                    c.camera_id,
                    c.model,
                    c.model.num_params(),
                    c.params.len()
                ),
            ));
        }
    }
    for r in rec.rigs.iter().flatten() {
        if r.ref_sensor.is_none() && !r.sensors.is_empty() {
            return Err(Error::format(
                dir.join(format!("rigs.{ext}")),
                format!("rig {}: has sensors but no reference sensor", r.rig_id),
            ));
        }
    }
    Ok(())
}
