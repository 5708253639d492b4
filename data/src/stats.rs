//! Normalisation statistics the way LeRobot computes `meta/stats.json`: statistics per episode
//! (min, max, mean, population std, count, and the 1/10/50/90/99 % quantiles from a
//! 5000-bin histogram), then aggregated over episodes (count-weighted means, the parallel
//! variance formula, count-weighted quantiles). One episode is in memory at a time.
//!
//! Images: per channel over pixel values scaled to [0, 1], on the frames LeRobot samples
//! (all frames of episodes shorter than 100, `round(linspace)` indices beyond).

use std::collections::BTreeMap;

use serde_json::{Value, json};

use crate::dataset::LeRobotDataset;
use crate::error::DataError;

/// Quantiles LeRobot records, with their keys.
pub const QUANTILES: [(f64, &str); 5] = [
    (0.01, "q01"),
    (0.10, "q10"),
    (0.50, "q50"),
    (0.90, "q90"),
    (0.99, "q99"),
];
const HISTOGRAM_BINS: usize = 5000;

/// Statistics of one feature, per element of its flattened shape.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Minimum.
    pub min: Vec<f64>,
    /// Maximum.
    pub max: Vec<f64>,
    /// Mean.
    pub mean: Vec<f64>,
    /// Population standard deviation.
    pub std: Vec<f64>,
    /// Samples the statistics were computed over (frames; sampled frames for images).
    pub count: usize,
    /// Quantiles in the order of [`QUANTILES`].
    pub quantiles: Vec<Vec<f64>>,
}

fn histogram_quantile(values: &[f64], lo: f64, hi: f64, q: f64) -> f64 {
    let n = HISTOGRAM_BINS;
    let step = (hi - lo) / n as f64;
    let edge = |i: usize| if i == n { hi } else { lo + i as f64 * step };
    let mut hist = vec![0u64; n];
    for &x in values {
        let mut idx = (((x - lo) / (hi - lo)) * n as f64)
            .floor()
            .clamp(0.0, (n - 1) as f64) as usize;
        if x < edge(idx) && idx > 0 {
            idx -= 1;
        } else if idx + 1 < n && x >= edge(idx + 1) {
            idx += 1;
        }
        hist[idx] += 1;
    }
    let target = q * values.len() as f64;
    let mut cumsum = 0u64;
    for (idx, &count) in hist.iter().enumerate() {
        let before = cumsum;
        cumsum += count;
        if cumsum as f64 >= target {
            if idx == 0 {
                return edge(0);
            }
            if count == 0 {
                return edge(idx);
            }
            let fraction = (target - before as f64) / count as f64;
            return edge(idx) + fraction * (edge(idx + 1) - edge(idx));
        }
    }
    edge(n)
}

impl FeatureStats {
    /// Statistics of `rows` samples of `width` values each (row-major).
    pub fn of_samples(values: &[f64], width: usize) -> Self {
        let rows = values.len() / width.max(1);
        let column = |j: usize| {
            values
                .iter()
                .skip(j)
                .step_by(width)
                .copied()
                .collect::<Vec<f64>>()
        };
        let mut s = Self {
            min: Vec::new(),
            max: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            count: rows,
            quantiles: vec![Vec::new(); QUANTILES.len()],
        };
        for j in 0..width {
            let c = column(j);
            let min = c.iter().copied().fold(f64::INFINITY, f64::min);
            let max = c.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let mean = c.iter().sum::<f64>() / rows as f64;
            let var = c.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / rows as f64;
            s.min.push(min);
            s.max.push(max);
            s.mean.push(mean);
            s.std.push(var.max(0.0).sqrt());
            for (k, (q, _)) in QUANTILES.iter().enumerate() {
                // With fewer than two samples LeRobot reports the mean for every quantile.
                let v = if rows < 2 {
                    mean
                } else {
                    histogram_quantile(&c, min - 1e-10, max + 1e-10, *q)
                };
                s.quantiles[k].push(v);
            }
        }
        s
    }

    /// Combines per-episode statistics as LeRobot's `aggregate_stats` does.
    pub fn aggregate(parts: &[FeatureStats]) -> Self {
        let total: usize = parts.iter().map(|p| p.count).sum();
        let width = parts.first().map_or(0, |p| p.mean.len());
        let weighted = |f: &dyn Fn(&FeatureStats, usize) -> f64, j: usize| {
            parts.iter().map(|p| f(p, j) * p.count as f64).sum::<f64>() / total as f64
        };
        let mean: Vec<f64> = (0..width).map(|j| weighted(&|p, j| p.mean[j], j)).collect();
        let std = (0..width)
            .map(|j| weighted(&|p, j| p.std[j].powi(2) + (p.mean[j] - mean[j]).powi(2), j).sqrt())
            .collect();
        Self {
            min: (0..width)
                .map(|j| parts.iter().map(|p| p.min[j]).fold(f64::INFINITY, f64::min))
                .collect(),
            max: (0..width)
                .map(|j| {
                    parts
                        .iter()
                        .map(|p| p.max[j])
                        .fold(f64::NEG_INFINITY, f64::max)
                })
                .collect(),
            quantiles: (0..QUANTILES.len())
                .map(|k| {
                    (0..width)
                        .map(|j| weighted(&|p, j| p.quantiles[k][j], j))
                        .collect()
                })
                .collect(),
            mean,
            std,
            count: total,
        }
    }

    /// The LeRobot `stats.json` entry; `image` nests per-channel values as `[[[v]], ...]`.
    pub fn to_json(&self, image: bool) -> Value {
        let shape = |v: &Vec<f64>| -> Value {
            if image {
                Value::Array(v.iter().map(|x| json!([[x]])).collect())
            } else {
                json!(v)
            }
        };
        let mut m = serde_json::Map::new();
        m.insert("min".into(), shape(&self.min));
        m.insert("max".into(), shape(&self.max));
        m.insert("mean".into(), shape(&self.mean));
        m.insert("std".into(), shape(&self.std));
        m.insert("count".into(), json!([self.count]));
        for (k, (_, key)) in QUANTILES.iter().enumerate() {
            m.insert(key.to_string(), shape(&self.quantiles[k]));
        }
        Value::Object(m)
    }
}

/// Frame indices LeRobot samples from an episode of `len` frames for image statistics.
pub fn image_sample_indices(len: usize) -> Vec<usize> {
    // len^0.75 frames, at least min(len, 100) and at most 10 000.
    let n = ((len as f64).powf(0.75) as usize).clamp(len.min(100), 10_000);
    if n <= 1 {
        return vec![0; n];
    }
    (0..n)
        .map(|i| ((i as f64) * (len as f64 - 1.0) / (n as f64 - 1.0)).round() as usize)
        .collect()
}

/// Statistics of one feature and whether it is an image feature.
pub type StatsMap = BTreeMap<String, (FeatureStats, bool)>;

/// The statistics of every numeric and image feature of every episode, in episode order.
pub fn episode_stats(ds: &LeRobotDataset) -> Result<Vec<StatsMap>, DataError> {
    let numeric: Vec<&str> = ds
        .info
        .features
        .iter()
        .filter(|(_, f)| f.is_numeric())
        .map(|(k, _)| k.as_str())
        .collect();
    let mut out: Vec<StatsMap> = vec![StatsMap::new(); ds.episodes.len()];
    ds.for_each_episode(&numeric, |ep, cols| {
        for (name, (width, values)) in cols {
            out[ep.index as usize].insert(
                name.clone(),
                (FeatureStats::of_samples(values, *width), false),
            );
        }
        Ok(())
    })?;
    for (name, _) in ds.info.features.iter().filter(|(_, f)| f.is_image()) {
        ds.for_each_episode_images(name, |ep, images| {
            let mut pixels = Vec::new();
            let sampled = image_sample_indices(images.len());
            for &idx in &sampled {
                let img = image::load_from_memory(&images[idx]).map_err(|e| DataError::Value {
                    path: ep.data_file.clone(),
                    episode: ep.index,
                    column: name.clone(),
                    message: format!("frame {idx}: undecodable image: {e}"),
                })?;
                let rgb = img.to_rgb8();
                // LeRobot shrinks images of 300 px or more by an integer factor before the statistics.
                let (w, h) = rgb.dimensions();
                let factor = if w.max(h) < 300 {
                    1
                } else {
                    (w.max(h) / 150).max(1)
                };
                for y in (0..h).step_by(factor as usize) {
                    for x in (0..w).step_by(factor as usize) {
                        let p = rgb.get_pixel(x, y);
                        pixels.extend([
                            p[0] as f64 / 255.0,
                            p[1] as f64 / 255.0,
                            p[2] as f64 / 255.0,
                        ]);
                    }
                }
            }
            let mut s = FeatureStats::of_samples(&pixels, 3);
            s.count = sampled.len();
            out[ep.index as usize].insert(name.clone(), (s, true));
            Ok(())
        })?;
    }
    Ok(out)
}

/// Computes the statistics of every numeric and image feature over the dataset, keyed by
/// feature name: per episode, then aggregated.
pub fn compute_stats(ds: &LeRobotDataset) -> Result<StatsMap, DataError> {
    Ok(aggregate_episodes(&episode_stats(ds)?))
}

/// Aggregates per-episode statistics (LeRobot's `aggregate_stats`).
pub fn aggregate_episodes(per_episode: &[StatsMap]) -> StatsMap {
    let mut parts: BTreeMap<String, (Vec<FeatureStats>, bool)> = BTreeMap::new();
    for ep in per_episode {
        for (name, (s, image)) in ep {
            parts
                .entry(name.clone())
                .or_insert_with(|| (Vec::new(), *image))
                .0
                .push(s.clone());
        }
    }
    parts
        .into_iter()
        .map(|(k, (p, image))| (k, (FeatureStats::aggregate(&p), image)))
        .collect()
}

/// The whole `stats.json` object.
pub fn stats_to_json(stats: &StatsMap) -> Value {
    Value::Object(
        stats
            .iter()
            .map(|(k, (s, image))| (k.clone(), s.to_json(*image)))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aggregate_equals_direct_computation_for_mean_and_std() {
        let a: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let b: Vec<f64> = (0..7).map(|i| (i * i) as f64 - 3.0).collect();
        let all: Vec<f64> = a.iter().chain(&b).copied().collect();
        let agg = FeatureStats::aggregate(&[
            FeatureStats::of_samples(&a, 1),
            FeatureStats::of_samples(&b, 1),
        ]);
        let direct = FeatureStats::of_samples(&all, 1);
        assert!((agg.mean[0] - direct.mean[0]).abs() < 1e-12);
        assert!((agg.std[0] - direct.std[0]).abs() < 1e-12);
        assert_eq!(
            (agg.min[0], agg.max[0], agg.count),
            (direct.min[0], direct.max[0], 17)
        );
    }

    #[test]
    fn histogram_median_of_uniform_values() {
        let v: Vec<f64> = (0..1001).map(|i| i as f64 / 1000.0).collect();
        let s = FeatureStats::of_samples(&v, 1);
        assert!(
            (s.quantiles[2][0] - 0.5).abs() < 1e-3,
            "{}",
            s.quantiles[2][0]
        );
        assert!((s.quantiles[0][0] - 0.01).abs() < 1e-3);
    }

    #[test]
    fn sampled_indices_follow_lerobot() {
        assert_eq!(image_sample_indices(3), [0, 1, 2]);
        let idx = image_sample_indices(1000);
        assert_eq!(idx.len(), 177);
        assert_eq!((idx[0], *idx.last().unwrap()), (0, 999));
    }
}
