//! Round trips through [`DatabaseWriter`] and [`Database`], detection, and every failure a user can meet.

use super::*;
use proptest::prelude::*;
use tempfile::TempDir;

fn cameras() -> Vec<Camera> {
    vec![
        Camera {
            camera_id: 1,
            model: CameraModel::SimpleRadial,
            width: 640,
            height: 480,
            params: vec![500.0, 320.0, 240.0, -0.01],
        },
        Camera {
            camera_id: 2,
            model: CameraModel::OpenCv,
            width: 1920,
            height: 1080,
            params: vec![1000.0, 1001.0, 960.0, 540.0, 0.1, -0.05, 0.001, -0.002],
        },
    ]
}

fn two_view(id1: u32, id2: u32, with_geometry: bool) -> TwoViewGeometry {
    TwoViewGeometry {
        image_id1: id1,
        image_id2: id2,
        config: if with_geometry { 2 } else { 1 },
        inlier_matches: vec![[0, 1], [2, 0]],
        f: with_geometry.then_some([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]),
        e: with_geometry.then_some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.5]),
        h: with_geometry.then_some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0]),
        qvec: with_geometry.then_some([0.5, 0.5, 0.5, 0.5]),
        tvec: with_geometry.then_some([1.0, 2.0, 3.0]),
    }
}

/// Writes the same content in either schema: 2 cameras, 3 images, features, matches, geometries.
fn write_common(w: &mut DatabaseWriter) {
    let cams = cameras();
    w.add_camera(&cams[0], true).unwrap();
    w.add_camera(&cams[1], false).unwrap();
    w.add_image(1, "a/one.png", 1).unwrap();
    w.add_image(2, "two.png", 1).unwrap();
    w.add_image(5, "five.jpg", 2).unwrap();
    w.add_keypoints_xy(1, &[[1.5, 2.5], [10.0, 20.0], [3.0, 4.0]])
        .unwrap();
    w.add_keypoints(
        2,
        &Keypoints {
            rows: 2,
            cols: 4,
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
        },
    )
    .unwrap();
    w.add_keypoints(
        5,
        &Keypoints {
            rows: 0,
            cols: 6,
            data: vec![],
        },
    )
    .unwrap();
    w.add_descriptors(
        1,
        &Descriptors {
            rows: 3,
            cols: 4,
            data: (0..12).collect(),
            extractor_type: None,
        },
    )
    .unwrap();
    w.add_matches(1, 2, &[[0, 1], [2, 0]]).unwrap();
    // Given in the other order: stored swapped under pair (2, 5).
    w.add_matches(5, 2, &[[7, 3]]).unwrap();
    w.add_matches(1, 5, &[]).unwrap();
    w.add_two_view_geometry(&two_view(1, 2, true)).unwrap();
    w.add_two_view_geometry(&two_view(2, 5, false)).unwrap();
}

fn check_common(db: &Database) {
    let cams = db.cameras_with_prior_focal_length().unwrap();
    let expected = cameras();
    assert_eq!(
        cams,
        vec![(expected[0].clone(), true), (expected[1].clone(), false)]
    );
    assert_eq!(db.cameras().unwrap(), expected);
    let images = db.images().unwrap();
    let names: Vec<_> = images
        .iter()
        .map(|i| (i.image_id, i.name.as_str(), i.camera_id))
        .collect();
    assert_eq!(
        names,
        vec![(1, "a/one.png", 1), (2, "two.png", 1), (5, "five.jpg", 2)]
    );

    let k1 = db.keypoints(1).unwrap().unwrap();
    assert_eq!((k1.rows, k1.cols), (3, 6));
    assert_eq!(k1.xy(1), Some([10.0, 20.0]));
    assert_eq!(&k1.data[..6], &[1.5, 2.5, 1.0, 0.0, 0.0, 1.0]);
    assert_eq!(k1.xy(3), None);
    let k2 = db.keypoints(2).unwrap().unwrap();
    assert_eq!(
        k2,
        Keypoints {
            rows: 2,
            cols: 4,
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
        }
    );
    assert_eq!(db.keypoints(5).unwrap().unwrap().rows, 0);
    assert_eq!(db.keypoints(99).unwrap(), None);
    let d = db.descriptors(1).unwrap().unwrap();
    assert_eq!(
        (d.rows, d.cols, d.data.clone()),
        (3, 4, (0..12).collect::<Vec<u8>>())
    );
    assert_eq!(db.descriptors(2).unwrap(), None);

    assert_eq!(
        db.matches().unwrap(),
        vec![
            PairMatches {
                image_id1: 1,
                image_id2: 2,
                matches: vec![[0, 1], [2, 0]]
            },
            PairMatches {
                image_id1: 2,
                image_id2: 5,
                matches: vec![[3, 7]]
            },
        ]
    );
    assert_eq!(db.matches_between(5, 2).unwrap(), Some(vec![[7, 3]]));
    assert_eq!(db.matches_between(2, 5).unwrap(), Some(vec![[3, 7]]));
    assert_eq!(db.matches_between(1, 5).unwrap(), Some(vec![]));
    assert_eq!(db.matches_between(2, 3).unwrap(), None);
    assert_eq!(
        db.two_view_geometries().unwrap(),
        vec![two_view(1, 2, true), two_view(2, 5, false)]
    );

    assert_eq!(db.num_cameras().unwrap(), 2);
    assert_eq!(db.num_images().unwrap(), 3);
    assert_eq!(db.num_keypoints().unwrap(), 5);
    assert_eq!(db.num_matched_pairs().unwrap(), 2);
    assert_eq!(db.num_verified_pairs().unwrap(), 2);
}

#[test]
fn schema_3_8_round_trip() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V3_8).unwrap();
    write_common(&mut w);
    let full = DbImagePrior {
        qvec: Some([1.0, 0.0, 0.0, 0.0]),
        tvec: Some([1.0, 2.0, 3.0]),
    };
    let gps_only = DbImagePrior {
        qvec: None,
        tvec: Some([4.0, 5.0, 6.0]),
    };
    w.set_image_prior(1, &full).unwrap();
    w.set_image_prior(2, &gps_only).unwrap();
    assert!(w.set_image_prior(9, &full).is_err());
    assert!(w.add_pose_prior(&pose_prior(1)).is_err());
    assert!(w
        .add_descriptors(
            2,
            &Descriptors {
                rows: 0,
                cols: 128,
                data: vec![],
                extractor_type: Some(1)
            }
        )
        .is_err());
    w.finish().unwrap();

    let db = Database::open(&path).unwrap();
    assert_eq!(db.schema(), DatabaseSchema::V3_8);
    let info = db.schema_info();
    assert_eq!(info.user_version, schema::USER_VERSION_3_8);
    assert_eq!(info.family(), "3.8-3.9");
    assert!(!info.has_rigs_and_frames && !info.descriptors_have_type && info.images_have_priors);
    check_common(&db);
    let priors: Vec<_> = db
        .images()
        .unwrap()
        .into_iter()
        .map(|i| (i.prior, i.frame_id))
        .collect();
    assert_eq!(
        priors,
        vec![(Some(full), None), (Some(gps_only), None), (None, None)]
    );
    assert_eq!(db.descriptors(1).unwrap().unwrap().extractor_type, None);
    assert_eq!(db.pose_priors().unwrap(), vec![]);
    assert_eq!(db.rigs().unwrap(), None);
    assert_eq!(db.rig_sensors().unwrap(), None);
    assert_eq!(db.frames().unwrap(), None);
    assert_eq!(db.frame_data().unwrap(), None);
}

fn pose_prior(image_id: u32) -> PosePrior {
    PosePrior {
        pose_prior_id: image_id as u64,
        corr_data_id: image_id as u64,
        corr_sensor_id: 1,
        corr_sensor_type: SENSOR_TYPE_CAMERA,
        position: Some([1.0, 2.0, 3.0]),
        position_covariance: Some([1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 3.0]),
        gravity: None,
        coordinate_system: 1,
    }
}

#[test]
fn schema_4_round_trip() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V4).unwrap();
    write_common(&mut w);
    w.add_descriptors(
        5,
        &Descriptors {
            rows: 1,
            cols: 2,
            data: vec![9, 8],
            extractor_type: Some(1),
        },
    )
    .unwrap();
    let p1 = pose_prior(1);
    let p2 = PosePrior {
        gravity: Some([0.0, 0.0, -1.0]),
        position_covariance: None,
        ..pose_prior(2)
    };
    w.add_pose_prior(&p1).unwrap();
    w.add_pose_prior(&p2).unwrap();
    assert!(w
        .set_image_prior(
            1,
            &DbImagePrior {
                qvec: None,
                tvec: Some([0.0; 3])
            }
        )
        .is_err());
    w.finish().unwrap();

    let db = Database::open(&path).unwrap();
    assert_eq!(db.schema(), DatabaseSchema::V4);
    assert_eq!(db.schema().to_string(), "4.x");
    let info = db.schema_info();
    assert_eq!(info.user_version, schema::USER_VERSION_4_2_1);
    assert_eq!(info.family(), "4.x");
    assert!(info.has_rigs_and_frames && info.descriptors_have_type && !info.images_have_priors);
    assert_eq!(info.pose_priors, PosePriorLayout::DataKeyed);
    check_common(&db);
    assert_eq!(db.descriptors(1).unwrap().unwrap().extractor_type, Some(0));
    assert_eq!(db.descriptors(5).unwrap().unwrap().extractor_type, Some(1));
    assert_eq!(db.pose_priors().unwrap(), vec![p1, p2]);
    let frames: Vec<_> = db
        .images()
        .unwrap()
        .into_iter()
        .map(|i| (i.image_id, i.frame_id, i.prior))
        .collect();
    assert_eq!(
        frames,
        vec![(1, Some(1), None), (2, Some(2), None), (5, Some(5), None)]
    );
    assert_eq!(
        db.rigs().unwrap(),
        Some(vec![
            DbRig {
                rig_id: 1,
                ref_sensor_id: 1,
                ref_sensor_type: 0
            },
            DbRig {
                rig_id: 2,
                ref_sensor_id: 2,
                ref_sensor_type: 0
            },
        ])
    );
    assert_eq!(db.rig_sensors().unwrap(), Some(vec![]));
    assert_eq!(
        db.frames().unwrap(),
        Some(vec![
            DbFrame {
                frame_id: 1,
                rig_id: 1
            },
            DbFrame {
                frame_id: 2,
                rig_id: 1
            },
            DbFrame {
                frame_id: 5,
                rig_id: 2
            },
        ])
    );
    assert_eq!(
        db.frame_data().unwrap(),
        Some(vec![
            DbFrameData {
                frame_id: 1,
                data_id: 1,
                sensor_id: 1,
                sensor_type: 0
            },
            DbFrameData {
                frame_id: 2,
                data_id: 2,
                sensor_id: 1,
                sensor_type: 0
            },
            DbFrameData {
                frame_id: 5,
                data_id: 5,
                sensor_id: 2,
                sensor_type: 0
            },
        ])
    );
}

#[test]
fn geometry_given_in_reverse_order_is_inverted() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V4).unwrap();
    let mut g = two_view(3, 1, true);
    g.qvec = Some([1.0, 0.0, 0.0, 0.0]);
    w.add_two_view_geometry(&g).unwrap();
    w.finish().unwrap();
    let back = Database::open(&path)
        .unwrap()
        .two_view_geometries()
        .unwrap();
    assert_eq!(back.len(), 1);
    let b = &back[0];
    assert_eq!((b.image_id1, b.image_id2), (1, 3));
    assert_eq!(b.inlier_matches, vec![[1, 0], [0, 2]]);
    assert_eq!(b.f, Some([0.1, 0.4, 0.7, 0.2, 0.5, 0.8, 0.3, 0.6, 0.9]));
    assert_eq!(b.h, Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5]));
    assert_eq!(b.qvec, Some([1.0, -0.0, -0.0, -0.0]));
    assert_eq!(b.tvec, Some([-1.0, -2.0, -3.0]));
}

#[test]
fn pre_3_14_zero_sentinels_read_as_unset() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V3_8).unwrap();
    let mut g = two_view(1, 2, true);
    g.e = Some([0.0; 9]);
    g.qvec = Some([1.0, 0.0, 0.0, 0.0]);
    g.tvec = Some([0.0; 3]);
    w.add_two_view_geometry(&g).unwrap();
    w.finish().unwrap();
    let back = &Database::open(&path)
        .unwrap()
        .two_view_geometries()
        .unwrap()[0];
    assert_eq!(back.e, None);
    assert_eq!((back.qvec, back.tvec), (None, None));
    assert_eq!(back.f, g.f);
}

/// A 3.10/3.11-style database: no prior columns, image-keyed `pose_priors`, no rigs.
#[test]
fn schema_3_10_reads_as_4x_with_image_keyed_priors() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let c = Connection::open(&path).unwrap();
    c.execute_batch(
        "CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY, model INTEGER NOT NULL, width INTEGER NOT NULL,
            height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
         CREATE TABLE images (image_id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL);
         CREATE TABLE pose_priors (image_id INTEGER PRIMARY KEY NOT NULL, position BLOB,
            coordinate_system INTEGER NOT NULL, position_covariance BLOB);
         CREATE TABLE keypoints (image_id INTEGER PRIMARY KEY, rows INTEGER, cols INTEGER, data BLOB);
         CREATE TABLE descriptors (image_id INTEGER PRIMARY KEY, rows INTEGER, cols INTEGER, data BLOB);
         CREATE TABLE matches (pair_id INTEGER PRIMARY KEY, rows INTEGER, cols INTEGER, data BLOB);
         CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY, rows INTEGER, cols INTEGER, data BLOB,
            config INTEGER, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB);
         PRAGMA user_version = 3100000;
         INSERT INTO images VALUES (4, 'x.png', 7);",
    )
    .unwrap();
    c.execute(
        "INSERT INTO pose_priors VALUES (4, ?1, 0, NULL)",
        [blob::blob_from_elems(&[10.0f64, 20.0, 30.0])],
    )
    .unwrap();
    drop(c);
    let db = Database::open(&path).unwrap();
    assert_eq!(db.schema(), DatabaseSchema::V4);
    assert_eq!(db.schema_info().family(), "3.10-3.11");
    assert_eq!(
        db.schema_info().pose_priors,
        PosePriorLayout::ImageKeyed {
            has_covariance: true
        }
    );
    assert_eq!(
        db.pose_priors().unwrap(),
        vec![PosePrior {
            pose_prior_id: 4,
            corr_data_id: 4,
            corr_sensor_id: 7,
            corr_sensor_type: SENSOR_TYPE_CAMERA,
            position: Some([10.0, 20.0, 30.0]),
            position_covariance: None,
            gravity: None,
            coordinate_system: 0,
        }]
    );
    assert_eq!(db.images().unwrap()[0].frame_id, None);
    assert_eq!(db.frames().unwrap(), None);
}

fn err_text(r: Result<impl std::fmt::Debug>) -> String {
    r.expect_err("must fail").to_string()
}

#[test]
fn foreign_files_are_clear_errors() {
    let dir = TempDir::new().unwrap();
    let sqlite = dir.path().join("other.db");
    Connection::open(&sqlite)
        .unwrap()
        .execute_batch("CREATE TABLE songs (id INTEGER, title TEXT);")
        .unwrap();
    let msg = err_text(Database::open(&sqlite));
    assert!(
        msg.contains("not a COLMAP database: missing table cameras"),
        "{msg}"
    );
    assert!(msg.contains("other.db"), "{msg}");

    let text = dir.path().join("notes.db");
    std::fs::write(
        &text,
        "this is not a database at all, just a longish text file ".repeat(4),
    )
    .unwrap();
    assert!(err_text(Database::open(&text)).contains("not an SQLite file"));
    let empty = dir.path().join("empty.db");
    std::fs::write(&empty, "").unwrap();
    assert!(err_text(Database::open(&empty)).contains("empty"));
    let missing = dir.path().join("missing.db");
    assert!(matches!(Database::open(&missing), Err(Error::Io { .. })));
    assert!(!missing.exists(), "opening must not create the file");
}

#[test]
fn corrupt_blobs_are_clear_errors() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V4).unwrap();
    write_common(&mut w);
    w.finish().unwrap();
    let c = Connection::open(&path).unwrap();
    c.execute_batch(
        "UPDATE keypoints SET rows = 1000000000000 WHERE image_id = 1;
         UPDATE cameras SET params = X'0000' WHERE camera_id = 2;
         UPDATE matches SET rows = 3 WHERE pair_id = 2147483649;
         UPDATE two_view_geometries SET F = X'00112233' WHERE pair_id = 2147483649;
         UPDATE descriptors SET cols = -4 WHERE image_id = 1;",
    )
    .unwrap();
    drop(c);
    let db = Database::open(&path).unwrap();
    let m = err_text(db.keypoints(1));
    assert!(
        m.contains("table keypoints, image_id 1")
            && m.contains("bytes expected")
            && m.contains("72 bytes"),
        "{m}"
    );
    let m = err_text(db.cameras());
    assert!(
        m.contains("table cameras, camera_id 2") && m.contains("64 bytes") && m.contains("2 bytes"),
        "{m}"
    );
    let m = err_text(db.matches());
    assert!(
        m.contains("table matches, pair (1, 2)") && m.contains("24 bytes expected"),
        "{m}"
    );
    let m = err_text(db.two_view_geometries());
    assert!(
        m.contains("table two_view_geometries, pair (1, 2)") && m.contains("column F"),
        "{m}"
    );
    let m = err_text(db.descriptors(1));
    assert!(m.contains("negative"), "{m}");
    // The other rows still read.
    assert!(db.keypoints(2).unwrap().is_some());
}

#[test]
fn unknown_camera_model_is_an_error() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V3_8).unwrap();
    w.add_camera(&cameras()[0], false).unwrap();
    w.finish().unwrap();
    Connection::open(&path)
        .unwrap()
        .execute_batch("UPDATE cameras SET model = 99")
        .unwrap();
    assert!(
        err_text(Database::open(&path).unwrap().cameras()).contains("unknown camera model id 99")
    );
}

#[test]
fn writer_rejects_bad_input() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V4).unwrap();
    let mut cam = cameras()[0].clone();
    cam.params.pop();
    assert!(w.add_camera(&cam, false).is_err());
    w.add_camera(&cameras()[0], false).unwrap();
    assert!(w.add_camera(&cameras()[0], false).is_err());
    assert!(w.add_image(1, "a.png", 9).is_err(), "unknown camera");
    w.add_image(1, "a.png", 1).unwrap();
    assert!(w.add_image(1, "b.png", 1).is_err(), "duplicate id");
    assert!(w.add_image(2, "a.png", 1).is_err(), "duplicate name");
    assert!(w.add_image(MAX_NUM_IMAGES as u32, "c.png", 1).is_err());
    assert!(w
        .add_keypoints(
            1,
            &Keypoints {
                rows: 2,
                cols: 2,
                data: vec![1.0; 3]
            }
        )
        .is_err());
    assert!(w
        .add_keypoints(
            1,
            &Keypoints {
                rows: 1,
                cols: 3,
                data: vec![1.0; 3]
            }
        )
        .is_err());
    assert!(w.add_matches(1, 1, &[]).is_err());
    let mut g = two_view(1, 2, true);
    g.tvec = None;
    assert!(w.add_two_view_geometry(&g).is_err());
    w.finish().unwrap();
    assert!(
        DatabaseWriter::create(&path, DatabaseSchema::V4).is_err(),
        "never overwrites"
    );
}

fn file_state(path: &Path) -> (Vec<u8>, Vec<String>) {
    let bytes = std::fs::read(path).unwrap();
    let mut names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    (bytes, names)
}

fn read_everything(path: &Path) {
    let db = Database::open(path).unwrap();
    db.cameras().unwrap();
    for i in db.images().unwrap() {
        db.keypoints(i.image_id).unwrap();
        db.descriptors(i.image_id).unwrap();
    }
    db.matches().unwrap();
    db.two_view_geometries().unwrap();
    db.pose_priors().unwrap();
    db.rigs().unwrap();
    db.frames().unwrap();
    db.num_keypoints().unwrap();
}

#[test]
fn reading_leaves_the_file_and_folder_untouched() {
    for schema in [DatabaseSchema::V3_8, DatabaseSchema::V4] {
        let dir = TempDir::new().unwrap();
        let path = dir.path().join("database.db");
        let mut w = DatabaseWriter::create(&path, schema).unwrap();
        write_common(&mut w);
        w.finish().unwrap();
        let before = file_state(&path);
        read_everything(&path);
        assert_eq!(
            file_state(&path),
            before,
            "rollback-journal database, schema {schema}"
        );

        // As COLMAP leaves it: WAL mode, checkpointed, no -wal file.
        let c = Connection::open(&path).unwrap();
        let mode: String = c
            .query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
        c.close().unwrap();
        let before = file_state(&path);
        assert_eq!(before.1, vec!["database.db".to_string()]);
        read_everything(&path);
        assert_eq!(file_state(&path), before, "WAL database, schema {schema}");
    }
}

#[test]
fn a_locked_database_is_reported_as_locked() {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V3_8).unwrap();
    write_common(&mut w);
    w.finish().unwrap();
    let holder = Connection::open(&path).unwrap();
    holder
        .execute_batch("BEGIN EXCLUSIVE; UPDATE cameras SET width = 1;")
        .unwrap();
    let msg = err_text(Database::open(&path));
    assert!(msg.contains("locked"), "{msg}");
    holder.execute_batch("ROLLBACK").unwrap();
    assert!(Database::open(&path).is_ok());
}

#[test]
fn pair_ids_match_colmap() {
    // The pair (1, 2) of a database the COLMAP 3.8 CLI wrote.
    assert_eq!(pair_id_from_image_ids(1, 2), 2_147_483_649);
    assert_eq!(pair_id_from_image_ids(2, 1), 2_147_483_649);
    assert_eq!(image_ids_from_pair_id(2_147_483_649), (1, 2));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]
    #[test]
    fn pair_id_round_trip(a in 0u32..(MAX_NUM_IMAGES as u32), b in 0u32..(MAX_NUM_IMAGES as u32)) {
        let id = pair_id_from_image_ids(a, b);
        prop_assert_eq!(id, pair_id_from_image_ids(b, a));
        prop_assert_eq!(image_ids_from_pair_id(id), (a.min(b), a.max(b)));
    }
}
