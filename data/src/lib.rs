//! LeRobot datasets for π0: the v3.0 and v2.1 on-disk layouts (parquet frames, JSON/parquet
//! metadata), and normalisation statistics computed the way LeRobot computes them.
//!
//! Reading order: [`info`] (meta/info.json) → [`dataset`] (episodes, tasks, frames) →
//! [`stats`] (per-episode statistics aggregated over the dataset).

pub mod columns;
pub mod dataset;
pub mod error;
pub mod frames;
pub mod info;
pub mod loader;
pub mod norm;
pub mod stats;
pub mod synthetic;
pub mod transforms;
pub mod writer;

pub use dataset::{Episode, LeRobotDataset, Version};
pub use error::DataError;
pub use info::{DatasetInfo, Feature};
pub use stats::{FeatureStats, compute_stats};
