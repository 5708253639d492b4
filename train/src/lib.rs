//! Fine-tuning π0 on LeRobot datasets.
//!
//! Reading order: [`recipe`] (what a run does) → [`trainer`] (the loop) → its parts:
//! [`schedule`] (openpi's warmup-cosine on Burn's schedulers), [`clip`] (global-norm clipping),
//! [`ema`], [`adapt`] (freezing and LoRA), [`param_ids`] (ids that survive a restart),
//! [`checkpoint`] (atomic, resumable checkpoints), [`metrics`] (JSONL) and [`plot`] (PNG curves).

pub mod adapt;
pub mod checkpoint;
pub mod clip;
pub mod ema;
pub mod error;
pub mod metrics;
pub mod param_ids;
pub mod plot;
pub mod recipe;
pub mod schedule;
pub mod trainer;

pub use error::TrainError;
pub use recipe::Recipe;
pub use trainer::{RunOptions, RunSummary, StepStats, Trainer};
