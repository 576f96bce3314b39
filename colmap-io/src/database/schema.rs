//! Which `database.db` schema a file has, and the exact tables COLMAP creates for each.
//!
//! Facts (COLMAP `src/base/database.cc` for 3.8, `src/colmap/scene/database_sqlite.cc` for 4.x, and the
//! `sqlite_master` of databases made by the real COLMAP 3.8 CLI and by pycolmap 4.2.1):
//! - 3.8-3.9: `images` carries `prior_qw..prior_tz` REAL columns; no `pose_priors`, `rigs` or `frames`;
//!   `descriptors` has no `type`; `PRAGMA user_version` = 3800 (the old `COLMAP_VERSION_NUMBER`).
//! - 3.10-3.11: the prior columns are gone, `pose_priors(image_id, position, coordinate_system
//!   [, position_covariance])` keyed by image.
//! - 3.12-3.13: `rigs`, `rig_sensors`, `frames`, `frame_data` appear (pose priors still keyed by image).
//! - 4.x: `pose_priors(pose_prior_id, corr_data_id, corr_sensor_id, corr_sensor_type, position,
//!   position_covariance, gravity, coordinate_system)`, `descriptors.type`, and since 4.2
//!   `two_view_geometries.camera1/camera2`; `user_version` = major·10⁶ + minor·10⁴ + patch·10² + revision
//!   (`MakeDatabaseVersionNumber`, 4.2.1 → 4020100). COLMAP 4.x migrates every older layout on open.
//!
//! The reader distinguishes only two [`DatabaseSchema`]s because only the image-prior columns change how
//! a row is read; everything 3.10 and later is read by the "4.x" code path, which looks at
//! [`SchemaInfo`] for the optional tables and columns (so a 3.10/3.11 database reads as "4.x" with no rigs
//! or frames and image-keyed pose priors).

use std::collections::HashSet;
use std::path::Path;

use rusqlite::Connection;
use serde::Serialize;

use crate::error::{Error, Result};

/// COLMAP's `kMaxNumImages` (`std::numeric_limits<int32_t>::max()`): the base of `pair_id`, and the bound of
/// the `image_id_check` constraint.
pub const MAX_NUM_IMAGES: u64 = 2_147_483_647;

/// `PRAGMA user_version` COLMAP 3.8 writes.
pub const USER_VERSION_3_8: i64 = 3800;

/// `PRAGMA user_version` pycolmap / COLMAP 4.2.1 writes (`MakeDatabaseVersionNumber(4, 2, 1, 0)`).
pub const USER_VERSION_4_2_1: i64 = 4_020_100;

/// The tables every COLMAP database has, in every version this crate reads.
pub const CORE_TABLES: [&str; 6] = [
    "cameras",
    "images",
    "keypoints",
    "descriptors",
    "matches",
    "two_view_geometries",
];

/// The 3.8 `images` prior columns: quaternion (w, x, y, z), then translation.
pub(crate) const PRIOR_COLUMNS: [&str; 7] = [
    "prior_qw", "prior_qx", "prior_qy", "prior_qz", "prior_tx", "prior_ty", "prior_tz",
];

/// The two `database.db` layouts that read differently.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(into = "&'static str")]
pub enum DatabaseSchema {
    /// COLMAP 3.8-3.9: image pose priors as `prior_q*`/`prior_t*` columns of `images`.
    V3_8,
    /// COLMAP 3.10 and later, 4.x included: `pose_priors` table, `rigs`/`frames` from 3.12.
    V4,
}

impl DatabaseSchema {
    /// `"3.8"` or `"4.x"`.
    pub fn as_str(self) -> &'static str {
        match self {
            DatabaseSchema::V3_8 => "3.8",
            DatabaseSchema::V4 => "4.x",
        }
    }
}

impl From<DatabaseSchema> for &'static str {
    fn from(s: DatabaseSchema) -> Self {
        s.as_str()
    }
}

impl std::fmt::Display for DatabaseSchema {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How a database stores pose priors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum PosePriorLayout {
    /// No `pose_priors` table (3.8-3.9: the priors are columns of `images`).
    Absent,
    /// 3.10-3.13: `pose_priors(image_id, position, coordinate_system[, position_covariance])`.
    ImageKeyed {
        /// 3.11 added `position_covariance`.
        has_covariance: bool,
    },
    /// 4.x: keyed by `pose_prior_id`, attached to a (data id, sensor) with gravity.
    DataKeyed,
}

/// What [`crate::database::Database::open`] found in the file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SchemaInfo {
    /// The reading code path.
    pub schema: DatabaseSchema,
    /// `PRAGMA user_version` (0 when the writer set none).
    pub user_version: i64,
    /// `rigs`, `rig_sensors`, `frames` and `frame_data` all exist (3.12+).
    pub has_rigs_and_frames: bool,
    /// The `pose_priors` form.
    pub pose_priors: PosePriorLayout,
    /// `descriptors` has the 4.x `type` column.
    pub descriptors_have_type: bool,
    /// `images` has the 3.8 `prior_q*`/`prior_t*` columns (read whenever present).
    pub images_have_priors: bool,
}

impl SchemaInfo {
    /// The COLMAP release family the layout belongs to, for messages: "3.8-3.9", "3.10-3.11", "3.12-3.13"
    /// or "4.x".
    pub fn family(&self) -> &'static str {
        match (self.schema, self.pose_priors, self.has_rigs_and_frames) {
            (DatabaseSchema::V3_8, _, _) => "3.8-3.9",
            (_, PosePriorLayout::DataKeyed, _) => "4.x",
            (_, _, true) => "3.12-3.13",
            (_, _, false) => "3.10-3.11",
        }
    }

    /// Whether COLMAP used zeros / identity as "not set" for two-view geometry matrices and poses
    /// (COLMAP 4.x migrates those to NULL for `user_version <= MakeDatabaseVersionNumber(3, 14, 0, 0)`).
    pub(crate) fn zero_means_unset(&self) -> bool {
        self.user_version <= 3_140_000
    }
}

/// The names of the tables in the file (the first query on a connection: a non-SQLite file fails here).
pub(crate) fn table_names(conn: &Connection, path: &Path) -> Result<HashSet<String>> {
    names_from_query(
        conn,
        path,
        "SELECT name FROM sqlite_master WHERE type = 'table'",
        0,
    )
}

/// The column names of `table` (one of this module's known table names, never user input).
pub(crate) fn column_names(conn: &Connection, path: &Path, table: &str) -> Result<HashSet<String>> {
    names_from_query(conn, path, &format!("PRAGMA table_info({table})"), 1)
}

/// The text in column `column` of every row `sql` returns: tables and columns are both listed by a query.
fn names_from_query(
    conn: &Connection,
    path: &Path,
    sql: &str,
    column: usize,
) -> Result<HashSet<String>> {
    let mut stmt = conn
        .prepare(sql)
        .map_err(|e| crate::database::sqlite_error(path, e))?;
    let names = stmt
        .query_map([], |row| row.get::<_, String>(column))
        .and_then(|rows| rows.collect::<std::result::Result<HashSet<_>, _>>())
        .map_err(|e| crate::database::sqlite_error(path, e))?;
    Ok(names)
}

/// Detects the schema; a file without COLMAP's core tables is a format error naming the first missing one.
pub(crate) fn detect(conn: &Connection, path: &Path) -> Result<SchemaInfo> {
    let tables = table_names(conn, path)?;
    if let Some(missing) = CORE_TABLES.iter().find(|t| !tables.contains(**t)) {
        return Err(Error::format(
            path,
            format!("not a COLMAP database: missing table {missing}"),
        ));
    }
    let image_columns = column_names(conn, path, "images")?;
    for c in ["image_id", "name", "camera_id"] {
        if !image_columns.contains(c) {
            return Err(Error::format(
                path,
                format!("not a COLMAP database: table images has no column {c}"),
            ));
        }
    }
    let has_prior_columns = PRIOR_COLUMNS.iter().all(|c| image_columns.contains(*c));
    let has_rigs_and_frames = ["rigs", "rig_sensors", "frames", "frame_data"]
        .iter()
        .all(|t| tables.contains(*t));
    let pose_priors = if tables.contains("pose_priors") {
        let cols = column_names(conn, path, "pose_priors")?;
        if cols.contains("corr_data_id") {
            PosePriorLayout::DataKeyed
        } else if cols.contains("image_id") {
            PosePriorLayout::ImageKeyed {
                has_covariance: cols.contains("position_covariance"),
            }
        } else {
            return Err(Error::format(
                path,
                "table pose_priors has neither corr_data_id (4.x) nor image_id (3.10-3.13): unknown layout",
            ));
        }
    } else {
        PosePriorLayout::Absent
    };
    let descriptors_have_type = column_names(conn, path, "descriptors")?.contains("type");
    let user_version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(|e| crate::database::sqlite_error(path, e))?;
    // The prior columns decide: a 3.8 database opened (and so migrated) by COLMAP 3.10+ loses them.
    let schema = if has_prior_columns && pose_priors == PosePriorLayout::Absent {
        DatabaseSchema::V3_8
    } else {
        DatabaseSchema::V4
    };
    Ok(SchemaInfo {
        schema,
        user_version,
        has_rigs_and_frames,
        pose_priors,
        descriptors_have_type,
        images_have_priors: has_prior_columns,
    })
}

/// COLMAP 3.8's tables, in COLMAP's order (`Database::CreateTables`), then its `user_version`.
pub(crate) fn create_sql_3_8() -> String {
    format!(
        "{CAMERAS_SQL}
        CREATE TABLE images (
            image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
            name TEXT NOT NULL UNIQUE,
            camera_id INTEGER NOT NULL,
            prior_qw REAL,
            prior_qx REAL,
            prior_qy REAL,
            prior_qz REAL,
            prior_tx REAL,
            prior_ty REAL,
            prior_tz REAL,
            CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < {MAX_NUM_IMAGES}),
            FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
        CREATE UNIQUE INDEX index_name ON images(name);
        {KEYPOINTS_SQL}
        CREATE TABLE descriptors (
            image_id INTEGER PRIMARY KEY NOT NULL,
            rows INTEGER NOT NULL,
            cols INTEGER NOT NULL,
            data BLOB,
            FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
        {MATCHES_SQL}
        {TWO_VIEW_GEOMETRIES_SQL});
        PRAGMA user_version = {USER_VERSION_3_8};"
    )
}

/// COLMAP 4.2.1's tables and indices, in `SqliteDatabase::CreateTables` order, then its `user_version`.
/// No `auto_vacuum`: COLMAP 4.x sets `PRAGMA auto_vacuum=1` on open, but only after switching to WAL, and
/// a new database made by pycolmap 4.2.1 reports `auto_vacuum = 0`; this matches that.
pub(crate) fn create_sql_4() -> String {
    format!(
        "CREATE TABLE rigs (
            rig_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
            ref_sensor_id INTEGER NOT NULL,
            ref_sensor_type INTEGER NOT NULL);
        CREATE UNIQUE INDEX rig_ref_sensor_assignment ON rigs(ref_sensor_id, ref_sensor_type);
        CREATE TABLE rig_sensors (
            rig_id INTEGER NOT NULL,
            sensor_id INTEGER NOT NULL,
            sensor_type INTEGER NOT NULL,
            sensor_from_rig BLOB,
            FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
        CREATE UNIQUE INDEX rig_sensor_assignment ON rig_sensors(sensor_id, sensor_type);
        {CAMERAS_SQL}
        CREATE TABLE frames (
            frame_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
            rig_id INTEGER NOT NULL,
            FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
        CREATE TABLE frame_data (
            frame_id INTEGER NOT NULL,
            data_id INTEGER NOT NULL,
            sensor_id INTEGER NOT NULL,
            sensor_type INTEGER NOT NULL,
            FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE);
        CREATE UNIQUE INDEX frame_sensor_assignment ON frame_data(data_id, sensor_type);
        CREATE TABLE images (
            image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
            name TEXT NOT NULL UNIQUE,
            camera_id INTEGER NOT NULL,
            CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < {MAX_NUM_IMAGES}),
            FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
        CREATE UNIQUE INDEX index_name ON images(name);
        CREATE TABLE pose_priors (
            pose_prior_id INTEGER PRIMARY KEY NOT NULL,
            corr_data_id INTEGER NOT NULL,
            corr_sensor_id INTEGER NOT NULL,
            corr_sensor_type INTEGER NOT NULL,
            position BLOB,
            position_covariance BLOB,
            gravity BLOB,
            coordinate_system INTEGER NOT NULL);
        CREATE UNIQUE INDEX pose_prior_data_assignment ON
            pose_priors(corr_data_id, corr_sensor_id, corr_sensor_type);
        {KEYPOINTS_SQL}
        CREATE TABLE descriptors (
            image_id INTEGER PRIMARY KEY NOT NULL,
            type INTEGER NOT NULL,
            rows INTEGER NOT NULL,
            cols INTEGER NOT NULL,
            data BLOB,
            FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
        {MATCHES_SQL}
        {TWO_VIEW_GEOMETRIES_SQL},
            camera1 BLOB,
            camera2 BLOB);
        PRAGMA user_version = {USER_VERSION_4_2_1};"
    )
}

/// `cameras`: the same in 3.8 and 4.x.
const CAMERAS_SQL: &str = "CREATE TABLE cameras (
            camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
            model INTEGER NOT NULL,
            width INTEGER NOT NULL,
            height INTEGER NOT NULL,
            params BLOB,
            prior_focal_length INTEGER NOT NULL);";

/// `keypoints`: the same in 3.8 and 4.x.
const KEYPOINTS_SQL: &str = "CREATE TABLE keypoints (
            image_id INTEGER PRIMARY KEY NOT NULL,
            rows INTEGER NOT NULL,
            cols INTEGER NOT NULL,
            data BLOB,
            FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);";

/// `matches`: the same in 3.8 and 4.x.
const MATCHES_SQL: &str = "CREATE TABLE matches (
            pair_id INTEGER PRIMARY KEY NOT NULL,
            rows INTEGER NOT NULL,
            cols INTEGER NOT NULL,
            data BLOB);";

/// `two_view_geometries` up to `tvec`, without the closing parenthesis: 3.8 ends the table there, 4.2
/// appends `camera1` and `camera2`.
const TWO_VIEW_GEOMETRIES_SQL: &str = "CREATE TABLE two_view_geometries (
            pair_id INTEGER PRIMARY KEY NOT NULL,
            rows INTEGER NOT NULL,
            cols INTEGER NOT NULL,
            data BLOB,
            config INTEGER NOT NULL,
            F BLOB,
            E BLOB,
            H BLOB,
            qvec BLOB,
            tvec BLOB";
