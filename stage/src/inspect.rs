//! `hlr inspect`: what hlr reads from a workspace, as JSON or as a short summary.

use anyhow::{Context, Result};
use colmap_io::database::Database;
use colmap_io::sparse::{read_reconstruction, Reconstruction, SparseFormat};
use colmap_io::Workspace;
use serde_json::{json, Value};

use crate::cli::InspectArgs;

/// Runs `hlr inspect`.
pub fn run(args: &InspectArgs, quiet: bool) -> Result<()> {
    let ws = Workspace::discover(&args.ws.workspace, &args.ws.overrides())?;
    let report = inspect_workspace(&ws)?;
    if args.check_images {
        let (rec, _) = read_reconstruction(&ws.sparse_dir)?;
        check_images(&ws, &rec)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else if !quiet {
        print!("{}", summary_from_report(&report));
    }
    std::io::Write::flush(&mut std::io::stdout()).context("writing the summary")?;
    Ok(())
}

/// The JSON object of `hlr inspect --json` (keys as the foundations issue lays them out).
pub fn inspect_workspace(ws: &Workspace) -> Result<Value> {
    let (rec, format) = read_reconstruction(&ws.sparse_dir)
        .with_context(|| format!("reading the sparse model in {}", ws.sparse_dir.display()))?;
    let database = match &ws.database {
        Some(p) => Some(database_summary(p)?),
        None => None,
    };
    let mesh = match &ws.mesh {
        Some(p) => {
            let m = colmap_io::mesh::read_ply(p)?;
            Some(json!({
                "path": p,
                "num_vertices": m.vertices.len(),
                "num_faces": m.faces.len(),
                "has_normals": m.normals.is_some(),
                "has_colors": m.colors.is_some(),
                "origin": crate::sparse_mesh::read_origin(p),
            }))
        }
        None => None,
    };
    Ok(json!({
        "workspace": ws.root,
        "layout": ws.layout,
        "images_path": ws.images_dir,
        "sparse_path": ws.sparse_dir,
        "sparse_format": match format { SparseFormat::Binary => "binary", SparseFormat::Text => "text" },
        "cameras": cameras_json(&rec),
        "images": images_json(&rec),
        "num_points3D": rec.points3d.len(),
        "rigs": rec.rigs.as_ref().map(|r| r.len()),
        "frames": rec.frames.as_ref().map(|f| f.len()),
        "database": database,
        "mesh": mesh,
        "mesh_missing": ws.mesh.is_none().then(|| ws.missing_mesh_error().to_string()),
        "reconstructions": ws.reconstructions.iter().map(|r| json!({
            "index": r.index,
            "sparse": r.sparse,
            "dense": r.dense,
            "registered_images": r.registered_images,
            "mesh": r.mesh,
            "used": r.sparse.as_deref() == Some(ws.sparse_dir.as_path())
                || (r.dense.is_some() && r.dense == ws.dense_dir),
            "description": r.describe(&ws.root),
        })).collect::<Vec<_>>(),
        "choice": ws.choice,
    }))
}

/// Every image of the model exists under the image folder and has its camera's size (header only, no decode).
fn check_images(ws: &Workspace, rec: &Reconstruction) -> Result<()> {
    for im in &rec.images {
        let path = ws.images_dir.join(&im.name);
        if !path.is_file() {
            anyhow::bail!(
                "{}: image file does not exist (image {} of the model, looked for under the images folder {})",
                path.display(),
                im.image_id,
                ws.images_dir.display()
            );
        }
        let cam = rec.camera(im.camera_id).with_context(|| {
            format!(
                "image {} refers to camera {}, which the model lacks",
                im.name, im.camera_id
            )
        })?;
        colmap_io::check_dimensions(
            &path,
            colmap_io::image_dimensions(&path)?,
            cam.width,
            cam.height,
        )?;
    }
    tracing::info!(
        "all {} images exist and match their cameras' sizes",
        rec.images.len()
    );
    Ok(())
}

fn cameras_json(rec: &Reconstruction) -> Value {
    rec.cameras
        .iter()
        .map(|c| json!({"id": c.camera_id, "model": c.model.name(), "width": c.width, "height": c.height, "params": c.params}))
        .collect()
}

fn images_json(rec: &Reconstruction) -> Value {
    rec.images
        .iter()
        .map(|im| {
            json!({
                "id": im.image_id,
                "name": im.name,
                "camera_id": im.camera_id,
                "qvec": im.cam_from_world.rotation,
                "tvec": im.cam_from_world.translation,
                "num_points2D": im.points2d.len(),
            })
        })
        .collect()
}

fn database_summary(path: &std::path::Path) -> Result<Value> {
    let db = Database::open(path)?;
    Ok(json!({
        "path": path,
        "schema": db.schema().to_string(),
        "num_cameras": db.num_cameras()?,
        "num_images": db.num_images()?,
        "num_keypoints": db.num_keypoints()?,
        "num_matched_pairs": db.num_matched_pairs()?,
        "num_verified_pairs": db.num_verified_pairs()?,
    }))
}

/// The readable form of the report.
fn summary_from_report(r: &Value) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "workspace   {} ({} layout)",
        r["workspace"].as_str().unwrap_or("?"),
        r["layout"].as_str().unwrap_or("?")
    );
    let _ = writeln!(
        s,
        "images      {}",
        r["images_path"].as_str().unwrap_or("?")
    );
    let _ = writeln!(
        s,
        "sparse      {} ({}): {} cameras, {} images, {} points",
        r["sparse_path"].as_str().unwrap_or("?"),
        r["sparse_format"].as_str().unwrap_or("?"),
        r["cameras"].as_array().map_or(0, |a| a.len()),
        r["images"].as_array().map_or(0, |a| a.len()),
        r["num_points3D"]
    );
    if let Some(cams) = r["cameras"].as_array() {
        for c in cams {
            let _ = writeln!(
                s,
                "  camera {} {} {}x{} {}",
                c["id"],
                c["model"].as_str().unwrap_or("?"),
                c["width"],
                c["height"],
                c["params"]
            );
        }
    }
    match (&r["rigs"], &r["frames"]) {
        (Value::Null, Value::Null) => {
            let _ = writeln!(s, "rigs/frames none (COLMAP 3.x model)");
        }
        (rigs, frames) => {
            let _ = writeln!(
                s,
                "rigs/frames {rigs} rigs, {frames} frames (COLMAP 4.x model)"
            );
        }
    }
    match &r["database"] {
        Value::Null => {
            let _ = writeln!(s, "database    none");
        }
        d => {
            let _ = writeln!(
                s,
                "database    {} (schema {}): {} cameras, {} images, {} keypoints, {} matched pairs, {} verified",
                d["path"].as_str().unwrap_or("?"),
                d["schema"].as_str().unwrap_or("?"),
                d["num_cameras"],
                d["num_images"],
                d["num_keypoints"],
                d["num_matched_pairs"],
                d["num_verified_pairs"]
            );
        }
    }
    match &r["mesh"] {
        Value::Null => {
            let _ = writeln!(s, "mesh        none");
            // Why, and the COLMAP command that makes one, on a line of its own.
            if let Some(why) = r["mesh_missing"].as_str() {
                let _ = writeln!(s, "            {why}");
            }
        }
        m => {
            let _ = writeln!(
                s,
                "mesh        {}: {} vertices, {} faces, normals {}, colours {}",
                m["path"].as_str().unwrap_or("?"),
                m["num_vertices"],
                m["num_faces"],
                m["has_normals"],
                m["has_colors"]
            );
            if !m["origin"].is_null() {
                let _ = writeln!(
                    s,
                    "  origin    {}",
                    crate::sparse_mesh::origin_line(&m["origin"])
                );
            }
        }
    }
    if let Some(list) = r["reconstructions"].as_array().filter(|l| l.len() > 1) {
        let _ = writeln!(s, "found       {} reconstructions:", list.len());
        for rec in list {
            let _ = writeln!(
                s,
                "  {} {}",
                if rec["used"].as_bool() == Some(true) {
                    "*"
                } else {
                    " "
                },
                rec["description"].as_str().unwrap_or("?")
            );
        }
        let _ = writeln!(
            s,
            "  (* used: the most registered images; pass --sparse, --images and --mesh for another)"
        );
    }
    s
}
