//! Creating a new `database.db` that COLMAP 3.8 (schema "3.8") or COLMAP / pycolmap 4.x (schema "4.x")
//! opens as its own.
//!
//! The tables, indices and `PRAGMA user_version` are those the real COLMAP 3.8 CLI and pycolmap 4.2.1
//! create (see [`super::schema`]). For 4.x every camera gets the trivial rig COLMAP 4.x's feature extractor
//! makes for a camera that is in no rig (`rig_id = camera_id`, the camera as reference sensor, no other
//! sensors) and every image the one-image frame it makes (`frame_id = image_id`, one `frame_data` row with
//! `data_id = image_id`, the camera as sensor): checked against a database pycolmap 4.2.1's
//! `extract_features` wrote. All rows go in one transaction, committed by [`DatabaseWriter::finish`];
//! dropping the writer without `finish` leaves an empty database.

use std::path::{Path, PathBuf};

use rusqlite::{params, Connection, OpenFlags, OptionalExtension};

use super::blob::blob_from_elems;
use super::schema::{self, DatabaseSchema, MAX_NUM_IMAGES};
use super::{
    pair_id_from_image_ids, sqlite_error, DbImagePrior, Descriptors, Keypoints, PosePrior,
    TwoViewGeometry, SENSOR_TYPE_CAMERA,
};
use crate::camera::Camera;
use crate::error::{Error, Result};

/// Writes a new COLMAP database; see the module docs.
#[derive(Debug)]
pub struct DatabaseWriter {
    conn: Connection,
    path: PathBuf,
    schema: DatabaseSchema,
}

impl DatabaseWriter {
    /// Creates `path` (which must not exist: an existing database is never overwritten) with COLMAP's
    /// empty schema for `schema`, and opens the transaction the `add_*` calls write into.
    pub fn create(path: impl AsRef<Path>, schema: DatabaseSchema) -> Result<DatabaseWriter> {
        let path = path.as_ref();
        if path.exists() {
            return Err(Error::format(
                path,
                "already exists: a new database is only written to a new path",
            ));
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE
                | OpenFlags::SQLITE_OPEN_CREATE
                | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| sqlite_error(path, e))?;
        let made = (|| -> rusqlite::Result<()> {
            let tables = match schema {
                DatabaseSchema::V3_8 => schema::create_sql_3_8(),
                DatabaseSchema::V4 => schema::create_sql_4(),
            };
            conn.execute_batch(&format!("BEGIN; {tables} COMMIT;"))?;
            conn.pragma_update(None, "foreign_keys", true)?;
            conn.execute_batch("BEGIN")
        })();
        if let Err(e) = made {
            drop(conn);
            // The file is ours (it did not exist): do not leave a half-made database behind.
            let _ = std::fs::remove_file(path);
            return Err(sqlite_error(path, e));
        }
        Ok(DatabaseWriter {
            conn,
            path: path.to_path_buf(),
            schema,
        })
    }

    /// The schema being written.
    pub fn schema(&self) -> DatabaseSchema {
        self.schema
    }

    /// Commits everything added and closes the database.
    pub fn finish(self) -> Result<()> {
        self.conn
            .execute_batch("COMMIT")
            .map_err(|e| sqlite_error(&self.path, e))?;
        self.conn
            .close()
            .map_err(|(_, e)| Error::database(&self.path, e))
    }

    fn sql(&self, e: rusqlite::Error) -> Error {
        sqlite_error(&self.path, e)
    }

    fn bad(&self, msg: impl Into<String>) -> Error {
        Error::format(&self.path, msg)
    }

    fn exists(&self, sql: &str, id: i64) -> Result<bool> {
        self.conn
            .prepare_cached(sql)
            .and_then(|mut s| s.exists([id]))
            .map_err(|e| self.sql(e))
    }

    /// Adds a camera with its own id; in 4.x also its trivial rig (`rig_id = camera_id`).
    /// `prior_focal_length` tells COLMAP the focal length is known (it then keeps it during early BA).
    pub fn add_camera(&mut self, camera: &Camera, prior_focal_length: bool) -> Result<()> {
        let id = camera.camera_id;
        if camera.params.len() != camera.model.num_params() {
            return Err(self.bad(format!(
                "camera {id}: model {} takes {} parameters, got {}",
                camera.model.name(),
                camera.model.num_params(),
                camera.params.len()
            )));
        }
        let width = i64::try_from(camera.width)
            .map_err(|_| self.bad(format!("camera {id}: width too large")))?;
        let height = i64::try_from(camera.height)
            .map_err(|_| self.bad(format!("camera {id}: height too large")))?;
        if self.exists("SELECT 1 FROM cameras WHERE camera_id = ?1", id as i64)? {
            return Err(self.bad(format!("camera {id} added twice")));
        }
        self.conn
            .prepare_cached(
                "INSERT INTO cameras(camera_id, model, width, height, params, prior_focal_length) \
                 VALUES(?1, ?2, ?3, ?4, ?5, ?6)",
            )
            .and_then(|mut s| {
                s.execute(params![
                    id,
                    camera.model.id(),
                    width,
                    height,
                    blob_from_elems(&camera.params),
                    prior_focal_length as i64
                ])
            })
            .map_err(|e| self.sql(e))?;
        if self.schema == DatabaseSchema::V4 {
            self.conn
                .prepare_cached(
                    "INSERT INTO rigs(rig_id, ref_sensor_id, ref_sensor_type) VALUES(?1, ?2, ?3)",
                )
                .and_then(|mut s| s.execute(params![id, id, SENSOR_TYPE_CAMERA]))
                .map_err(|e| self.sql(e))?;
        }
        Ok(())
    }

    /// Adds an image of an already added camera; in 4.x also its frame (`frame_id = image_id`) in the
    /// camera's rig, and the `frame_data` row tying the image to it.
    pub fn add_image(&mut self, image_id: u32, name: &str, camera_id: u32) -> Result<()> {
        if image_id as u64 >= MAX_NUM_IMAGES {
            return Err(self.bad(format!(
                "image {image_id}: ids must be below {MAX_NUM_IMAGES} (COLMAP's limit)"
            )));
        }
        if name.is_empty() {
            return Err(self.bad(format!("image {image_id}: empty name")));
        }
        if !self.exists(
            "SELECT 1 FROM cameras WHERE camera_id = ?1",
            camera_id as i64,
        )? {
            return Err(self.bad(format!(
                "image {image_id}: camera {camera_id} has not been added"
            )));
        }
        if self.exists("SELECT 1 FROM images WHERE image_id = ?1", image_id as i64)? {
            return Err(self.bad(format!("image {image_id} added twice")));
        }
        self.conn
            .prepare_cached("INSERT INTO images(image_id, name, camera_id) VALUES(?1, ?2, ?3)")
            .and_then(|mut s| s.execute(params![image_id, name, camera_id]))
            .map_err(|e| self.sql(e))?;
        if self.schema == DatabaseSchema::V4 {
            let rig_id: Option<i64> = self
                .conn
                .prepare_cached(
                    "SELECT rig_id FROM rigs WHERE ref_sensor_id = ?1 AND ref_sensor_type = ?2",
                )
                .and_then(|mut s| {
                    s.query_row(params![camera_id, SENSOR_TYPE_CAMERA], |r| r.get(0))
                        .optional()
                })
                .map_err(|e| self.sql(e))?;
            let rig_id = rig_id.ok_or_else(|| {
                self.bad(format!("image {image_id}: camera {camera_id} has no rig"))
            })?;
            self.conn
                .prepare_cached("INSERT INTO frames(frame_id, rig_id) VALUES(?1, ?2)")
                .and_then(|mut s| s.execute(params![image_id, rig_id]))
                .map_err(|e| self.sql(e))?;
            self.conn
                .prepare_cached(
                    "INSERT INTO frame_data(frame_id, data_id, sensor_id, sensor_type) VALUES(?1, ?2, ?3, ?4)",
                )
                .and_then(|mut s| s.execute(params![image_id, image_id, camera_id, SENSOR_TYPE_CAMERA]))
                .map_err(|e| self.sql(e))?;
        }
        Ok(())
    }

    /// Sets an image's 3.8 prior columns (`None` parts are NULL, COLMAP 3.8's "no prior"). Schema 3.8 only:
    /// 4.x keeps priors in `pose_priors` ([`DatabaseWriter::add_pose_prior`]).
    pub fn set_image_prior(&mut self, image_id: u32, prior: &DbImagePrior) -> Result<()> {
        if self.schema != DatabaseSchema::V3_8 {
            return Err(
                self.bad("image prior columns exist only in the 3.8 schema; use add_pose_prior")
            );
        }
        let q = prior.qvec.map_or([None; 4], |q| q.map(Some));
        let t = prior.tvec.map_or([None; 3], |t| t.map(Some));
        let n = self
            .conn
            .prepare_cached(
                "UPDATE images SET prior_qw = ?1, prior_qx = ?2, prior_qy = ?3, prior_qz = ?4, \
                 prior_tx = ?5, prior_ty = ?6, prior_tz = ?7 WHERE image_id = ?8",
            )
            .and_then(|mut s| {
                s.execute(params![q[0], q[1], q[2], q[3], t[0], t[1], t[2], image_id])
            })
            .map_err(|e| self.sql(e))?;
        if n != 1 {
            return Err(self.bad(format!(
                "image prior for image {image_id}, which has not been added"
            )));
        }
        Ok(())
    }

    /// Adds a 4.x pose prior. `None` blobs are written as NaN, as COLMAP writes its unset defaults (a NULL
    /// position would read back in COLMAP as the origin). Schema 4.x only.
    pub fn add_pose_prior(&mut self, prior: &PosePrior) -> Result<()> {
        if self.schema != DatabaseSchema::V4 {
            return Err(self.bad("the 3.8 schema has no pose_priors table; use set_image_prior"));
        }
        let id =
            i64::try_from(prior.pose_prior_id).map_err(|_| self.bad("pose_prior_id too large"))?;
        let data =
            i64::try_from(prior.corr_data_id).map_err(|_| self.bad("corr_data_id too large"))?;
        let nan3 = [f64::NAN; 3];
        let nan9 = [f64::NAN; 9];
        self.conn
            .prepare_cached(
                "INSERT INTO pose_priors(pose_prior_id, corr_data_id, corr_sensor_id, corr_sensor_type, position, \
                 position_covariance, coordinate_system, gravity) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            )
            .and_then(|mut s| {
                s.execute(params![
                    id,
                    data,
                    prior.corr_sensor_id,
                    prior.corr_sensor_type,
                    blob_from_elems(&prior.position.unwrap_or(nan3)),
                    blob_from_elems(&prior.position_covariance.unwrap_or(nan9)),
                    prior.coordinate_system,
                    blob_from_elems(&prior.gravity.unwrap_or(nan3)),
                ])
            })
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// Adds an image's keypoints (`rows × cols` f32, cols 2, 4 or 6).
    pub fn add_keypoints(&mut self, image_id: u32, keypoints: &Keypoints) -> Result<()> {
        let Keypoints { rows, cols, data } = keypoints;
        if rows.checked_mul(*cols) != Some(data.len()) {
            return Err(self.bad(format!(
                "keypoints of image {image_id}: {rows} × {cols} values expected, got {}",
                data.len()
            )));
        }
        if !matches!(cols, 2 | 4 | 6) {
            return Err(self.bad(format!(
                "keypoints of image {image_id}: cols = {cols}, COLMAP reads 2, 4 or 6"
            )));
        }
        self.conn
            .prepare_cached(
                "INSERT INTO keypoints(image_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)",
            )
            .and_then(|mut s| {
                s.execute(params![
                    image_id,
                    *rows as i64,
                    *cols as i64,
                    blob_from_elems(data)
                ])
            })
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// Adds keypoints given by position only, in COLMAP's own 6-column layout with an identity affine
    /// shape (what `FeatureKeypoint(x, y)` stores: scale 1, orientation 0).
    pub fn add_keypoints_xy(&mut self, image_id: u32, xy: &[[f32; 2]]) -> Result<()> {
        let data = xy
            .iter()
            .flat_map(|&[x, y]| [x, y, 1.0, 0.0, 0.0, 1.0])
            .collect();
        self.add_keypoints(
            image_id,
            &Keypoints {
                rows: xy.len(),
                cols: 6,
                data,
            },
        )
    }

    /// Adds an image's descriptors. In 4.x `extractor_type` `None` is written as SIFT (0); the 3.8 schema
    /// has no type column and only SIFT, so another type is an error there.
    pub fn add_descriptors(&mut self, image_id: u32, descriptors: &Descriptors) -> Result<()> {
        let Descriptors {
            rows,
            cols,
            data,
            extractor_type,
        } = descriptors;
        if rows.checked_mul(*cols) != Some(data.len()) {
            return Err(self.bad(format!(
                "descriptors of image {image_id}: {rows} × {cols} bytes expected, got {}",
                data.len()
            )));
        }
        let (r, c) = (*rows as i64, *cols as i64);
        match self.schema {
            DatabaseSchema::V3_8 => {
                if extractor_type.is_some_and(|t| t != 0) {
                    return Err(self.bad(format!(
                        "descriptors of image {image_id}: the 3.8 schema stores only SIFT (type 0)"
                    )));
                }
                self.conn
                    .prepare_cached("INSERT INTO descriptors(image_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)")
                    .and_then(|mut s| s.execute(params![image_id, r, c, data]))
            }
            DatabaseSchema::V4 => self
                .conn
                .prepare_cached(
                    "INSERT INTO descriptors(image_id, rows, cols, data, type) VALUES(?1, ?2, ?3, ?4, ?5)",
                )
                .and_then(|mut s| s.execute(params![image_id, r, c, data, extractor_type.unwrap_or(0)])),
        }
        .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// Adds the raw matches of a pair, `[idx in image_id1, idx in image_id2]`; stored under the pair id
    /// with the smaller image first (columns swapped when `image_id1 > image_id2`, as COLMAP does).
    pub fn add_matches(
        &mut self,
        image_id1: u32,
        image_id2: u32,
        matches: &[[u32; 2]],
    ) -> Result<()> {
        let pair_id = self.pair_id(image_id1, image_id2)?;
        let flat = flat_matches(matches, image_id1 > image_id2);
        self.conn
            .prepare_cached("INSERT INTO matches(pair_id, rows, cols, data) VALUES(?1, ?2, 2, ?3)")
            .and_then(|mut s| {
                s.execute(params![
                    pair_id,
                    matches.len() as i64,
                    blob_from_elems(&flat)
                ])
            })
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// Adds a verified two-view geometry. When `image_id1 > image_id2` it is inverted first, as COLMAP's
    /// `TwoViewGeometry::Invert` does (matches swapped, F and E transposed, H inverted, pose inverted).
    /// `None` matrices and poses are written as NULL, COLMAP 4.x's "not set".
    pub fn add_two_view_geometry(&mut self, geometry: &TwoViewGeometry) -> Result<()> {
        let pair_id = self.pair_id(geometry.image_id1, geometry.image_id2)?;
        if geometry.qvec.is_some() != geometry.tvec.is_some() {
            return Err(self.bad(format!(
                "two-view geometry ({}, {}): qvec and tvec must both be set or both be None",
                geometry.image_id1, geometry.image_id2
            )));
        }
        let g = if geometry.image_id1 > geometry.image_id2 {
            inverted(geometry).ok_or_else(|| {
                self.bad(format!(
                    "two-view geometry ({}, {}): H is singular, cannot store the pair the other way round",
                    geometry.image_id1, geometry.image_id2
                ))
            })?
        } else {
            geometry.clone()
        };
        let flat = flat_matches(&g.inlier_matches, false);
        let b9 = |m: Option<[f64; 9]>| m.map(|m| blob_from_elems(&m));
        self.conn
            .prepare_cached(
                "INSERT INTO two_view_geometries(pair_id, rows, cols, data, config, F, E, H, qvec, tvec) \
                 VALUES(?1, ?2, 2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
            )
            .and_then(|mut s| {
                s.execute(params![
                    pair_id,
                    g.inlier_matches.len() as i64,
                    blob_from_elems(&flat),
                    g.config,
                    b9(g.f),
                    b9(g.e),
                    b9(g.h),
                    g.qvec.map(|q| blob_from_elems(&q)),
                    g.tvec.map(|t| blob_from_elems(&t)),
                ])
            })
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    fn pair_id(&self, a: u32, b: u32) -> Result<i64> {
        if a == b {
            return Err(self.bad(format!(
                "image pair ({a}, {b}): an image cannot be paired with itself"
            )));
        }
        if a.max(b) as u64 >= MAX_NUM_IMAGES {
            return Err(self.bad(format!(
                "image pair ({a}, {b}): ids must be below {MAX_NUM_IMAGES}"
            )));
        }
        // < 2^62 for ids below 2^31 - 1.
        Ok(pair_id_from_image_ids(a, b) as i64)
    }
}

fn flat_matches(matches: &[[u32; 2]], swap: bool) -> Vec<u32> {
    matches
        .iter()
        .flat_map(|&[i, j]| if swap { [j, i] } else { [i, j] })
        .collect()
}

fn transposed(m: [f64; 9]) -> [f64; 9] {
    [m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]]
}

/// 3×3 inverse (row-major) by the adjugate; `None` when singular or not finite.
fn inverse3(m: [f64; 9]) -> Option<[f64; 9]> {
    let [a, b, c, d, e, f, g, h, i] = m;
    let co = [
        e * i - f * h,
        c * h - b * i,
        b * f - c * e,
        f * g - d * i,
        a * i - c * g,
        c * d - a * f,
        d * h - e * g,
        b * g - a * h,
        a * e - b * d,
    ];
    let det = a * co[0] + b * co[3] + c * co[6];
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    Some(co.map(|x| x / det))
}

/// `cam1_from_cam2` from `cam2_from_cam1`: conjugate rotation, `t' = -Rᵀ t` (rotation normalised first).
fn inverted_pose(q: [f64; 4], t: [f64; 3]) -> Option<([f64; 4], [f64; 3])> {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n == 0.0 || !n.is_finite() {
        return None;
    }
    let inv = crate::pose::Rigid3 {
        rotation: q,
        translation: t,
    }
    .inverse();
    Some((inv.rotation, inv.translation))
}

/// The geometry of the swapped pair (COLMAP's `TwoViewGeometry::Invert`).
fn inverted(g: &TwoViewGeometry) -> Option<TwoViewGeometry> {
    let h = match g.h {
        Some(h) => Some(inverse3(h)?),
        None => None,
    };
    let (qvec, tvec) = match (g.qvec, g.tvec) {
        (Some(q), Some(t)) => {
            let (q, t) = inverted_pose(q, t)?;
            (Some(q), Some(t))
        }
        _ => (None, None),
    };
    Some(TwoViewGeometry {
        image_id1: g.image_id2,
        image_id2: g.image_id1,
        config: g.config,
        inlier_matches: g.inlier_matches.iter().map(|&[i, j]| [j, i]).collect(),
        f: g.f.map(transposed),
        e: g.e.map(transposed),
        h,
        qvec,
        tvec,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn inverse3_times_m_is_identity() {
        let m = [2.0, 1.0, 0.5, 0.0, 3.0, 1.0, 0.1, 0.2, 1.0];
        let inv = inverse3(m).unwrap();
        for r in 0..3 {
            for c in 0..3 {
                let v: f64 = (0..3).map(|k| m[r * 3 + k] * inv[k * 3 + c]).sum();
                assert!((v - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(inverse3([0.0; 9]).is_none());
    }

    #[test]
    fn pose_inverse_composes_to_identity() {
        let q = [0.9, 0.1, -0.3, 0.2];
        let t = [1.0, -2.0, 0.5];
        let (qi, ti) = inverted_pose(q, t).unwrap();
        // Inverting twice gives back the (normalised) pose.
        let (q2, t2) = inverted_pose(qi, ti).unwrap();
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        for k in 0..4 {
            assert!((q2[k] - q[k] / n).abs() < 1e-12);
        }
        for k in 0..3 {
            assert!((t2[k] - t[k]).abs() < 1e-12);
        }
    }
}
