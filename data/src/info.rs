//! `meta/info.json`: version, frame rate, features and file-path templates.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::DataError;

/// One feature (column) of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// `float32`, `int64`, `image`, `video`, `string`, ...
    pub dtype: String,
    /// Per-frame shape, e.g. `[8]` or `[256, 256, 3]`.
    pub shape: Vec<usize>,
    /// Optional axis or element names.
    #[serde(default)]
    pub names: serde_json::Value,
    /// Anything else LeRobot stores (video codec information, ...).
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

impl Feature {
    /// Whether frames of this feature are images stored in the parquet files.
    pub fn is_image(&self) -> bool {
        self.dtype == "image"
    }

    /// Whether this is a numeric feature (statistics apply).
    pub fn is_numeric(&self) -> bool {
        matches!(
            self.dtype.as_str(),
            "float32" | "float64" | "int64" | "int32" | "bool"
        )
    }
}

/// The parts of `meta/info.json` the reader relies on (other fields are kept as they are).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// `v3.0` or `v2.1`.
    pub codebase_version: String,
    /// Frames per second.
    pub fps: f64,
    /// Column name → feature.
    pub features: BTreeMap<String, Feature>,
    /// Number of episodes.
    pub total_episodes: usize,
    /// Number of frames.
    pub total_frames: usize,
    /// Number of distinct tasks.
    pub total_tasks: usize,
    /// Template of data file paths.
    pub data_path: String,
    /// Template of video file paths, when videos exist.
    #[serde(default)]
    pub video_path: Option<String>,
    /// Episodes per chunk folder.
    #[serde(default)]
    pub chunks_size: Option<usize>,
    /// Everything else.
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

impl DatasetInfo {
    /// Reads `meta/info.json` under `root`.
    pub fn read(root: &Path) -> Result<Self, DataError> {
        let path = root.join("meta/info.json");
        let text = std::fs::read_to_string(&path).map_err(|e| DataError::io(&path, e))?;
        serde_json::from_str(&text).map_err(|e| DataError::meta(&path, e.to_string()))
    }
}
