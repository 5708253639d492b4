//! Training recipes: one TOML file says everything a run does (model, data, optimiser,
//! schedule, EMA, LoRA/freezing, checkpoints, validation). Unknown fields are refused.
//!
//! Built-in recipes (`builtin:NAME`): `tiny` (the CPU smoke run on the synthetic dataset),
//! `pi0_libero` (openpi's recipe), `pi0_libero_lerobot` (LeRobot's defaults) and
//! `pi0_libero_lora`; the same files live in `configs/`.

use std::path::{Path, PathBuf};

use pi0_model::CheckpointLayout;
use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// A complete training recipe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// Name shown in logs and stored with checkpoints.
    pub name: String,
    /// Which model to build.
    #[serde(default)]
    pub model: ModelSection,
    /// Which data to read and how.
    pub data: DataSection,
    /// AdamW and gradient clipping.
    pub optim: OptimSection,
    /// Learning-rate schedule.
    pub schedule: ScheduleSection,
    /// Steps, seed, EMA, accumulation.
    pub train: TrainSection,
    /// Checkpoint cadence and format.
    #[serde(default)]
    pub checkpoint: CheckpointSection,
    /// Held-out evaluation.
    #[serde(default)]
    pub validation: ValidationSection,
    /// Parts that are not trained.
    #[serde(default)]
    pub freeze: FreezeSection,
    /// Low-rank adapters instead of full fine-tuning.
    #[serde(default)]
    pub lora: Option<LoraSection>,
}

/// The model: a preset or a config file; `--init` (or `init`) loads pretrained weights.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// `pi0` or `tiny`. Default: the initial checkpoint's config, else `tiny`.
    pub preset: Option<String>,
    /// A model TOML (the format `pi0 config` prints), instead of a preset.
    pub config: Option<PathBuf>,
    /// Checkpoint folder to start from (any layout the model loads).
    pub init: Option<PathBuf>,
}

/// Dataset, camera mapping, transforms and batch size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSection {
    /// LeRobot dataset folder (v2.1 or v3.0), or `builtin:synthetic`.
    pub dataset: String,
    /// Feature names: `libero` (LeRobot's LIBERO names) or `libero_openpi`.
    #[serde(default = "default_mapping")]
    pub mapping: String,
    /// Global batch size (split into `train.grad_accum` micro-batches).
    pub batch_size: usize,
    /// `actions[:d] -= state[:d]` for these first `d` dims (openpi LIBERO: 6).
    #[serde(default)]
    pub delta_action_dims: Option<usize>,
    /// `zscore`, `quantile` or `none`.
    #[serde(default = "default_norm")]
    pub normalization: String,
    /// openpi's image augmentations on the training batches.
    #[serde(default = "yes")]
    pub augment: bool,
    /// Rotate images 180° (data recorded upside down relative to the model's convention).
    #[serde(default)]
    pub rotate_180: bool,
    /// `words` (a word-level vocabulary of the dataset's tasks), `init` (the initial
    /// checkpoint's `tokenizer.json`) or a path to a `tokenizer.json`. Default: `init` when
    /// an initial checkpoint has one, else `words`.
    #[serde(default)]
    pub tokenizer: Option<String>,
    /// Image decoding threads.
    #[serde(default = "two")]
    pub threads: usize,
}

/// AdamW (decoupled weight decay, as in openpi/optax and PyTorch) and global-norm clipping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimSection {
    /// β₁. Default 0.9.
    #[serde(default = "beta1")]
    pub beta1: f32,
    /// β₂. Default 0.95 (openpi).
    #[serde(default = "beta2")]
    pub beta2: f32,
    /// ε, outside the square root. Default 1e-8.
    #[serde(default = "eps")]
    pub eps: f32,
    /// Decoupled weight decay (multiplied by the learning rate).
    pub weight_decay: f32,
    /// Clip the global gradient norm to this value; none when absent.
    #[serde(default)]
    pub clip_norm: Option<f32>,
}

impl OptimSection {
    /// Burn's AdamW with these settings (ε and weight decay always explicit: Burn's defaults
    /// differ from openpi's). Clipping is not part of it: see [`crate::clip`].
    pub fn adamw(&self) -> burn::optim::ModuleOptimizer {
        burn::optim::AdamWConfig::new()
            .with_beta_1(self.beta1)
            .with_beta_2(self.beta2)
            .with_epsilon(self.eps)
            .with_weight_decay(self.weight_decay)
            .init()
    }
}

/// Linear warmup then cosine decay, as optax's `warmup_cosine_decay_schedule`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleSection {
    /// Peak learning rate.
    pub peak_lr: f64,
    /// Warmup steps (from `peak_lr / (warmup_steps + 1)` to `peak_lr`).
    pub warmup_steps: usize,
    /// Step at which the cosine reaches `end_lr` (counted from 0, warmup included).
    pub decay_steps: usize,
    /// Final learning rate.
    pub end_lr: f64,
}

/// The loop itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSection {
    /// Optimiser steps.
    pub steps: u64,
    /// Seed of initialisation, shuffling, augmentation, noise and times.
    #[serde(default)]
    pub seed: u64,
    /// EMA decay of the weights used for inference; none when absent.
    #[serde(default)]
    pub ema_decay: Option<f64>,
    /// Micro-batches per optimiser step (gradients averaged).
    #[serde(default = "one")]
    pub grad_accum: usize,
    /// Metrics line every this many steps.
    #[serde(default = "ten")]
    pub log_every: u64,
}

/// Checkpoint cadence, retention and key layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointSection {
    /// Save every this many steps (and at the end).
    #[serde(default = "thousand")]
    pub every: u64,
    /// Keep the last this many checkpoints.
    #[serde(default = "three")]
    pub keep: usize,
    /// Key layout of `model.safetensors`: `lerobot`, `openpi` or `lerobot_legacy`.
    #[serde(default = "default_layout")]
    pub layout: String,
}

impl Default for CheckpointSection {
    fn default() -> Self {
        Self {
            every: 1000,
            keep: 3,
            layout: default_layout(),
        }
    }
}

/// Held-out episodes and how often they are evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationSection {
    /// The last this many episodes are held out of training (0: no validation).
    #[serde(default)]
    pub episodes: usize,
    /// Evaluate every this many steps (and at the end).
    #[serde(default = "thousand")]
    pub every: u64,
    /// Batches per evaluation (at the training batch size).
    #[serde(default = "four")]
    pub batches: usize,
}

impl Default for ValidationSection {
    fn default() -> Self {
        Self {
            episodes: 0,
            every: 1000,
            batches: 4,
        }
    }
}

/// Parts kept at their initial weights.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FreezeSection {
    /// The SigLIP tower.
    #[serde(default)]
    pub vision: bool,
    /// The whole VLM (SigLIP, projector, Gemma-2B): only the action expert and heads train.
    #[serde(default)]
    pub vlm: bool,
}

/// LoRA on every linear layer of the Gemma layers; everything else is frozen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoraSection {
    /// Rank on the VLM's Gemma (openpi: 16).
    pub vlm_rank: usize,
    /// Alpha on the VLM's Gemma (openpi: 16).
    pub vlm_alpha: f64,
    /// Rank on the action expert (openpi: 32).
    pub expert_rank: usize,
    /// Alpha on the action expert (openpi: 32).
    pub expert_alpha: f64,
}

fn default_mapping() -> String {
    "libero".into()
}
fn default_norm() -> String {
    "zscore".into()
}
fn default_layout() -> String {
    "lerobot".into()
}
fn yes() -> bool {
    true
}
fn one() -> usize {
    1
}
fn two() -> usize {
    2
}
fn three() -> usize {
    3
}
fn four() -> usize {
    4
}
fn ten() -> u64 {
    10
}
fn thousand() -> u64 {
    1000
}
fn beta1() -> f32 {
    0.9
}
fn beta2() -> f32 {
    0.95
}
fn eps() -> f32 {
    1e-8
}

/// The built-in recipes: name and TOML text (the files in `configs/`).
pub const BUILTIN: [(&str, &str); 4] = [
    ("tiny", include_str!("../../configs/train_tiny.toml")),
    ("pi0_libero", include_str!("../../configs/pi0_libero.toml")),
    (
        "pi0_libero_lerobot",
        include_str!("../../configs/pi0_libero_lerobot.toml"),
    ),
    (
        "pi0_libero_lora",
        include_str!("../../configs/pi0_libero_lora.toml"),
    ),
];

impl Recipe {
    /// Parses a recipe; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, TrainError> {
        let recipe: Recipe = toml::from_str(text).map_err(|e| TrainError::Recipe {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        recipe.validate().map_err(|message| TrainError::Recipe {
            origin: origin.to_string(),
            message,
        })?;
        Ok(recipe)
    }

    /// Loads `builtin:NAME` or a TOML file.
    pub fn load(spec: &str) -> Result<Self, TrainError> {
        if let Some(name) = spec.strip_prefix("builtin:") {
            let (_, text) =
                BUILTIN
                    .iter()
                    .find(|(n, _)| *n == name)
                    .ok_or_else(|| TrainError::Recipe {
                        origin: spec.to_string(),
                        message: format!(
                            "no built-in recipe `{name}` (there are: {})",
                            BUILTIN.map(|(n, _)| n).join(", ")
                        ),
                    })?;
            return Self::from_toml_str(text, spec);
        }
        let path = Path::new(spec);
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        Self::from_toml_str(&text, spec)
    }

    /// The recipe as TOML (stored in every checkpoint).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a recipe always serialises")
    }

    /// Checks values that parse but make no sense.
    pub fn validate(&self) -> Result<(), String> {
        let d = &self.data;
        if d.batch_size == 0 {
            return Err("data.batch_size must be at least 1".into());
        }
        let accum = self.train.grad_accum;
        if accum == 0 || d.batch_size % accum != 0 {
            return Err(format!(
                "train.grad_accum ({accum}) must divide data.batch_size ({})",
                d.batch_size
            ));
        }
        if pi0_data::frames::FeatureMapping::preset(&d.mapping).is_err() {
            return Err(format!(
                "data.mapping `{}`: expected libero or libero_openpi",
                d.mapping
            ));
        }
        if !["zscore", "quantile", "none"].contains(&d.normalization.as_str()) {
            return Err(format!(
                "data.normalization `{}`: expected zscore, quantile or none",
                d.normalization
            ));
        }
        if self
            .checkpoint
            .layout
            .replace('_', "-")
            .parse::<CheckpointLayout>()
            .is_err()
        {
            return Err(format!(
                "checkpoint.layout `{}`: expected lerobot, openpi or lerobot_legacy",
                self.checkpoint.layout
            ));
        }
        let s = &self.schedule;
        if !(s.peak_lr > 0.0 && s.peak_lr <= 1.0) || s.end_lr < 0.0 || s.end_lr > s.peak_lr {
            return Err("schedule: need 0 < peak_lr ≤ 1 and 0 ≤ end_lr ≤ peak_lr".into());
        }
        if s.decay_steps <= s.warmup_steps {
            return Err(format!(
                "schedule.decay_steps ({}) must exceed warmup_steps ({})",
                s.decay_steps, s.warmup_steps
            ));
        }
        if let Some(e) = self.train.ema_decay
            && !(0.0..1.0).contains(&e)
        {
            return Err(format!("train.ema_decay {e} must lie in [0, 1)"));
        }
        if self.checkpoint.every == 0 || self.checkpoint.keep == 0 || self.train.log_every == 0 {
            return Err("checkpoint.every, checkpoint.keep and train.log_every must be ≥ 1".into());
        }
        if self.validation.episodes > 0
            && (self.validation.every == 0 || self.validation.batches == 0)
        {
            return Err("validation.every and validation.batches must be ≥ 1".into());
        }
        if let Some(l) = &self.lora
            && (l.vlm_rank == 0 || l.expert_rank == 0)
        {
            return Err("lora ranks must be ≥ 1".into());
        }
        if self.model.preset.is_some() && self.model.config.is_some() {
            return Err("model: give either preset or config, not both".into());
        }
        Ok(())
    }

    /// The key layout of exported checkpoints (`lerobot_legacy` and `lerobot-legacy` alike).
    pub fn checkpoint_layout(&self) -> CheckpointLayout {
        self.checkpoint
            .layout
            .replace('_', "-")
            .parse()
            .expect("validated when the recipe was read")
    }

    /// Micro-batch size.
    pub fn micro_batch(&self) -> usize {
        self.data.batch_size / self.train.grad_accum
    }
}
