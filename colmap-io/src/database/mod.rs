//! COLMAP's `database.db` (SQLite), read-only, in the 3.8 and 4.x schemas; and a writer that creates
//! new databases COLMAP 3.8 and pycolmap 4.x open.
//!
//! Reading never modifies the file: the connection is `SQLITE_OPEN_READ_ONLY` and `query_only`. A
//! database in WAL mode with no `-wal` file beside it (fully checkpointed: no COLMAP has it open) is opened
//! `immutable`, because a plain read-only open of a WAL database creates `-wal`/`-shm` files in the
//! user's folder and cannot remove them. A database held by a running COLMAP is retried for
//! [`BUSY_TIMEOUT`], then reported as locked.
//!
//! Every BLOB is checked (`rows × cols × element size == bytes`) before decoding; a bad one is an
//! [`Error::Format`] naming the table, the row's id and both sizes.

mod blob;
pub mod schema;
mod writer;

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;

use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::types::ValueRef;
use rusqlite::{Connection, OpenFlags, Row};
use serde::Serialize;

use crate::camera::{Camera, CameraModel};
use crate::error::{Error, Result};

pub use schema::{DatabaseSchema, PosePriorLayout, SchemaInfo, MAX_NUM_IMAGES};
pub use writer::DatabaseWriter;

/// How long a read waits for a lock held by another process (a running COLMAP) before failing.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(2);

/// COLMAP's `SensorType::CAMERA` (`INVALID = -1`, `CAMERA = 0`, `IMU = 1`).
pub const SENSOR_TYPE_CAMERA: i32 = 0;

/// COLMAP's `pair_id` of two images: `kMaxNumImages · min + max` (`Database::ImagePairToPairId`), so the
/// pair is unordered. Ids must be below [`MAX_NUM_IMAGES`], as COLMAP's `image_id_check` enforces.
///
/// ```
/// use colmap_io::database::{image_ids_from_pair_id, pair_id_from_image_ids};
/// assert_eq!(pair_id_from_image_ids(1, 2), 2_147_483_649);
/// assert_eq!(pair_id_from_image_ids(2, 1), pair_id_from_image_ids(1, 2));
/// assert_eq!(image_ids_from_pair_id(pair_id_from_image_ids(7, 3)), (3, 7));
/// ```
pub fn pair_id_from_image_ids(a: u32, b: u32) -> u64 {
    let (lo, hi) = if a > b { (b, a) } else { (a, b) };
    MAX_NUM_IMAGES * lo as u64 + hi as u64
}

/// The inverse of [`pair_id_from_image_ids`] (`Database::PairIdToImagePair`): the smaller id first.
pub fn image_ids_from_pair_id(pair_id: u64) -> (u32, u32) {
    let id2 = pair_id % MAX_NUM_IMAGES;
    let id1 = pair_id / MAX_NUM_IMAGES;
    // Both fit: id2 < 2^31, and id1 ≤ u64::MAX / (2^31 - 1) could exceed u32 only for pair ids no
    // database of valid image ids holds; saturate rather than wrap.
    (u32::try_from(id1).unwrap_or(u32::MAX), id2 as u32)
}

/// The 3.8 `images.prior_q*`/`prior_t*` columns. COLMAP 3.8 leaves unset priors NaN, which SQLite stores
/// as NULL; a part is `Some` only when all its columns are finite numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DbImagePrior {
    /// Prior world-to-camera rotation (qw, qx, qy, qz).
    pub qvec: Option<[f64; 4]>,
    /// Prior world-to-camera translation.
    pub tvec: Option<[f64; 3]>,
}

/// One row of `images`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DbImage {
    /// COLMAP's image id.
    pub image_id: u32,
    /// Path relative to the image folder.
    pub name: String,
    /// The camera (intrinsics) the image uses.
    pub camera_id: u32,
    /// The frame holding the image (4.x `frame_data` with sensor type CAMERA); `None` before 3.12 or when
    /// the image has no frame.
    pub frame_id: Option<u32>,
    /// The 3.8 prior columns; `None` when the schema has none or none is set.
    pub prior: Option<DbImagePrior>,
}

/// One row of `keypoints`: `rows` keypoints of `cols` f32 each (2: x y; 4: x y scale orientation;
/// 6: x y a11 a12 a21 a22), row-major.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Keypoints {
    /// Number of keypoints.
    pub rows: usize,
    /// Values per keypoint: 2, 4 or 6.
    pub cols: usize,
    /// `rows × cols` values, row-major.
    pub data: Vec<f32>,
}

impl Keypoints {
    /// Keypoint `i`'s position (COLMAP pixel convention: the top-left pixel's centre is (0.5, 0.5)).
    pub fn xy(&self, i: usize) -> Option<[f32; 2]> {
        if self.cols < 2 || i >= self.rows {
            return None;
        }
        let start = i.checked_mul(self.cols)?;
        match self.data.get(start..start.checked_add(2)?)? {
            [x, y] => Some([*x, *y]),
            _ => None,
        }
    }
}

/// One row of `descriptors`: `rows` descriptors of `cols` bytes (128 for SIFT), row-major.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Descriptors {
    /// Number of descriptors.
    pub rows: usize,
    /// Bytes per descriptor.
    pub cols: usize,
    /// `rows × cols` bytes, row-major.
    pub data: Vec<u8>,
    /// 4.x `descriptors.type` (`FeatureExtractorType`: -1 undefined, 0 SIFT, ...); `None` in 3.8, where
    /// every descriptor is SIFT.
    pub extractor_type: Option<i32>,
}

/// One row of `matches`: feature index pairs (index in image 1, index in image 2).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairMatches {
    /// The smaller image id.
    pub image_id1: u32,
    /// The larger image id.
    pub image_id2: u32,
    /// (point2D_idx1, point2D_idx2) per match.
    pub matches: Vec<[u32; 2]>,
}

/// One row of `two_view_geometries`, for image_id1 < image_id2 as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TwoViewGeometry {
    /// The smaller image id.
    pub image_id1: u32,
    /// The larger image id.
    pub image_id2: u32,
    /// `TwoViewGeometry::ConfigurationType` (0 undefined, 1 degenerate, 2 calibrated, 3 uncalibrated,
    /// 4 planar, 5 panoramic, 6 planar or panoramic, 7 watermark, 8 multiple).
    pub config: i32,
    /// Geometrically verified (point2D_idx1, point2D_idx2) pairs.
    pub inlier_matches: Vec<[u32; 2]>,
    /// Fundamental matrix, row-major (COLMAP stores the transpose of its column-major Eigen matrix, i.e.
    /// row-major bytes).
    pub f: Option<[f64; 9]>,
    /// Essential matrix, row-major.
    pub e: Option<[f64; 9]>,
    /// Homography, row-major.
    pub h: Option<[f64; 9]>,
    /// `cam2_from_cam1` rotation (qw, qx, qy, qz).
    pub qvec: Option<[f64; 4]>,
    /// `cam2_from_cam1` translation.
    pub tvec: Option<[f64; 3]>,
}

/// A pose prior in COLMAP 4.x's form. A 3.10-3.13 row keyed by `image_id` is presented as COLMAP 4.x
/// migrates it: `pose_prior_id = corr_data_id = image_id`, `corr_sensor_id` = the image's camera, sensor type
/// CAMERA, no gravity. Blobs that are NULL or all NaN (COLMAP's "unset") are `None`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PosePrior {
    /// The prior's id.
    pub pose_prior_id: u64,
    /// The data (image) it belongs to.
    pub corr_data_id: u64,
    /// The sensor (camera) id of that data.
    pub corr_sensor_id: u32,
    /// The sensor type ([`SENSOR_TYPE_CAMERA`]).
    pub corr_sensor_type: i32,
    /// Prior position in world coordinates.
    pub position: Option<[f64; 3]>,
    /// 3×3 position covariance, row-major.
    pub position_covariance: Option<[f64; 9]>,
    /// Gravity direction (4.x only).
    pub gravity: Option<[f64; 3]>,
    /// `PosePrior::CoordinateSystem` (-1 undefined, 0 WGS84, 1 Cartesian).
    pub coordinate_system: i32,
}

/// One row of `rigs` (3.12+).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DbRig {
    /// The rig's id.
    pub rig_id: u32,
    /// The reference sensor's id (a camera id for camera sensors).
    pub ref_sensor_id: u32,
    /// The reference sensor's type.
    pub ref_sensor_type: i32,
}

/// One row of `rig_sensors`: a non-reference sensor of a rig.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DbRigSensor {
    /// The rig.
    pub rig_id: u32,
    /// The sensor's id.
    pub sensor_id: u32,
    /// The sensor's type.
    pub sensor_type: i32,
    /// `sensor_from_rig` as qw qx qy qz tx ty tz; `None` when unknown.
    pub sensor_from_rig: Option<[f64; 7]>,
}

/// One row of `frames`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DbFrame {
    /// The frame's id.
    pub frame_id: u32,
    /// Its rig.
    pub rig_id: u32,
}

/// One row of `frame_data`: a sensor measurement (an image for cameras) belonging to a frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DbFrameData {
    /// The frame.
    pub frame_id: u32,
    /// The data id (the image id for camera sensors).
    pub data_id: u64,
    /// The sensor's id.
    pub sensor_id: u32,
    /// The sensor's type.
    pub sensor_type: i32,
}

/// An open, read-only `database.db`.
#[derive(Debug)]
pub struct Database {
    conn: Connection,
    path: PathBuf,
    info: SchemaInfo,
}

/// Maps a SQLite failure to this crate's error, turning the ones a user can act on into plain words.
pub(crate) fn sqlite_error(path: &Path, e: rusqlite::Error) -> Error {
    use rusqlite::ErrorCode;
    match e.sqlite_error_code() {
        Some(ErrorCode::DatabaseBusy) | Some(ErrorCode::DatabaseLocked) => Error::format(
            path,
            format!(
                "database is locked by another process (is COLMAP still running on it?); waited {} s",
                BUSY_TIMEOUT.as_secs()
            ),
        ),
        Some(ErrorCode::NotADatabase) => Error::format(path, "not a COLMAP database: not an SQLite file"),
        _ => Error::database(path, e),
    }
}

/// SQLite's file header magic.
const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

impl Database {
    /// Opens `path` read-only and detects its schema.
    pub fn open(path: impl AsRef<Path>) -> Result<Database> {
        let path = path.as_ref();
        let header = read_header(path)?;
        // Byte 18 of the header is the write format: 2 means WAL mode.
        let wal_mode = header[18] == 2;
        let wal_exists = wal_path(path).exists();
        let conn = if wal_mode && !wal_exists {
            open_immutable(path).or_else(|_| open_read_only(path))?
        } else {
            open_read_only(path)?
        };
        conn.busy_timeout(BUSY_TIMEOUT)
            .map_err(|e| sqlite_error(path, e))?;
        conn.pragma_update(None, "query_only", true)
            .map_err(|e| sqlite_error(path, e))?;
        let info = schema::detect(&conn, path)?;
        Ok(Database {
            conn,
            path: path.to_path_buf(),
            info,
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The reading code path: 3.8 or 4.x.
    pub fn schema(&self) -> DatabaseSchema {
        self.info.schema
    }

    /// Everything detected about the layout.
    pub fn schema_info(&self) -> &SchemaInfo {
        &self.info
    }

    fn err(&self, table: &str, key: impl std::fmt::Display, msg: impl std::fmt::Display) -> Error {
        Error::format(&self.path, format!("table {table}, {key}: {msg}"))
    }

    fn sql(&self, e: rusqlite::Error) -> Error {
        sqlite_error(&self.path, e)
    }

    /// Runs `sql` and calls `f` on each row, mapping SQLite errors.
    fn for_each_row(
        &self,
        sql: &str,
        params: impl rusqlite::Params,
        mut f: impl FnMut(&Row<'_>) -> Result<()>,
    ) -> Result<()> {
        let mut stmt = self.conn.prepare(sql).map_err(|e| self.sql(e))?;
        let mut rows = stmt.query(params).map_err(|e| self.sql(e))?;
        while let Some(row) = rows.next().map_err(|e| self.sql(e))? {
            f(row)?;
        }
        Ok(())
    }

    fn count(&self, sql: &str) -> Result<u64> {
        let n: i64 = self
            .conn
            .query_row(sql, [], |r| r.get(0))
            .map_err(|e| self.sql(e))?;
        Ok(u64::try_from(n).unwrap_or(0))
    }

    /// All cameras, by camera id. An unknown model id or a params blob that is not `num_params × 8` bytes
    /// is an error.
    pub fn cameras(&self) -> Result<Vec<Camera>> {
        Ok(self
            .cameras_with_prior_focal_length()?
            .into_iter()
            .map(|(c, _)| c)
            .collect())
    }

    /// All cameras with their `prior_focal_length` flag (whether the focal length is trusted).
    pub fn cameras_with_prior_focal_length(&self) -> Result<Vec<(Camera, bool)>> {
        let t = "cameras";
        let mut out = Vec::new();
        self.for_each_row(
            "SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras ORDER BY camera_id",
            [],
            |row| {
                let camera_id = get_u32(row, 0, "camera_id").map_err(|m| self.err(t, "a row", m))?;
                let key = format!("camera_id {camera_id}");
                let cam = (|| -> std::result::Result<(Camera, bool), String> {
                    let model_id = get_i64(row, 1, "model")?;
                    let model = CameraModel::from_id(model_id)
                        .ok_or_else(|| format!("unknown camera model id {model_id}"))?;
                    let width = u64::try_from(get_i64(row, 2, "width")?).map_err(|_| "negative width".to_string())?;
                    let height =
                        u64::try_from(get_i64(row, 3, "height")?).map_err(|_| "negative height".to_string())?;
                    let bytes = blob::blob_bytes(value(row, 4)?, "params")?;
                    let n = model.num_params();
                    if bytes.len() != n * 8 {
                        return Err(format!(
                            "model {} has {n} parameters = {} bytes, the params blob has {} bytes",
                            model.name(),
                            n * 8,
                            bytes.len()
                        ));
                    }
                    let params = blob::elems_from_bytes::<f64>(bytes);
                    let prior = get_i64(row, 5, "prior_focal_length")? != 0;
                    Ok((Camera { camera_id, model, width, height, params }, prior))
                })()
                .map_err(|m| self.err(t, &key, m))?;
                out.push(cam);
                Ok(())
            },
        )?;
        Ok(out)
    }

    /// All images, by image id, with their frame (4.x) and prior (3.8).
    pub fn images(&self) -> Result<Vec<DbImage>> {
        let t = "images";
        let mut cols = "images.image_id, images.name, images.camera_id".to_string();
        let priors = self.info.images_have_priors;
        if priors {
            for c in schema::PRIOR_COLUMNS {
                cols.push_str(", images.");
                cols.push_str(c);
            }
        }
        let frames = self.info.has_rigs_and_frames;
        let sql = if frames {
            format!(
                "SELECT {cols}, frame_data.frame_id FROM images LEFT JOIN frame_data \
                 ON images.image_id = frame_data.data_id AND frame_data.sensor_type = {SENSOR_TYPE_CAMERA} \
                 ORDER BY images.image_id"
            )
        } else {
            format!("SELECT {cols} FROM images ORDER BY images.image_id")
        };
        let mut out = Vec::new();
        self.for_each_row(&sql, [], |row| {
            let image_id = get_u32(row, 0, "image_id").map_err(|m| self.err(t, "a row", m))?;
            let key = format!("image_id {image_id}");
            let image = (|| -> std::result::Result<DbImage, String> {
                let name = get_text(row, 1, "name")?;
                let camera_id = get_u32(row, 2, "camera_id")?;
                let mut next = 3;
                let prior = if priors {
                    let mut v = [None; 7];
                    for (i, c) in schema::PRIOR_COLUMNS.iter().enumerate() {
                        v[i] = get_finite_real(row, 3 + i, c)?;
                    }
                    next += 7;
                    let qvec = match v[..4] {
                        [Some(w), Some(x), Some(y), Some(z)] => Some([w, x, y, z]),
                        _ => None,
                    };
                    let tvec = match v[4..] {
                        [Some(x), Some(y), Some(z)] => Some([x, y, z]),
                        _ => None,
                    };
                    (qvec.is_some() || tvec.is_some()).then_some(DbImagePrior { qvec, tvec })
                } else {
                    None
                };
                let frame_id = if frames {
                    match value(row, next)? {
                        ValueRef::Null => None,
                        _ => Some(get_u32(row, next, "frame_data.frame_id")?),
                    }
                } else {
                    None
                };
                Ok(DbImage {
                    image_id,
                    name,
                    camera_id,
                    frame_id,
                    prior,
                })
            })()
            .map_err(|m| self.err(t, &key, m))?;
            out.push(image);
            Ok(())
        })?;
        Ok(out)
    }

    /// The keypoints of one image; `None` when the image has no row.
    pub fn keypoints(&self, image_id: u32) -> Result<Option<Keypoints>> {
        let t = "keypoints";
        let key = format!("image_id {image_id}");
        let mut out = None;
        self.for_each_row(
            "SELECT rows, cols, data FROM keypoints WHERE image_id = ?1",
            [image_id],
            |row| {
                let (rows, cols, data) =
                    dynamic_matrix::<f32>(row, 0).map_err(|m| self.err(t, &key, m))?;
                if rows > 0 && !matches!(cols, 2 | 4 | 6) {
                    return Err(self.err(
                        t,
                        &key,
                        format!("cols = {cols}: COLMAP keypoints have 2, 4 or 6 columns"),
                    ));
                }
                out = Some(Keypoints { rows, cols, data });
                Ok(())
            },
        )?;
        Ok(out)
    }

    /// The descriptors of one image; `None` when the image has no row.
    pub fn descriptors(&self, image_id: u32) -> Result<Option<Descriptors>> {
        let t = "descriptors";
        let key = format!("image_id {image_id}");
        let typed = self.info.descriptors_have_type;
        let sql = if typed {
            "SELECT rows, cols, data, type FROM descriptors WHERE image_id = ?1"
        } else {
            "SELECT rows, cols, data FROM descriptors WHERE image_id = ?1"
        };
        let mut out = None;
        self.for_each_row(sql, [image_id], |row| {
            let (rows, cols, data) =
                dynamic_matrix::<u8>(row, 0).map_err(|m| self.err(t, &key, m))?;
            let extractor_type = if typed {
                let v = get_i64(row, 3, "type").map_err(|m| self.err(t, &key, m))?;
                Some(
                    i32::try_from(v)
                        .map_err(|_| self.err(t, &key, format!("type = {v} out of range")))?,
                )
            } else {
                None
            };
            out = Some(Descriptors {
                rows,
                cols,
                data,
                extractor_type,
            });
            Ok(())
        })?;
        Ok(out)
    }

    /// All non-empty `matches` rows, by pair id (COLMAP's `ReadAllMatches` skips `rows = 0` too).
    pub fn matches(&self) -> Result<Vec<PairMatches>> {
        let mut out = Vec::new();
        self.for_each_row(
            "SELECT pair_id, rows, cols, data FROM matches WHERE rows > 0 ORDER BY pair_id",
            [],
            |row| {
                let (image_id1, image_id2) = self.pair(row, "matches")?;
                let matches = self.match_pairs(row, 1, "matches", image_id1, image_id2)?;
                out.push(PairMatches {
                    image_id1,
                    image_id2,
                    matches,
                });
                Ok(())
            },
        )?;
        Ok(out)
    }

    /// The matches between two images in the order asked: `[idx in image_id1, idx in image_id2]`, swapped
    /// back when `image_id1 > image_id2` as COLMAP's `ReadMatches` does. `None` when the pair has no row.
    pub fn matches_between(&self, image_id1: u32, image_id2: u32) -> Result<Option<Vec<[u32; 2]>>> {
        let pair_id = pair_id_from_image_ids(image_id1, image_id2) as i64;
        let (lo, hi) = image_ids_from_pair_id(pair_id as u64);
        let mut out = None;
        self.for_each_row(
            "SELECT pair_id, rows, cols, data FROM matches WHERE pair_id = ?1",
            [pair_id],
            |row| {
                let mut m = self.match_pairs(row, 1, "matches", lo, hi)?;
                if image_id1 > image_id2 {
                    m.iter_mut().for_each(|p| p.swap(0, 1));
                }
                out = Some(m);
                Ok(())
            },
        )?;
        Ok(out)
    }

    /// All `two_view_geometries` rows, by pair id (including rows without inliers: their `config` still
    /// says why the pair failed). For databases written before COLMAP 3.14 (`user_version <= 3140000`,
    /// 3.8 included), all-zero F/E/H and a zero or identity pose mean "not set" and read as `None`, as
    /// COLMAP 4.x's migration does.
    pub fn two_view_geometries(&self) -> Result<Vec<TwoViewGeometry>> {
        let t = "two_view_geometries";
        let zero_unset = self.info.zero_means_unset();
        let mut out = Vec::new();
        self.for_each_row(
            "SELECT pair_id, rows, cols, data, config, F, E, H, qvec, tvec FROM two_view_geometries ORDER BY pair_id",
            [],
            |row| {
                let (image_id1, image_id2) = self.pair(row, t)?;
                let key = format!("pair ({image_id1}, {image_id2})");
                let inlier_matches = self.match_pairs(row, 1, t, image_id1, image_id2)?;
                let g = (|| -> std::result::Result<TwoViewGeometry, String> {
                    let config = i32::try_from(get_i64(row, 4, "config")?).map_err(|_| "config out of range")?;
                    let mut mats = [None; 3];
                    for (i, name) in ["F", "E", "H"].iter().enumerate() {
                        mats[i] = blob::fixed_from_blob::<9>(value(row, 5 + i)?, name)?;
                        if zero_unset && mats[i].is_some_and(|m| m.iter().all(|&x| x == 0.0)) {
                            mats[i] = None;
                        }
                    }
                    let mut qvec = blob::fixed_from_blob::<4>(value(row, 8)?, "qvec")?;
                    let mut tvec = blob::fixed_from_blob::<3>(value(row, 9)?, "tvec")?;
                    if qvec.is_some() != tvec.is_some() {
                        return Err("qvec and tvec must both be NULL or both be set".into());
                    }
                    if zero_unset {
                        if let (Some(q), Some(tv)) = (qvec, tvec) {
                            let zero = q.iter().all(|&x| x == 0.0);
                            let identity = q == [1.0, 0.0, 0.0, 0.0] && tv.iter().all(|&x| x == 0.0);
                            if zero || identity {
                                qvec = None;
                                tvec = None;
                            }
                        }
                    }
                    let [f, e, h] = mats;
                    Ok(TwoViewGeometry { image_id1, image_id2, config, inlier_matches, f, e, h, qvec, tvec })
                })()
                .map_err(|m| self.err(t, &key, m))?;
                out.push(g);
                Ok(())
            },
        )?;
        Ok(out)
    }

    /// All pose priors, in COLMAP 4.x's form (see [`PosePrior`]); empty for 3.8 databases, whose priors are
    /// [`DbImage::prior`].
    pub fn pose_priors(&self) -> Result<Vec<PosePrior>> {
        let t = "pose_priors";
        let mut out = Vec::new();
        match self.info.pose_priors {
            PosePriorLayout::Absent => {}
            PosePriorLayout::ImageKeyed { has_covariance } => {
                let cov = if has_covariance {
                    "pose_priors.position_covariance"
                } else {
                    "NULL"
                };
                // COLMAP's migration joins with images (an orphan prior is dropped): same here.
                let sql = format!(
                    "SELECT pose_priors.image_id, images.camera_id, pose_priors.position, \
                     pose_priors.coordinate_system, {cov} FROM pose_priors JOIN images \
                     ON pose_priors.image_id = images.image_id ORDER BY pose_priors.image_id"
                );
                self.for_each_row(&sql, [], |row| {
                    let image_id =
                        get_u32(row, 0, "image_id").map_err(|m| self.err(t, "a row", m))?;
                    let p = (|| -> std::result::Result<PosePrior, String> {
                        Ok(PosePrior {
                            pose_prior_id: image_id as u64,
                            corr_data_id: image_id as u64,
                            corr_sensor_id: get_u32(row, 1, "images.camera_id")?,
                            corr_sensor_type: SENSOR_TYPE_CAMERA,
                            position: unset_if_nan(blob::fixed_from_blob::<3>(
                                value(row, 2)?,
                                "position",
                            )?),
                            coordinate_system: get_i32(row, 3, "coordinate_system")?,
                            position_covariance: unset_if_nan(blob::fixed_from_blob::<9>(
                                value(row, 4)?,
                                "position_covariance",
                            )?),
                            gravity: None,
                        })
                    })()
                    .map_err(|m| self.err(t, format!("image_id {image_id}"), m))?;
                    out.push(p);
                    Ok(())
                })?;
            }
            PosePriorLayout::DataKeyed => {
                let sql = "SELECT pose_prior_id, corr_data_id, corr_sensor_id, corr_sensor_type, position, \
                           position_covariance, gravity, coordinate_system FROM pose_priors ORDER BY pose_prior_id";
                self.for_each_row(sql, [], |row| {
                    let id =
                        get_u64(row, 0, "pose_prior_id").map_err(|m| self.err(t, "a row", m))?;
                    let p = (|| -> std::result::Result<PosePrior, String> {
                        Ok(PosePrior {
                            pose_prior_id: id,
                            corr_data_id: get_u64(row, 1, "corr_data_id")?,
                            corr_sensor_id: get_u32(row, 2, "corr_sensor_id")?,
                            corr_sensor_type: get_i32(row, 3, "corr_sensor_type")?,
                            position: unset_if_nan(blob::fixed_from_blob::<3>(
                                value(row, 4)?,
                                "position",
                            )?),
                            position_covariance: unset_if_nan(blob::fixed_from_blob::<9>(
                                value(row, 5)?,
                                "position_covariance",
                            )?),
                            gravity: unset_if_nan(blob::fixed_from_blob::<3>(
                                value(row, 6)?,
                                "gravity",
                            )?),
                            coordinate_system: get_i32(row, 7, "coordinate_system")?,
                        })
                    })()
                    .map_err(|m| self.err(t, format!("pose_prior_id {id}"), m))?;
                    out.push(p);
                    Ok(())
                })?;
            }
        }
        Ok(out)
    }

    /// `rigs`, by rig id; `None` before 3.12 (no such table).
    pub fn rigs(&self) -> Result<Option<Vec<DbRig>>> {
        if !self.info.has_rigs_and_frames {
            return Ok(None);
        }
        let t = "rigs";
        let mut out = Vec::new();
        self.for_each_row(
            "SELECT rig_id, ref_sensor_id, ref_sensor_type FROM rigs ORDER BY rig_id",
            [],
            |row| {
                let r = (|| -> std::result::Result<DbRig, String> {
                    Ok(DbRig {
                        rig_id: get_u32(row, 0, "rig_id")?,
                        ref_sensor_id: get_u32(row, 1, "ref_sensor_id")?,
                        ref_sensor_type: get_i32(row, 2, "ref_sensor_type")?,
                    })
                })()
                .map_err(|m| self.err(t, "a row", m))?;
                out.push(r);
                Ok(())
            },
        )?;
        Ok(Some(out))
    }

    /// `rig_sensors`, by rig then sensor; `None` before 3.12.
    pub fn rig_sensors(&self) -> Result<Option<Vec<DbRigSensor>>> {
        if !self.info.has_rigs_and_frames {
            return Ok(None);
        }
        let t = "rig_sensors";
        let mut out = Vec::new();
        self.for_each_row(
            "SELECT rig_id, sensor_id, sensor_type, sensor_from_rig FROM rig_sensors \
             ORDER BY rig_id, sensor_type, sensor_id",
            [],
            |row| {
                let rig_id = get_u32(row, 0, "rig_id").map_err(|m| self.err(t, "a row", m))?;
                let s = (|| -> std::result::Result<DbRigSensor, String> {
                    Ok(DbRigSensor {
                        rig_id,
                        sensor_id: get_u32(row, 1, "sensor_id")?,
                        sensor_type: get_i32(row, 2, "sensor_type")?,
                        sensor_from_rig: blob::fixed_from_blob::<7>(
                            value(row, 3)?,
                            "sensor_from_rig",
                        )?,
                    })
                })()
                .map_err(|m| self.err(t, format!("rig_id {rig_id}"), m))?;
                out.push(s);
                Ok(())
            },
        )?;
        Ok(Some(out))
    }

    /// `frames`, by frame id; `None` before 3.12.
    pub fn frames(&self) -> Result<Option<Vec<DbFrame>>> {
        if !self.info.has_rigs_and_frames {
            return Ok(None);
        }
        let mut out = Vec::new();
        self.for_each_row(
            "SELECT frame_id, rig_id FROM frames ORDER BY frame_id",
            [],
            |row| {
                let f = (|| -> std::result::Result<DbFrame, String> {
                    Ok(DbFrame {
                        frame_id: get_u32(row, 0, "frame_id")?,
                        rig_id: get_u32(row, 1, "rig_id")?,
                    })
                })()
                .map_err(|m| self.err("frames", "a row", m))?;
                out.push(f);
                Ok(())
            },
        )?;
        Ok(Some(out))
    }

    /// `frame_data`, by frame then sensor; `None` before 3.12.
    pub fn frame_data(&self) -> Result<Option<Vec<DbFrameData>>> {
        if !self.info.has_rigs_and_frames {
            return Ok(None);
        }
        let mut out = Vec::new();
        self.for_each_row(
            "SELECT frame_id, data_id, sensor_id, sensor_type FROM frame_data \
             ORDER BY frame_id, sensor_type, sensor_id, data_id",
            [],
            |row| {
                let d = (|| -> std::result::Result<DbFrameData, String> {
                    Ok(DbFrameData {
                        frame_id: get_u32(row, 0, "frame_id")?,
                        data_id: get_u64(row, 1, "data_id")?,
                        sensor_id: get_u32(row, 2, "sensor_id")?,
                        sensor_type: get_i32(row, 3, "sensor_type")?,
                    })
                })()
                .map_err(|m| self.err("frame_data", "a row", m))?;
                out.push(d);
                Ok(())
            },
        )?;
        Ok(Some(out))
    }

    /// Number of cameras.
    pub fn num_cameras(&self) -> Result<u64> {
        self.count("SELECT COUNT(*) FROM cameras")
    }

    /// Number of images.
    pub fn num_images(&self) -> Result<u64> {
        self.count("SELECT COUNT(*) FROM images")
    }

    /// Total keypoints over all images (sum of `keypoints.rows`).
    pub fn num_keypoints(&self) -> Result<u64> {
        self.count("SELECT COALESCE(SUM(rows), 0) FROM keypoints")
    }

    /// Image pairs with at least one raw match.
    pub fn num_matched_pairs(&self) -> Result<u64> {
        self.count("SELECT COUNT(*) FROM matches WHERE rows > 0")
    }

    /// Image pairs with at least one geometrically verified match.
    pub fn num_verified_pairs(&self) -> Result<u64> {
        self.count("SELECT COUNT(*) FROM two_view_geometries WHERE rows > 0")
    }

    /// The image pair of a `matches` / `two_view_geometries` row's `pair_id` (column 0).
    fn pair(&self, row: &Row<'_>, table: &str) -> Result<(u32, u32)> {
        let pair_id = get_u64(row, 0, "pair_id").map_err(|m| self.err(table, "a row", m))?;
        let (a, b) = image_ids_from_pair_id(pair_id);
        if a >= b || (b as u64) >= MAX_NUM_IMAGES {
            return Err(self.err(
                table,
                format!("pair_id {pair_id}"),
                "not a valid pair of distinct image ids",
            ));
        }
        Ok((a, b))
    }

    /// A `rows × 2` u32 match matrix starting at column `col` (rows, cols, data).
    fn match_pairs(
        &self,
        row: &Row<'_>,
        col: usize,
        table: &str,
        id1: u32,
        id2: u32,
    ) -> Result<Vec<[u32; 2]>> {
        let key = format!("pair ({id1}, {id2})");
        let (rows, cols, data) =
            dynamic_matrix::<u32>(row, col).map_err(|m| self.err(table, &key, m))?;
        if rows == 0 {
            return Ok(Vec::new());
        }
        if cols != 2 {
            return Err(self.err(
                table,
                &key,
                format!("cols = {cols}: matches have 2 columns"),
            ));
        }
        Ok(data.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
    }
}

/// Reads the first 100 bytes; a missing file is an I/O error, a short or foreign one a format error.
fn read_header(path: &Path) -> Result<[u8; 100]> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let meta = f.metadata().map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::format(path, "not a regular file"));
    }
    let mut header = [0u8; 100];
    let mut got = 0;
    while got < header.len() {
        match f.read(&mut header[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(Error::io(path, e)),
        }
    }
    if got == 0 {
        return Err(Error::format(
            path,
            "not a COLMAP database: the file is empty",
        ));
    }
    if got < header.len() || &header[..16] != SQLITE_MAGIC {
        return Err(Error::format(
            path,
            "not a COLMAP database: not an SQLite file",
        ));
    }
    Ok(header)
}

/// `<db>-wal`, where SQLite keeps a WAL database's uncheckpointed pages.
fn wal_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push("-wal");
    PathBuf::from(s)
}

fn open_read_only(path: &Path) -> Result<Connection> {
    Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| sqlite_error(path, e))
}

/// Opens with `immutable=1` (no locks, no `-shm`/`-wal` files), through a `file:` URI of the canonical path.
fn open_immutable(path: &Path) -> Result<Connection> {
    let uri = immutable_uri(path)
        .ok_or_else(|| Error::format(path, "path cannot be written as an SQLite URI"))?;
    Connection::open_with_flags(
        uri,
        OpenFlags::SQLITE_OPEN_READ_ONLY
            | OpenFlags::SQLITE_OPEN_NO_MUTEX
            | OpenFlags::SQLITE_OPEN_URI,
    )
    .map_err(|e| sqlite_error(path, e))
}

#[cfg(unix)]
fn immutable_uri(path: &Path) -> Option<String> {
    use std::os::unix::ffi::OsStrExt;
    let abs = std::fs::canonicalize(path).ok()?;
    let mut uri = String::from("file://");
    for &b in abs.as_os_str().as_bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'/' | b'-' | b'.' | b'_' | b'~') {
            uri.push(b as char);
        } else {
            uri.push_str(&format!("%{b:02X}"));
        }
    }
    uri.push_str("?mode=ro&immutable=1");
    Some(uri)
}

#[cfg(not(unix))]
fn immutable_uri(_path: &Path) -> Option<String> {
    None
}

/// `None` when every element is NaN (COLMAP's default, "unset", for priors and gravity).
fn unset_if_nan<const N: usize>(v: Option<[f64; N]>) -> Option<[f64; N]> {
    v.filter(|a| !a.iter().all(|x| x.is_nan()))
}

fn value<'a>(row: &'a Row<'_>, idx: usize) -> std::result::Result<ValueRef<'a>, String> {
    row.get_ref(idx).map_err(|e| e.to_string())
}

fn type_name(v: ValueRef<'_>) -> &'static str {
    match v {
        ValueRef::Null => "NULL",
        ValueRef::Integer(_) => "an INTEGER",
        ValueRef::Real(_) => "a REAL",
        ValueRef::Text(_) => "TEXT",
        ValueRef::Blob(_) => "a BLOB",
    }
}

fn get_i64(row: &Row<'_>, idx: usize, what: &str) -> std::result::Result<i64, String> {
    match value(row, idx)? {
        ValueRef::Integer(i) => Ok(i),
        other => Err(format!("{what} is {}, not an INTEGER", type_name(other))),
    }
}

fn get_u32(row: &Row<'_>, idx: usize, what: &str) -> std::result::Result<u32, String> {
    let v = get_i64(row, idx, what)?;
    u32::try_from(v).map_err(|_| format!("{what} = {v} is not a 32-bit unsigned id"))
}

fn get_u64(row: &Row<'_>, idx: usize, what: &str) -> std::result::Result<u64, String> {
    let v = get_i64(row, idx, what)?;
    u64::try_from(v).map_err(|_| format!("{what} = {v} is negative"))
}

fn get_i32(row: &Row<'_>, idx: usize, what: &str) -> std::result::Result<i32, String> {
    let v = get_i64(row, idx, what)?;
    i32::try_from(v).map_err(|_| format!("{what} = {v} is out of range"))
}

fn get_text(row: &Row<'_>, idx: usize, what: &str) -> std::result::Result<String, String> {
    match value(row, idx)? {
        ValueRef::Text(b) => {
            String::from_utf8(b.to_vec()).map_err(|_| format!("{what} is not valid UTF-8"))
        }
        other => Err(format!("{what} is {}, not TEXT", type_name(other))),
    }
}

/// A REAL column that may be NULL; NaN and ±∞ read as `None` (COLMAP 3.8's "no prior").
fn get_finite_real(
    row: &Row<'_>,
    idx: usize,
    what: &str,
) -> std::result::Result<Option<f64>, String> {
    let v = match value(row, idx)? {
        ValueRef::Null => return Ok(None),
        ValueRef::Real(r) => r,
        ValueRef::Integer(i) => i as f64,
        other => return Err(format!("{what} is {}, not a REAL", type_name(other))),
    };
    Ok(v.is_finite().then_some(v))
}

/// `rows, cols, data` at columns `col..col+3`, decoded after the length check.
fn dynamic_matrix<T: blob::LeScalar>(
    row: &Row<'_>,
    col: usize,
) -> std::result::Result<(usize, usize, Vec<T>), String> {
    let rows = get_i64(row, col, "rows")?;
    let cols = get_i64(row, col + 1, "cols")?;
    let bytes = blob::blob_bytes(value(row, col + 2)?, "data")?;
    blob::matrix_from_blob::<T>(bytes, rows, cols)
}
