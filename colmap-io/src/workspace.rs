//! Discovery of a COLMAP workspace's layout: where the images, the sparse model, the database and the mesh are.
//!
//! COLMAP leaves a project as `images/`, `database.db`, `sparse/0..N/`, and after `image_undistorter` a dense
//! workspace `dense/{images,sparse,stereo}` with the meshers' `dense/meshed-poisson.ply` and
//! `dense/meshed-delaunay.ply`. `colmap automatic_reconstructor` (and the GUI's automatic reconstruction) nests one
//! dense folder per model instead: `sparse/N` pairs with `dense/N/{images,sparse,stereo,fused.ply,meshed-*.ply}`.
//! A user may also point at a dense folder itself. Every reconstruction found is listed
//! ([`Workspace::reconstructions`]); when there are several, the one with the most registered images is used (ties
//! to the lowest number) and [`Workspace::choice`] says so. Every guess made here can be overridden by the caller.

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
    /// The dense workspace folder (`dense/`, `dense/N`, or the root itself), where there is one.
    pub dense_dir: Option<PathBuf>,
    /// Every reconstruction found: each numbered model with its dense folder (in numeric order).
    pub reconstructions: Vec<ReconstructionDirs>,
    /// Which of several reconstructions was used and why, in words (`None` when there was no choice to make).
    pub choice: Option<String>,
}

/// One reconstruction of a project: a sparse model and the dense folder made from it, as far as they exist.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ReconstructionDirs {
    /// `N` of `sparse/N` and `dense/N`; `None` for a model written into `sparse/` itself, or the flat `dense/`.
    pub index: Option<u64>,
    /// The sparse model folder, where there is one.
    pub sparse: Option<PathBuf>,
    /// The dense folder, where there is one.
    pub dense: Option<PathBuf>,
    /// The registered images of the model (of the dense folder's model when there is no sparse one), where the
    /// images file says.
    pub registered_images: Option<u64>,
    /// The newest mesh in the dense folder.
    pub mesh: Option<PathBuf>,
}

impl ReconstructionDirs {
    /// A short description: "sparse/0 (9 images) with dense/0 (mesh meshed-poisson.ply)".
    pub fn describe(&self, root: &Path) -> String {
        let rel = |p: &Path| {
            p.strip_prefix(root)
                .ok()
                .filter(|r| !r.as_os_str().is_empty())
                .unwrap_or(p)
                .display()
                .to_string()
        };
        let images = self
            .registered_images
            .map_or(String::new(), |n| format!(" ({n} images)"));
        let mesh = self.mesh.as_deref().map_or(", no mesh".to_string(), |m| {
            format!(
                ", mesh {}",
                m.file_name()
                    .map_or(m.display().to_string(), |f| f.to_string_lossy().into())
            )
        });
        match (&self.sparse, &self.dense) {
            (Some(s), Some(d)) => format!("{}{images} with {}{mesh}", rel(s), rel(d)),
            (Some(s), None) => format!("{}{images}, no dense folder", rel(s)),
            (None, Some(d)) => format!("{}{images}{mesh} (no sparse model)", rel(d)),
            (None, None) => "nothing".to_string(),
        }
    }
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

/// The number of registered images a model's images file gives: the count at the start of `images.bin`, or the
/// `# Number of images:` line COLMAP writes at the top of `images.txt` (else its non-comment lines / 2).
pub fn registered_images(model_dir: &Path) -> Option<u64> {
    use std::io::Read;
    let bin = model_dir.join("images.bin");
    if bin.is_file() {
        let mut head = [0u8; 8];
        std::fs::File::open(&bin).ok()?.read_exact(&mut head).ok()?;
        return Some(u64::from_le_bytes(head));
    }
    let text = std::fs::read_to_string(model_dir.join("images.txt")).ok()?;
    for line in text.lines().take_while(|l| l.starts_with('#')) {
        if let Some(rest) = line.strip_prefix("# Number of images:") {
            if let Some(n) = rest.split(',').next().and_then(|n| n.trim().parse().ok()) {
                return Some(n);
            }
        }
    }
    let lines = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .count() as u64;
    Some(lines.div_ceil(2))
}

/// The size of a model's images file, the tie-break after the registered images.
fn images_file_size(model_dir: &Path) -> u64 {
    ["images.bin", "images.txt"]
        .iter()
        .filter_map(|f| std::fs::metadata(model_dir.join(f)).ok())
        .map(|m| m.len())
        .max()
        .unwrap_or(0)
}

/// True when `dir` is a dense folder, or at least holds a mesher's output.
fn is_dense_or_meshed(dir: &Path) -> bool {
    is_dense_dir(dir)
        || dir.join("meshed-poisson.ply").is_file()
        || dir.join("meshed-delaunay.ply").is_file()
}

/// The numbered folders `parent/N` that pass `keep`, in numeric order.
fn numbered_dirs(parent: &Path, keep: impl Fn(&Path) -> bool) -> Vec<(u64, PathBuf)> {
    let mut found: Vec<(u64, PathBuf)> = std::fs::read_dir(parent)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let n: u64 = e.file_name().to_str()?.parse().ok()?;
            let p = e.path();
            keep(&p).then_some((n, p))
        })
        .collect();
    found.sort();
    found
}

/// Every reconstruction of the project at `root`: `sparse/N` paired with `dense/N` (the automatic reconstructor's
/// layout), a model in `sparse/` itself, and the flat `dense/` of a manual `image_undistorter` run, which goes with
/// the model it was made from (unknown here: it is paired with every model that has no `dense/N` of its own).
fn reconstructions_of(root: &Path) -> Vec<ReconstructionDirs> {
    let sparse_root = root.join("sparse");
    let dense_root = root.join("dense");
    let sparse = numbered_dirs(&sparse_root, is_sparse_model_dir);
    let mut dense = numbered_dirs(&dense_root, is_dense_or_meshed);
    // A dense/ folder handed over as the workspace with its numbered models inside.
    if sparse.is_empty() && dense.is_empty() {
        dense = numbered_dirs(root, is_dense_or_meshed);
    }
    let flat_dense = Some(dense_root.clone()).filter(|d| is_dense_or_meshed(d));
    let mut indices: Vec<u64> = sparse.iter().chain(&dense).map(|(n, _)| *n).collect();
    indices.sort_unstable();
    indices.dedup();
    let find = |list: &[(u64, PathBuf)], n: u64| {
        list.iter().find(|(m, _)| *m == n).map(|(_, p)| p.clone())
    };
    let pair = |index: Option<u64>, sparse: Option<PathBuf>, dense: Option<PathBuf>| {
        let counted = sparse
            .clone()
            .or_else(|| dense.as_ref().map(|d| d.join("sparse")));
        ReconstructionDirs {
            index,
            registered_images: counted.as_deref().and_then(registered_images),
            mesh: dense
                .as_deref()
                .and_then(|d| meshes_in(d).into_iter().next()),
            sparse,
            dense,
        }
    };
    let mut out = Vec::new();
    if is_sparse_model_dir(&sparse_root) {
        out.push(pair(None, Some(sparse_root.clone()), flat_dense.clone()));
    }
    for n in indices {
        let s = find(&sparse, n);
        let d = find(&dense, n).or_else(|| s.as_ref().and(flat_dense.clone()));
        out.push(pair(Some(n), s, d));
    }
    if out.is_empty() {
        if let Some(d) = flat_dense {
            out.push(pair(None, None, Some(d)));
        }
    }
    out
}

/// The reconstruction to use among `found` (those with a sparse model when `need_sparse`, else those with a dense
/// folder): the most registered images, then the largest images file, then the lowest number.
fn chosen_reconstruction(found: &[ReconstructionDirs], need_sparse: bool) -> Option<usize> {
    let model_of = |r: &ReconstructionDirs| {
        if need_sparse {
            r.sparse.clone()
        } else {
            r.dense
                .as_ref()
                .filter(|d| is_dense_dir(d))
                .map(|d| d.join("sparse"))
        }
    };
    found
        .iter()
        .enumerate()
        .filter_map(|(i, r)| model_of(r).map(|m| (i, r, m)))
        .max_by_key(|(i, r, m)| {
            (
                r.registered_images.unwrap_or(0),
                images_file_size(m),
                // Ties go to the first (lowest number): max_by_key keeps the last maximum.
                std::cmp::Reverse(*i),
            )
        })
        .map(|(i, _, _)| i)
}

/// The same folder, whatever the spelling (`a/./b`, a link, a relative path).
fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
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

impl Workspace {
    /// Finds the images, model, database and mesh of the workspace at `root`, honouring `overrides`.
    ///
    /// The sparse layout (original images) is chosen when `images/` and a model under `sparse/` exist, since the
    /// next COLMAP pass extracts features from those; the dense layout when `root` is itself a dense folder, when
    /// only the dense workspace exists, or when asked. Of several reconstructions (`sparse/N` with `dense/N`, as
    /// `colmap automatic_reconstructor` leaves them) the one with the most registered images is used, ties to the
    /// lowest number; the mesh is looked for in that reconstruction's dense folder only (another model's mesh is in
    /// another frame). A missing piece is an error that names the COLMAP command which makes it.
    pub fn discover(root: &Path, overrides: &WorkspaceOverrides) -> Result<Workspace> {
        if !root.is_dir() {
            return Err(Error::format(root, "workspace folder does not exist"));
        }
        let root_is_dense = is_dense_dir(root);
        let reconstructions = if root_is_dense {
            Vec::new()
        } else {
            reconstructions_of(root)
        };
        let best_sparse = chosen_reconstruction(&reconstructions, true);
        let best_dense = chosen_reconstruction(&reconstructions, false);
        let layout = match overrides.layout {
            Some(l) => l,
            None if overrides.sparse.is_some() => Layout::Sparse,
            None if root_is_dense => Layout::Dense,
            None if best_sparse.is_some() && root.join("images").is_dir() => Layout::Sparse,
            None if best_dense.is_some() => Layout::Dense,
            None => Layout::Sparse,
        };
        let chosen = match (layout, &overrides.sparse) {
            (_, Some(given)) => reconstructions
                .iter()
                .position(|r| r.sparse.as_deref().is_some_and(|s| same_dir(s, given))),
            (Layout::Sparse, None) => best_sparse,
            (Layout::Dense, None) => best_dense,
        };
        let dense_dir = if root_is_dense {
            Some(root.to_path_buf())
        } else {
            match chosen {
                Some(i) => reconstructions[i].dense.clone(),
                None => Some(root.join("dense")).filter(|d| is_dense_or_meshed(d)),
            }
        };
        let choice = match chosen {
            Some(i) if reconstructions.len() > 1 => {
                let list: Vec<String> = reconstructions.iter().map(|r| r.describe(root)).collect();
                let why = if overrides.sparse.is_some() {
                    "the model given with --sparse"
                } else {
                    "the one with the most registered images (pass --sparse, --images and --mesh for another)"
                };
                Some(format!(
                    "{} reconstructions in {}: {}; using {}, {why}",
                    reconstructions.len(),
                    root.display(),
                    list.join("; "),
                    reconstructions[i].describe(root)
                ))
            }
            _ => None,
        };
        let sparse_candidate = chosen.and_then(|i| reconstructions[i].sparse.clone());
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
            reconstructions,
            choice,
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
        model(&r.join("sparse/2"), "txt");
        fs::write(r.join("sparse/0/images.bin"), 3u64.to_le_bytes()).unwrap();
        fs::write(r.join("sparse/1/images.bin"), 7u64.to_le_bytes()).unwrap();
        // A text model: COLMAP's header line gives the count (here the largest file, but fewer images).
        let txt = format!(
            "# Image list\n# Number of images: 5, mean observations per image: 1\n{}",
            "x\n".repeat(500)
        );
        fs::write(r.join("sparse/2/images.txt"), txt).unwrap();
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.sparse_dir, r.join("sparse/1"));
        assert_eq!(registered_images(&r.join("sparse/2")), Some(5));
        let choice = ws.choice.unwrap();
        assert!(
            choice.contains("3 reconstructions") && choice.contains("using sparse/1 (7 images)"),
            "{choice}"
        );
        // Equal counts: the lowest number.
        fs::write(r.join("sparse/0/images.bin"), 7u64.to_le_bytes()).unwrap();
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.sparse_dir, r.join("sparse/0"));
    }

    /// `colmap automatic_reconstructor`'s layout: `sparse/N` with `dense/N/{images,sparse,stereo,meshed-*.ply}`.
    fn automatic(r: &Path, n: u64, images: u64, mesh: bool) {
        model(&r.join(format!("sparse/{n}")), "bin");
        fs::write(
            r.join(format!("sparse/{n}/images.bin")),
            images.to_le_bytes(),
        )
        .unwrap();
        let d = r.join(format!("dense/{n}"));
        fs::create_dir_all(d.join("images")).unwrap();
        fs::create_dir_all(d.join("stereo")).unwrap();
        model(&d.join("sparse"), "bin");
        fs::write(d.join("sparse/images.bin"), images.to_le_bytes()).unwrap();
        fs::write(d.join("fused.ply"), b"ply").unwrap();
        if mesh {
            fs::write(d.join("meshed-poisson.ply"), b"ply").unwrap();
        }
    }

    #[test]
    fn automatic_reconstructor_pairs_sparse_n_with_dense_n() {
        let t = tempfile::tempdir().unwrap();
        let r = t.path();
        fs::create_dir_all(r.join("images")).unwrap();
        fs::write(r.join("database.db"), b"").unwrap();
        automatic(r, 0, 9, true);
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.layout, Layout::Sparse);
        assert_eq!(ws.sparse_dir, r.join("sparse/0"));
        assert_eq!(ws.images_dir, r.join("images"));
        assert_eq!(ws.dense_dir, Some(r.join("dense/0")));
        assert_eq!(ws.mesh, Some(r.join("dense/0/meshed-poisson.ply")));
        assert_eq!(ws.reconstructions.len(), 1);
        assert_eq!(ws.choice, None);
        // Two models: the larger one, and its own dense folder and mesh, never the other's.
        automatic(r, 1, 12, false);
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.sparse_dir, r.join("sparse/1"));
        assert_eq!(ws.dense_dir, Some(r.join("dense/1")));
        assert_eq!(ws.mesh, None);
        assert!(ws.missing_mesh_error().to_string().contains("dense/1"));
        let choice = ws.choice.clone().unwrap();
        assert!(
            choice.contains("sparse/0 (9 images) with dense/0, mesh meshed-poisson.ply"),
            "{choice}"
        );
        assert!(
            choice.contains("using sparse/1 (12 images) with dense/1, no mesh"),
            "{choice}"
        );
        assert_eq!(
            ws.reconstructions
                .iter()
                .map(|p| p.index)
                .collect::<Vec<_>>(),
            [Some(0), Some(1)]
        );
        // --sparse picks the pair, and its mesh comes with it.
        let o = WorkspaceOverrides {
            sparse: Some(r.join("sparse/./0")),
            ..Default::default()
        };
        let ws = Workspace::discover(r, &o).unwrap();
        assert_eq!(ws.mesh, Some(r.join("dense/0/meshed-poisson.ply")));
        assert!(ws.choice.unwrap().contains("given with --sparse"));
        // --layout dense: the chosen pair's undistorted images and PINHOLE model.
        let o = WorkspaceOverrides {
            layout: Some(Layout::Dense),
            ..Default::default()
        };
        let ws = Workspace::discover(r, &o).unwrap();
        assert_eq!(ws.sparse_dir, r.join("dense/1/sparse"));
        assert_eq!(ws.images_dir, r.join("dense/1/images"));
        // Without images/ and sparse/: the dense folders alone, or the dense/ folder passed as the workspace.
        fs::remove_dir_all(r.join("sparse")).unwrap();
        let ws = Workspace::discover(r, &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.layout, Layout::Dense);
        assert_eq!(ws.sparse_dir, r.join("dense/1/sparse"));
        let ws = Workspace::discover(&r.join("dense"), &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.layout, Layout::Dense);
        assert_eq!(ws.images_dir, r.join("dense/1/images"));
        let ws = Workspace::discover(&r.join("dense/0"), &WorkspaceOverrides::default()).unwrap();
        assert_eq!(ws.mesh, Some(r.join("dense/0/meshed-poisson.ply")));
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
