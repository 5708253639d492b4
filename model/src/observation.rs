//! One batch of model inputs, already preprocessed: images in `[-1, 1]`, token ids and mask,
//! padded normalised state. Checks shapes and values before anything runs.

use burn::tensor::{Bool, Int, Tensor};

use crate::config::Pi0Config;
use crate::error::ModelError;

/// What π0 sees at one time step, for a batch of `B` samples.
#[derive(Debug, Clone)]
pub struct Observation {
    /// One `[B, 3, S, S]` image per camera slot, in `[-1, 1]`; a missing camera is all −1.
    pub images: Vec<Tensor<4>>,
    /// One `[B]` mask per camera: false where the camera is missing.
    pub image_masks: Vec<Tensor<1, Bool>>,
    /// Prompt token ids `[B, L]` (BOS, text, newline, padding 0).
    pub tokens: Tensor<2, Int>,
    /// `[B, L]`, true on real tokens.
    pub token_mask: Tensor<2, Bool>,
    /// Normalised state zero-padded to `max_state_dim`: `[B, max_state_dim]`.
    pub state: Tensor<2>,
}

impl Observation {
    /// Batch size.
    pub fn batch_size(&self) -> usize {
        self.state.dims()[0]
    }

    /// Checks every shape against the config and rejects NaN/inf in images and state.
    pub fn validate(&self, config: &Pi0Config) -> Result<(), ModelError> {
        let err = |m: String| Err(ModelError::Input(m));
        let b = self.batch_size();
        let s = config.vision.image_size;
        if self.images.len() != config.num_cameras || self.image_masks.len() != config.num_cameras {
            return err(format!(
                "expected {} cameras, got {} images and {} masks",
                config.num_cameras,
                self.images.len(),
                self.image_masks.len()
            ));
        }
        for (i, (img, mask)) in self.images.iter().zip(&self.image_masks).enumerate() {
            if img.dims() != [b, 3, s, s] {
                return err(format!(
                    "image {i}: shape {:?}, expected [{b}, 3, {s}, {s}]",
                    img.dims()
                ));
            }
            if mask.dims() != [b] {
                return err(format!(
                    "image mask {i}: shape {:?}, expected [{b}]",
                    mask.dims()
                ));
            }
            if !all_finite(img) {
                return err(format!("image {i} contains NaN or infinity"));
            }
        }
        let l = config.tokenizer_max_length;
        if self.tokens.dims() != [b, l] || self.token_mask.dims() != [b, l] {
            return err(format!(
                "tokens {:?} / token mask {:?}, expected [{b}, {l}]",
                self.tokens.dims(),
                self.token_mask.dims()
            ));
        }
        if self.state.dims() != [b, config.max_state_dim] {
            return err(format!(
                "state shape {:?}, expected [{b}, {}] (pad the state with zeros)",
                self.state.dims(),
                config.max_state_dim
            ));
        }
        if !all_finite(&self.state) {
            return err("state contains NaN or infinity".into());
        }
        Ok(())
    }
}

/// True when no element is NaN or infinite.
pub fn all_finite<const D: usize>(t: &Tensor<D>) -> bool {
    let bad: i64 = t
        .clone()
        .is_finite()
        .bool_not()
        .int()
        .sum()
        .into_scalar::<i64>();
    bad == 0
}
