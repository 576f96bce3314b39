//! The text sparse model, as COLMAP's `scene/reconstruction_io_text.cc` writes it: a comment header (with
//! `# Number of ...` counts), then one line per record, fields separated by single spaces; images take two
//! lines (pose, then points2D, which may be empty).
//!
//! Floats are written the way a C++ stream at `precision(17)` writes a double (`%.17g`: 17 significant
//! digits, trailing zeros dropped), which COLMAP sets so that text loses no precision; so a model that
//! COLMAP wrote in text comes back byte for byte (in its dialect, below), and any double survives text
//! exactly.
//!
//! The writers of COLMAP versions differ in one byte: COLMAP 3.8 (`src/base/reconstruction.cc`) cuts the
//! space after the last field of a points2D line, COLMAP 3.9 and later (`scene/reconstruction_io*.cc`, whose
//! `seekp(-1)` moves the put position but does not shorten the string) leave it. [`TextDialect`] names the
//! two; [`write_text`] writes the current one, [`write_text_dialect`] either, and [`detect_text_dialect`]
//! tells which one a folder holds, so a model can be written back exactly as it came.
//!
//! Reading is a little more lenient than COLMAP: any run of spaces or tabs separates fields, and an image
//! name is the rest of its line (COLMAP stops at the first space, so names with spaces do not survive it).

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use super::rig::{DataId, Frame, Rig, RigSensor, SensorId, SensorType};
use super::{
    check_writable, part_path, read_file, reconstruction_from_dir, write_parts, EncodedParts,
    Image, PartParsers, Point2D, Point3D, Reconstruction, TrackElement,
};
use crate::camera::{Camera, CameraModel};
use crate::error::{Error, Result};
use crate::pose::Rigid3;

/// The text extension and parsers.
const TEXT: PartParsers = PartParsers {
    ext: "txt",
    cameras: cameras_from_text,
    images: images_from_text,
    points3d: points3d_from_text,
    rigs: rigs_from_text,
    frames: frames_from_text,
};

/// Reads the model in `dir` from `cameras.txt`, `images.txt`, `points3D.txt`, and `rigs.txt` /
/// `frames.txt` where they exist.
pub fn read_text(dir: impl AsRef<Path>) -> Result<Reconstruction> {
    reconstruction_from_dir(dir.as_ref(), &TEXT)
}

/// Which COLMAP version's text writer to match byte for byte (they differ only at the end of a non-empty
/// points2D line in `images.txt`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
pub enum TextDialect {
    /// COLMAP 3.8 and earlier: no space after the last points2D field.
    Legacy,
    /// COLMAP 3.9 and later, including 4.x and pycolmap 4.x: a space after the last points2D field.
    #[default]
    Current,
}

/// The dialect of the `images.txt` in `dir`, from its first non-empty points2D line; `None` when no image
/// has keypoints (then both dialects give the same bytes).
pub fn detect_text_dialect(dir: impl AsRef<Path>) -> Result<Option<TextDialect>> {
    let path = dir.as_ref().join("images.txt");
    let bytes = read_file(&path)?;
    let text = utf8(&path, &bytes)?;
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let points = lines.next().unwrap_or("");
        if !points.trim().is_empty() {
            let dialect = if points.ends_with(' ') {
                TextDialect::Current
            } else {
                TextDialect::Legacy
            };
            return Ok(Some(dialect));
        }
    }
    Ok(None)
}

/// Writes the model into `dir` as `cameras.txt`, `images.txt`, `points3D.txt`, plus `rigs.txt` /
/// `frames.txt` when the model has them (an existing file of a part the model lacks is left alone), in the
/// layout COLMAP 3.9 and later write ([`TextDialect::Current`]).
pub fn write_text(dir: impl AsRef<Path>, rec: &Reconstruction) -> Result<()> {
    write_text_dialect(dir, rec, TextDialect::Current)
}

/// [`write_text`] in the given COLMAP version's layout.
pub fn write_text_dialect(
    dir: impl AsRef<Path>,
    rec: &Reconstruction,
    dialect: TextDialect,
) -> Result<()> {
    let dir = dir.as_ref();
    check_writable(dir, "txt", rec)?;
    let parts = EncodedParts {
        cameras: cameras_to_text(&rec.cameras).into_bytes(),
        images: images_to_text(&part_path(dir, "images", "txt"), rec, dialect)?.into_bytes(),
        points3d: points3d_to_text(rec).into_bytes(),
        rigs: rec.rigs.as_deref().map(|r| rigs_to_text(r).into_bytes()),
        frames: rec
            .frames
            .as_deref()
            .map(|f| frames_to_text(f).into_bytes()),
    };
    write_parts(dir, "txt", &parts)
}

/// A double as C++'s `operator<<` writes it at `precision(17)` (printf `%.17g`), including glibc's
/// `nan`, `-nan`, `inf`, `-inf`.
pub(crate) fn g17(x: f64) -> String {
    const P: i32 = 17;
    let sign = if x.is_sign_negative() { "-" } else { "" };
    if x.is_nan() {
        return format!("{sign}nan");
    }
    if x.is_infinite() {
        return format!("{sign}inf");
    }
    // Correctly rounded to P significant digits: "d.ddddddddddddddddeX".
    let sci = format!("{:.*e}", (P - 1) as usize, x.abs());
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
    if !(-4..P).contains(&exp) {
        let frac = digits[1..].trim_end_matches('0');
        let dot = if frac.is_empty() { "" } else { "." };
        let esign = if exp < 0 { '-' } else { '+' };
        return format!("{sign}{}{dot}{frac}e{esign}{:02}", &digits[..1], exp.abs());
    }
    let (int, frac) = if exp >= 0 {
        let split = exp as usize + 1;
        (digits[..split].to_string(), digits[split..].to_string())
    } else {
        ("0".to_string(), "0".repeat((-exp - 1) as usize) + &digits)
    };
    let frac = frac.trim_end_matches('0');
    if frac.is_empty() {
        format!("{sign}{int}")
    } else {
        format!("{sign}{int}.{frac}")
    }
}

/// The file as text, or an error naming the first byte that is not UTF-8.
fn utf8<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a str> {
    std::str::from_utf8(bytes).map_err(|e| {
        Error::format(
            path,
            format!("not a text file: invalid UTF-8 at byte {}", e.valid_up_to()),
        )
    })
}

/// The data lines of a file: trimmed, with their 1-based line numbers, comments and blank lines skipped.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// The whitespace-separated fields of one line, parsed one by one with errors that name the field.
struct Fields<'a> {
    rest: &'a str,
    index: usize,
}

type Msg = String;

impl<'a> Fields<'a> {
    fn new(line: &'a str) -> Self {
        Fields {
            rest: line,
            index: 0,
        }
    }
    fn next(&mut self, what: &str) -> std::result::Result<&'a str, Msg> {
        let s = self.rest.trim_start();
        if s.is_empty() {
            return Err(format!(
                "line ends before {what} (field {})",
                self.index + 1
            ));
        }
        let end = s.find(char::is_whitespace).unwrap_or(s.len());
        self.rest = &s[end..];
        self.index += 1;
        Ok(&s[..end])
    }
    fn is_empty(&self) -> bool {
        self.rest.trim().is_empty()
    }
    fn rest(&mut self) -> &'a str {
        let r = self.rest.trim();
        self.rest = "";
        r
    }
    fn parse<T: std::str::FromStr>(&mut self, what: &str) -> std::result::Result<T, Msg> {
        let i = self.index + 1;
        let s = self.next(what)?;
        s.parse().map_err(|_| {
            format!(
                "{what} (field {i}) is `{s}`, which is not a valid {}",
                std::any::type_name::<T>()
            )
        })
    }
    fn f64(&mut self, what: &str) -> std::result::Result<f64, Msg> {
        let i = self.index + 1;
        let s = self.next(what)?;
        parse_f64(s).ok_or_else(|| format!("{what} (field {i}) is `{s}`, not a number"))
    }
    fn pose(&mut self) -> std::result::Result<Rigid3, Msg> {
        let mut v = [0.0; 7];
        for (x, name) in v.iter_mut().zip(["QW", "QX", "QY", "QZ", "TX", "TY", "TZ"]) {
            *x = self.f64(name)?;
        }
        Ok(Rigid3 {
            rotation: [v[0], v[1], v[2], v[3]],
            translation: [v[4], v[5], v[6]],
        })
    }
    fn sensor(&mut self, what: &str) -> std::result::Result<SensorId, Msg> {
        let i = self.index + 1;
        let t = self.next(what)?;
        let sensor_type = SensorType::from_name(t).ok_or_else(|| {
            format!("{what} type (field {i}) is `{t}`, not INVALID, CAMERA or IMU")
        })?;
        let id = self.parse(what)?;
        Ok(SensorId { sensor_type, id })
    }
    fn end(&self) -> std::result::Result<(), Msg> {
        if self.is_empty() {
            Ok(())
        } else {
            Err(format!(
                "unexpected extra fields after field {}: `{}`",
                self.index,
                self.rest.trim()
            ))
        }
    }
}

/// A float as `std::stold` accepts the ones COLMAP writes: decimal, exponent, `nan`/`inf` in any case and
/// with a sign (Rust's parser takes all but a signed NaN, handled here).
fn parse_f64(s: &str) -> Option<f64> {
    s.parse().ok().or_else(|| {
        let unsigned = s.strip_prefix('-').or_else(|| s.strip_prefix('+'))?;
        unsigned.eq_ignore_ascii_case("nan").then_some(f64::NAN)
    })
}

fn line_err(path: &Path, line: usize, m: Msg) -> Error {
    Error::format(path, format!("line {line}: {m}"))
}

/// Parses `cameras.txt` (`path` names it in errors).
pub(crate) fn cameras_from_text(path: &Path, bytes: &[u8]) -> Result<Vec<Camera>> {
    let mut cameras = Vec::new();
    for (no, line) in data_lines(utf8(path, bytes)?) {
        let parse = || -> std::result::Result<Camera, Msg> {
            let mut f = Fields::new(line);
            let camera_id = f.parse("CAMERA_ID")?;
            let name = f.next("MODEL")?;
            let model = CameraModel::from_name(name)
                .ok_or_else(|| format!("camera {camera_id}: unknown camera model `{name}`"))?;
            let width = f.parse("WIDTH")?;
            let height = f.parse("HEIGHT")?;
            let mut params = Vec::with_capacity(model.num_params());
            for p in model.param_names() {
                params.push(
                    f.f64(p)
                        .map_err(|m| format!("camera {camera_id} ({model}): {m}"))?,
                );
            }
            f.end().map_err(|m| {
                format!(
                    "camera {camera_id}: {model} takes {} parameters; {m}",
                    model.num_params()
                )
            })?;
            Ok(Camera {
                camera_id,
                model,
                width,
                height,
                params,
            })
        };
        cameras.push(parse().map_err(|m| line_err(path, no, m))?);
    }
    Ok(cameras)
}

/// Parses `images.txt` (`path` names it in errors): each image a pose line and the points2D line after it.
pub(crate) fn images_from_text(path: &Path, bytes: &[u8]) -> Result<Vec<Image>> {
    let text = utf8(path, bytes)?;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    let mut images = Vec::new();
    while let Some((no, line)) = lines.next() {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let head = || -> std::result::Result<(u32, Rigid3, u32, String), Msg> {
            let mut f = Fields::new(line);
            let image_id = f.parse("IMAGE_ID")?;
            let ctx = |m: Msg| format!("image {image_id}: {m}");
            let pose = f.pose().map_err(ctx)?;
            let camera_id = f.parse("CAMERA_ID").map_err(ctx)?;
            let name = f.rest();
            if name.is_empty() {
                return Err(ctx("line ends before NAME".into()));
            }
            Ok((image_id, pose, camera_id, name.to_owned()))
        };
        let (image_id, cam_from_world, camera_id, name) =
            head().map_err(|m| line_err(path, no, m))?;
        // The next line, whatever it holds, is this image's points2D (COLMAP reads it unconditionally); a
        // file that ends right after the pose line is read as an image without keypoints.
        let mut points2d = Vec::new();
        if let Some((no, line)) = lines.next() {
            let mut f = Fields::new(line);
            while !f.is_empty() {
                let mut point = || -> std::result::Result<Point2D, Msg> {
                    let x = f.f64("X")?;
                    let y = f.f64("Y")?;
                    let id = f.next("POINT3D_ID")?;
                    let point3d_id = match id {
                        "-1" => None,
                        s => match s.parse::<u64>() {
                            Ok(u64::MAX) => None,
                            Ok(v) => Some(v),
                            Err(_) => {
                                return Err(format!(
                                    "POINT3D_ID is `{s}`, neither -1 nor a point id"
                                ))
                            }
                        },
                    };
                    Ok(Point2D {
                        xy: [x, y],
                        point3d_id,
                    })
                };
                let p = point().map_err(|m| {
                    line_err(
                        path,
                        no,
                        format!(
                            "image {image_id}, points2D entry {}: {m}",
                            points2d.len() + 1
                        ),
                    )
                })?;
                points2d.push(p);
            }
        }
        images.push(Image {
            image_id,
            cam_from_world,
            camera_id,
            name,
            points2d,
        });
    }
    Ok(images)
}

/// Parses `points3D.txt` (`path` names it in errors).
pub(crate) fn points3d_from_text(path: &Path, bytes: &[u8]) -> Result<Vec<Point3D>> {
    let mut points = Vec::new();
    for (no, line) in data_lines(utf8(path, bytes)?) {
        let parse = || -> std::result::Result<Point3D, Msg> {
            let mut f = Fields::new(line);
            let point3d_id = f.parse("POINT3D_ID")?;
            let ctx = |m: Msg| format!("point {point3d_id}: {m}");
            let mut xyz = [0.0; 3];
            for (v, name) in xyz.iter_mut().zip(["X", "Y", "Z"]) {
                *v = f.f64(name).map_err(ctx)?;
            }
            let mut color = [0u8; 3];
            for (c, name) in color.iter_mut().zip(["R", "G", "B"]) {
                *c = f.parse(name).map_err(ctx)?;
            }
            let error = f.f64("ERROR").map_err(ctx)?;
            let mut track = Vec::new();
            while !f.is_empty() {
                let image_id = f.parse("track IMAGE_ID").map_err(ctx)?;
                let point2d_idx = f.parse("track POINT2D_IDX").map_err(ctx)?;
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
        points.push(parse().map_err(|m| line_err(path, no, m))?);
    }
    Ok(points)
}

/// Parses `rigs.txt` (`path` names it in errors).
pub(crate) fn rigs_from_text(path: &Path, bytes: &[u8]) -> Result<Vec<Rig>> {
    let mut rigs = Vec::new();
    for (no, line) in data_lines(utf8(path, bytes)?) {
        let parse = || -> std::result::Result<Rig, Msg> {
            let mut f = Fields::new(line);
            let rig_id = f.parse("RIG_ID")?;
            let ctx = |m: Msg| format!("rig {rig_id}: {m}");
            let ns: u64 = f.parse("NUM_SENSORS").map_err(ctx)?;
            let mut rig = Rig {
                rig_id,
                ref_sensor: None,
                sensors: Vec::new(),
            };
            if ns > 0 {
                rig.ref_sensor = Some(f.sensor("REF_SENSOR").map_err(ctx)?);
            }
            // No allocation from the count: each sensor must actually be on the line.
            for _ in 1..ns {
                let sensor = f.sensor("SENSOR").map_err(ctx)?;
                let sensor_from_rig = match f.next("HAS_POSE").map_err(ctx)? {
                    "0" => None,
                    "1" => Some(f.pose().map_err(ctx)?),
                    v => return Err(ctx(format!("HAS_POSE is `{v}`, expected 0 or 1"))),
                };
                rig.sensors.push(RigSensor {
                    sensor,
                    sensor_from_rig,
                });
            }
            f.end()
                .map_err(|m| ctx(format!("NUM_SENSORS is {ns}; {m}")))?;
            Ok(rig)
        };
        rigs.push(parse().map_err(|m| line_err(path, no, m))?);
    }
    Ok(rigs)
}

/// Parses `frames.txt` (`path` names it in errors).
pub(crate) fn frames_from_text(path: &Path, bytes: &[u8]) -> Result<Vec<Frame>> {
    let mut frames = Vec::new();
    for (no, line) in data_lines(utf8(path, bytes)?) {
        let parse = || -> std::result::Result<Frame, Msg> {
            let mut f = Fields::new(line);
            let frame_id = f.parse("FRAME_ID")?;
            let ctx = |m: Msg| format!("frame {frame_id}: {m}");
            let rig_id = f.parse("RIG_ID").map_err(ctx)?;
            let rig_from_world = f.pose().map_err(ctx)?;
            let nd: u32 = f.parse("NUM_DATA_IDS").map_err(ctx)?;
            let mut data_ids = Vec::new();
            for _ in 0..nd {
                let sensor = f.sensor("DATA_ID sensor").map_err(ctx)?;
                let data_id = f.parse("DATA_ID").map_err(ctx)?;
                data_ids.push(DataId { sensor, data_id });
            }
            f.end()
                .map_err(|m| ctx(format!("NUM_DATA_IDS is {nd}; {m}")))?;
            Ok(Frame {
                frame_id,
                rig_id,
                rig_from_world,
                data_ids,
            })
        };
        frames.push(parse().map_err(|m| line_err(path, no, m))?);
    }
    Ok(frames)
}

fn put_pose(out: &mut String, p: &Rigid3) {
    for v in p.rotation.iter().chain(&p.translation) {
        let _ = write!(out, "{} ", g17(*v));
    }
}

fn put_sensor(out: &mut String, s: &SensorId) {
    let _ = write!(out, "{} {} ", s.sensor_type.name(), s.id);
}

/// `x / n` as COLMAP's `ComputeMean...` helpers give it (0 for no records).
fn mean(x: usize, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        x as f64 / n as f64
    }
}

/// Drops the single trailing space the field loop left, as COLMAP does (`substr(0, size - 1)`).
fn pop_space(line: &mut String) {
    if line.ends_with(' ') {
        line.pop();
    }
}

pub(crate) fn cameras_to_text(cameras: &[Camera]) -> String {
    let mut out = String::new();
    out.push_str("# Camera list with one line of data per camera:\n");
    out.push_str("#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(out, "# Number of cameras: {}", cameras.len());
    for c in cameras {
        let mut line = format!(
            "{} {} {} {} ",
            c.camera_id,
            c.model.name(),
            c.width,
            c.height
        );
        for p in &c.params {
            let _ = write!(line, "{} ", g17(*p));
        }
        pop_space(&mut line);
        out.push_str(&line);
        out.push('\n');
    }
    out
}

/// Encodes `images.txt`; a name that the two-line layout cannot carry (empty, with a `\n`, or with
/// leading/trailing whitespace) is an error. A `\r` inside a name is carried: COLMAP's `std::getline` and
/// [`images_from_text`] split lines at `\n` only, so such a name (which the reader accepts) reads back as is.
pub(crate) fn images_to_text(
    path: &Path,
    rec: &Reconstruction,
    dialect: TextDialect,
) -> Result<String> {
    let mut out = String::new();
    out.push_str("# Image list with two lines of data per image:\n");
    out.push_str("#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
    out.push_str("#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let _ = writeln!(
        out,
        "# Number of images: {}, mean observations per image: {}",
        rec.images.len(),
        g17(mean(rec.num_observations(), rec.images.len()))
    );
    for im in &rec.images {
        if im.name.is_empty() || im.name.contains('\n') || im.name.trim() != im.name {
            return Err(Error::format(
                path,
                format!("image {}: name {:?} cannot be stored in text (empty, line break, or edge spaces)", im.image_id, im.name),
            ));
        }
        let _ = write!(out, "{} ", im.image_id);
        put_pose(&mut out, &im.cam_from_world);
        let _ = writeln!(out, "{} {}", im.camera_id, im.name);
        let mut line = String::new();
        for p in &im.points2d {
            let _ = write!(line, "{} {} ", g17(p.xy[0]), g17(p.xy[1]));
            match p.point3d_id {
                Some(id) => {
                    let _ = write!(line, "{id} ");
                }
                None => line.push_str("-1 "),
            }
        }
        if dialect == TextDialect::Legacy {
            pop_space(&mut line);
        }
        out.push_str(&line);
        out.push('\n');
    }
    Ok(out)
}

/// Encodes `points3D.txt`. A point without a track keeps the space after ERROR, as COLMAP's writer does.
pub(crate) fn points3d_to_text(rec: &Reconstruction) -> String {
    let mut out = String::new();
    out.push_str("# 3D point list with one line of data per point:\n");
    out.push_str("#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let _ = writeln!(
        out,
        "# Number of points: {}, mean track length: {}",
        rec.points3d.len(),
        g17(mean(rec.num_observations(), rec.points3d.len()))
    );
    for p in &rec.points3d {
        let [x, y, z] = p.xyz.map(g17);
        let [r, g, b] = p.color;
        let _ = write!(
            out,
            "{} {x} {y} {z} {r} {g} {b} {} ",
            p.point3d_id,
            g17(p.error)
        );
        let mut track = String::new();
        for t in &p.track {
            let _ = write!(track, "{} {} ", t.image_id, t.point2d_idx);
        }
        pop_space(&mut track);
        out.push_str(&track);
        out.push('\n');
    }
    out
}

pub(crate) fn rigs_to_text(rigs: &[Rig]) -> String {
    let mut out = String::new();
    out.push_str("# Rig calib list with one line of data per calib:\n");
    out.push_str(
        "#   RIG_ID, NUM_SENSORS, REF_SENSOR_TYPE, REF_SENSOR_ID, SENSORS[] as (SENSOR_TYPE, SENSOR_ID, \
         HAS_POSE, [QW, QX, QY, QZ, TX, TY, TZ])\n",
    );
    let _ = writeln!(out, "# Number of rigs: {}", rigs.len());
    for r in rigs {
        let mut line = format!("{} {} ", r.rig_id, r.num_sensors());
        if let Some(s) = &r.ref_sensor {
            put_sensor(&mut line, s);
        }
        for s in &r.sensors {
            put_sensor(&mut line, &s.sensor);
            match &s.sensor_from_rig {
                Some(p) => {
                    line.push_str("1 ");
                    put_pose(&mut line, p);
                }
                None => line.push_str("0 "),
            }
        }
        pop_space(&mut line);
        out.push_str(&line);
        out.push('\n');
    }
    out
}

pub(crate) fn frames_to_text(frames: &[Frame]) -> String {
    let mut out = String::new();
    out.push_str("# Frame list with one line of data per frame:\n");
    out.push_str(
        "#   FRAME_ID, RIG_ID, RIG_FROM_WORLD[QW, QX, QY, QZ, TX, TY, TZ], NUM_DATA_IDS, DATA_IDS[] as \
         (SENSOR_TYPE, SENSOR_ID, DATA_ID)\n",
    );
    let _ = writeln!(out, "# Number of frames: {}", frames.len());
    for f in frames {
        let _ = write!(out, "{} {} ", f.frame_id, f.rig_id);
        put_pose(&mut out, &f.rig_from_world);
        let _ = write!(out, "{}", f.data_ids.len());
        for d in &f.data_ids {
            let _ = write!(
                out,
                " {} {} {}",
                d.sensor.sensor_type.name(),
                d.sensor.id,
                d.data_id
            );
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn g17_matches_printf() {
        // Values and the strings `printf("%.17g")` gives for them (glibc).
        let cases = [
            (0.0, "0"),
            (-0.0, "-0"),
            (1.0, "1"),
            (0.1, "0.10000000000000001"),
            (-2.5, "-2.5"),
            (1e-5, "1.0000000000000001e-05"),
            (0.0001, "0.0001"),
            (123456789.0, "123456789"),
            (1e16, "10000000000000000"),
            (1e17, "1e+17"),
            (1.5e300, "1.5000000000000001e+300"),
            (f64::MIN_POSITIVE, "2.2250738585072014e-308"),
            (5e-324, "4.9406564584124654e-324"),
            (2.0 / 3.0, "0.66666666666666663"),
            (f64::INFINITY, "inf"),
            (f64::NEG_INFINITY, "-inf"),
            (f64::NAN, "nan"),
        ];
        for (x, want) in cases {
            assert_eq!(g17(x), want, "{x:e}");
        }
    }

    proptest! {
        #[test]
        fn g17_round_trips_every_double(bits in any::<u64>()) {
            let x = f64::from_bits(bits);
            let back = parse_f64(&g17(x)).unwrap();
            prop_assert!(back.to_bits() == x.to_bits() || (x.is_nan() && back.is_nan()), "{x:e} -> {}", g17(x));
        }
    }

    #[test]
    fn images_points2d_line_may_be_empty_and_name_may_hold_slashes() {
        let text = "# c\n1 1 0 0 0 0 0 0 1 a/b c.jpg\n\n2 1 0 0 0 1 2 3 1 d.png\n1.5 2 -1 3 4 7\n";
        let ims = images_from_text(Path::new("images.txt"), text.as_bytes()).unwrap();
        assert_eq!(ims.len(), 2);
        assert_eq!(ims[0].name, "a/b c.jpg");
        assert!(ims[0].points2d.is_empty());
        assert_eq!(
            ims[1].points2d[0],
            Point2D {
                xy: [1.5, 2.0],
                point3d_id: None
            }
        );
        assert_eq!(ims[1].points2d[1].point3d_id, Some(7));
    }

    #[test]
    fn errors_name_line_and_field() {
        let e = cameras_from_text(Path::new("cameras.txt"), b"# x\n1 PINHOLE 10 10 1 1 5\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("cameras.txt: line 2: camera 1 (PINHOLE)") && e.contains("cy"),
            "{e}"
        );
        let e = cameras_from_text(Path::new("cameras.txt"), b"1 FOO 10 10 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown camera model `FOO`"), "{e}");
        let e = points3d_from_text(Path::new("points3D.txt"), b"4 1 2 3 255 0 300 0.5\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("point 4") && e.contains("`300`"), "{e}");
        let e = frames_from_text(
            Path::new("frames.txt"),
            b"1 1 1 0 0 0 0 0 0 99999999 CAMERA 1 1\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("frame 1") && e.contains("line ends before"),
            "{e}"
        );
    }
}
