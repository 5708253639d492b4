//! The training loop: flow matching over LeRobot batches with Burn's AdamW, global-norm
//! clipping, openpi's schedule, gradient accumulation, EMA, validation and atomic checkpoints.
//!
//! Reading order: [`Trainer::prepare`] (everything checked before the first step) →
//! [`Trainer::run`] → [`Trainer::train_step`] → [`Trainer::save`].
//!
//! Determinism: batches are a pure function of (seed, micro-batch index) (see
//! `pi0_data::loader`), and the noise and flow time of every sample come from a generator seeded
//! with (seed, the sample's index in the run). A resumed run therefore sees exactly the inputs of an
//! uninterrupted one, and with the optimiser and EMA state restored bit-exactly its weights are
//! identical.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::tensor::{DType, Device, Tensor, TensorData};
use pi0_data::frames::{FeatureMapping, FrameStore};
use pi0_data::loader::{Batch, HostBatch, Loader, LoaderConfig, Normalization, mix};
use pi0_data::norm::{NormMode, NormStats, openpi_norm_stats_json, read_lerobot_stats};
use pi0_data::synthetic::SyntheticSpec;
use pi0_data::transforms::Augment;
use pi0_data::{LeRobotDataset, compute_stats};
use pi0_model::checkpoint::{load_checkpoint, load_checkpoint_config, save_checkpoint};
use pi0_model::tokenizer::word_level_tokenizer;
use pi0_model::{Pi0, Pi0Config, PromptTokenizer};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

use crate::adapt::{apply_freeze, apply_lora, count_trainable};
use crate::checkpoint::{
    TrainState, latest_checkpoint, read_train_state, save_checkpoint_dir, write_train_state,
};
use crate::clip::{clip_global_norm, global_norm, scale_grads};
use crate::ema::Ema;
use crate::error::TrainError;
use crate::metrics::{MetricsLog, Record};
use crate::param_ids::with_stable_ids;
use crate::recipe::Recipe;
use crate::schedule::warmup_cosine;

/// How a run is started from the command line.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Run folder: checkpoints, metrics, the generated dataset of `builtin:synthetic`.
    pub run_dir: PathBuf,
    /// Continue from the newest checkpoint in `run_dir`.
    pub resume: bool,
    /// Overrides `model.init`.
    pub init: Option<PathBuf>,
    /// Overrides `data.dataset`.
    pub dataset: Option<String>,
    /// Overrides `train.steps` (e.g. to extend a finished run).
    pub steps: Option<u64>,
    /// The (non-autodiff) device to train on.
    pub device: Device,
    /// Show a progress bar on a terminal.
    pub progress: bool,
}

/// Statistics of one optimiser step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Mean loss over the micro-batches.
    pub loss: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// Learning rate used.
    pub lr: f64,
}

/// Held-out frames evaluated at fixed noise and times.
struct Validation {
    loader: Loader,
    batches: usize,
}

/// A prepared run.
pub struct Trainer {
    /// The recipe in force.
    pub recipe: Recipe,
    /// The model being trained (on the autodiff device).
    pub model: Pi0,
    /// EMA weights, when the recipe has EMA.
    pub ema: Option<Ema>,
    /// Optimiser steps done.
    pub step: u64,
    /// Run folder.
    pub run_dir: PathBuf,
    optim: ModuleOptimizer,
    schedule: ModuleLrScheduler,
    loader: Arc<Loader>,
    validation: Option<Validation>,
    tokenizer: PromptTokenizer,
    tokenizer_json: String,
    norm_stats: BTreeMap<String, NormStats>,
    dataset: String,
    init: Option<PathBuf>,
    /// The autodiff device the model trains on.
    device: Device,
    /// The same device without autodiff, for validation.
    plain_device: Device,
    progress: bool,
}

const RNG_SCHEME: &str =
    "per sample: StdRng(mix(seed, sample_index)), sample_index = step × batch_size + i";

/// Noise `[b, h, a]` and flow times for `b` consecutive samples starting at sample `first` of
/// the run's sample stream, drawn on the host (so every backend sees the same values) from a
/// generator per sample: the same sample gets the same draw however the stream is cut into
/// micro-batches.
pub fn noise_and_times(
    config: &Pi0Config,
    seed: u64,
    first: u64,
    b: usize,
) -> (Vec<f32>, Vec<f32>) {
    let per = config.chunk_size * config.max_action_dim;
    let mut noise = Vec::with_capacity(b * per);
    let mut times = Vec::with_capacity(b);
    for i in 0..b as u64 {
        let mut rng = StdRng::seed_from_u64(mix(seed, first + i, 0));
        noise.extend((0..per).map(|_| -> f32 { StandardNormal.sample(&mut rng) }));
        times.extend(pi0_model::timestep::sample_flow_times(
            1,
            config.time_beta_alpha,
            config.time_beta_beta,
            config.time_scale,
            config.time_offset,
            &mut rng,
        ));
    }
    (noise, times)
}

/// The mean flow-matching loss of one micro-batch and its gradients per parameter (the
/// training path's backward pass; `model` lives on an autodiff device).
pub fn gradients(
    model: &Pi0,
    obs: &pi0_model::Observation,
    actions: Tensor<3>,
    noise: Tensor<3>,
    times: &[f32],
) -> (f32, GradientsParams) {
    let loss = model.forward_train(obs, actions, noise, times, None).loss();
    let value = loss.clone().into_scalar::<f32>();
    (value, GradientsParams::from_grads(loss.backward(), model))
}

fn io<T>(r: std::io::Result<T>, path: &Path) -> Result<T, TrainError> {
    r.map_err(|e| TrainError::io(path, e))
}

impl Trainer {
    /// Builds everything a run needs and checks recipe, dataset, model and checkpoints
    /// against each other before any step runs. Without a recipe a resumed run continues with
    /// its own, and a new run uses the built-in `tiny`.
    pub fn prepare(
        recipe: impl Into<Option<Recipe>>,
        opts: RunOptions,
    ) -> Result<Self, TrainError> {
        let recipe: Option<Recipe> = recipe.into();
        let ckpt_root = opts.run_dir.join("checkpoints");
        let resume_from = if opts.resume {
            latest_checkpoint(&ckpt_root)?
        } else {
            if latest_checkpoint(&ckpt_root)?.is_some() {
                return Err(TrainError::Mismatch(format!(
                    "{} already has checkpoints: pass --resume to continue it, or choose another run folder",
                    opts.run_dir.display()
                )));
            }
            None
        };
        let state = match &resume_from {
            Some((_, dir)) => Some(read_train_state(dir)?),
            None => None,
        };
        let mut recipe = match (&state, recipe) {
            (Some(s), given) => {
                let stored = Recipe::from_toml_str(&s.recipe, "the checkpoint's train_state.json")?;
                let mut given = given.unwrap_or_else(|| stored.clone());
                given.train.steps = stored.train.steps;
                if given != stored {
                    return Err(TrainError::Mismatch(format!(
                        "the recipe differs from the one {} was trained with (only train.steps may change on --resume)",
                        opts.run_dir.display()
                    )));
                }
                stored
            }
            (None, Some(given)) => given,
            (None, None) => Recipe::load("builtin:tiny")?,
        };
        if let Some(steps) = opts.steps {
            recipe.train.steps = steps;
        }
        let init = match &state {
            Some(s) => s.init.clone(),
            None => opts.init.clone().or(recipe.model.init.clone()),
        };
        let dataset = match &state {
            Some(s) => s.dataset.clone(),
            None => opts.dataset.clone().unwrap_or(recipe.data.dataset.clone()),
        };

        // The model config.
        let config = match (&resume_from, &recipe.model) {
            (Some((_, dir)), _) => load_checkpoint_config(dir)?.0,
            (None, m) if m.config.is_some() => {
                let path = m.config.as_ref().unwrap();
                let text = io(std::fs::read_to_string(path), path)?;
                Pi0Config::from_toml_str(&text, &path.display().to_string())?
            }
            (None, m) => match (&m.preset, &init) {
                (Some(p), _) => Pi0Config::preset(p).map_err(|e| TrainError::Recipe {
                    origin: "model.preset".into(),
                    message: e.to_string(),
                })?,
                (None, Some(dir)) => load_checkpoint_config(dir)?.0,
                (None, None) => Pi0Config::tiny(),
            },
        };

        // Data.
        let root = resolve_dataset(&dataset, &opts.run_dir, &config)?;
        let ds = LeRobotDataset::open(&root)?;
        let mapping =
            FeatureMapping::preset(&recipe.data.mapping)?.with_slots(config.num_cameras)?;
        let store = FrameStore::load(&ds, &mapping)?;
        if store.state_dim > config.max_state_dim || store.action_dim > config.max_action_dim {
            return Err(TrainError::Mismatch(format!(
                "dataset {}: state/action widths ({}, {}) exceed the model's max_state_dim/max_action_dim ({}, {})",
                root.display(),
                store.state_dim,
                store.action_dim,
                config.max_state_dim,
                config.max_action_dim
            )));
        }
        let episodes: Vec<i64> = store.episode_range.keys().copied().collect();
        let held = recipe.validation.episodes;
        if held >= episodes.len() {
            return Err(TrainError::Mismatch(format!(
                "validation.episodes = {held} leaves no training episodes (the dataset has {})",
                episodes.len()
            )));
        }
        let first_held = episodes[episodes.len() - held..].first().copied();
        let is_val = |e: i64| first_held.is_some_and(|f| e >= f);
        let (train_store, val_store) = (
            store.select_episodes(|e| !is_val(e)),
            store.select_episodes(is_val),
        );

        let norm_stats = dataset_norm_stats(&ds, &mapping)?;
        let normalization = match recipe.data.normalization.as_str() {
            "none" => None,
            mode => Some(Normalization {
                state: norm_stats["state"].clone(),
                actions: norm_stats["actions"].clone(),
                mode: if mode == "quantile" {
                    NormMode::Quantile
                } else {
                    NormMode::ZScore
                },
            }),
        };

        // Tokenizer.
        let (tokenizer, tokenizer_json) = build_tokenizer(
            &recipe,
            &ds,
            &config,
            init.as_deref(),
            resume_from.as_ref().map(|(_, d)| d.as_path()),
        )?;

        // Loaders.
        let micro = recipe.micro_batch();
        let mut lc = LoaderConfig::for_model(&config, micro, recipe.train.seed);
        lc.threads = recipe.data.threads;
        lc.delta_action_dims = recipe.data.delta_action_dims;
        lc.rotate_180 = recipe.data.rotate_180;
        lc.normalization = normalization;
        lc.augment = (0..config.num_cameras)
            .map(|slot| {
                recipe.data.augment.then_some(Augment {
                    crop_rotate: slot == 0,
                    color: true,
                })
            })
            .collect();
        let mut vc = lc.clone();
        vc.augment = vec![None; config.num_cameras];
        vc.seed = recipe.train.seed ^ 0x5A11_DA7E;
        let loader = Arc::new(Loader::new(Arc::new(train_store), lc)?);
        let validation = if held > 0 {
            Some(Validation {
                loader: Loader::new(Arc::new(val_store), vc)?,
                batches: recipe.validation.batches,
            })
        } else {
            None
        };

        // Model.
        let device = opts.device.clone().autodiff();
        device.seed(recipe.train.seed);
        let mut model = config.init(&device);
        if resume_from.is_none()
            && let Some(dir) = &init
        {
            let path = dir.join("model.safetensors");
            let layout = load_checkpoint(&mut model, &path, DType::F32)?;
            tracing::info!("initialised from {} ({layout} layout)", path.display());
        }
        model = apply_freeze(model, &recipe.freeze);
        if let Some(lora) = &recipe.lora {
            model = apply_lora(model, lora);
        }
        model = with_stable_ids(model);
        let mut optim = recipe.optim.adamw();
        let mut schedule = warmup_cosine(&recipe.schedule).map_err(|m| TrainError::Recipe {
            origin: recipe.name.clone(),
            message: format!("schedule: {m}"),
        })?;
        let mut ema = recipe.train.ema_decay.map(|d| Ema::new(&model, d));
        let mut step = 0;
        if let (Some((s, dir)), Some(st)) = (&resume_from, &state) {
            let bad =
                |what: &str, e: String| TrainError::checkpoint(&dir.join("state").join(what), e);
            model = model
                .try_load_file(dir.join("state/model.bpk"))
                .map_err(|e| bad("model.bpk", e.to_string()))?;
            optim = optim
                .load(dir.join("state/optimizer.bpk"))
                .map_err(|e| bad("optimizer.bpk", e.to_string()))?;
            if let Some(ema) = &mut ema {
                ema.model = ema
                    .model
                    .clone()
                    .try_load_file(dir.join("state/ema.bpk"))
                    .map_err(|e| bad("ema.bpk", e.to_string()))?;
            }
            if st.loader_step != s * recipe.train.grad_accum as u64 {
                return Err(TrainError::checkpoint(
                    dir,
                    "loader position does not match the step",
                ));
            }
            step = *s;
            for _ in 0..step {
                schedule.step();
            }
            tracing::info!("resuming {} at step {step}", dir.display());
        }
        let (trainable, total) = count_trainable(&model);
        tracing::info!(
            "recipe {}: {trainable} of {total} parameters train; {} training frames, {} held out",
            recipe.name,
            loader.epoch_len(),
            validation.as_ref().map_or(0, |v| v.loader.epoch_len())
        );
        Ok(Self {
            recipe,
            model,
            ema,
            step,
            run_dir: opts.run_dir,
            optim,
            schedule,
            loader,
            validation,
            tokenizer,
            tokenizer_json,
            norm_stats,
            dataset,
            init,
            device,
            plain_device: opts.device,
            progress: opts.progress,
        })
    }

    fn to_batch(&self, hb: &HostBatch) -> Result<Batch, TrainError> {
        let c = &self.model.config;
        Ok(hb.to_batch(
            &self.tokenizer,
            c.tokenizer_max_length,
            c.vision.image_size,
            &self.device,
        )?)
    }

    /// One optimiser step over `micro` batches (the loader's batches `step × accum …`).
    pub fn train_step(&mut self, micro: &[HostBatch]) -> Result<StepStats, TrainError> {
        let config = self.model.config.clone();
        let mut accumulator = GradientsAccumulator::<Pi0>::new();
        let mut loss_sum = 0.0f32;
        for (m, hb) in micro.iter().enumerate() {
            let batch = self.to_batch(hb)?;
            let b = hb.frames.len();
            let first = (self.step * micro.len() as u64 + m as u64) * b as u64;
            let (noise, times) = noise_and_times(&config, self.recipe.train.seed, first, b);
            let noise = Tensor::<3>::from_data(
                TensorData::new(noise, [b, config.chunk_size, config.max_action_dim]),
                &self.device,
            );
            let (loss, grads) = gradients(&self.model, &batch.obs, batch.actions, noise, &times);
            loss_sum += loss;
            accumulator.accumulate(&self.model, grads);
        }
        let loss = loss_sum / micro.len() as f32;
        let mut grads = accumulator.grads();
        if micro.len() > 1 {
            scale_grads(&self.model, &mut grads, 1.0 / micro.len() as f32);
        }
        let grad_norm = match self.recipe.optim.clip_norm {
            Some(max) => clip_global_norm(&self.model, &mut grads, max),
            None => global_norm(&self.model, &grads),
        };
        let step = self.step + 1;
        if !loss.is_finite() {
            return Err(TrainError::Diverged {
                step,
                what: "loss",
                value: loss,
            });
        }
        if !grad_norm.is_finite() {
            return Err(TrainError::Diverged {
                step,
                what: "gradient norm",
                value: grad_norm,
            });
        }
        let lr = self.schedule.step();
        let lr_base = lr.base();
        self.model = self.optim.step(lr, self.model.clone(), grads);
        if let Some(ema) = &mut self.ema {
            ema.update(&self.model);
        }
        self.step = step;
        Ok(StepStats {
            loss,
            grad_norm,
            lr: lr_base,
        })
    }

    /// The weights used for inference: EMA when enabled, LoRA merged, without autodiff.
    pub fn inference_model(&self) -> Pi0 {
        let m = match &self.ema {
            Some(e) => e.model.clone(),
            None => self.model.valid(),
        };
        if self.recipe.lora.is_some() {
            m.materialize()
        } else {
            m
        }
    }

    /// Mean loss at fixed noise/times and sampled-action MSE on the held-out episodes.
    pub fn validate(&self) -> Result<Option<(f64, f64)>, TrainError> {
        match &self.validation {
            Some(v) => self.evaluate(&v.loader, v.batches).map(Some),
            None => Ok(None),
        }
    }

    /// The training data loader.
    pub fn train_loader(&self) -> &Loader {
        &self.loader
    }

    /// Mean loss at fixed noise/times and sampled-action MSE (normalised, over the data's
    /// real action dims) of the inference weights on the first `batches` batches of `loader`.
    pub fn evaluate(&self, loader: &Loader, batches: usize) -> Result<(f64, f64), TrainError> {
        let model = self.inference_model();
        let c = &model.config;
        let device = self.plain_device.clone();
        let (mut loss_sum, mut mse_sum) = (0.0f64, 0.0f64);
        let real_dims = self.loader_action_dims();
        for i in 0..batches {
            let hb = loader.load_batch(i as u64)?;
            let batch = hb.to_batch(
                &self.tokenizer,
                c.tokenizer_max_length,
                c.vision.image_size,
                &device,
            )?;
            let b = hb.frames.len();
            let (noise, times) =
                noise_and_times(c, self.recipe.train.seed ^ 0xFA11, (i * b) as u64, b);
            let noise = Tensor::<3>::from_data(
                TensorData::new(noise, [b, c.chunk_size, c.max_action_dim]),
                &device,
            );
            loss_sum += model
                .compute_loss(&batch.obs, batch.actions.clone(), noise.clone(), &times)
                .into_scalar::<f32>() as f64;
            let sampled = model.sample_actions(&batch.obs, noise, None).actions;
            let diff = (sampled - batch.actions).slice([0..b, 0..c.chunk_size, 0..real_dims]);
            mse_sum += diff.square().mean().into_scalar::<f32>() as f64;
        }
        let n = batches as f64;
        Ok((loss_sum / n, mse_sum / n))
    }

    fn loader_action_dims(&self) -> usize {
        self.norm_stats["actions"].mean.len()
    }

    /// Writes a checkpoint of the current step (see [`crate::checkpoint`]).
    pub fn save(&self) -> Result<PathBuf, TrainError> {
        let root = self.run_dir.join("checkpoints");
        let layout = self.recipe.checkpoint_layout();
        save_checkpoint_dir(&root, self.step, self.recipe.checkpoint.keep, |dir| {
            let export = self.inference_model();
            save_checkpoint(&export, &dir.join("model.safetensors"), layout)?;
            let write =
                |name: &str, text: &str| io(std::fs::write(dir.join(name), text), &dir.join(name));
            write("pi0.toml", &export.config.to_toml_string())?;
            write("tokenizer.json", &self.tokenizer_json)?;
            write("norm_stats.json", &openpi_norm_stats_json(&self.norm_stats))?;
            let state = dir.join("state");
            let bad = |what: &str, e: String| TrainError::checkpoint(&state.join(what), e);
            self.model
                .clone()
                .save_file(state.join("model.bpk"))
                .map_err(|e| bad("model.bpk", e.to_string()))?;
            self.optim
                .save(state.join("optimizer.bpk"))
                .map_err(|e| bad("optimizer.bpk", e.to_string()))?;
            if let Some(ema) = &self.ema {
                ema.model
                    .clone()
                    .save_file(state.join("ema.bpk"))
                    .map_err(|e| bad("ema.bpk", e.to_string()))?;
            }
            write_train_state(
                dir,
                &TrainState {
                    step: self.step,
                    recipe: self.recipe.to_toml_string(),
                    dataset: self.dataset.clone(),
                    loader_step: self.step * self.recipe.train.grad_accum as u64,
                    rng: RNG_SCHEME.into(),
                    init: self.init.clone(),
                },
            )
        })
    }

    /// Trains until `train.steps`, logging, validating and checkpointing on the way.
    pub fn run(&mut self) -> Result<RunSummary, TrainError> {
        let total = self.recipe.train.steps;
        let accum = self.recipe.train.grad_accum as u64;
        io(std::fs::create_dir_all(&self.run_dir), &self.run_dir)?;
        let mut log = MetricsLog::open(&self.run_dir.join("metrics.jsonl"), self.step)?;
        let bar = progress_bar(total, self.step, self.progress);
        let stream = self.loader.clone().stream(self.step * accum);
        let start = Instant::now();
        let start_step = self.step;
        let (mut window_loss, mut window_norm, mut window_n) = (0.0f64, 0.0f64, 0u64);
        let mut window_start = Instant::now();
        let mut last = None;
        let mut saved_at = None;
        if self.step == 0
            && let Some((loss, mse)) = self.validate()?
        {
            bar.suspend(|| {
                tracing::info!(
                    "before training: validation loss {loss:.4}, sampled-action MSE {mse:.4}"
                )
            });
            log.write(&Record::Val {
                step: 0,
                loss,
                action_mse: mse,
            })?;
        }
        while self.step < total {
            let mut micro = Vec::with_capacity(accum as usize);
            for _ in 0..accum {
                let hb = stream
                    .recv()
                    .map_err(|_| TrainError::Mismatch("the data loader stopped".into()))??;
                micro.push(hb);
            }
            let s = self.train_step(&micro)?;
            last = Some(s);
            window_loss += s.loss as f64;
            window_norm += s.grad_norm as f64;
            window_n += 1;
            bar.set_position(self.step);
            bar.set_message(format!(
                "loss {:.4}  lr {:.2e}  |g| {:.3}",
                s.loss, s.lr, s.grad_norm
            ));
            if self.step % self.recipe.train.log_every == 0 || self.step == total {
                let secs = window_start.elapsed().as_secs_f64();
                let rec = Record::Train {
                    step: self.step,
                    loss: window_loss / window_n as f64,
                    lr: s.lr,
                    grad_norm: window_norm / window_n as f64,
                    steps_per_s: window_n as f64 / secs.max(1e-9),
                    elapsed_s: start.elapsed().as_secs_f64(),
                };
                if bar.is_hidden() {
                    tracing::info!(
                        "step {}/{total}  loss {:.4}  lr {:.2e}  |g| {:.3}  {:.2} steps/s",
                        self.step,
                        window_loss / window_n as f64,
                        s.lr,
                        window_norm / window_n as f64,
                        window_n as f64 / secs.max(1e-9)
                    );
                }
                log.write(&rec)?;
                (window_loss, window_norm, window_n) = (0.0, 0.0, 0);
                window_start = Instant::now();
            }
            let v = &self.recipe.validation;
            if v.episodes > 0
                && (self.step % v.every == 0 || self.step == total)
                && let Some((loss, mse)) = self.validate()?
            {
                bar.suspend(|| {
                    tracing::info!(
                        "step {}: validation loss {loss:.4}, sampled-action MSE {mse:.4}",
                        self.step
                    )
                });
                log.write(&Record::Val {
                    step: self.step,
                    loss,
                    action_mse: mse,
                })?;
            }
            if self.step % self.recipe.checkpoint.every == 0 || self.step == total {
                let dir = self.save()?;
                saved_at = Some(dir.clone());
                bar.suspend(|| tracing::info!("saved {}", dir.display()));
            }
        }
        bar.finish_and_clear();
        let secs = start.elapsed().as_secs_f64();
        Ok(RunSummary {
            steps: self.step - start_step,
            seconds: secs,
            last,
            checkpoint: saved_at,
        })
    }
}

/// What a call of [`Trainer::run`] did.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Steps run in this call.
    pub steps: u64,
    /// Wall time.
    pub seconds: f64,
    /// The last step's statistics.
    pub last: Option<StepStats>,
    /// The last checkpoint written.
    pub checkpoint: Option<PathBuf>,
}

fn progress_bar(total: u64, at: u64, visible: bool) -> indicatif::ProgressBar {
    let bar = if visible {
        indicatif::ProgressBar::new(total)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} {per_sec} ETA {eta}  {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_position(at);
    bar.reset_eta();
    bar
}

/// The dataset folder: a path, or `builtin:synthetic` generated once into the run folder at
/// the model's image size.
fn resolve_dataset(spec: &str, run_dir: &Path, config: &Pi0Config) -> Result<PathBuf, TrainError> {
    if spec == "builtin:synthetic" {
        let root = run_dir.join("dataset");
        if !root.exists() {
            io(std::fs::create_dir_all(run_dir), run_dir)?;
            let s = SyntheticSpec {
                image_side: config.vision.image_size,
                ..Default::default()
            };
            pi0_data::writer::write_v30(&root, &s.dataset_spec(), &s.episodes())?;
            tracing::info!("wrote the synthetic dataset to {}", root.display());
        }
        return Ok(root);
    }
    if spec.starts_with("builtin:") {
        return Err(TrainError::Recipe {
            origin: "data.dataset".into(),
            message: format!("unknown built-in dataset `{spec}` (there is: builtin:synthetic)"),
        });
    }
    let root = PathBuf::from(spec);
    if !root.join("meta/info.json").exists() {
        return Err(TrainError::Mismatch(format!(
            "dataset {}: no meta/info.json (expected a LeRobot dataset folder)",
            root.display()
        )));
    }
    Ok(root)
}

/// State and action statistics: the dataset's `meta/stats.json` when it has them, else
/// computed as LeRobot computes them.
fn dataset_norm_stats(
    ds: &LeRobotDataset,
    mapping: &FeatureMapping,
) -> Result<BTreeMap<String, NormStats>, TrainError> {
    let path = ds.root.join("meta/stats.json");
    let from_file = if path.exists() {
        Some(read_lerobot_stats(&path)?)
    } else {
        None
    };
    let pick = |file: &Option<BTreeMap<String, NormStats>>| {
        let f = file.as_ref()?;
        Some((
            f.get(&mapping.state)?.clone(),
            f.get(&mapping.actions)?.clone(),
        ))
    };
    let (state, actions) = match pick(&from_file) {
        Some(sa) => sa,
        None => {
            let s = compute_stats(ds)?;
            let get = |k: &str| {
                s.get(k)
                    .map(|v| NormStats::from_stats(&v.0))
                    .ok_or_else(|| {
                        TrainError::Mismatch(format!(
                            "dataset {}: no statistics for `{k}`",
                            ds.root.display()
                        ))
                    })
            };
            (get(&mapping.state)?, get(&mapping.actions)?)
        }
    };
    Ok(BTreeMap::from([
        ("state".to_string(), state),
        ("actions".to_string(), actions),
    ]))
}

fn build_tokenizer(
    recipe: &Recipe,
    ds: &LeRobotDataset,
    config: &Pi0Config,
    init: Option<&Path>,
    resume: Option<&Path>,
) -> Result<(PromptTokenizer, String), TrainError> {
    let len = config.tokenizer_max_length;
    let from_file = |path: &Path| -> Result<(PromptTokenizer, String), TrainError> {
        let tok = PromptTokenizer::from_file(path, len)?;
        let json = io(std::fs::read_to_string(path), path)?;
        Ok((tok, json))
    };
    if let Some(dir) = resume {
        return from_file(&dir.join("tokenizer.json"));
    }
    let choice = recipe.data.tokenizer.clone().unwrap_or_else(|| match init {
        Some(d) if d.join("tokenizer.json").exists() => "init".into(),
        _ => "words".into(),
    });
    match choice.as_str() {
        "words" => {
            let cleaned: Vec<String> = ds.tasks.iter().map(|t| PromptTokenizer::clean(t)).collect();
            let mut words: Vec<&str> = cleaned
                .iter()
                .flat_map(|t| t.split(' '))
                .filter(|w| !w.is_empty())
                .collect();
            words.sort();
            words.dedup();
            if words.len() + 5 > config.vlm.vocab_size {
                return Err(TrainError::Mismatch(format!(
                    "the dataset's tasks have {} distinct words, more than the model's vocabulary ({}) holds",
                    words.len(),
                    config.vlm.vocab_size
                )));
            }
            let tok = word_level_tokenizer(&words)?;
            let json = tok
                .to_string(false)
                .map_err(|e| pi0_model::ModelError::Tokenizer(e.to_string()))?;
            Ok((PromptTokenizer::new(tok, 2, len), json))
        }
        "init" => {
            let dir = init.ok_or_else(|| TrainError::Recipe {
                origin: "data.tokenizer".into(),
                message: "`init` needs an initial checkpoint (--init DIR)".into(),
            })?;
            from_file(&dir.join("tokenizer.json"))
        }
        path => from_file(Path::new(path)),
    }
}
