//! Experiment presets: `steer/presets/libero_ood.toml` maps each libero-ood prompt to its two
//! base tasks (ids in the 40-task LIBERO order) and the TLI schedule length N.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::SteerError;

/// One libero-ood task and its TLI settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodTask {
    /// The prompt (the BDDL file name with `_` → space, typos included).
    pub prompt: String,
    /// Suite: `libero_goal_ood` or `libero_spatial_ood`.
    pub suite: String,
    /// Base task A (40-task order).
    pub a: usize,
    /// Base task B.
    pub b: usize,
    /// TLI per-call schedule length.
    pub n: usize,
}

/// A preset file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodPreset {
    /// The tasks.
    pub task: Vec<OodTask>,
}

/// The 40 LIBERO base tasks in the order the ids refer to: libero_10 0–9, goal 10–19,
/// object 20–29, spatial 30–39.
pub const BASE_SUITES: [(&str, usize); 4] = [
    ("libero_10", 0),
    ("libero_goal", 10),
    ("libero_object", 20),
    ("libero_spatial", 30),
];

impl OodPreset {
    /// Parses and checks a preset.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SteerError> {
        let p: OodPreset =
            toml::from_str(text).map_err(|e| SteerError::Config(format!("{origin}: {e}")))?;
        for t in &p.task {
            if t.a >= 40 || t.b >= 40 {
                return Err(SteerError::Config(format!(
                    "{origin}: task {:?} names base task {} — ids run 0..39",
                    t.prompt,
                    t.a.max(t.b)
                )));
            }
            if !["libero_goal_ood", "libero_spatial_ood", "libero_object_ood"]
                .contains(&t.suite.as_str())
            {
                return Err(SteerError::Config(format!(
                    "{origin}: unknown suite {:?}",
                    t.suite
                )));
            }
        }
        Ok(p)
    }

    /// The built-in libero-ood preset.
    pub fn libero_ood() -> Self {
        Self::from_toml_str(
            include_str!("../presets/libero_ood.toml"),
            "steer/presets/libero_ood.toml",
        )
        .expect("the built-in preset is valid")
    }

    /// The entry for `prompt`.
    pub fn find(&self, prompt: &str) -> Result<&OodTask, SteerError> {
        self.task
            .iter()
            .find(|t| t.prompt == prompt)
            .ok_or_else(|| SteerError::Config(format!("the preset has no task {prompt:?}")))
    }

    /// Checks every prompt against the BDDL files of `libero_ood_dir` (`<suite>/<prompt with _>.bddl`).
    pub fn check_against(&self, libero_ood_dir: &Path) -> Result<(), SteerError> {
        for t in &self.task {
            let file = libero_ood_dir
                .join(&t.suite)
                .join(format!("{}.bddl", t.prompt.replace(' ', "_")));
            if !file.exists() {
                return Err(SteerError::Config(format!(
                    "preset task {:?}: no BDDL file {}",
                    t.prompt,
                    file.display()
                )));
            }
        }
        Ok(())
    }
}
