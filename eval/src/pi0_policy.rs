//! π0 as a LIBERO policy: the observation made into the model's input the way openpi's LIBERO
//! client does it (images rotated 180° from robosuite's raw array, resized with padding; the 8-d
//! state normalised; the prompt tokenised), an action chunk sampled — optionally steered — and
//! mapped back to 7-d LIBERO actions (unnormalised, delta dims made absolute again).

use std::path::Path;

use burn::tensor::{Bool, DType, Device, Int, Tensor, TensorData};
use pi0_data::norm::{NormMode, NormStats, read_openpi_norm_stats};
use pi0_model::checkpoint::load_pretrained;
use pi0_model::observation::Observation as ModelObs;
use pi0_model::preprocess::image_to_tensor;
use pi0_model::{Pi0, PromptTokenizer};
use pi0_steer::{Intervention, Steerer};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use crate::camera::to_policy_view;
use crate::env::{LiberoEnv, Observation};
use crate::error::SimError;
use crate::policy::{Action, EpisodeInfo, Policy};

/// How a checkpoint's inputs and outputs were transformed in training.
#[derive(Clone, Debug)]
pub struct Pi0Transforms {
    /// Normalisation of state and actions (`None`: raw values).
    pub norm: Option<(NormStats, NormStats, NormMode)>,
    /// Actions were stored relative to the state on these leading dims (openpi's pi0_libero: 6).
    pub delta_action_dims: usize,
}

/// A π0 checkpoint driving the robot.
pub struct Pi0Policy {
    model: Pi0,
    tokenizer: PromptTokenizer,
    transforms: Pi0Transforms,
    /// Steerers by the (suite, task index) they serve; `None` serves every task.
    steerers: std::collections::HashMap<Option<(String, usize)>, Steerer>,
    /// The key of `steerers` for the current episode.
    active: Option<(String, usize)>,
    device: Device,
    prompt: String,
    rng: rand::rngs::StdRng,
    label: String,
}

impl Pi0Policy {
    /// Loads `dir` (model.safetensors, pi0.toml/config.json, tokenizer.json, norm_stats.json;
    /// the training recipe in train_state.json, when present, gives the normalisation mode and
    /// delta dims, else z-score and `default_delta_dims`).
    pub fn load(
        dir: &Path,
        device: &Device,
        dtype: DType,
        default_delta_dims: usize,
    ) -> Result<Self, SimError> {
        let err = |e: String| SimError::Policy(format!("{}: {e}", dir.display()));
        let (model, _) =
            load_pretrained(dir, device, DType::F32).map_err(|e| err(e.to_string()))?;
        let model = model.with_dtype(dtype);
        let c = &model.config;
        let tokenizer =
            PromptTokenizer::from_file(&dir.join("tokenizer.json"), c.tokenizer_max_length)
                .map_err(|e| err(e.to_string()))?;
        let (mode, delta) =
            recipe_transforms(dir).unwrap_or((Some(NormMode::ZScore), default_delta_dims));
        let norm = match mode {
            None => None,
            Some(mode) => {
                let path = dir.join("norm_stats.json");
                let stats = read_openpi_norm_stats(&path).map_err(|e| err(e.to_string()))?;
                let get = |k: &str| {
                    stats
                        .get(k)
                        .cloned()
                        .ok_or_else(|| err(format!("norm_stats.json has no `{k}`")))
                };
                Some((get("state")?, get("actions")?, mode))
            }
        };
        Ok(Pi0Policy {
            label: format!("pi0:{}", dir.display()),
            model,
            tokenizer,
            transforms: Pi0Transforms {
                norm,
                delta_action_dims: delta,
            },
            steerers: Default::default(),
            active: None,
            device: device.clone(),
            prompt: String::new(),
            rng: rand::rngs::StdRng::seed_from_u64(0),
        })
    }

    /// Applies `intervention` on every inference call.
    pub fn with_steering(mut self, intervention: Intervention) -> Result<Self, SimError> {
        let steerer = Steerer::new(&self.model, intervention, PromptTokenizer::PALIGEMMA_BOS)
            .map_err(|e| SimError::Policy(e.to_string()))?;
        self.steerers = [(None, steerer)].into();
        self.label += "+steer";
        Ok(self)
    }

    /// Applies a different intervention per task, `(suite, task index) → intervention`;
    /// tasks not named run unsteered (this replaces [`Self::with_steering`]). Every latent is
    /// loaded and checked here.
    pub fn with_steering_per_task(
        mut self,
        plan: impl IntoIterator<Item = ((String, usize), Intervention)>,
    ) -> Result<Self, SimError> {
        for (key, intervention) in plan {
            let steerer =
                Steerer::new(&self.model, intervention, PromptTokenizer::PALIGEMMA_BOS)
                    .map_err(|e| SimError::Policy(format!("{} task {}: {e}", key.0, key.1)))?;
            self.steerers.insert(Some(key), steerer);
        }
        self.steerers.remove(&None);
        self.label += "+steer";
        Ok(self)
    }

    /// The model.
    pub fn model(&self) -> &Pi0 {
        &self.model
    }

    fn model_input(&self, obs: &Observation) -> Result<ModelObs, SimError> {
        let c = &self.model.config;
        let d = &self.device;
        let side = c.vision.image_size as u32;
        let mut images = Vec::new();
        let mut masks = Vec::new();
        for slot in 0..c.num_cameras {
            match obs.images.get(slot) {
                Some(img) => {
                    images.push(image_to_tensor(&to_policy_view(img), side, d).unsqueeze::<4>());
                    masks.push(true);
                }
                None => {
                    images.push(Tensor::<4>::full(
                        [1, 3, side as usize, side as usize],
                        -1.0,
                        d,
                    ));
                    masks.push(false);
                }
            }
        }
        let mut state: Vec<f32> = obs.state.iter().map(|v| *v as f32).collect();
        if let Some((s, _, mode)) = &self.transforms.norm {
            let n = s.mean.len().min(state.len());
            s.normalize(&mut state[..n], *mode);
        }
        state.resize(c.max_state_dim, 0.0);
        let p = self
            .tokenizer
            .encode(&self.prompt)
            .map_err(|e| SimError::Policy(e.to_string()))?;
        let l = c.tokenizer_max_length;
        let ids: Vec<i64> = p.ids.iter().map(|x| *x as i64).collect();
        Ok(ModelObs {
            images,
            image_masks: masks
                .into_iter()
                .map(|m| Tensor::<1, Bool>::full([1], m, d))
                .collect(),
            tokens: Tensor::<2, Int>::from_data(TensorData::new(ids, [1, l]), d),
            token_mask: Tensor::<2, Bool>::from_data(TensorData::new(p.mask, [1, l]), d),
            state: Tensor::<2>::from_data(TensorData::new(state, [1, c.max_state_dim]), d),
        })
    }
}

/// The recipe's normalisation and delta dims from `train_state.json`, if the checkpoint has one.
fn recipe_transforms(dir: &Path) -> Option<(Option<NormMode>, usize)> {
    let v = pi0_model::checkpoint::read_json(&dir.join("train_state.json")).ok()?;
    let recipe: toml::Value = toml::from_str(v.get("recipe")?.as_str()?).ok()?;
    let data = recipe.get("data")?;
    let mode = match data
        .get("normalization")
        .and_then(|x| x.as_str())
        .unwrap_or("zscore")
    {
        "none" => None,
        "quantile" => Some(NormMode::Quantile),
        _ => Some(NormMode::ZScore),
    };
    let delta = data
        .get("delta_action_dims")
        .and_then(|x| x.as_integer())
        .unwrap_or(0) as usize;
    Some((mode, delta))
}

impl Policy for Pi0Policy {
    fn name(&self) -> String {
        self.label.clone()
    }

    fn reset(&mut self, episode: &EpisodeInfo) -> Result<(), SimError> {
        self.prompt = episode.prompt.clone();
        self.rng = rand::rngs::StdRng::seed_from_u64(episode.seed);
        let key = Some((episode.suite.clone(), episode.task_index));
        self.active = if self.steerers.contains_key(&key) {
            key
        } else {
            None
        };
        if let Some(s) = self.steerers.get_mut(&self.active) {
            s.reset();
        }
        Ok(())
    }

    fn act(&mut self, obs: &Observation, env: &LiberoEnv) -> Result<Vec<Action>, SimError> {
        let c = &self.model.config;
        let input = self.model_input(obs)?;
        let (h, a) = (c.chunk_size, c.max_action_dim);
        // Noise from the policy's own generator: reproducible per episode, whatever the thread.
        let noise: Vec<f32> = (0..h * a)
            .map(|_| StandardNormal.sample(&mut self.rng))
            .collect();
        let noise = Tensor::<3>::from_data(TensorData::new(noise, [1, h, a]), &self.device);
        let out = match self.steerers.get_mut(&self.active) {
            Some(s) => s.sample(&self.model, &input, noise, env.steps()),
            None => self.model.sample_actions(&input, noise, None),
        };
        let values = pi0_model::tensor_io::to_vec(out.actions.cast(DType::F32));
        let mut chunk = Vec::with_capacity(h);
        for t in 0..h {
            let mut row: Vec<f32> = values[t * a..t * a + 7].to_vec();
            if let Some((_, s, mode)) = &self.transforms.norm {
                let n = s.mean.len().min(7);
                s.unnormalize(&mut row[..n], *mode);
            }
            for j in 0..self.transforms.delta_action_dims.min(6) {
                row[j] += obs.state[j] as f32;
            }
            if row.iter().any(|v| !v.is_finite()) {
                return Err(SimError::Policy(format!(
                    "non-finite action at chunk step {t}"
                )));
            }
            chunk.push(std::array::from_fn(|k| row[k] as f64));
        }
        Ok(chunk)
    }
}
