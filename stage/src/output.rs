//! Output that appears whole or not at all, from one writer at a time, and never outside its folder.
//!
//! Everything is written into `O.partial` beside the final folder `O`, under the output's lock
//! ([`crate::output_lock`], held from before `O.partial` is made until after it is renamed); only when the run
//! has written every file is `O.partial` renamed to `O` (one `rename`, atomic on one file system). An existing
//! `O` (`--overwrite`) is swapped with `O.partial` in one `renameat2(RENAME_EXCHANGE)` on Linux, so `O` is at
//! every instant either the old output or the new one, and the old one, now at `O.partial`, is removed after;
//! where the exchange is not available (another system, a file system without it) the old `O` is moved to
//! `O.replaced` first, and a run that finds `O.replaced` without `O` (the one instant between the two renames)
//! puts it back. A run that fails removes its `O.partial`; a run that is killed leaves it, and the next run,
//! once it holds the lock (so no live run is writing it), removes it before starting. Paths inside the output
//! come from image names in the model, so each one is checked to stay inside the output folder.

use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::output_lock::OutputLock;

/// A folder being written; see the module doc.
pub struct AtomicOutput {
    final_dir: PathBuf,
    partial_dir: PathBuf,
    committed: bool,
    /// The identity (device, inode) of `O.partial` as this run made it, to check that `O` is this run's once
    /// renamed.
    identity: Option<(u64, u64)>,
    /// Held as long as the output is being written; dropped after `O.partial` is removed or renamed.
    _lock: OutputLock,
}

/// Where the old `O` waits while it is replaced, where the two folders cannot be exchanged in one call.
fn replaced_dir_of(final_dir: &Path) -> PathBuf {
    let mut name = final_dir
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".replaced");
    final_dir.with_file_name(name)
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
    /// Starts writing `final_dir`, taking its lock (an error naming the other command where one holds it). An
    /// existing `final_dir` is an error unless `overwrite`; a stale `.partial` from a killed run is removed.
    pub fn begin(final_dir: &Path, overwrite: bool) -> Result<AtomicOutput> {
        Self::begin_locked(OutputLock::acquire(final_dir)?, final_dir, overwrite)
    }

    /// [`AtomicOutput::begin`] with the lock of `final_dir` already taken (`hlr run` takes it before it reads
    /// anything, so that a second run stops at once).
    pub fn begin_locked(
        lock: OutputLock,
        final_dir: &Path,
        overwrite: bool,
    ) -> Result<AtomicOutput> {
        let replaced = replaced_dir_of(final_dir);
        if replaced.exists() {
            if final_dir.exists() {
                tracing::info!(
                    "removing {} left by an interrupted replacement",
                    replaced.display()
                );
                remove_any(&replaced)?;
            } else {
                tracing::warn!(
                    "putting back {} as {}: a replacement of it was interrupted",
                    replaced.display(),
                    final_dir.display()
                );
                rename_with_context(&replaced, final_dir)?;
            }
        }
        if final_dir.exists() && !overwrite {
            bail!(
                "{}: output folder already exists (pass --overwrite to replace it)",
                final_dir.display()
            );
        }
        let partial_dir = partial_dir_of(final_dir);
        if partial_dir.symlink_metadata().is_ok() {
            // We hold the lock: no live run is writing it.
            tracing::info!(
                "removing {} left by an interrupted run",
                partial_dir.display()
            );
            remove_any(&partial_dir)
                .with_context(|| format!("removing the stale {}", partial_dir.display()))?;
        }
        std::fs::create_dir(&partial_dir)
            .with_context(|| format!("creating {}", partial_dir.display()))?;
        Ok(AtomicOutput {
            final_dir: final_dir.to_path_buf(),
            identity: identity_of(&partial_dir),
            partial_dir,
            committed: false,
            _lock: lock,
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

    /// Makes the output whole: renames `O.partial` to `O` (replacing an old `O` when overwriting, see the module
    /// doc), and checks that what is at `O` then is this run's.
    pub fn commit(mut self) -> Result<PathBuf> {
        sync_dir(&self.partial_dir);
        if self.final_dir.symlink_metadata().is_ok() {
            if exchange(&self.partial_dir, &self.final_dir)? {
                // The old output is now at O.partial.
                self.committed = true;
                if let Err(e) = remove_any(&self.partial_dir) {
                    tracing::warn!(
                        "the old output is left at {} (the next run removes it): {e:#}",
                        self.partial_dir.display()
                    );
                }
            } else {
                let replaced = replaced_dir_of(&self.final_dir);
                std::fs::rename(&self.final_dir, &replaced).with_context(|| {
                    format!("moving the old {} aside", self.final_dir.display())
                })?;
                if let Err(e) = rename_with_context(&self.partial_dir, &self.final_dir) {
                    // Put the old one back rather than leave no O.
                    let _ = std::fs::rename(&replaced, &self.final_dir);
                    return Err(e);
                }
                self.committed = true;
                if let Err(e) = remove_any(&replaced) {
                    tracing::warn!(
                        "the old output is left at {} (the next run removes it): {e:#}",
                        replaced.display()
                    );
                }
            }
        } else {
            rename_with_context(&self.partial_dir, &self.final_dir)?;
            self.committed = true;
        }
        if let Some(ours) = self.identity {
            if identity_of(&self.final_dir) != Some(ours) {
                bail!(
                    "{}: after the rename this folder is not this run's output (was it replaced by something other than hlr?)",
                    self.final_dir.display()
                );
            }
        }
        if let Some(parent) = self.final_dir.parent() {
            sync_dir(parent);
        }
        Ok(self.final_dir.clone())
    }
}

/// Swaps `a` and `b` in one call where the system can (Linux `renameat2` with `RENAME_EXCHANGE`); `false` where
/// it cannot (the caller then renames in two steps).
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> Result<bool> {
    use rustix::fs::{renameat_with, RenameFlags, CWD};
    match renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE) {
        Ok(()) => Ok(true),
        Err(e)
            if e == rustix::io::Errno::INVAL
                || e == rustix::io::Errno::NOSYS
                || e == rustix::io::Errno::NOTSUP =>
        {
            Ok(false)
        }
        Err(e) => Err(std::io::Error::from(e))
            .with_context(|| format!("exchanging {} with {}", a.display(), b.display())),
    }
}

/// Swaps `a` and `b` in one call where the system can; not on this system.
#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> Result<bool> {
    Ok(false)
}

/// The (device, inode) of `path` (not following a link), where the system has them.
#[cfg(unix)]
fn identity_of(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    path.symlink_metadata().ok().map(|m| (m.dev(), m.ino()))
}

/// The (device, inode) of `path`, where the system has them (not here).
#[cfg(not(unix))]
fn identity_of(_path: &Path) -> Option<(u64, u64)> {
    None
}

/// Removes `path`, a folder with its content or a file or link.
fn remove_any(path: &Path) -> Result<()> {
    let is_dir = path.symlink_metadata().map(|m| m.is_dir()).unwrap_or(false);
    if is_dir {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    }
    .with_context(|| format!("removing {}", path.display()))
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
    fn one_writer_at_a_time_and_overwrite_leaves_no_old_folder() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("O");
        let first = AtomicOutput::begin(&out, false).unwrap();
        std::fs::write(first.file("a.txt").unwrap(), b"first").unwrap();
        let e = format!("{:#}", AtomicOutput::begin(&out, true).err().unwrap());
        assert!(e.contains("another command") && e.contains("pid"), "{e}");
        // The refused run touched nothing of the first one's.
        assert!(first.root().join("a.txt").is_file());
        first.commit().unwrap();
        let second = AtomicOutput::begin(&out, true).unwrap();
        std::fs::write(second.file("b.txt").unwrap(), b"second").unwrap();
        second.commit().unwrap();
        assert!(out.join("b.txt").is_file() && !out.join("a.txt").exists());
        let left: Vec<_> = std::fs::read_dir(t.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(left, vec!["O".to_string()]);
    }

    #[test]
    fn an_interrupted_two_step_replacement_is_put_back() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("O");
        std::fs::create_dir_all(replaced_dir_of(&out)).unwrap();
        std::fs::write(replaced_dir_of(&out).join("old.txt"), b"old").unwrap();
        let o = AtomicOutput::begin(&out, false);
        // O is back, so a run without --overwrite is refused.
        assert!(o.is_err());
        assert!(out.join("old.txt").is_file() && !replaced_dir_of(&out).exists());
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
