//! The training loader: shuffled, seeded, epoch-exact batches of π0 inputs, decoded on
//! several threads and prefetched, resumable from any step.
//!
//! Frames are visited in one random permutation per epoch (seeded by `seed` and the epoch);
//! the epochs are laid end to end and step `s` takes positions `s·B .. (s+1)·B` of that
//! stream, so every frame appears exactly once per epoch and a run restarted at step `s`
//! sees exactly the batches it would have seen. Every random draw of a sample (augmentation)
//! is seeded by `(seed, step, position in batch)`, so a batch is the same whatever the
//! thread count.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use pi0_model::{Observation, PromptTokenizer};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;

use crate::error::DataError;
use crate::frames::FrameStore;
use crate::norm::{NormMode, NormStats};
use crate::transforms::{Augment, prepare_image};

/// Normalisation applied to state and actions (after delta actions, before padding).
#[derive(Debug, Clone)]
pub struct Normalization {
    /// State statistics.
    pub state: NormStats,
    /// Action statistics.
    pub actions: NormStats,
    /// z-score or quantile.
    pub mode: NormMode,
}

/// How batches are made.
#[derive(Debug, Clone)]
pub struct LoaderConfig {
    /// Samples per batch.
    pub batch_size: usize,
    /// Shuffle and augmentation seed.
    pub seed: u64,
    /// Action chunk length.
    pub horizon: usize,
    /// Square image side of the model.
    pub image_size: u32,
    /// State is zero-padded to this width.
    pub state_dim: usize,
    /// Actions are zero-padded to this width.
    pub action_dim: usize,
    /// Decode threads per batch.
    pub threads: usize,
    /// Batches prepared ahead by [`Loader::stream`].
    pub prefetch: usize,
    /// Per camera slot: augmentations, or `None` for none (evaluation).
    pub augment: Vec<Option<Augment>>,
    /// `actions[:d] -= state[:d]` (openpi's delta actions for LIBERO dims 0–5).
    pub delta_action_dims: Option<usize>,
    /// Rotate every image by 180° (`img[::-1, ::-1]`), for data recorded upside down
    /// relative to what the model is trained on.
    pub rotate_180: bool,
    /// Normalisation, if any.
    pub normalization: Option<Normalization>,
}

impl LoaderConfig {
    /// openpi's `pi0_libero` data settings for the three camera slots (agent view, wrist,
    /// missing): crop + rotation + colour jitter on the agent view, colour jitter on the
    /// wrist, 50-step chunks at 224 px, padded to 32; delta actions on dims 0–5 when `delta`.
    pub fn pi0_libero(batch_size: usize, seed: u64, delta: bool) -> Self {
        Self {
            batch_size,
            seed,
            horizon: 50,
            image_size: 224,
            state_dim: 32,
            action_dim: 32,
            threads: 2,
            prefetch: 2,
            augment: vec![
                Some(Augment {
                    crop_rotate: true,
                    color: true,
                }),
                Some(Augment {
                    crop_rotate: false,
                    color: true,
                }),
                None,
            ],
            delta_action_dims: delta.then_some(6),
            rotate_180: false,
            normalization: None,
        }
    }
}

impl LoaderConfig {
    /// [`LoaderConfig::pi0_libero`] shaped for `model`: its chunk length, image side and padded
    /// state/action widths.
    pub fn for_model(model: &pi0_model::Pi0Config, batch_size: usize, seed: u64) -> Self {
        Self {
            horizon: model.chunk_size,
            image_size: model.vision.image_size as u32,
            state_dim: model.max_state_dim,
            action_dim: model.max_action_dim,
            ..Self::pi0_libero(batch_size, seed, false)
        }
    }
}

/// One batch on the host, in the model's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct HostBatch {
    /// The step this batch belongs to.
    pub step: u64,
    /// Global frame indices of the samples.
    pub frames: Vec<usize>,
    /// Per camera slot: `[B, 3, S, S]` in `[-1, 1]` (all −1 for a missing camera).
    pub images: Vec<Vec<f32>>,
    /// Per camera slot: whether it is present.
    pub image_present: Vec<bool>,
    /// `[B, state_dim]`.
    pub state: Vec<f32>,
    /// `[B, horizon, action_dim]`.
    pub actions: Vec<f32>,
    /// `[B, horizon]`: true where the chunk ran past the episode end.
    pub action_pad: Vec<bool>,
    /// Task string per sample.
    pub prompts: Vec<String>,
}

/// Batches as Burn tensors.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Model inputs.
    pub obs: Observation,
    /// `[B, horizon, action_dim]`.
    pub actions: Tensor<3>,
    /// `[B, horizon]`.
    pub action_pad: Tensor<2, Bool>,
}

impl HostBatch {
    /// Tokenises the prompts and moves everything to `device`.
    pub fn to_batch(
        &self,
        tokenizer: &PromptTokenizer,
        token_len: usize,
        side: usize,
        device: &Device,
    ) -> Result<Batch, pi0_model::ModelError> {
        let b = self.frames.len();
        let mut ids = Vec::with_capacity(b * token_len);
        let mut mask = Vec::with_capacity(b * token_len);
        for p in &self.prompts {
            let t = tokenizer.encode(p)?;
            ids.extend(t.ids.iter().map(|x| *x as i64));
            mask.extend(t.mask);
        }
        let state_dim = self.state.len() / b;
        let horizon = self.action_pad.len() / b;
        let action_dim = self.actions.len() / (b * horizon);
        Ok(Batch {
            obs: Observation {
                images: self
                    .images
                    .iter()
                    .map(|img| {
                        Tensor::from_data(TensorData::new(img.clone(), [b, 3, side, side]), device)
                    })
                    .collect(),
                image_masks: self
                    .image_present
                    .iter()
                    .map(|p| Tensor::<1, Bool>::full([b], *p, device))
                    .collect(),
                tokens: Tensor::<2, Int>::from_data(TensorData::new(ids, [b, token_len]), device),
                token_mask: Tensor::<2, Bool>::from_data(
                    TensorData::new(mask, [b, token_len]),
                    device,
                ),
                state: Tensor::from_data(
                    TensorData::new(self.state.clone(), [b, state_dim]),
                    device,
                ),
            },
            actions: Tensor::from_data(
                TensorData::new(self.actions.clone(), [b, horizon, action_dim]),
                device,
            ),
            action_pad: Tensor::from_data(
                TensorData::new(self.action_pad.clone(), [b, horizon]),
                device,
            ),
        })
    }
}

/// Makes batches from a [`FrameStore`].
#[derive(Debug)]
pub struct Loader {
    store: Arc<FrameStore>,
    config: LoaderConfig,
}

/// SplitMix64-style mixing of a seed with two counters: the seed of one independent draw.
pub fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut z =
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Loader {
    /// Checks the config against the store.
    pub fn new(store: Arc<FrameStore>, config: LoaderConfig) -> Result<Self, DataError> {
        let bad = |m: String| Err(DataError::Unsupported(format!("loader: {m}")));
        if store.is_empty() || config.batch_size == 0 {
            return bad("empty dataset or batch size 0".into());
        }
        if store.state_dim > config.state_dim || store.action_dim > config.action_dim {
            return bad(format!(
                "the dataset's state/action widths ({}, {}) exceed the model's ({}, {})",
                store.state_dim, store.action_dim, config.state_dim, config.action_dim
            ));
        }
        if config.augment.len() != store.images.len() {
            return bad(format!(
                "{} augmentation entries for {} camera slots",
                config.augment.len(),
                store.images.len()
            ));
        }
        Ok(Self { store, config })
    }

    /// Frames per epoch.
    pub fn epoch_len(&self) -> usize {
        self.store.len()
    }

    /// The frame order of `epoch`.
    pub fn epoch_order(&self, epoch: u64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.store.len()).collect();
        order.shuffle(&mut StdRng::seed_from_u64(mix(self.config.seed, epoch, 0)));
        order
    }

    /// Global frames of the batch at `step`.
    pub fn batch_frames(&self, step: u64) -> Vec<usize> {
        let n = self.store.len() as u64;
        let b = self.config.batch_size as u64;
        let mut out = Vec::with_capacity(b as usize);
        let mut cached: Option<(u64, Vec<usize>)> = None;
        for pos in step * b..(step + 1) * b {
            let (epoch, i) = (pos / n, (pos % n) as usize);
            if cached.as_ref().is_none_or(|(e, _)| *e != epoch) {
                cached = Some((epoch, self.epoch_order(epoch)));
            }
            out.push(cached.as_ref().unwrap().1[i]);
        }
        out
    }

    fn sample(&self, step: u64, slot: usize, frame: usize) -> Result<SampleOut, DataError> {
        let s = &self.store;
        let c = &self.config;
        // Seeded by the sample's position in the stream of samples, so that the same sample
        // gets the same augmentation however the stream is cut into batches.
        let position = step * c.batch_size as u64 + slot as u64;
        let mut rng = StdRng::seed_from_u64(mix(c.seed, position + 1, 1));
        let mut images = Vec::with_capacity(s.images.len());
        for (cam, imgs) in s.images.iter().enumerate() {
            let side = c.image_size as usize;
            images.push(match imgs {
                Some(imgs) => {
                    let img =
                        image::load_from_memory(&imgs[frame]).map_err(|e| DataError::Value {
                            path: "frame store".into(),
                            episode: s.episode[frame],
                            column: format!("camera slot {cam}"),
                            message: format!("frame {frame}: undecodable image: {e}"),
                        })?;
                    let mut rgb = img.to_rgb8();
                    if c.rotate_180 {
                        image::imageops::rotate180_in_place(&mut rgb);
                    }
                    prepare_image(&rgb, c.image_size, c.augment[cam], &mut rng)
                }
                None => vec![-1.0; 3 * side * side],
            });
        }
        let mut state = s.state(frame).to_vec();
        let (mut actions, pad) = s.action_chunk(frame, c.horizon);
        if let Some(d) = c.delta_action_dims {
            let d = d.min(s.action_dim).min(s.state_dim);
            for row in actions.chunks_mut(s.action_dim) {
                for j in 0..d {
                    row[j] -= state[j];
                }
            }
        }
        if let Some(n) = &c.normalization {
            n.state.normalize(&mut state, n.mode);
            n.actions.normalize(&mut actions, n.mode);
        }
        state.resize(c.state_dim, 0.0);
        let mut padded = Vec::with_capacity(c.horizon * c.action_dim);
        for row in actions.chunks(s.action_dim) {
            padded.extend_from_slice(row);
            padded.extend(std::iter::repeat_n(0.0, c.action_dim - s.action_dim));
        }
        Ok(SampleOut {
            images,
            state,
            actions: padded,
            pad,
            prompt: s.task[frame].clone(),
        })
    }

    /// Decodes the batch at `step` on `threads` threads.
    pub fn load_batch(&self, step: u64) -> Result<HostBatch, DataError> {
        self.load_frames(step, &self.batch_frames(step))
    }

    /// Decodes the given global frames as one batch (augmentation seeded as batch `step`):
    /// for passes over an exact set of frames, such as collecting text latents.
    pub fn load_frames(&self, step: u64, frames: &[usize]) -> Result<HostBatch, DataError> {
        let frames = frames.to_vec();
        let threads = self.config.threads.max(1).min(frames.len());
        let per = frames.len().div_ceil(threads);
        let results: Vec<Result<Vec<SampleOut>, DataError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = frames
                .chunks(per)
                .enumerate()
                .map(|(t, chunk)| {
                    scope.spawn(move || {
                        chunk
                            .iter()
                            .enumerate()
                            .map(|(i, f)| self.sample(step, t * per + i, *f))
                            .collect::<Result<Vec<_>, _>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("decode thread panicked"))
                .collect()
        });
        let cams = self.store.images.len();
        let mut batch = HostBatch {
            step,
            frames: frames.clone(),
            images: vec![Vec::new(); cams],
            image_present: self.store.images.iter().map(Option::is_some).collect(),
            state: Vec::new(),
            actions: Vec::new(),
            action_pad: Vec::new(),
            prompts: Vec::new(),
        };
        for part in results {
            for s in part? {
                for (slot, img) in s.images.into_iter().enumerate() {
                    batch.images[slot].extend(img);
                }
                batch.state.extend(s.state);
                batch.actions.extend(s.actions);
                batch.action_pad.extend(s.pad);
                batch.prompts.push(s.prompt);
            }
        }
        Ok(batch)
    }

    /// Batches from `start_step` on, prepared by a background thread up to `prefetch` ahead.
    pub fn stream(self: Arc<Self>, start_step: u64) -> Receiver<Result<HostBatch, DataError>> {
        let (tx, rx) = sync_channel(self.config.prefetch.max(1));
        std::thread::spawn(move || {
            let mut step = start_step;
            loop {
                let batch = self.load_batch(step);
                let failed = batch.is_err();
                if tx.send(batch).is_err() || failed {
                    return;
                }
                step += 1;
            }
        });
        rx
    }
}

struct SampleOut {
    images: Vec<Vec<f32>>,
    state: Vec<f32>,
    actions: Vec<f32>,
    pad: Vec<bool>,
    prompt: String,
}
