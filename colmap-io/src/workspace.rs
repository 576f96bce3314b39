//! Discovery of a COLMAP workspace's layout: where the images, the sparse model, the database and the mesh are.
//!
//! COLMAP leaves a project as `images/`, `database.db`, `sparse/0..N/`, and after `image_undistorter` a dense
//! workspace `dense/{images,sparse,stereo}` with the meshers' `dense/meshed-poisson.ply` and
//! `dense/meshed-delaunay.ply` (the automatic reconstructor nests one per model as `dense/N/`). A user may also
//! point at the dense folder itself. Every guess made here can be overridden by the caller.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use crate::error::{Error, Result};

/// Which images the stage works on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// The original (possibly distorted) images with the mapper's model: `images/` and `sparse/N`.
    Sparse,
    /// The undistorted images of `image_undistorter`: `dense/images` and `dense/sparse` (PINHOLE cameras).
    Dense,
}

/// Paths the user gave explicitly; each one replaces the corresponding guess.
#[derive(Debug, Clone, Default)]
pub struct WorkspaceOverrides {
    /// Force a layout instead of guessing it.
    pub layout: Option<Layout>,
    /// The sparse model folder (holding `cameras.bin` or `cameras.txt`).
    pub sparse: Option<PathBuf>,
    /// The image folder that image names are relative to.
    pub images: Option<PathBuf>,
    /// The mesh (PLY).
    pub mesh: Option<PathBuf>,
    /// The COLMAP database.
    pub database: Option<PathBuf>,
}

/// A discovered workspace: every path the stage reads, resolved once.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Workspace {
    /// The folder the user named.
    pub root: PathBuf,
    /// Sparse (original images) or dense (undistorted images).
    pub layout: Layout,
    /// The folder of the images the model's names are relative to.
    pub images_dir: PathBuf,
    /// The sparse model folder.
    pub sparse_dir: PathBuf,
    /// `database.db`, where there is one.
    pub database: Option<PathBuf>,
    /// The mesh, where one was found or given.
    pub mesh: Option<PathBuf>,
    /// The dense workspace folder (`dense/` or the root itself), where there is one.
    pub dense_dir: Option<PathBuf>,
}

/// True when `dir` holds a sparse model (cameras, images and points3D in binary or text).
pub fn is_sparse_model_dir(dir: &Path) -> bool {
    ["bin", "txt"].iter().any(|ext| {
        ["cameras", "images", "points3D"]
            .iter()
            .all(|f| dir.join(format!("{f}.{ext}")).is_file())
    })
}

/// True when `dir` looks like an `image_undistorter` output: `images/`, `sparse/` with a model, `stereo/`.
pub fn is_dense_dir(dir: &Path) -> bool {
    dir.join("images").is_dir()
        && is_sparse_model_dir(&dir.join("sparse"))
        && dir.join("stereo").is_dir()
}

/// The numbered models under `sparse/` (`sparse/0`, `sparse/1`, ...), in numeric order, plus `sparse` itself when
/// the model was written there directly.
pub fn sparse_models_in(sparse_root: &Path) -> Vec<PathBuf> {
    let mut numbered: Vec<(u64, PathBuf)> = std::fs::read_dir(sparse_root)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let n: u64 = e.file_name().to_str()?.parse().ok()?;
            let p = e.path();
            is_sparse_model_dir(&p).then_some((n, p))
        })
        .collect();
    numbered.sort();
    let mut out: Vec<PathBuf> = numbered.into_iter().map(|(_, p)| p).collect();
    if is_sparse_model_dir(sparse_root) {
        out.insert(0, sparse_root.to_path_buf());
    }
    out
}

/// The model COLMAP users mean when they say "the reconstruction": among `sparse/N`, the one with the largest
/// images file (the mapper's largest model is usually, but not always, `0`).
fn largest_model(models: &[PathBuf]) -> Option<PathBuf> {
    models
        .iter()
        .max_by_key(|d| {
            let size = ["images.bin", "images.txt"]
                .iter()
                .filter_map(|f| std::fs::metadata(d.join(f)).ok())
                .map(|m| m.len())
                .max()
                .unwrap_or(0);
            // Ties go to the lowest number: max_by_key keeps the last maximum, so negate the order.
            (size, std::cmp::Reverse(d.to_path_buf()))
        })
        .cloned()
}

/// The meshes COLMAP's meshers write in a dense folder, newest first.
pub fn meshes_in(dense_dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<(SystemTime, PathBuf)> = ["meshed-poisson.ply", "meshed-delaunay.ply"]
        .iter()
        .map(|f| dense_dir.join(f))
        .filter(|p| p.is_file())
        .map(|p| {
            (
                std::fs::metadata(&p)
                    .and_then(|m| m.modified())
                    .unwrap_or(SystemTime::UNIX_EPOCH),
                p,
            )
        })
        .collect();
    found.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    found.into_iter().map(|(_, p)| p).collect()
}

/// The dense folder of a project: the root itself, `dense/`, or the automatic reconstructor's `dense/0`.
fn dense_dir_of(root: &Path) -> Option<PathBuf> {
    if is_dense_dir(root) {
        return Some(root.to_path_buf());
    }
    let dense = root.join("dense");
    if is_dense_dir(&dense)
        || dense.join("meshed-poisson.ply").is_file()
        || dense.join("meshed-delaunay.ply").is_file()
    {
        return Some(dense);
    }
    let nested = dense.join("0");
    is_dense_dir(&nested).then_some(nested)
}

impl Workspace {
    /// Finds the images, model, database and mesh of the workspace at `root`, honouring `overrides`.
    ///
    /// The sparse layout (original images) is chosen when `images/` and a model under `sparse/` exist, since the
    /// next COLMAP pass extracts features from those; the dense layout when `root` is itself a dense folder, when
    /// only the dense workspace exists, or when asked. A missing piece is an error that names the COLMAP command
    /// which makes it.
    pub fn discover(root: &Path, overrides: &WorkspaceOverrides) -> Result<Workspace> {
        if !root.is_dir() {
            return Err(Error::format(root, "workspace folder does not exist"));
        }
        let dense_dir = dense_dir_of(root);
        let sparse_candidate = largest_model(&sparse_models_in(&root.join("sparse")));
        let layout = match overrides.layout {
            Some(l) => l,
            None if overrides.sparse.is_some() => Layout::Sparse,
            None if is_dense_dir(root) => Layout::Dense,
            None if sparse_candidate.is_some() && root.join("images").is_dir() => Layout::Sparse,
            None if dense_dir.as_deref().is_some_and(is_dense_dir) => Layout::Dense,
            None => Layout::Sparse,
        };
        let (default_sparse, default_images) = match layout {
            Layout::Sparse => (sparse_candidate, root.join("images")),
            Layout::Dense => match &dense_dir {
                Some(d) => (
                    Some(d.join("sparse")).filter(|p| is_sparse_model_dir(p)),
                    d.join("images"),
                ),
                None => (None, root.join("dense").join("images")),
            },
        };
        let sparse_dir = match (&overrides.sparse, default_sparse) {
            (Some(p), _) => {
                if !is_sparse_model_dir(p) {
                    return Err(Error::format(
                        p,
                        "not a sparse model folder: expected cameras, images and points3D (.bin or .txt)",
                    ));
                }
                p.clone()
            }
            (None, Some(p)) => p,
            (None, None) => {
                let hint = match layout {
                    Layout::Sparse => format!(
                        "no sparse model under {}: run `colmap mapper --database_path {} --image_path {} --output_path {}` (or pass --sparse)",
                        root.join("sparse").display(),
                        root.join("database.db").display(),
                        root.join("images").display(),
                        root.join("sparse").display()
                    ),
                    Layout::Dense => format!(
                        "no dense workspace under {}: run `colmap image_undistorter --image_path {} --input_path {} --output_path {}` (or pass --sparse and --images)",
                        root.display(),
                        root.join("images").display(),
                        root.join("sparse/0").display(),
                        root.join("dense").display()
                    ),
                };
                return Err(Error::format(root, hint));
            }
        };
        let images_dir = overrides.images.clone().unwrap_or(default_images);
        if !images_dir.is_dir() {
            return Err(Error::format(
                &images_dir,
                "image folder does not exist (pass --images)",
            ));
        }
        let database = match &overrides.database {
            Some(p) if !p.is_file() => {
                return Err(Error::format(p, "database file does not exist"))
            }
            Some(p) => Some(p.clone()),
            None => Some(root.join("database.db")).filter(|p| p.is_file()),
        };
        let mesh = match &overrides.mesh {
            Some(p) if !p.is_file() => return Err(Error::format(p, "mesh file does not exist")),
            Some(p) => Some(p.clone()),
            None => dense_dir
                .as_deref()
                .and_then(|d| meshes_in(d).into_iter().next()),
        };
        Ok(Workspace {
            root: root.to_path_buf(),
            layout,
            images_dir,
            sparse_dir,
            database,
            mesh,
            dense_dir,
        })
    }

    /// The error to show when a run needs a mesh and none was found: it names the COLMAP commands that make one.
    pub fn missing_mesh_error(&self) -> Error {
        let dense = self
            .dense_dir
            .clone()
            .unwrap_or_else(|| self.root.join("dense"));
        Error::format(
            &self.root,
            format!(
                "no mesh found (looked for meshed-poisson.ply and meshed-delaunay.ply in {}): run \
                 `colmap poisson_mesher --input_path {} --output_path {}` after stereo_fusion, or pass --mesh PATH",
                dense.display(),
                dense.join("fused.ply").display(),
                dense.join("meshed-poisson.ply").display()
            ),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    fn model(dir: &Path, ext: &str) {
        fs::create_dir_all(dir).unwrap();
        for f in ["cameras", "images", "points3D"] {
            fs::write(dir.join(format!("{f}.{ext}")), b"x").unwrap();
        }
    }

    #[test]
    fn plain_project_picks_sparse_layout_and_finds_database_and_mesh() {
        let t = tempfile::tempdir().unwrap();
        let r = t.path();
        fs::create_dir_all(r.join("images")).unwrap();
        model(&r.join("sparse/0"), "bin");
        fs::write(r.join("database.db"), b"").unwrap();
        fs::create_dir_all(r.join("dense")).unwrap();
        fs::write(r.join("dense/meshed-poisson.ply"), b"ply").unwrap();
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.layout, Layout::Sparse);
        assert_eq!(ws.sparse_dir, r.join("sparse/0"));
        assert_eq!(ws.images_dir, r.join("images"));
        assert_eq!(ws.database, Some(r.join("database.db")));
        assert_eq!(ws.mesh, Some(r.join("dense/meshed-poisson.ply")));
    }

    #[test]
    fn largest_numbered_model_wins() {
        let t = tempfile::tempdir().unwrap();
        let r = t.path();
        fs::create_dir_all(r.join("images")).unwrap();
        model(&r.join("sparse/0"), "bin");
        model(&r.join("sparse/1"), "bin");
        fs::write(r.join("sparse/1/images.bin"), vec![0u8; 100]).unwrap();
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.sparse_dir, r.join("sparse/1"));
    }

    #[test]
    fn dense_folder_itself_is_dense_layout() {
        let t = tempfile::tempdir().unwrap();
        let d = t.path();
        fs::create_dir_all(d.join("images")).unwrap();
        fs::create_dir_all(d.join("stereo")).unwrap();
        model(&d.join("sparse"), "txt");
        let ws = Workspace::discover(d, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.layout, Layout::Dense);
        assert_eq!(ws.sparse_dir, d.join("sparse"));
        assert_eq!(ws.images_dir, d.join("images"));
        assert_eq!(ws.mesh, None);
    }

    #[test]
    fn only_dense_workspace_gives_dense_layout_and_overrides_win() {
        let t = tempfile::tempdir().unwrap();
        let r = t.path();
        let d = r.join("dense");
        fs::create_dir_all(d.join("images")).unwrap();
        fs::create_dir_all(d.join("stereo")).unwrap();
        model(&d.join("sparse"), "bin");
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.layout, Layout::Dense);
        assert_eq!(ws.images_dir, d.join("images"));
        let mesh = r.join("my.ply");
        fs::write(&mesh, b"ply").unwrap();
        let o = WorkspaceOverrides {
            mesh: Some(mesh.clone()),
            ..Default::default()
        };
        assert_eq!(Workspace::discover(r, &o).unwrap().mesh, Some(mesh));
    }

    #[test]
    fn missing_model_names_the_colmap_command() {
        let t = tempfile::tempdir().unwrap();
        fs::create_dir_all(t.path().join("images")).unwrap();
        let e = Workspace::discover(t.path(), &WorkspaceOverrides::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("colmap mapper"), "{e}");
        let e = Workspace::discover(&t.path().join("nope"), &WorkspaceOverrides::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("does not exist"), "{e}");
    }

    #[test]
    fn missing_mesh_error_names_poisson_mesher() {
        let t = tempfile::tempdir().unwrap();
        fs::create_dir_all(t.path().join("images")).unwrap();
        model(&t.path().join("sparse/0"), "bin");
        let ws = Workspace::discover(t.path(), &WorkspaceOverrides::default()).unwrap();
        assert!(ws
            .missing_mesh_error()
            .to_string()
            .contains("colmap poisson_mesher"));
    }
}
