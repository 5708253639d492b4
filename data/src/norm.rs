//! Normalisation of state and actions for π0: z-score `(x − mean)/(std + 1e-6)` (π0) or
//! quantile `(x − q01)/(q99 − q01 + 1e-6)·2 − 1` (π0-FAST, π0.5), with statistics padded to the
//! model's width (mean 0 / std 1, q01 −1 / q99 1). Reads and writes LeRobot's `stats.json`
//! and openpi's `norm_stats.json`.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Value, json};

use crate::error::DataError;
use crate::stats::FeatureStats;

const EPS: f32 = 1e-6;

/// Which normalisation to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormMode {
    /// `(x − mean)/(std + 1e-6)`.
    ZScore,
    /// `(x − q01)/(q99 − q01 + 1e-6)·2 − 1`.
    Quantile,
}

/// Per-element statistics of one vector feature.
#[derive(Debug, Clone, PartialEq)]
pub struct NormStats {
    /// Mean.
    pub mean: Vec<f32>,
    /// Standard deviation.
    pub std: Vec<f32>,
    /// 1 % quantile.
    pub q01: Vec<f32>,
    /// 99 % quantile.
    pub q99: Vec<f32>,
}

impl NormStats {
    /// From computed statistics.
    pub fn from_stats(s: &FeatureStats) -> Self {
        let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect();
        Self {
            mean: f(&s.mean),
            std: f(&s.std),
            q01: f(&s.quantiles[0]),
            q99: f(&s.quantiles[4]),
        }
    }

    /// Pads to `width` with the identity statistics (mean 0, std 1, q01 −1, q99 1).
    pub fn padded(&self, width: usize) -> Self {
        let pad = |v: &[f32], fill: f32| {
            let mut v = v.to_vec();
            v.resize(width.max(v.len()), fill);
            v
        };
        Self {
            mean: pad(&self.mean, 0.0),
            std: pad(&self.std, 1.0),
            q01: pad(&self.q01, -1.0),
            q99: pad(&self.q99, 1.0),
        }
    }

    /// Normalises `x` in place (rows of `mean.len()` or fewer values; extra values untouched).
    pub fn normalize(&self, x: &mut [f32], mode: NormMode) {
        let n = self.mean.len();
        for (i, v) in x.iter_mut().enumerate() {
            let j = i % n;
            *v = match mode {
                NormMode::ZScore => (*v - self.mean[j]) / (self.std[j] + EPS),
                NormMode::Quantile => {
                    (*v - self.q01[j]) / (self.q99[j] - self.q01[j] + EPS) * 2.0 - 1.0
                }
            };
        }
    }

    /// Inverse of [`Self::normalize`].
    pub fn unnormalize(&self, x: &mut [f32], mode: NormMode) {
        let n = self.mean.len();
        for (i, v) in x.iter_mut().enumerate() {
            let j = i % n;
            *v = match mode {
                NormMode::ZScore => *v * (self.std[j] + EPS) + self.mean[j],
                NormMode::Quantile => {
                    (*v + 1.0) / 2.0 * (self.q99[j] - self.q01[j] + EPS) + self.q01[j]
                }
            };
        }
    }

    fn from_json(v: &Value, path: &Path, name: &str) -> Result<Self, DataError> {
        let get = |k: &str| -> Result<Vec<f32>, DataError> {
            v.get(k)
                .and_then(Value::as_array)
                .map(|a| {
                    a.iter()
                        .filter_map(|x| x.as_f64().map(|x| x as f32))
                        .collect()
                })
                .ok_or_else(|| DataError::meta(path, format!("`{name}` has no numeric `{k}`")))
        };
        let mean = get("mean")?;
        let std = get("std")?;
        // Older files may lack quantiles; fall back to mean ± 3 std.
        let q01 = get("q01")
            .unwrap_or_else(|_| mean.iter().zip(&std).map(|(m, s)| m - 3.0 * s).collect());
        let q99 = get("q99")
            .unwrap_or_else(|_| mean.iter().zip(&std).map(|(m, s)| m + 3.0 * s).collect());
        if [std.len(), q01.len(), q99.len()]
            .iter()
            .any(|l| *l != mean.len())
        {
            return Err(DataError::meta(
                path,
                format!("`{name}`: mean, std, q01, q99 differ in length"),
            ));
        }
        Ok(Self {
            mean,
            std,
            q01,
            q99,
        })
    }

    fn to_json(&self) -> Value {
        json!({"mean": self.mean, "std": self.std, "q01": self.q01, "q99": self.q99})
    }
}

/// Reads the vector features of a LeRobot `meta/stats.json` (image features are skipped).
pub fn read_lerobot_stats(path: &Path) -> Result<BTreeMap<String, NormStats>, DataError> {
    let v = read_json(path)?;
    let obj = v
        .as_object()
        .ok_or_else(|| DataError::meta(path, "not a JSON object"))?;
    let mut out = BTreeMap::new();
    for (name, s) in obj {
        let is_vector = s
            .get("mean")
            .and_then(Value::as_array)
            .is_some_and(|a| a.iter().all(Value::is_number));
        if is_vector {
            out.insert(name.clone(), NormStats::from_json(s, path, name)?);
        }
    }
    Ok(out)
}

/// Reads openpi's `norm_stats.json` (`{"norm_stats": {"state": …, "actions": …}}`).
pub fn read_openpi_norm_stats(path: &Path) -> Result<BTreeMap<String, NormStats>, DataError> {
    let v = read_json(path)?;
    let obj = v
        .get("norm_stats")
        .and_then(Value::as_object)
        .ok_or_else(|| DataError::meta(path, "no `norm_stats` object"))?;
    obj.iter()
        .map(|(k, s)| Ok((k.clone(), NormStats::from_json(s, path, k)?)))
        .collect()
}

/// The openpi `norm_stats.json` text for `state` and `actions` statistics.
pub fn openpi_norm_stats_json(stats: &BTreeMap<String, NormStats>) -> String {
    let inner: serde_json::Map<String, Value> = stats
        .iter()
        .map(|(k, s)| (k.clone(), s.to_json()))
        .collect();
    serde_json::to_string_pretty(&json!({ "norm_stats": inner })).expect("serialisable")
}

fn read_json(path: &Path) -> Result<Value, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| DataError::meta(path, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats() -> NormStats {
        NormStats {
            mean: vec![1.0, -2.0],
            std: vec![0.5, 2.0],
            q01: vec![0.0, -5.0],
            q99: vec![2.0, 1.0],
        }
    }

    #[test]
    fn zscore_and_quantile_round_trip() {
        for mode in [NormMode::ZScore, NormMode::Quantile] {
            let orig = [1.5f32, 0.0, -3.0, 4.0];
            let mut x = orig;
            stats().normalize(&mut x, mode);
            stats().unnormalize(&mut x, mode);
            for (a, b) in x.iter().zip(orig) {
                assert!((a - b).abs() < 1e-5, "{mode:?}");
            }
        }
        let mut x = [1.5f32];
        stats().normalize(&mut x, NormMode::ZScore);
        assert!((x[0] - 0.5 / (0.5 + 1e-6)).abs() < 1e-6);
        let mut x = [2.0f32, 1.0];
        stats().normalize(&mut x, NormMode::Quantile);
        assert!((x[0] - 1.0).abs() < 1e-5 && (x[1] - 1.0).abs() < 1e-5);
    }

    #[test]
    fn padding_is_identity() {
        let p = stats().padded(4);
        let mut x = [0.0f32, 0.0, 0.7, -0.3];
        p.normalize(&mut x, NormMode::ZScore);
        assert!((x[2] - 0.7 / (1.0 + 1e-6)).abs() < 1e-6);
        let mut y = [0.0f32, 0.0, 0.7, -0.3];
        p.normalize(&mut y, NormMode::Quantile);
        assert!((y[2] - 0.7).abs() < 1e-5);
    }

    #[test]
    fn openpi_file_round_trips() {
        let mut m = BTreeMap::new();
        m.insert("state".to_string(), stats());
        let dir = std::env::temp_dir().join(format!("pi0-norm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("norm_stats.json");
        std::fs::write(&path, openpi_norm_stats_json(&m)).unwrap();
        assert_eq!(read_openpi_norm_stats(&path).unwrap(), m);
    }
}
