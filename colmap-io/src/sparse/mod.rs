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

use std::path::{Path, PathBuf};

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
    let has_all = |ext: &str| REQUIRED.iter().all(|n| part_path(dir, n, ext).is_file());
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

/// The file of part `name` (`cameras`, `rigs`, ...) of the model in `dir` in the encoding with extension
/// `ext`: every reader, writer and check names the files the same way.
fn part_path(dir: &Path, name: &str, ext: &str) -> PathBuf {
    dir.join(format!("{name}.{ext}"))
}

/// One encoding's file extension and its parser of each part, so that one reader serves both encodings.
struct PartParsers {
    /// `"bin"` or `"txt"`.
    ext: &'static str,
    /// `cameras.{ext}`.
    cameras: fn(&Path, &[u8]) -> Result<Vec<Camera>>,
    /// `images.{ext}`.
    images: fn(&Path, &[u8]) -> Result<Vec<Image>>,
    /// `points3D.{ext}`.
    points3d: fn(&Path, &[u8]) -> Result<Vec<Point3D>>,
    /// `rigs.{ext}`.
    rigs: fn(&Path, &[u8]) -> Result<Vec<Rig>>,
    /// `frames.{ext}`.
    frames: fn(&Path, &[u8]) -> Result<Vec<Frame>>,
}

/// The model in `dir` read with one encoding's parsers: the three required parts, then rigs and frames
/// where their files exist (the reader behind [`read_binary`] and [`read_text`]).
fn reconstruction_from_dir(dir: &Path, parsers: &PartParsers) -> Result<Reconstruction> {
    let ext = parsers.ext;
    Ok(Reconstruction {
        cameras: part_from_file(&part_path(dir, "cameras", ext), parsers.cameras)?,
        images: part_from_file(&part_path(dir, "images", ext), parsers.images)?,
        points3d: part_from_file(&part_path(dir, "points3D", ext), parsers.points3d)?,
        rigs: optional_part_from_file(&part_path(dir, "rigs", ext), parsers.rigs)?,
        frames: optional_part_from_file(&part_path(dir, "frames", ext), parsers.frames)?,
    })
}

/// One part parsed from its file.
fn part_from_file<T>(path: &Path, parse: fn(&Path, &[u8]) -> Result<T>) -> Result<T> {
    parse(path, &read_file(path)?)
}

/// One optional part parsed from its file, `None` where the file does not exist.
fn optional_part_from_file<T>(
    path: &Path,
    parse: fn(&Path, &[u8]) -> Result<T>,
) -> Result<Option<T>> {
    if path.exists() {
        part_from_file(path, parse).map(Some)
    } else {
        Ok(None)
    }
}

/// A model's files, encoded, before any is written (so that an encoding error leaves the folder as it was).
struct EncodedParts {
    /// `cameras.{ext}`.
    cameras: Vec<u8>,
    /// `images.{ext}`.
    images: Vec<u8>,
    /// `points3D.{ext}`.
    points3d: Vec<u8>,
    /// `rigs.{ext}`, `None` where the model has no rigs.
    rigs: Option<Vec<u8>>,
    /// `frames.{ext}`, `None` where the model has no frames.
    frames: Option<Vec<u8>>,
}

/// Writes the encoded parts into `dir` with extension `ext` in COLMAP's order, a part the model lacks not
/// at all (an existing file of it is left alone): the writing behind [`write_binary`] and
/// [`write_text_dialect`].
fn write_parts(dir: &Path, ext: &str, parts: &EncodedParts) -> Result<()> {
    write_file(&part_path(dir, "cameras", ext), &parts.cameras)?;
    write_file(&part_path(dir, "images", ext), &parts.images)?;
    write_file(&part_path(dir, "points3D", ext), &parts.points3d)?;
    if let Some(rigs) = &parts.rigs {
        write_file(&part_path(dir, "rigs", ext), rigs)?;
    }
    if let Some(frames) = &parts.frames {
        write_file(&part_path(dir, "frames", ext), frames)?;
    }
    Ok(())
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
                part_path(dir, "cameras", ext),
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
                part_path(dir, "rigs", ext),
                format!("rig {}: has sensors but no reference sensor", r.rig_id),
            ));
        }
    }
    Ok(())
}
