//! Run metrics: one JSON object per line in `RUN/metrics.jsonl` (`kind` = `train` or `val`),
//! appended as the run goes and trimmed back to the resumed step on `--resume`, so a crashed
//! and resumed run has one line per logged step.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// One metrics record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Record {
    /// Training metrics, averaged over the steps since the previous record.
    Train {
        /// Optimiser step (1-based: the number of updates done).
        step: u64,
        /// Mean flow-matching loss.
        loss: f64,
        /// Learning rate of the last step.
        lr: f64,
        /// Global gradient norm before clipping (mean).
        grad_norm: f64,
        /// Optimiser steps per second.
        steps_per_s: f64,
        /// Seconds since the run (or its resumption) started.
        elapsed_s: f64,
    },
    /// Held-out metrics.
    Val {
        /// Optimiser step.
        step: u64,
        /// Mean loss at fixed noise and times.
        loss: f64,
        /// MSE of sampled action chunks against the data (normalised, real action dims).
        action_mse: f64,
    },
}

impl Record {
    /// The step the record belongs to.
    pub fn step(&self) -> u64 {
        match self {
            Record::Train { step, .. } | Record::Val { step, .. } => *step,
        }
    }
}

/// Appends records to a run's `metrics.jsonl`.
pub struct MetricsLog {
    path: PathBuf,
    file: File,
}

impl MetricsLog {
    /// Opens `path` for appending after dropping records past `keep_until` (atomically).
    pub fn open(path: &Path, keep_until: u64) -> Result<Self, TrainError> {
        if path.exists() {
            let kept: Vec<Record> = read_metrics(path)?
                .into_iter()
                .filter(|r| r.step() <= keep_until)
                .collect();
            let mut text = String::new();
            for r in &kept {
                text.push_str(&serde_json::to_string(r).expect("records serialise"));
                text.push('\n');
            }
            pi0_model::checkpoint::write_atomic(path, text.as_bytes())?;
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| TrainError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends one record and flushes it.
    pub fn write(&mut self, record: &Record) -> Result<(), TrainError> {
        let line = serde_json::to_string(record).expect("records serialise");
        writeln!(self.file, "{line}")
            .and_then(|_| self.file.flush())
            .map_err(|e| TrainError::io(&self.path, e))
    }
}

/// Reads every record of a `metrics.jsonl`; a torn last line (a crash mid-write) is skipped.
pub fn read_metrics(path: &Path) -> Result<Vec<Record>, TrainError> {
    let file = File::open(path).map_err(|e| TrainError::io(path, e))?;
    let lines: Vec<String> = BufReader::new(file)
        .lines()
        .collect::<Result<_, _>>()
        .map_err(|e| TrainError::io(path, e))?;
    let mut out = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() => break,
            Err(e) => {
                return Err(TrainError::Mismatch(format!(
                    "{} line {}: {e}",
                    path.display(),
                    i + 1
                )));
            }
        }
    }
    Ok(out)
}
