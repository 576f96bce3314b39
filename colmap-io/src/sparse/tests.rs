//! Round trips through both encodings, on a model built here (its mutation tests are in `crate::mutation`).

use std::f64::consts::FRAC_1_SQRT_2;
use std::path::Path;

use super::binary::*;
use super::text::*;
use super::*;
use crate::camera::CameraModel;

fn pose(q: [f64; 4], t: [f64; 3]) -> Rigid3 {
    Rigid3 {
        rotation: q,
        translation: t,
    }
}

fn camera_sensor(id: u32) -> SensorId {
    SensorId {
        sensor_type: SensorType::Camera,
        id,
    }
}

/// A model with every kind of record and awkward numbers (values with no short decimal form, tiny and
/// huge exponents, negative zero, unnormalised quaternions).
pub(crate) fn sample() -> Reconstruction {
    let cam = |camera_id, model: CameraModel, width, height| {
        let params = (0..model.num_params())
            .map(|i| 100.0 / (i as f64 + 3.0) - 7.0 * i as f64)
            .collect();
        Camera {
            camera_id,
            model,
            width,
            height,
            params,
        }
    };
    let mut cameras = vec![
        cam(1, CameraModel::SimplePinhole, 640, 480),
        cam(2, CameraModel::OpenCv, 1920, 1080),
        cam(3, CameraModel::FullOpenCv, 4000, 3000),
        cam(5, CameraModel::RadTanThinPrismFisheye, 1, 1),
        cam(4, CameraModel::Equirectangular, 2048, 1024),
    ];
    cameras[0].params = vec![1e-300, -0.0, 1.5e300];
    let p = |x: f64, y: f64, id: Option<u64>| Point2D {
        xy: [x, y],
        point3d_id: id,
    };
    let images = vec![
        Image {
            image_id: 1,
            cam_from_world: pose([0.1, 0.2, 0.3, 0.9], [1.0 / 3.0, -2e-7, 12345.678901234567]),
            camera_id: 1,
            name: "seq_a/left/0001.jpg".into(),
            points2d: vec![
                p(0.5, 0.5, Some(10)),
                p(100.25, 3.0 / 7.0, None),
                p(639.5, 479.5, Some(11)),
            ],
        },
        Image {
            image_id: 7,
            cam_from_world: pose([1.0, 0.0, 0.0, 0.0], [0.0; 3]),
            camera_id: 2,
            name: "seq_a/right/0001 copy.png".into(),
            points2d: vec![],
        },
        Image {
            image_id: 3,
            cam_from_world: pose([FRAC_1_SQRT_2, 0.0, -FRAC_1_SQRT_2, 0.0], [-1.0, 2.0, -3.0]),
            camera_id: 5,
            name: "x.JPG".into(),
            points2d: vec![p(1.0, 2.0, Some(10)), p(3.0, 4.0, None)],
        },
    ];
    let points3d = vec![
        Point3D {
            point3d_id: 10,
            xyz: [0.1, -0.2, 3.0e10],
            color: [255, 0, 128],
            error: 0.4142135623730951,
            track: vec![
                TrackElement {
                    image_id: 1,
                    point2d_idx: 0,
                },
                TrackElement {
                    image_id: 3,
                    point2d_idx: 0,
                },
            ],
        },
        Point3D {
            point3d_id: 11,
            xyz: [1.0, 2.0, 3.0],
            color: [1, 2, 3],
            error: -1.0,
            track: vec![TrackElement {
                image_id: 1,
                point2d_idx: 2,
            }],
        },
        Point3D {
            point3d_id: u64::MAX - 1,
            xyz: [0.0; 3],
            color: [0; 3],
            error: 0.0,
            track: vec![],
        },
    ];
    let rigs = vec![
        Rig {
            rig_id: 1,
            ref_sensor: Some(camera_sensor(1)),
            sensors: vec![
                RigSensor {
                    sensor: camera_sensor(2),
                    sensor_from_rig: Some(pose([0.9, 0.1, 0.0, -0.1], [0.12, 0.0, 1e-3])),
                },
                RigSensor {
                    sensor: SensorId {
                        sensor_type: SensorType::Imu,
                        id: 9,
                    },
                    sensor_from_rig: None,
                },
            ],
        },
        Rig {
            rig_id: 2,
            ref_sensor: Some(camera_sensor(5)),
            sensors: vec![],
        },
        Rig {
            rig_id: 3,
            ref_sensor: None,
            sensors: vec![],
        },
    ];
    let frames = vec![
        Frame {
            frame_id: 1,
            rig_id: 1,
            rig_from_world: pose([0.1, 0.2, 0.3, 0.9], [1.0 / 3.0, -2e-7, 12345.678901234567]),
            data_ids: vec![
                DataId {
                    sensor: camera_sensor(1),
                    data_id: 1,
                },
                DataId {
                    sensor: camera_sensor(2),
                    data_id: 7,
                },
            ],
        },
        Frame {
            frame_id: 2,
            rig_id: 2,
            rig_from_world: Rigid3::identity(),
            data_ids: vec![],
        },
        Frame {
            frame_id: 3,
            rig_id: 2,
            rig_from_world: pose([0.5, 0.5, 0.5, 0.5], [9.0, 8.0, 7.0]),
            data_ids: vec![DataId {
                sensor: camera_sensor(5),
                data_id: u64::from(u32::MAX) + 5,
            }],
        },
    ];
    Reconstruction {
        cameras,
        images,
        points3d,
        rigs: Some(rigs),
        frames: Some(frames),
    }
}

const FILES: [&str; 5] = ["cameras", "images", "points3D", "rigs", "frames"];

fn files_of(dir: &Path, ext: &str) -> Vec<(String, Vec<u8>)> {
    FILES
        .iter()
        .map(|n| format!("{n}.{ext}"))
        .filter(|n| dir.join(n).exists())
        .map(|n| {
            let bytes = std::fs::read(dir.join(&n)).unwrap();
            (n, bytes)
        })
        .collect()
}

#[test]
fn binary_round_trip_is_exact_and_byte_identical() {
    let rec = sample();
    let a = tempfile::tempdir().unwrap();
    write_binary(a.path(), &rec).unwrap();
    assert_eq!(detect_format(a.path()), Some(SparseFormat::Binary));
    let (back, format) = read_reconstruction(a.path()).unwrap();
    assert_eq!(format, SparseFormat::Binary);
    assert_eq!(back, rec);
    let b = tempfile::tempdir().unwrap();
    write_binary(b.path(), &back).unwrap();
    let (fa, fb) = (files_of(a.path(), "bin"), files_of(b.path(), "bin"));
    assert_eq!(fa.len(), 5);
    assert_eq!(fa, fb);
}

#[test]
fn text_round_trip_is_exact_and_byte_identical() {
    let rec = sample();
    let a = tempfile::tempdir().unwrap();
    write_text(a.path(), &rec).unwrap();
    assert_eq!(detect_format(a.path()), Some(SparseFormat::Text));
    let (back, format) = read_reconstruction(a.path()).unwrap();
    assert_eq!(format, SparseFormat::Text);
    // %.17g keeps every double, so equality is exact, not merely within formatting.
    assert_eq!(back, rec);
    let b = tempfile::tempdir().unwrap();
    write_text(b.path(), &back).unwrap();
    let (fa, fb) = (files_of(a.path(), "txt"), files_of(b.path(), "txt"));
    assert_eq!(fa.len(), 5);
    assert_eq!(fa, fb);
}

#[test]
fn text_and_binary_carry_the_same_model() {
    let rec = sample();
    let dir = tempfile::tempdir().unwrap();
    write_text(dir.path(), &rec).unwrap();
    let from_text = read_text(dir.path()).unwrap();
    write_binary(dir.path(), &from_text).unwrap();
    // Both encodings present: binary is preferred.
    assert_eq!(detect_format(dir.path()), Some(SparseFormat::Binary));
    assert_eq!(read_binary(dir.path()).unwrap(), rec);
}

#[test]
fn text_layout_matches_colmap_writer() {
    let dir = tempfile::tempdir().unwrap();
    write_text(dir.path(), &sample()).unwrap();
    let read = |n: &str| std::fs::read_to_string(dir.path().join(n)).unwrap();
    let cameras = read("cameras.txt");
    assert!(cameras.starts_with(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n\
         # Number of cameras: 5\n1 SIMPLE_PINHOLE 640 480 1e-300 -0 1.5000000000000001e+300\n"
    ));
    let images = read("images.txt");
    assert!(
        images.contains("# Number of images: 3, mean observations per image: 1\n"),
        "{images}"
    );
    assert!(images.contains(
        "1 0.10000000000000001 0.20000000000000001 0.29999999999999999 0.90000000000000002 \
         0.33333333333333331 -1.9999999999999999e-07 12345.678901234567 1 seq_a/left/0001.jpg\n\
         0.5 0.5 10 100.25 0.42857142857142855 -1 639.5 479.5 11 \n"
    ));
    assert!(
        images.contains(" 2 seq_a/right/0001 copy.png\n\n3 "),
        "{images}"
    );
    let points = read("points3D.txt");
    assert!(
        points.contains("# Number of points: 3, mean track length: 1\n"),
        "{points}"
    );
    assert!(points.contains("\n11 1 2 3 1 2 3 -1 1 2\n"), "{points}");
    // An empty track keeps the space after ERROR, as COLMAP's writer leaves it.
    assert!(
        points.ends_with("\n18446744073709551614 0 0 0 0 0 0 0 \n"),
        "{points}"
    );
    let rigs = read("rigs.txt");
    assert!(rigs.contains("# Number of rigs: 3\n"));
    assert!(rigs.contains("\n1 3 CAMERA 1 CAMERA 2 1 0.90000000000000002 0.10000000000000001 0 -0.10000000000000001 0.12 0 0.001 IMU 9 0\n2 1 CAMERA 5\n3 0\n"), "{rigs}");
    let frames = read("frames.txt");
    assert!(frames.contains("# Number of frames: 3\n"));
    assert!(
        frames.contains("\n2 2 1 0 0 0 0 0 0 0\n3 2 0.5 0.5 0.5 0.5 9 8 7 1 CAMERA 5 4294967300\n"),
        "{frames}"
    );
}

#[test]
fn both_text_dialects_round_trip_and_are_detected() {
    let rec = sample();
    for dialect in [TextDialect::Legacy, TextDialect::Current] {
        let a = tempfile::tempdir().unwrap();
        write_text_dialect(a.path(), &rec, dialect).unwrap();
        assert_eq!(detect_text_dialect(a.path()).unwrap(), Some(dialect));
        let back = read_text(a.path()).unwrap();
        assert_eq!(back, rec);
        let b = tempfile::tempdir().unwrap();
        write_text_dialect(
            b.path(),
            &back,
            detect_text_dialect(a.path()).unwrap().unwrap(),
        )
        .unwrap();
        assert_eq!(files_of(a.path(), "txt"), files_of(b.path(), "txt"));
        let images = std::fs::read_to_string(a.path().join("images.txt")).unwrap();
        let end = if dialect == TextDialect::Legacy {
            "479.5 11\n"
        } else {
            "479.5 11 \n"
        };
        assert!(images.contains(end), "{images}");
    }
    let mut bare = rec;
    bare.images.iter_mut().for_each(|i| i.points2d.clear());
    let dir = tempfile::tempdir().unwrap();
    write_text(dir.path(), &bare).unwrap();
    assert_eq!(detect_text_dialect(dir.path()).unwrap(), None);
}

#[test]
fn models_without_rigs_and_frames_read_as_none() {
    let mut rec = sample();
    rec.rigs = None;
    rec.frames = None;
    for text in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        if text {
            write_text(dir.path(), &rec).unwrap();
        } else {
            write_binary(dir.path(), &rec).unwrap();
        }
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
        assert_eq!(read_reconstruction(dir.path()).unwrap().0, rec);
    }
}

#[test]
fn lookups_find_by_id_and_name() {
    let rec = sample();
    assert_eq!(
        rec.camera(4).map(|c| c.model),
        Some(CameraModel::Equirectangular)
    );
    assert!(rec.camera(99).is_none());
    assert_eq!(
        rec.image(7).map(|i| i.name.as_str()),
        Some("seq_a/right/0001 copy.png")
    );
    assert_eq!(rec.image_by_name("x.JPG").map(|i| i.image_id), Some(3));
    assert!(rec.image_by_name("x.jpg").is_none());
    assert_eq!(rec.point3d(11).map(|p| p.color), Some([1, 2, 3]));
    assert_eq!(rec.num_observations(), 3);
}

#[test]
fn unwritable_models_are_refused_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = sample();
    rec.cameras[1].params.pop();
    let e = write_binary(dir.path(), &rec).unwrap_err().to_string();
    assert!(
        e.contains("cameras.bin")
            && e.contains("camera 2: model OPENCV takes 8 parameters, the camera has 7"),
        "{e}"
    );
    let mut rec = sample();
    if let Some(r) = rec.rigs.as_mut() {
        r[0].ref_sensor = None;
    }
    let e = write_text(dir.path(), &rec).unwrap_err().to_string();
    assert!(
        e.contains("rigs.txt") && e.contains("rig 1: has sensors but no reference sensor"),
        "{e}"
    );
    let mut rec = sample();
    rec.images[0].name = "bad\nname".into();
    assert!(write_text(dir.path(), &rec).is_err());
    rec.images[0].name = "bad\0name".into();
    assert!(write_binary(dir.path(), &rec).is_err());
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written on refusal"
    );
}

/// Found by the mutation soak: the reader accepted a name with a `\r` inside that the writer then refused.
#[test]
fn a_carriage_return_inside_a_name_round_trips_through_text() {
    let mut rec = sample();
    rec.images[0].name = "s\rq_a/left/0001.jpg".into();
    let p = Path::new("images.txt");
    let text = images_to_text(p, &rec, TextDialect::Current).unwrap();
    let back = images_from_text(p, text.as_bytes()).unwrap();
    assert_eq!(back, rec.images);
    rec.images[0].name = "trailing\r".into();
    assert!(images_to_text(p, &rec, TextDialect::Current).is_err());
}

#[test]
fn missing_model_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(detect_format(dir.path()), None);
    let e = read_reconstruction(dir.path()).unwrap_err().to_string();
    assert!(e.contains("not a sparse model"), "{e}");
    std::fs::write(dir.path().join("cameras.bin"), 0u64.to_le_bytes()).unwrap();
    assert_eq!(detect_format(dir.path()), None);
}

// Mutation tests of these parsers (truncations, bit flips, huge counts, field swaps) are in `crate::mutation`.
