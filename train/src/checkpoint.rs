//! Training checkpoints: `RUN/checkpoints/step_NNNNNNNN/`, written into a temporary folder and
//! renamed into place, so an interrupted save leaves the previous checkpoint untouched.
//!
//! Contents:
//! - `model.safetensors`, `pi0.toml`, `tokenizer.json`, `norm_stats.json`: the inference
//!   export (EMA weights when the recipe has EMA, LoRA merged), loadable by `pi0 sample` and
//!   in the key layout the recipe names (LeRobot's by default);
//! - `train_state.json`: step, recipe, data source, loader position and RNG scheme;
//! - `state/model.bpk`, `state/optimizer.bpk`, `state/ema.bpk`: Burn records of the trained
//!   module (LoRA factors included), the AdamW moments and the EMA weights, bit-exact.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// Everything needed to continue a run besides the tensors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    /// Optimiser steps done.
    pub step: u64,
    /// The recipe as TOML.
    pub recipe: String,
    /// The dataset actually read (after command-line overrides).
    pub dataset: String,
    /// Index of the next micro-batch the loader produces (`step × grad_accum`).
    pub loader_step: u64,
    /// How noise and times are drawn: a fresh generator per (seed, sample index), so the
    /// generator state is the step counter itself.
    pub rng: String,
    /// The initial checkpoint, if any.
    pub init: Option<PathBuf>,
}

/// The folder name of the checkpoint at `step`.
pub fn step_dir_name(step: u64) -> String {
    format!("step_{step:08}")
}

fn parse_step(name: &str) -> Option<u64> {
    name.strip_prefix("step_")?.parse().ok()
}

/// Complete checkpoints under `root`, oldest first.
pub fn list_checkpoints(root: &Path) -> Result<Vec<(u64, PathBuf)>, TrainError> {
    if !root.exists() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for entry in std::fs::read_dir(root).map_err(|e| TrainError::io(root, e))? {
        let entry = entry.map_err(|e| TrainError::io(root, e))?;
        let name = entry.file_name().to_string_lossy().to_string();
        if let Some(step) = parse_step(&name)
            && entry.path().join("train_state.json").exists()
        {
            out.push((step, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// The newest complete checkpoint under `root`.
pub fn latest_checkpoint(root: &Path) -> Result<Option<(u64, PathBuf)>, TrainError> {
    Ok(list_checkpoints(root)?.pop())
}

/// Writes a checkpoint: `fill` populates a temporary folder, which is then renamed to
/// `root/step_NNNNNNNN`; afterwards only the newest `keep` checkpoints are kept, and
/// temporary folders left by interrupted saves are removed.
pub fn save_checkpoint_dir(
    root: &Path,
    step: u64,
    keep: usize,
    fill: impl FnOnce(&Path) -> Result<(), TrainError>,
) -> Result<PathBuf, TrainError> {
    std::fs::create_dir_all(root).map_err(|e| TrainError::io(root, e))?;
    let name = step_dir_name(step);
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
    }
    std::fs::create_dir_all(tmp.join("state")).map_err(|e| TrainError::io(&tmp, e))?;
    if let Err(e) = fill(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    let dst = root.join(&name);
    if dst.exists() {
        std::fs::remove_dir_all(&dst).map_err(|e| TrainError::io(&dst, e))?;
    }
    std::fs::rename(&tmp, &dst).map_err(|e| TrainError::io(&dst, e))?;
    prune(root, keep)?;
    Ok(dst)
}

fn prune(root: &Path, keep: usize) -> Result<(), TrainError> {
    let all = list_checkpoints(root)?;
    for (_, dir) in all.iter().take(all.len().saturating_sub(keep)) {
        std::fs::remove_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    }
    for entry in std::fs::read_dir(root).map_err(|e| TrainError::io(root, e))? {
        let entry = entry.map_err(|e| TrainError::io(root, e))?;
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with(".step_") && name.contains(".tmp-") {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
    Ok(())
}

/// Reads `train_state.json` of a checkpoint folder.
pub fn read_train_state(dir: &Path) -> Result<TrainState, TrainError> {
    let path = dir.join("train_state.json");
    let text = std::fs::read_to_string(&path).map_err(|e| TrainError::io(&path, e))?;
    serde_json::from_str(&text).map_err(|e| TrainError::checkpoint(&path, e.to_string()))
}

/// Writes `train_state.json` into a checkpoint folder being filled.
pub fn write_train_state(dir: &Path, state: &TrainState) -> Result<(), TrainError> {
    let text = serde_json::to_string_pretty(state).expect("train state serialises");
    let path = dir.join("train_state.json");
    std::fs::write(&path, text).map_err(|e| TrainError::io(&path, e))
}
