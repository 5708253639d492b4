//! The model crate's error type: every failure names the file, key or field at fault.

use std::path::PathBuf;

/// Errors from building, loading, saving or feeding the model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A config is inconsistent or a field is unknown or missing.
    #[error("config: {0}")]
    Config(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A safetensors file is truncated, corrupt or holds an unsupported dtype.
    #[error("{path}: not a valid safetensors file: {message}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// A checkpoint's keys or shapes do not match the model config.
    #[error("{path}: checkpoint does not match the model (layout {layout}):\n{report}")]
    CheckpointMismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// The key layout that was detected.
        layout: String,
        /// Every missing, unexpected and mis-shaped key, one per line.
        report: String,
    },
    /// An input tensor or value is malformed (wrong shape, NaN, missing key).
    #[error("input: {0}")]
    Input(String),
    /// The tokenizer could not be loaded or failed to encode.
    #[error("tokenizer: {0}")]
    Tokenizer(String),
}

impl ModelError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
