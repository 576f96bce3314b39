//! One writer per output folder: an exclusive OS file lock on `O.lock`, beside the output folder `O`.
//!
//! `hlr run`, `hlr synth` and `hlr report` take it before they touch `O` or `O.partial` and hold it for their
//! whole life; a second command on the same `O` finds it held and stops at once, naming the holder (its
//! command, pid and start time, which the holder writes into the lock file). The lock is `flock(2)` on Unix
//! (std's `File::try_lock`), so the operating system releases it when its holder ends in any way, a
//! `SIGKILL` included: a `.partial` left by a killed run is then stale, and the next run that takes the lock
//! removes it. The same lock is taken by `flock(1)` on the same file, for scripts.
//!
//! The holder removes `O.lock` while it still holds it, so no lock file is left beside a finished output. A
//! run that opened the file just before it was removed would then lock a file no longer at that path; each
//! run therefore checks, once it holds the lock, that `O.lock` is still the file it locked, and otherwise
//! opens it again.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};

/// How long a command that finds the lock held waits for the holder's line to be written (the holder
/// writes it right after it takes the lock).
const HOLDER_WAIT: Duration = Duration::from_millis(300);

/// The lock file of the output folder `final_dir`: `O.lock` beside `O`.
pub fn lock_path_of(final_dir: &Path) -> PathBuf {
    let mut name = final_dir
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".lock");
    final_dir.with_file_name(name)
}

/// The exclusive lock on one output folder, held until dropped.
#[derive(Debug)]
pub struct OutputLock {
    file: File,
    path: PathBuf,
}

impl OutputLock {
    /// Takes the lock of the output folder `final_dir` (creating its parent folder), or fails at once naming
    /// the command that holds it.
    pub fn acquire(final_dir: &Path) -> Result<OutputLock> {
        if let Some(parent) = final_dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let path = lock_path_of(final_dir);
        // A few tries: each one lost only to a holder that removed the file between our open and our lock.
        for _ in 0..100 {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .with_context(|| format!("opening the lock file {}", path.display()))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => {
                    let holder = holder_of(&mut file);
                    bail!(
                        "{}: another command is writing this output ({holder}; lock file {}): wait for it to end, or stop it",
                        final_dir.display(),
                        path.display()
                    );
                }
                Err(TryLockError::Error(e)) => {
                    return Err(e).with_context(|| format!("locking {}", path.display()))
                }
            }
            if !still_at(&file, &path) {
                continue;
            }
            file.set_len(0)
                .and_then(|()| file.seek(SeekFrom::Start(0)).map(|_| ()))
                .and_then(|()| file.write_all(holder_line().as_bytes()))
                .and_then(|()| file.flush())
                .with_context(|| format!("writing {}", path.display()))?;
            return Ok(OutputLock { file, path });
        }
        bail!(
            "{}: could not take the lock file (it kept being replaced)",
            path.display()
        )
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Removed while held (see the module doc); the lock goes with the file handle.
        if still_at(&self.file, &self.path) {
            let _ = std::fs::remove_file(&self.path);
        }
        let _ = self.file.unlock();
    }
}

/// Whether `path` still names the file `file` has open.
#[cfg(unix)]
fn still_at(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Whether `path` still names the file `file` has open (elsewhere: whether it exists).
#[cfg(not(unix))]
fn still_at(_file: &File, path: &Path) -> bool {
    path.exists()
}

/// What the lock file says of its holder: `hlr run, pid 1234, started 2026-12-24T15:01:02Z`.
fn holder_line() -> String {
    let mut args = std::env::args();
    let program = args
        .next()
        .map(|a| {
            Path::new(&a)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or(a)
        })
        .unwrap_or_else(|| "hlr".into());
    let command = match args.next() {
        Some(sub) => format!("{program} {sub}"),
        None => program,
    };
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format!(
        "{command}, pid {}, started {}\n",
        std::process::id(),
        utc_timestamp(now)
    )
}

/// The holder's line from a lock file held by another command, waiting a moment for it to be written.
fn holder_of(file: &mut File) -> String {
    let deadline = Instant::now() + HOLDER_WAIT;
    loop {
        let mut text = String::new();
        let read = file
            .seek(SeekFrom::Start(0))
            .and_then(|_| file.read_to_string(&mut text));
        if read.is_ok() && text.ends_with('\n') {
            if let Some(line) = text.lines().next().filter(|l| !l.trim().is_empty()) {
                return line.trim().to_string();
            }
        }
        if Instant::now() >= deadline {
            return "a command that has not yet said who it is".into();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `secs` since the Unix epoch as an ISO 8601 UTC time, `2026-12-24T15:01:02Z` (the civil date from the day
/// count: H. Hinnant's `civil_from_days`).
fn utc_timestamp(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_timestamps_are_civil_dates() {
        assert_eq!(utc_timestamp(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_timestamp(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_timestamp(1_798_124_462), "2026-12-24T15:01:02Z");
    }

    #[test]
    fn a_second_lock_is_refused_naming_the_holder_and_free_once_dropped() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("O");
        let lock = OutputLock::acquire(&out).unwrap();
        let text = std::fs::read_to_string(lock_path_of(&out)).unwrap();
        assert!(
            text.contains(&format!("pid {}", std::process::id())),
            "{text}"
        );
        let e = format!("{:#}", OutputLock::acquire(&out).unwrap_err());
        assert!(
            e.contains(&format!("pid {}", std::process::id()))
                && e.contains("started 20")
                && e.contains(&out.display().to_string()),
            "{e}"
        );
        drop(lock);
        assert!(!lock_path_of(&out).exists());
        let again = OutputLock::acquire(&out).unwrap();
        drop(again);
    }

    #[test]
    fn a_lock_file_left_unlocked_is_taken_over() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("O");
        std::fs::write(lock_path_of(&out), "hlr run, pid 1, started long ago\n").unwrap();
        let _lock = OutputLock::acquire(&out).unwrap();
        let text = std::fs::read_to_string(lock_path_of(&out)).unwrap();
        assert!(!text.contains("pid 1,"), "{text}");
    }
}
