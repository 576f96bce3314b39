//! Output that appears whole or not at all, and never outside its folder.
//!
//! Everything is written into `O.partial` beside the final folder `O`; only when the run has written every file is
//! `O.partial` renamed to `O` (one `rename`, atomic on one file system). A run that fails removes its `O.partial`;
//! a run that is killed leaves it, and the next run removes it before starting. Paths inside the output come from
//! image names in the model, so each one is checked to stay inside the output folder.

use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};

/// A folder being written; see the module doc.
pub struct AtomicOutput {
    final_dir: PathBuf,
    partial_dir: PathBuf,
    committed: bool,
}

/// The sibling folder a run writes into before its output is complete.
pub fn partial_dir_of(final_dir: &Path) -> PathBuf {
    let mut name = final_dir
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".partial");
    final_dir.with_file_name(name)
}

/// Checks that `rel` (an image name from a model or database) is a plain relative path that stays inside the
/// folder it is joined to: no `..`, no root or drive, no NUL, not empty.
pub fn checked_relative(rel: &str) -> Result<&Path> {
    if rel.is_empty() {
        bail!("empty file name");
    }
    if rel.contains('\0') {
        bail!("file name {rel:?} contains a NUL byte");
    }
    let p = Path::new(rel);
    for c in p.components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => bail!(
                "file name {rel:?} contains '..': refusing to write outside the output folder"
            ),
            Component::RootDir | Component::Prefix(_) => {
                bail!("file name {rel:?} is absolute: refusing to write outside the output folder")
            }
        }
    }
    Ok(p)
}

impl AtomicOutput {
    /// Starts writing `final_dir`. An existing `final_dir` is an error unless `overwrite`; a stale `.partial` from
    /// a killed run is removed.
    pub fn begin(final_dir: &Path, overwrite: bool) -> Result<AtomicOutput> {
        if final_dir.exists() && !overwrite {
            bail!(
                "{}: output folder already exists (pass --overwrite to replace it)",
                final_dir.display()
            );
        }
        if let Some(parent) = final_dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let partial_dir = partial_dir_of(final_dir);
        if partial_dir.exists() {
            tracing::info!(
                "removing {} left by an interrupted run",
                partial_dir.display()
            );
            std::fs::remove_dir_all(&partial_dir)
                .with_context(|| format!("removing the stale {}", partial_dir.display()))?;
        }
        std::fs::create_dir(&partial_dir)
            .with_context(|| format!("creating {}", partial_dir.display()))?;
        Ok(AtomicOutput {
            final_dir: final_dir.to_path_buf(),
            partial_dir,
            committed: false,
        })
    }

    /// The folder being written (`O.partial`).
    pub fn root(&self) -> &Path {
        &self.partial_dir
    }

    /// `O.partial/<rel>` with its parent folders created; `rel` must stay inside (see [`checked_relative`]), and no
    /// existing link on the way may lead outside.
    pub fn file(&self, rel: &str) -> Result<PathBuf> {
        let rel = checked_relative(rel)?;
        let path = self.partial_dir.join(rel);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
            let real = parent
                .canonicalize()
                .with_context(|| format!("resolving {}", parent.display()))?;
            let root = self
                .partial_dir
                .canonicalize()
                .with_context(|| format!("resolving {}", self.partial_dir.display()))?;
            if !real.starts_with(&root) {
                bail!(
                    "{}: a link leads outside the output folder; refusing to write there",
                    path.display()
                );
            }
        }
        if path.is_symlink() {
            bail!(
                "{}: is a link; refusing to write through it",
                path.display()
            );
        }
        Ok(path)
    }

    /// Copies `src` to `O.partial/<rel>`.
    pub fn copy_in(&self, src: &Path, rel: &str) -> Result<()> {
        let dst = self.file(rel)?;
        std::fs::copy(src, &dst)
            .with_context(|| format!("copying {} to {}", src.display(), dst.display()))?;
        Ok(())
    }

    /// Makes the output whole: renames `O.partial` to `O` (replacing an old `O` when overwriting).
    pub fn commit(mut self) -> Result<PathBuf> {
        sync_dir(&self.partial_dir);
        if self.final_dir.exists() {
            let mut old_name = self
                .final_dir
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_default();
            old_name.push(".old");
            let old = self.final_dir.with_file_name(old_name);
            if old.exists() {
                std::fs::remove_dir_all(&old)
                    .with_context(|| format!("removing {}", old.display()))?;
            }
            std::fs::rename(&self.final_dir, &old)
                .with_context(|| format!("moving the old {} aside", self.final_dir.display()))?;
            rename_with_context(&self.partial_dir, &self.final_dir)?;
            std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
        } else {
            rename_with_context(&self.partial_dir, &self.final_dir)?;
        }
        self.committed = true;
        Ok(self.final_dir.clone())
    }
}

/// Renames `from` to `to`, naming both on failure.
fn rename_with_context(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to)
        .with_context(|| format!("renaming {} to {}", from.display(), to.display()))
}

/// Flushes the folder's entries to disk where the platform allows (best effort: a failure only costs durability).
fn sync_dir(dir: &Path) {
    if let Ok(f) = std::fs::File::open(dir) {
        let _ = f.sync_all();
    }
}

impl Drop for AtomicOutput {
    fn drop(&mut self) {
        if !self.committed && self.partial_dir.exists() {
            let _ = std::fs::remove_dir_all(&self.partial_dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_escape_are_refused() {
        for bad in ["../x.png", "a/../../x.png", "/etc/passwd", "", "a\0b"] {
            assert!(checked_relative(bad).is_err(), "{bad:?}");
        }
        for ok in ["a.png", "cam1/a.png", "./a.png"] {
            assert!(checked_relative(ok).is_ok(), "{ok:?}");
        }
    }

    #[test]
    fn output_appears_only_on_commit_and_failed_runs_leave_nothing() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("O");
        {
            let o = AtomicOutput::begin(&out, false).unwrap();
            std::fs::write(o.file("images/a.png").unwrap(), b"x").unwrap();
            assert!(!out.exists());
        } // dropped without commit, as on an error
        assert!(!out.exists() && !partial_dir_of(&out).exists());
        let o = AtomicOutput::begin(&out, false).unwrap();
        std::fs::write(o.file("images/a.png").unwrap(), b"x").unwrap();
        o.commit().unwrap();
        assert!(out.join("images/a.png").is_file());
        assert!(AtomicOutput::begin(&out, false).is_err());
        let o = AtomicOutput::begin(&out, true).unwrap();
        std::fs::write(o.file("b.txt").unwrap(), b"y").unwrap();
        o.commit().unwrap();
        assert!(out.join("b.txt").is_file() && !out.join("images").exists());
    }

    #[test]
    fn stale_partial_is_removed() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("O");
        std::fs::create_dir_all(partial_dir_of(&out).join("junk")).unwrap();
        let o = AtomicOutput::begin(&out, false).unwrap();
        assert!(!o.root().join("junk").exists());
    }

    #[cfg(unix)]
    #[test]
    fn links_leading_outside_are_refused() {
        let t = tempfile::tempdir().unwrap();
        let outside = t.path().join("outside");
        std::fs::create_dir(&outside).unwrap();
        let o = AtomicOutput::begin(&t.path().join("O"), false).unwrap();
        std::os::unix::fs::symlink(&outside, o.root().join("images")).unwrap();
        assert!(o.file("images/a.png").is_err());
    }
}
