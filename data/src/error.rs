//! The data crate's error type: every failure names the file and, where it applies, the
//! episode and column.

use std::path::PathBuf;

/// Errors from reading or checking a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A metadata file is missing, malformed or inconsistent.
    #[error("{path}: {message}")]
    Meta {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// A parquet file is truncated or corrupt.
    #[error("{path}: not a readable parquet file: {message}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The reader's message.
        message: String,
    },
    /// A column is missing or of an unexpected type.
    #[error("{path}: column `{column}`: {message}")]
    Column {
        /// The file.
        path: PathBuf,
        /// The column.
        column: String,
        /// What was wrong.
        message: String,
    },
    /// A value is not usable (NaN, infinite, out of range).
    #[error("{path}: episode {episode}, column `{column}`: {message}")]
    Value {
        /// The file.
        path: PathBuf,
        /// The episode.
        episode: i64,
        /// The column.
        column: String,
        /// What was wrong.
        message: String,
    },
    /// A feature this reader does not handle yet.
    #[error("{0}")]
    Unsupported(String),
}

impl DataError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// A metadata error.
    pub fn meta(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Meta {
            path: path.into(),
            message: message.into(),
        }
    }
}
