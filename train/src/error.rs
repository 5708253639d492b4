//! The training crate's error type: every variant names the file, field or step at fault.

use std::path::{Path, PathBuf};

/// What can go wrong before or during a run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A recipe that does not parse or makes no sense.
    #[error("recipe {origin}: {message}")]
    Recipe {
        /// File or `builtin:NAME`.
        origin: String,
        /// What is wrong.
        message: String,
    },
    /// Model, checkpoint or tokenizer problems.
    #[error(transparent)]
    Model(#[from] pi0_model::ModelError),
    /// Dataset problems.
    #[error(transparent)]
    Data(#[from] pi0_data::DataError),
    /// The dataset does not fit the model, or the run folder does not fit the recipe.
    #[error("{0}")]
    Mismatch(String),
    /// A training checkpoint that cannot be resumed from.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The checkpoint folder or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The loss or gradient norm stopped being finite.
    #[error("step {step}: {what} is not finite ({value}); the last checkpoint is intact")]
    Diverged {
        /// Optimiser step.
        step: u64,
        /// `loss` or `gradient norm`.
        what: &'static str,
        /// The value seen.
        value: f32,
    },
    /// File-system errors, with the path.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

impl TrainError {
    /// An I/O error at `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// A checkpoint error at `path`.
    pub fn checkpoint(path: &Path, message: impl Into<String>) -> Self {
        Self::Checkpoint {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
