//! Capturing text latents: the prefix pass (the one that fills the KV cache) with a hook that
//! sums, in f32, the residual stream entering each VLM layer over the chosen positions, one
//! batch at a time, so that any number of frames streams through in constant memory.

use std::path::Path;
use std::sync::Arc;

use burn::tensor::{DType, Device, Tensor};
use pi0_data::LeRobotDataset;
use pi0_data::frames::{FeatureMapping, FrameStore};
use pi0_data::loader::{Loader, LoaderConfig};
use pi0_model::{LayerHook, Observation, Pi0, PromptTokenizer, Stream};

use crate::error::SteerError;
use crate::latent::{LatentMeta, TextLatent, config_hash};

/// Sums the prefix stream at each layer input `0..depth` over batch and frames.
pub struct CaptureHook {
    /// First position summed.
    pub offset: usize,
    /// Positions summed.
    pub len: usize,
    /// Per layer: `[1, len, width]` in f32.
    pub sums: Vec<Option<Tensor<3>>>,
    /// Frames seen.
    pub count: usize,
    depth: usize,
}

impl CaptureHook {
    /// Captures positions `offset..offset+len` of a model with `depth` VLM layers.
    pub fn new(offset: usize, len: usize, depth: usize) -> Self {
        Self {
            offset,
            len,
            sums: vec![None; depth],
            count: 0,
            depth,
        }
    }

    /// The text slots of `model`: every text token position after the cameras.
    pub fn text_slots(model: &Pi0) -> Self {
        let c = &model.config;
        Self::new(text_offset(model), c.tokenizer_max_length, c.vlm.depth)
    }

    /// Every prefix position.
    pub fn all_positions(model: &Pi0) -> Self {
        let c = &model.config;
        Self::new(0, text_offset(model) + c.tokenizer_max_length, c.vlm.depth)
    }

    /// Runs the prefix pass of `obs` and adds its states to the sums.
    pub fn add_batch(&mut self, model: &Pi0, obs: &Observation) {
        let _ = model.prefill(obs, Some(self as &mut dyn LayerHook));
        self.count += obs.batch_size();
    }

    /// The mean so far, as host rows.
    pub fn mean(&self) -> Vec<Vec<f32>> {
        self.sums
            .iter()
            .map(|s| {
                let s = s.clone().expect("at least one batch was captured");
                (s / self.count as f32)
                    .into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .expect("f32 data")
            })
            .collect()
    }
}

impl LayerHook for CaptureHook {
    fn layer_input(&mut self, stream: Stream, layer: usize, hidden: Tensor<3>) -> Tensor<3> {
        if stream == Stream::Prefix && layer < self.depth {
            let [b, _, w] = hidden.dims();
            let part = hidden
                .clone()
                .slice([0..b, self.offset..self.offset + self.len, 0..w])
                .cast(DType::F32)
                .sum_dim(0);
            let slot = &mut self.sums[layer];
            *slot = Some(match slot.take() {
                Some(acc) => acc + part,
                None => part,
            });
        }
        hidden
    }
}

/// First prefix position of the text tokens (after every camera's image tokens).
pub fn text_offset(model: &Pi0) -> usize {
    let c = &model.config;
    c.num_cameras * c.vision.tokens_per_image()
}

/// Which frames a latent averages: the first `episodes` episodes of `task` (by episode
/// index) and frames `frames.0..frames.1` of each (the paper: 20 episodes, frames 0–119).
#[derive(Debug, Clone)]
pub struct CollectSpec {
    /// The task string, exactly as in the dataset.
    pub task: String,
    /// How many episodes of the task.
    pub episodes: usize,
    /// Frame range within each episode.
    pub frames: (usize, usize),
    /// Frames per prefix pass.
    pub batch_size: usize,
    /// Store every prefix position instead of the text slots only.
    pub all_positions: bool,
}

/// Collects the text latent of `spec.task` from the dataset at `root`.
pub fn collect_latent(
    model: &Pi0,
    tokenizer: &PromptTokenizer,
    root: &Path,
    mapping: &FeatureMapping,
    spec: &CollectSpec,
    device: &Device,
) -> Result<TextLatent, SteerError> {
    let c = &model.config;
    let ds = LeRobotDataset::open(root)?;
    if !ds.tasks.iter().any(|t| t == &spec.task) {
        return Err(SteerError::Config(format!(
            "dataset {} has no task {:?} (it has: {})",
            root.display(),
            spec.task,
            ds.tasks.join(" | ")
        )));
    }
    let store = FrameStore::load(&ds, mapping)?;
    let mut episodes: Vec<i64> = store
        .episode_range
        .iter()
        .filter(|(_, (start, _))| store.task[*start] == spec.task)
        .map(|(e, _)| *e)
        .collect();
    episodes.truncate(spec.episodes);
    let mut frames = Vec::new();
    for e in &episodes {
        let (start, len) = store.episode_range[e];
        for f in spec.frames.0..spec.frames.1.min(len) {
            frames.push(start + f);
        }
    }
    if frames.is_empty() {
        return Err(SteerError::Config(format!(
            "no frames of {:?} in range {}..{}",
            spec.task, spec.frames.0, spec.frames.1
        )));
    }
    let mut lc = LoaderConfig::for_model(c, spec.batch_size.max(1), 0);
    lc.augment = vec![None; mapping.cameras.len()];
    let loader = Loader::new(Arc::new(store), lc)?;
    let mut hook = if spec.all_positions {
        CaptureHook::all_positions(model)
    } else {
        CaptureHook::text_slots(model)
    };
    for (i, chunk) in frames.chunks(spec.batch_size.max(1)).enumerate() {
        let hb = loader.load_frames(i as u64, chunk)?;
        let batch = hb.to_batch(
            tokenizer,
            c.tokenizer_max_length,
            c.vision.image_size,
            device,
        )?;
        hook.add_batch(model, &batch.obs);
    }
    let prompt = tokenizer.encode(&spec.task)?;
    let real = prompt.mask.iter().filter(|m| **m).count();
    Ok(TextLatent {
        values: hook.mean(),
        slots: hook.len,
        width: c.vlm.width,
        meta: LatentMeta {
            config_hash: config_hash(c),
            dataset: root.display().to_string(),
            task: spec.task.clone(),
            episodes,
            frames: [spec.frames.0, spec.frames.1],
            count: hook.count,
            prompt_ids: prompt.ids[..real].to_vec(),
            offset: hook.offset,
        },
    })
}
