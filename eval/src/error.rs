//! The simulator crate's error type: every failure names the task, file or field at fault.

use std::path::PathBuf;

/// What can go wrong when exporting, loading, stepping or evaluating a LIBERO task.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// An unknown suite name.
    #[error("unknown suite `{0}` (known: {known})", known = crate::suite::Suite::NAMES.join(", "))]
    UnknownSuite(String),
    /// A task index or name that the suite does not have.
    #[error("suite {suite}: no task {task} (it has {count})")]
    UnknownTask {
        /// The suite.
        suite: String,
        /// The index or name asked for.
        task: String,
        /// How many tasks the suite has.
        count: usize,
    },
    /// An export folder whose files are missing, truncated or inconsistent.
    #[error("export {path}: {message}")]
    Export {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// MuJoCo refused the scene or a patch.
    #[error("{task}: MuJoCo: {message}")]
    Mujoco {
        /// The task.
        task: String,
        /// MuJoCo's message.
        message: String,
    },
    /// Rendering failed (no EGL device, camera missing).
    #[error("rendering: {0}")]
    Render(String),
    /// An action that cannot be applied (wrong length, NaN or infinite values).
    #[error("bad action at step {step}: {message}")]
    BadAction {
        /// The environment step.
        step: usize,
        /// What is wrong.
        message: String,
    },
    /// The simulation produced non-finite or exploding state.
    #[error("simulation diverged at step {step}: {message}")]
    Diverged {
        /// The environment step.
        step: usize,
        /// What was seen.
        message: String,
    },
    /// The exporter (Python) failed.
    #[error("export of {suite} failed: {message}")]
    Exporter {
        /// The suite.
        suite: String,
        /// Its output.
        message: String,
    },
    /// A policy failed.
    #[error("policy: {0}")]
    Policy(String),
    /// File-system errors.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// JSON that does not parse or does not match its schema.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The error.
        source: serde_json::Error,
    },
}

impl SimError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.into(),
            source,
        }
    }

    /// A malformed export file.
    pub fn export(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        SimError::Export {
            path: path.into(),
            message: message.into(),
        }
    }
}
