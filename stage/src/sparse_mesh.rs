//! A mesh from the sparse model, for machines whose COLMAP has no dense stereo (no CUDA).
//!
//! `hlr oriented-points` writes the model's 3D points as an oriented point cloud, the PLY layout
//! `colmap poisson_mesher` reads (that of `stereo_fusion`'s `fused.ply`: `float x y z nx ny nz`, `uchar red green
//! blue`). Each normal is the smallest principal axis of the point's k nearest points, turned towards the mean
//! centre of the cameras that see the point (its track): `hlr_solver::point_normals`. `scripts/reconstruct.sh`
//! then runs `poisson_mesher` on it and records where the mesh came from in a sidecar, `<mesh>.origin.json`
//! beside the mesh (`dense/meshed-poisson.origin.json`), which `hlr inspect` and the run's report show.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use colmap_io::{read_reconstruction, write_ply, Mesh, Reconstruction, Workspace};
use serde_json::Value;

use crate::cli::OrientedPointsArgs;

/// Runs `hlr oriented-points`.
pub fn run(args: &OrientedPointsArgs, quiet: bool) -> Result<()> {
    if args.neighbours < 3 {
        bail!(
            "--neighbours {}: at least 3 points are needed to fit a plane",
            args.neighbours
        );
    }
    let ws = Workspace::discover(&args.ws.workspace, &args.ws.overrides())?;
    let (rec, _) = read_reconstruction(&ws.sparse_dir)
        .with_context(|| format!("reading the sparse model in {}", ws.sparse_dir.display()))?;
    let cloud = oriented_points(&rec, args.neighbours)
        .with_context(|| format!("{}: cannot orient its points", ws.sparse_dir.display()))?;
    write_atomically(&args.out, &cloud)?;
    if !quiet {
        eprintln!(
            "hlr: {} oriented points of {} written to {} (normals from the {} nearest points, towards the cameras that see each point)",
            cloud.vertices.len(),
            ws.sparse_dir.display(),
            args.out.display(),
            args.neighbours
        );
    }
    Ok(())
}

/// The model's 3D points with oriented normals and their colours, as a mesh without faces.
pub fn oriented_points(rec: &Reconstruction, neighbours: usize) -> Result<Mesh> {
    if rec.points3d.is_empty() {
        bail!("the model has no 3D points: nothing to mesh");
    }
    if rec.images.is_empty() {
        bail!("the model has no images: the normals cannot be turned towards any camera");
    }
    let centre = |im: &colmap_io::Image| im.cam_from_world.inverse().translation;
    if let Some(im) = rec
        .images
        .iter()
        .find(|im| centre(im).iter().any(|x| !x.is_finite()))
    {
        bail!("image {} ({}) has a non-finite pose", im.image_id, im.name);
    }
    let n_img = rec.images.len() as f64;
    let all_mean = rec.images.iter().fold([0.0; 3], |acc, im| {
        let c = centre(im);
        [0, 1, 2].map(|k| acc[k] + c[k] / n_img)
    });
    let centres: std::collections::HashMap<u32, [f64; 3]> = rec
        .images
        .iter()
        .map(|im| (im.image_id, centre(im)))
        .collect();
    let points: Vec<[f64; 3]> = rec.points3d.iter().map(|p| p.xyz).collect();
    if let Some(p) = rec
        .points3d
        .iter()
        .find(|p| p.xyz.iter().any(|x| !x.is_finite()))
    {
        bail!("point {} has a non-finite coordinate", p.point3d_id);
    }
    // The mean centre of the cameras in the point's track; the mean of all cameras where the track names none
    // the model holds.
    let towards: Vec<[f64; 3]> = rec
        .points3d
        .iter()
        .map(|p| {
            let seen: Vec<[f64; 3]> = p
                .track
                .iter()
                .filter_map(|t| centres.get(&t.image_id).copied())
                .collect();
            if seen.is_empty() {
                all_mean
            } else {
                let n = seen.len() as f64;
                seen.iter()
                    .fold([0.0; 3], |acc, c| [0, 1, 2].map(|k| acc[k] + c[k] / n))
            }
        })
        .collect();
    let normals = hlr_solver::point_normals::oriented_normals(&points, &towards, neighbours);
    Ok(Mesh {
        vertices: points.iter().map(|p| p.map(|x| x as f32)).collect(),
        normals: Some(normals.iter().map(|n| n.map(|x| x as f32)).collect()),
        colors: Some(rec.points3d.iter().map(|p| p.color).collect()),
        faces: Vec::new(),
    })
}

/// Writes the cloud as `out.partial`, then renames it: the file appears whole or not at all.
fn write_atomically(out: &Path, cloud: &Mesh) -> Result<()> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating the folder {}", parent.display()))?;
    }
    let mut partial = out.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    write_ply(&partial, cloud)?;
    std::fs::rename(&partial, out)
        .with_context(|| format!("renaming {} to {}", partial.display(), out.display()))?;
    Ok(())
}

/// The origin sidecar of a mesh: `meshed-poisson.ply` → `meshed-poisson.origin.json`, beside it.
pub fn origin_path(mesh: &Path) -> PathBuf {
    mesh.with_extension("origin.json")
}

/// The mesh's origin record, where its sidecar exists, parses, and was written for this very file (its
/// `mesh_bytes` equals the mesh's size: a mesh replaced since then has no recorded origin). An unreadable or
/// stale sidecar is not an error (the mesh is still usable), only no origin.
pub fn read_origin(mesh: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(origin_path(mesh)).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    let size = std::fs::metadata(mesh).ok()?.len();
    (v.get("mesh_bytes").and_then(Value::as_u64) == Some(size)).then_some(v)
}

/// One line saying where the mesh came from: "mesh from 2,277 sparse points (poisson_mesher, trim 5)".
pub fn origin_line(origin: &Value) -> String {
    let points = origin["num_points"]
        .as_u64()
        .map_or_else(|| "?".to_string(), thousands);
    let mut details = Vec::new();
    if let Some(m) = origin["mesher"].as_str() {
        details.push(m.to_string());
    }
    if let Some(t) = origin["trim"].as_f64() {
        details.push(format!("trim {t}"));
    }
    if let Some(k) = origin["neighbours"].as_u64() {
        details.push(format!("normals from {k} neighbours"));
    }
    let from = origin["source"].as_str().unwrap_or("sparse");
    let mut s = format!("mesh from {points} {from} points");
    if !details.is_empty() {
        s.push_str(&format!(" ({})", details.join(", ")));
    }
    s
}

/// `1234567` → `1,234,567`.
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use colmap_io::{Image, Point3D, Rigid3, TrackElement};

    /// Two cameras at z = +3 looking at points on the plane z = 0 (a 6×6 grid), one camera id per image.
    fn plane_model() -> Reconstruction {
        let camera = |id: u32, x: f64| Image {
            image_id: id,
            // x_cam = x_world + t with the identity rotation: centre -t.
            cam_from_world: Rigid3 {
                rotation: [1.0, 0.0, 0.0, 0.0],
                translation: [-x, 0.0, -3.0],
            },
            camera_id: 1,
            name: format!("{id}.png"),
            points2d: Vec::new(),
        };
        let mut points = Vec::new();
        for i in 0..6 {
            for j in 0..6 {
                points.push(Point3D {
                    point3d_id: (i * 6 + j + 1) as u64,
                    xyz: [f64::from(i) * 0.1, f64::from(j) * 0.1, 0.0],
                    color: [10, 20, 30],
                    error: 0.5,
                    track: vec![
                        TrackElement {
                            image_id: 1,
                            point2d_idx: 0,
                        },
                        TrackElement {
                            image_id: 2,
                            point2d_idx: 0,
                        },
                    ],
                });
            }
        }
        Reconstruction {
            images: vec![camera(1, -1.0), camera(2, 1.0)],
            points3d: points,
            ..Default::default()
        }
    }

    #[test]
    fn points_of_a_plane_get_its_normal_towards_the_cameras() {
        let cloud = oriented_points(&plane_model(), 20).unwrap();
        assert_eq!(cloud.vertices.len(), 36);
        assert!(cloud.faces.is_empty());
        assert_eq!(cloud.colors.as_ref().unwrap()[0], [10, 20, 30]);
        for n in cloud.normals.unwrap() {
            assert!((n[2] - 1.0).abs() < 1e-5, "{n:?}");
        }
        let mut empty = plane_model();
        empty.points3d.clear();
        assert!(oriented_points(&empty, 20)
            .unwrap_err()
            .to_string()
            .contains("no 3D points"));
    }

    #[test]
    fn the_cloud_reads_back_and_the_origin_is_shown_only_for_its_own_mesh() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("dense/sparse-points.ply");
        write_atomically(&out, &oriented_points(&plane_model(), 20).unwrap()).unwrap();
        assert!(!dir.path().join("dense/sparse-points.ply.partial").exists());
        let back = std::fs::read(&out).unwrap();
        assert!(back.starts_with(b"ply\n"));
        // A "mesh" and its sidecar: shown while the size agrees, not once the mesh is replaced.
        let mesh = dir.path().join("dense/meshed-poisson.ply");
        std::fs::write(&mesh, b"ply mesh bytes").unwrap();
        assert_eq!(
            origin_path(&mesh),
            dir.path().join("dense/meshed-poisson.origin.json")
        );
        let record = serde_json::json!({"source": "sparse", "num_points": 2277, "mesher": "poisson_mesher",
            "trim": 5, "neighbours": 20, "mesh_bytes": 14});
        std::fs::write(origin_path(&mesh), record.to_string()).unwrap();
        let origin = read_origin(&mesh).unwrap();
        assert_eq!(
            origin_line(&origin),
            "mesh from 2,277 sparse points (poisson_mesher, trim 5, normals from 20 neighbours)"
        );
        std::fs::write(&mesh, b"another mesh").unwrap();
        assert_eq!(read_origin(&mesh), None);
        std::fs::write(origin_path(&mesh), b"{not json").unwrap();
        assert_eq!(read_origin(&mesh), None);
    }

    #[test]
    fn thousands_separators() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1265), "1,265");
        assert_eq!(thousands(1234567), "1,234,567");
    }
}
