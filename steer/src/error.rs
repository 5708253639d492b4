//! The steering crate's error type.

use std::path::PathBuf;

/// What can go wrong when collecting, loading or applying latents.
#[derive(Debug, thiserror::Error)]
pub enum SteerError {
    /// A latent file that cannot be read or does not fit the model.
    #[error("latent {path}: {message}")]
    Latent {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A bad intervention or preset.
    #[error("{0}")]
    Config(String),
    /// Model errors.
    #[error(transparent)]
    Model(#[from] pi0_model::ModelError),
    /// Dataset errors.
    #[error(transparent)]
    Data(#[from] pi0_data::DataError),
    /// File-system errors.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}
