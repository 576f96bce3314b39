//! The binary sparse model, little-endian, field by field as COLMAP's `scene/reconstruction_io_binary.cc`
//! reads and writes it (the same layout since 3.x for cameras/images/points3D; rigs/frames since 3.12).
//!
//! Every count is checked against the bytes left before anything is allocated from it, so a corrupt or
//! hostile file fails at once with a message naming the record, never with a huge allocation or a panic.

use std::path::Path;

use super::rig::{DataId, Frame, Rig, RigSensor, SensorId, SensorType};
use super::{
    check_writable, part_path, reconstruction_from_dir, write_parts, EncodedParts, Image,
    PartParsers, Point2D, Point3D, Reconstruction, TrackElement,
};
use crate::camera::{Camera, CameraModel};
use crate::error::{Error, Result};
use crate::pose::Rigid3;

/// The binary marker of a keypoint without a 3D point (`kInvalidPoint3DId`).
const NO_POINT3D: u64 = u64::MAX;

/// Smallest possible record sizes in bytes, used to bound counts before allocating.
const CAMERA_MIN: usize = 4 + 4 + 8 + 8;
const IMAGE_MIN: usize = 4 + 7 * 8 + 4 + 1 + 8;
const POINT2D_SIZE: usize = 3 * 8;
const POINT3D_MIN: usize = 8 + 3 * 8 + 3 + 8 + 8;
const TRACK_ELEMENT_SIZE: usize = 4 + 4;
const RIG_MIN: usize = 4 + 4;
const RIG_SENSOR_MIN: usize = 4 + 4 + 1;
const FRAME_MIN: usize = 4 + 4 + 7 * 8 + 4;
const DATA_ID_SIZE: usize = 4 + 4 + 8;

/// The binary extension and parsers.
const BINARY: PartParsers = PartParsers {
    ext: "bin",
    cameras: cameras_from_bytes,
    images: images_from_bytes,
    points3d: points3d_from_bytes,
    rigs: rigs_from_bytes,
    frames: frames_from_bytes,
};

/// Reads the model in `dir` from `cameras.bin`, `images.bin`, `points3D.bin`, and `rigs.bin` /
/// `frames.bin` where they exist.
pub fn read_binary(dir: impl AsRef<Path>) -> Result<Reconstruction> {
    reconstruction_from_dir(dir.as_ref(), &BINARY)
}

/// Writes the model into `dir` as `cameras.bin`, `images.bin`, `points3D.bin`, plus `rigs.bin` /
/// `frames.bin` when the model has them (an existing file of a part the model lacks is left alone).
pub fn write_binary(dir: impl AsRef<Path>, rec: &Reconstruction) -> Result<()> {
    let dir = dir.as_ref();
    check_writable(dir, "bin", rec)?;
    let parts = EncodedParts {
        cameras: cameras_to_bytes(&rec.cameras),
        images: images_to_bytes(&part_path(dir, "images", "bin"), &rec.images)?,
        points3d: points3d_to_bytes(&rec.points3d),
        rigs: rec
            .rigs
            .as_deref()
            .map(|r| rigs_to_bytes(&part_path(dir, "rigs", "bin"), r))
            .transpose()?,
        frames: rec
            .frames
            .as_deref()
            .map(|f| frames_to_bytes(&part_path(dir, "frames", "bin"), f))
            .transpose()?,
    };
    write_parts(dir, "bin", &parts)
}

/// A cursor over a whole file; errors carry the byte offset, the caller adds the file and record.
struct Bytes<'a> {
    data: &'a [u8],
    pos: usize,
}

/// An error message before the file name is attached.
type Msg = String;

impl<'a> Bytes<'a> {
    fn new(data: &'a [u8]) -> Self {
        Bytes { data, pos: 0 }
    }
    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
    fn take<const N: usize>(&mut self, what: &str) -> std::result::Result<[u8; N], Msg> {
        let end = self
            .pos
            .checked_add(N)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| {
                format!(
                    "file ends at byte {} while reading {what} ({N} bytes needed, {} left)",
                    self.data.len(),
                    self.remaining()
                )
            })?;
        let mut out = [0u8; N];
        out.copy_from_slice(&self.data[self.pos..end]);
        self.pos = end;
        Ok(out)
    }
    fn u8(&mut self, what: &str) -> std::result::Result<u8, Msg> {
        self.take::<1>(what).map(|b| b[0])
    }
    fn u32(&mut self, what: &str) -> std::result::Result<u32, Msg> {
        self.take(what).map(u32::from_le_bytes)
    }
    fn i32(&mut self, what: &str) -> std::result::Result<i32, Msg> {
        self.take(what).map(i32::from_le_bytes)
    }
    fn u64(&mut self, what: &str) -> std::result::Result<u64, Msg> {
        self.take(what).map(u64::from_le_bytes)
    }
    fn f64(&mut self, what: &str) -> std::result::Result<f64, Msg> {
        self.take(what).map(f64::from_le_bytes)
    }
    fn pose(&mut self, what: &str) -> std::result::Result<Rigid3, Msg> {
        let mut v = [0.0; 7];
        for x in &mut v {
            *x = self.f64(what)?;
        }
        Ok(Rigid3 {
            rotation: [v[0], v[1], v[2], v[3]],
            translation: [v[4], v[5], v[6]],
        })
    }
    /// A count of records each at least `min_size` bytes long, checked against what is left so that it
    /// is safe to allocate.
    fn count(
        &mut self,
        count: u64,
        items: &str,
        min_size: usize,
    ) -> std::result::Result<usize, Msg> {
        let left = self.remaining();
        let fits = usize::try_from(count)
            .ok()
            .filter(|&c| c.checked_mul(min_size).is_some_and(|b| b <= left));
        fits.ok_or_else(|| {
            format!("claims {count} {items} but only {left} bytes remain (each needs at least {min_size})")
        })
    }
    fn sensor(&mut self, what: &str) -> std::result::Result<SensorId, Msg> {
        let t = self.i32(what)?;
        let sensor_type = SensorType::from_id(t).ok_or_else(|| {
            format!("{what}: sensor type {t} is not one COLMAP defines (-1, 0, 1)")
        })?;
        let id = self.u32(what)?;
        Ok(SensorId { sensor_type, id })
    }
    /// Fails when bytes follow the last record: COLMAP never writes any, so they mean a corrupt count.
    fn finish(&self, items: &str) -> std::result::Result<(), Msg> {
        match self.remaining() {
            0 => Ok(()),
            n => Err(format!(
                "{n} bytes left after the last of the {items} the header announced"
            )),
        }
    }
}

/// Parses `cameras.bin` (`path` names it in errors).
pub(crate) fn cameras_from_bytes(path: &Path, data: &[u8]) -> Result<Vec<Camera>> {
    let err = |m: Msg| Error::format(path, m);
    let mut b = Bytes::new(data);
    let n = b.u64("the camera count").map_err(err)?;
    let n = b
        .count(n, "cameras", CAMERA_MIN)
        .map_err(|m| err(format!("header {m}")))?;
    let mut cameras = Vec::with_capacity(n);
    for i in 0..n {
        let rec = |b: &mut Bytes| -> std::result::Result<Camera, Msg> {
            let camera_id = b.u32("camera_id")?;
            let ctx = |m: Msg| format!("camera {camera_id}: {m}");
            let model_id = b.i32("model_id").map_err(ctx)?;
            let model = CameraModel::from_id(i64::from(model_id))
                .ok_or_else(|| ctx(format!("unknown camera model id {model_id}")))?;
            let width = b.u64("width").map_err(ctx)?;
            let height = b.u64("height").map_err(ctx)?;
            let mut params = Vec::with_capacity(model.num_params());
            for name in model.param_names() {
                params.push(b.f64(name).map_err(ctx)?);
            }
            Ok(Camera {
                camera_id,
                model,
                width,
                height,
                params,
            })
        };
        cameras.push(rec(&mut b).map_err(|m| err(format!("record {} of {n}: {m}", i + 1)))?);
    }
    b.finish("cameras").map_err(err)?;
    Ok(cameras)
}

/// Parses `images.bin` (`path` names it in errors).
pub(crate) fn images_from_bytes(path: &Path, data: &[u8]) -> Result<Vec<Image>> {
    let err = |m: Msg| Error::format(path, m);
    let mut b = Bytes::new(data);
    let n = b.u64("the image count").map_err(err)?;
    let n = b
        .count(n, "images", IMAGE_MIN)
        .map_err(|m| err(format!("header {m}")))?;
    let mut images = Vec::with_capacity(n);
    for i in 0..n {
        let rec = |b: &mut Bytes| -> std::result::Result<Image, Msg> {
            let image_id = b.u32("image_id")?;
            let ctx = |m: Msg| format!("image {image_id}: {m}");
            let cam_from_world = b.pose("cam_from_world").map_err(ctx)?;
            let camera_id = b.u32("camera_id").map_err(ctx)?;
            let rest = &b.data[b.pos..];
            let len = rest
                .iter()
                .position(|&c| c == 0)
                .ok_or_else(|| ctx("name has no terminating NUL".into()))?;
            let name = std::str::from_utf8(&rest[..len])
                .map_err(|e| ctx(format!("name is not valid UTF-8 ({e})")))?
                .to_owned();
            b.pos += len + 1;
            let np = b.u64("num_points2D").map_err(ctx)?;
            let np = b.count(np, "points2D", POINT2D_SIZE).map_err(ctx)?;
            let mut points2d = Vec::with_capacity(np);
            for _ in 0..np {
                let x = b.f64("point2D x").map_err(ctx)?;
                let y = b.f64("point2D y").map_err(ctx)?;
                let id = b.u64("point3D_id").map_err(ctx)?;
                points2d.push(Point2D {
                    xy: [x, y],
                    point3d_id: (id != NO_POINT3D).then_some(id),
                });
            }
            Ok(Image {
                image_id,
                cam_from_world,
                camera_id,
                name,
                points2d,
            })
        };
        images.push(rec(&mut b).map_err(|m| err(format!("record {} of {n}: {m}", i + 1)))?);
    }
    b.finish("images").map_err(err)?;
    Ok(images)
}

/// Parses `points3D.bin` (`path` names it in errors).
pub(crate) fn points3d_from_bytes(path: &Path, data: &[u8]) -> Result<Vec<Point3D>> {
    let err = |m: Msg| Error::format(path, m);
    let mut b = Bytes::new(data);
    let n = b.u64("the point count").map_err(err)?;
    let n = b
        .count(n, "points", POINT3D_MIN)
        .map_err(|m| err(format!("header {m}")))?;
    let mut points = Vec::with_capacity(n);
    for i in 0..n {
        let rec = |b: &mut Bytes| -> std::result::Result<Point3D, Msg> {
            let point3d_id = b.u64("point3D_id")?;
            let ctx = |m: Msg| format!("point {point3d_id}: {m}");
            let mut xyz = [0.0; 3];
            for v in &mut xyz {
                *v = b.f64("xyz").map_err(ctx)?;
            }
            let mut color = [0u8; 3];
            for c in &mut color {
                *c = b.u8("rgb").map_err(ctx)?;
            }
            let error = b.f64("error").map_err(ctx)?;
            let nt = b.u64("track_length").map_err(ctx)?;
            let nt = b
                .count(nt, "track elements", TRACK_ELEMENT_SIZE)
                .map_err(ctx)?;
            let mut track = Vec::with_capacity(nt);
            for _ in 0..nt {
                let image_id = b.u32("track image_id").map_err(ctx)?;
                let point2d_idx = b.u32("track point2D_idx").map_err(ctx)?;
                track.push(TrackElement {
                    image_id,
                    point2d_idx,
                });
            }
            Ok(Point3D {
                point3d_id,
                xyz,
                color,
                error,
                track,
            })
        };
        points.push(rec(&mut b).map_err(|m| err(format!("record {} of {n}: {m}", i + 1)))?);
    }
    b.finish("points").map_err(err)?;
    Ok(points)
}

/// Parses `rigs.bin` (`path` names it in errors).
pub(crate) fn rigs_from_bytes(path: &Path, data: &[u8]) -> Result<Vec<Rig>> {
    let err = |m: Msg| Error::format(path, m);
    let mut b = Bytes::new(data);
    let n = b.u64("the rig count").map_err(err)?;
    let n = b
        .count(n, "rigs", RIG_MIN)
        .map_err(|m| err(format!("header {m}")))?;
    let mut rigs = Vec::with_capacity(n);
    for i in 0..n {
        let rec = |b: &mut Bytes| -> std::result::Result<Rig, Msg> {
            let rig_id = b.u32("rig_id")?;
            let ctx = |m: Msg| format!("rig {rig_id}: {m}");
            let ns = b.u32("num_sensors").map_err(ctx)?;
            if ns == 0 {
                return Ok(Rig {
                    rig_id,
                    ref_sensor: None,
                    sensors: Vec::new(),
                });
            }
            let ref_sensor = Some(b.sensor("reference sensor").map_err(ctx)?);
            let others = b
                .count(u64::from(ns - 1), "non-reference sensors", RIG_SENSOR_MIN)
                .map_err(ctx)?;
            let mut sensors = Vec::with_capacity(others);
            for _ in 0..others {
                let sensor = b.sensor("sensor").map_err(ctx)?;
                let sensor_from_rig = match b.u8("has_pose").map_err(ctx)? {
                    0 => None,
                    1 => Some(b.pose("sensor_from_rig").map_err(ctx)?),
                    v => return Err(ctx(format!("has_pose byte is {v}, expected 0 or 1"))),
                };
                sensors.push(RigSensor {
                    sensor,
                    sensor_from_rig,
                });
            }
            Ok(Rig {
                rig_id,
                ref_sensor,
                sensors,
            })
        };
        rigs.push(rec(&mut b).map_err(|m| err(format!("record {} of {n}: {m}", i + 1)))?);
    }
    b.finish("rigs").map_err(err)?;
    Ok(rigs)
}

/// Parses `frames.bin` (`path` names it in errors).
pub(crate) fn frames_from_bytes(path: &Path, data: &[u8]) -> Result<Vec<Frame>> {
    let err = |m: Msg| Error::format(path, m);
    let mut b = Bytes::new(data);
    let n = b.u64("the frame count").map_err(err)?;
    let n = b
        .count(n, "frames", FRAME_MIN)
        .map_err(|m| err(format!("header {m}")))?;
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let rec = |b: &mut Bytes| -> std::result::Result<Frame, Msg> {
            let frame_id = b.u32("frame_id")?;
            let ctx = |m: Msg| format!("frame {frame_id}: {m}");
            let rig_id = b.u32("rig_id").map_err(ctx)?;
            let rig_from_world = b.pose("rig_from_world").map_err(ctx)?;
            let nd = b.u32("num_data_ids").map_err(ctx)?;
            let nd = b
                .count(u64::from(nd), "data ids", DATA_ID_SIZE)
                .map_err(ctx)?;
            let mut data_ids = Vec::with_capacity(nd);
            for _ in 0..nd {
                let sensor = b.sensor("data id sensor").map_err(ctx)?;
                let data_id = b.u64("data_id").map_err(ctx)?;
                data_ids.push(DataId { sensor, data_id });
            }
            Ok(Frame {
                frame_id,
                rig_id,
                rig_from_world,
                data_ids,
            })
        };
        frames.push(rec(&mut b).map_err(|m| err(format!("record {} of {n}: {m}", i + 1)))?);
    }
    b.finish("frames").map_err(err)?;
    Ok(frames)
}

fn put_pose(out: &mut Vec<u8>, p: &Rigid3) {
    for v in p.rotation.iter().chain(&p.translation) {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn put_sensor(out: &mut Vec<u8>, s: &SensorId) {
    out.extend_from_slice(&s.sensor_type.id().to_le_bytes());
    out.extend_from_slice(&s.id.to_le_bytes());
}

fn len_u64(n: usize) -> [u8; 8] {
    (n as u64).to_le_bytes()
}

/// Encodes `cameras.bin` (parameter counts already checked).
pub(crate) fn cameras_to_bytes(cameras: &[Camera]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + cameras.len() * (CAMERA_MIN + 12 * 8));
    out.extend_from_slice(&len_u64(cameras.len()));
    for c in cameras {
        out.extend_from_slice(&c.camera_id.to_le_bytes());
        out.extend_from_slice(&c.model.id().to_le_bytes());
        out.extend_from_slice(&c.width.to_le_bytes());
        out.extend_from_slice(&c.height.to_le_bytes());
        for p in &c.params {
            out.extend_from_slice(&p.to_le_bytes());
        }
    }
    out
}

/// Encodes `images.bin`; a name with a NUL byte cannot be stored and is an error.
pub(crate) fn images_to_bytes(path: &Path, images: &[Image]) -> Result<Vec<u8>> {
    let size: usize = images
        .iter()
        .map(|i| IMAGE_MIN + i.name.len() + i.points2d.len() * POINT2D_SIZE)
        .sum();
    let mut out = Vec::with_capacity(8 + size);
    out.extend_from_slice(&len_u64(images.len()));
    for im in images {
        if im.name.as_bytes().contains(&0) {
            return Err(Error::format(
                path,
                format!("image {}: name contains a NUL byte", im.image_id),
            ));
        }
        out.extend_from_slice(&im.image_id.to_le_bytes());
        put_pose(&mut out, &im.cam_from_world);
        out.extend_from_slice(&im.camera_id.to_le_bytes());
        out.extend_from_slice(im.name.as_bytes());
        out.push(0);
        out.extend_from_slice(&len_u64(im.points2d.len()));
        for p in &im.points2d {
            out.extend_from_slice(&p.xy[0].to_le_bytes());
            out.extend_from_slice(&p.xy[1].to_le_bytes());
            out.extend_from_slice(&p.point3d_id.unwrap_or(NO_POINT3D).to_le_bytes());
        }
    }
    Ok(out)
}

/// Encodes `points3D.bin`.
pub(crate) fn points3d_to_bytes(points: &[Point3D]) -> Vec<u8> {
    let size: usize = points
        .iter()
        .map(|p| POINT3D_MIN + p.track.len() * TRACK_ELEMENT_SIZE)
        .sum();
    let mut out = Vec::with_capacity(8 + size);
    out.extend_from_slice(&len_u64(points.len()));
    for p in points {
        out.extend_from_slice(&p.point3d_id.to_le_bytes());
        for v in &p.xyz {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&p.color);
        out.extend_from_slice(&p.error.to_le_bytes());
        out.extend_from_slice(&len_u64(p.track.len()));
        for t in &p.track {
            out.extend_from_slice(&t.image_id.to_le_bytes());
            out.extend_from_slice(&t.point2d_idx.to_le_bytes());
        }
    }
    out
}

/// Encodes `rigs.bin` (reference sensors already checked); more than 2^32-1 sensors is an error.
pub(crate) fn rigs_to_bytes(path: &Path, rigs: &[Rig]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    out.extend_from_slice(&len_u64(rigs.len()));
    for r in rigs {
        let ns = u32::try_from(r.num_sensors()).map_err(|_| {
            Error::format(
                path,
                format!("rig {}: too many sensors for a u32 count", r.rig_id),
            )
        })?;
        out.extend_from_slice(&r.rig_id.to_le_bytes());
        out.extend_from_slice(&ns.to_le_bytes());
        if let Some(s) = &r.ref_sensor {
            put_sensor(&mut out, s);
        }
        for s in &r.sensors {
            put_sensor(&mut out, &s.sensor);
            match &s.sensor_from_rig {
                Some(p) => {
                    out.push(1);
                    put_pose(&mut out, p);
                }
                None => out.push(0),
            }
        }
    }
    Ok(out)
}

/// Encodes `frames.bin`; more than 2^32-1 data ids in a frame is an error.
pub(crate) fn frames_to_bytes(path: &Path, frames: &[Frame]) -> Result<Vec<u8>> {
    let size: usize = frames
        .iter()
        .map(|f| FRAME_MIN + f.data_ids.len() * DATA_ID_SIZE)
        .sum();
    let mut out = Vec::with_capacity(8 + size);
    out.extend_from_slice(&len_u64(frames.len()));
    for f in frames {
        let nd = u32::try_from(f.data_ids.len()).map_err(|_| {
            Error::format(
                path,
                format!("frame {}: too many data ids for a u32 count", f.frame_id),
            )
        })?;
        out.extend_from_slice(&f.frame_id.to_le_bytes());
        out.extend_from_slice(&f.rig_id.to_le_bytes());
        put_pose(&mut out, &f.rig_from_world);
        out.extend_from_slice(&nd.to_le_bytes());
        for d in &f.data_ids {
            put_sensor(&mut out, &d.sensor);
            out.extend_from_slice(&d.data_id.to_le_bytes());
        }
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn hundred_byte_images_bin_claiming_2_pow_40_images_fails_fast() {
        let mut data = (1u64 << 40).to_le_bytes().to_vec();
        data.resize(100, 0);
        let start = Instant::now();
        let e = images_from_bytes(Path::new("images.bin"), &data)
            .unwrap_err()
            .to_string();
        assert!(start.elapsed() < Duration::from_millis(100));
        assert!(e.starts_with("images.bin: "), "{e}");
        assert!(
            e.contains("1099511627776 images") && e.contains("only 92 bytes remain"),
            "{e}"
        );
    }

    #[test]
    fn huge_points2d_count_names_the_image() {
        let im = Image {
            image_id: 3,
            cam_from_world: Rigid3::identity(),
            camera_id: 1,
            name: "a/b.jpg".into(),
            points2d: vec![
                Point2D {
                    xy: [1.0, 2.0],
                    point3d_id: None
                };
                5
            ],
        };
        let mut data = images_to_bytes(Path::new("images.bin"), &[im]).unwrap();
        let at = 8 + 4 + 56 + 4 + "a/b.jpg".len() + 1;
        data[at..at + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let e = images_from_bytes(Path::new("images.bin"), &data)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("image 3")
                && e.contains("claims 1099511627776 points2D but only 120 bytes remain"),
            "{e}"
        );
    }

    #[test]
    fn unknown_model_and_sensor_type_are_named() {
        let cam = Camera {
            camera_id: 7,
            model: CameraModel::Pinhole,
            width: 4,
            height: 3,
            params: vec![1.0; 4],
        };
        let mut data = cameras_to_bytes(&[cam]);
        data[12..16].copy_from_slice(&99i32.to_le_bytes());
        let e = cameras_from_bytes(Path::new("cameras.bin"), &data)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("camera 7") && e.contains("unknown camera model id 99"),
            "{e}"
        );

        let rig = Rig {
            rig_id: 2,
            ref_sensor: Some(SensorId {
                sensor_type: SensorType::Camera,
                id: 1,
            }),
            sensors: vec![],
        };
        let mut data = rigs_to_bytes(Path::new("rigs.bin"), &[rig]).unwrap();
        data[16..20].copy_from_slice(&5i32.to_le_bytes());
        let e = rigs_from_bytes(Path::new("rigs.bin"), &data)
            .unwrap_err()
            .to_string();
        assert!(e.contains("rig 2") && e.contains("sensor type 5"), "{e}");
    }

    #[test]
    fn trailing_bytes_and_truncation_are_errors() {
        let mut data = points3d_to_bytes(&[]);
        data.push(0);
        assert!(points3d_from_bytes(Path::new("points3D.bin"), &data).is_err());
        assert!(points3d_from_bytes(Path::new("points3D.bin"), &[1, 2, 3]).is_err());
        assert!(
            points3d_from_bytes(Path::new("points3D.bin"), &0u64.to_le_bytes())
                .unwrap()
                .is_empty()
        );
    }
}
