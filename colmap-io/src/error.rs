//! The one error type of `colmap-io`: every variant names the file and the cause.

use std::path::{Path, PathBuf};

/// Anything that can go wrong while reading or writing a COLMAP file.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused to read or write the file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file was read but its content is not what COLMAP writes.
    #[error("{}: {msg}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, in words a user can act on.
        msg: String,
    },
    /// SQLite failed on `database.db`.
    #[error("{}: database: {source}", path.display())]
    Database {
        /// The database file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: rusqlite::Error,
    },
    /// An image file is truncated or corrupt (found by [`crate::image_integrity::check_image_integrity`]).
    #[error("{}: damaged image: {what}", path.display())]
    Damaged {
        /// The image file.
        path: PathBuf,
        /// What is wrong with it.
        what: String,
    },
    /// An image file could not be decoded or encoded.
    #[error("{}: image: {msg}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }
    /// A format error on `path`.
    pub fn format(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.as_ref().to_path_buf(),
            msg: msg.into(),
        }
    }
    /// A database error on `path`.
    pub fn database(path: impl AsRef<Path>, source: rusqlite::Error) -> Self {
        Error::Database {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }
    /// An image error on `path`.
    pub fn image(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Image {
            path: path.as_ref().to_path_buf(),
            msg: msg.into(),
        }
    }
    /// The file this error is about.
    pub fn path(&self) -> &Path {
        match self {
            Error::Io { path, .. }
            | Error::Format { path, .. }
            | Error::Database { path, .. }
            | Error::Damaged { path, .. }
            | Error::Image { path, .. } => path,
        }
    }
}
