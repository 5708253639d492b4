//! A text latent 𝒯: the mean residual stream of the prefix pass at the input of every VLM layer,
//! `[layers, slots, width]` in f32, stored as safetensors (tensor `latent`) with its provenance
//! in the file's metadata.

use std::collections::HashMap;
use std::path::Path;

use pi0_model::Pi0Config;
use serde::{Deserialize, Serialize};

use crate::error::SteerError;

/// Where a latent came from and what its rows are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentMeta {
    /// Hash of the model config ([`config_hash`]) the latent was captured with.
    pub config_hash: String,
    /// Dataset folder.
    pub dataset: String,
    /// Task string.
    pub task: String,
    /// Episode indices averaged over.
    pub episodes: Vec<i64>,
    /// Frame range within each episode, `[start, end)`.
    pub frames: [usize; 2],
    /// Number of frames averaged.
    pub count: usize,
    /// The prompt's token ids (BOS … "\n"), unpadded.
    pub prompt_ids: Vec<u32>,
    /// First prefix position of the stored rows (the first text token when only text slots
    /// are stored, 0 when all prefix positions are).
    pub offset: usize,
}

/// The mean hidden states of one task.
#[derive(Debug, Clone, PartialEq)]
pub struct TextLatent {
    /// `[layers][slots × width]`, row-major.
    pub values: Vec<Vec<f32>>,
    /// Rows per layer.
    pub slots: usize,
    /// Hidden width.
    pub width: usize,
    /// Provenance.
    pub meta: LatentMeta,
}

/// A short stable hash of a model config (its TOML text, FNV-1a 64).
pub fn config_hash(config: &Pi0Config) -> String {
    let h = pi0_model::params::fnv1a64(config.to_toml_string().as_bytes());
    format!("{h:016x}")
}

impl TextLatent {
    /// Number of layers stored (the VLM depth).
    pub fn layers(&self) -> usize {
        self.values.len()
    }

    /// Row `slot` of layer `layer`.
    pub fn row(&self, layer: usize, slot: usize) -> &[f32] {
        &self.values[layer][slot * self.width..(slot + 1) * self.width]
    }

    /// `[slots × width]` of `layer` restricted to the text slots `first..first+n` of the prefix
    /// (zero rows where the latent stores nothing).
    pub fn text_rows(&self, layer: usize, text_offset: usize, n: usize) -> Vec<f32> {
        let mut out = vec![0.0; n * self.width];
        for i in 0..n {
            let pos = text_offset + i;
            if pos >= self.meta.offset && pos - self.meta.offset < self.slots {
                let r = self.row(layer, pos - self.meta.offset);
                out[i * self.width..(i + 1) * self.width].copy_from_slice(r);
            }
        }
        out
    }

    /// Checks that the latent was captured with `config` (same config hash, depth and width).
    pub fn check_fits(&self, config: &Pi0Config, path: &Path) -> Result<(), SteerError> {
        let bad = |message: String| SteerError::Latent {
            path: path.to_path_buf(),
            message,
        };
        if self.width != config.vlm.width || self.layers() != config.vlm.depth {
            return Err(bad(format!(
                "captured at {} layers × width {}, the model has {} × {}",
                self.layers(),
                self.width,
                config.vlm.depth,
                config.vlm.width
            )));
        }
        let want = config_hash(config);
        if self.meta.config_hash != want {
            return Err(bad(format!(
                "captured with model config {} but this model's config is {want}",
                self.meta.config_hash
            )));
        }
        Ok(())
    }

    /// Writes the latent (safetensors, atomically).
    pub fn save(&self, path: &Path) -> Result<(), SteerError> {
        let flat: Vec<f32> = self.values.iter().flatten().copied().collect();
        let bytes: Vec<u8> = flat.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = safetensors::tensor::TensorView::new(
            safetensors::Dtype::F32,
            vec![self.layers(), self.slots, self.width],
            &bytes,
        )
        .map_err(|e| SteerError::Config(e.to_string()))?;
        let meta: HashMap<String, String> = HashMap::from([(
            "pi0_text_latent".to_string(),
            serde_json::to_string(&self.meta).expect("metadata serialises"),
        )]);
        let out = safetensors::serialize([("latent", view)], Some(meta))
            .map_err(|e| SteerError::Config(e.to_string()))?;
        pi0_model::checkpoint::write_atomic(path, &out)?;
        Ok(())
    }

    /// Reads a latent written by [`TextLatent::save`].
    pub fn load(path: &Path) -> Result<Self, SteerError> {
        let bad = |message: String| SteerError::Latent {
            path: path.to_path_buf(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| SteerError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let meta_text = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("pi0_text_latent"))
            .ok_or_else(|| {
                bad("no `pi0_text_latent` metadata (not written by pi0 steer collect)".into())
            })?;
        let meta: LatentMeta =
            serde_json::from_str(meta_text).map_err(|e| bad(format!("metadata: {e}")))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let t = st
            .tensor("latent")
            .map_err(|_| bad("no tensor `latent`".into()))?;
        let shape = t.shape().to_vec();
        if t.dtype() != safetensors::Dtype::F32 || shape.len() != 3 {
            return Err(bad(format!(
                "`latent` must be f32 [layers, slots, width], found {:?} {shape:?}",
                t.dtype()
            )));
        }
        let (layers, slots, width) = (shape[0], shape[1], shape[2]);
        let flat: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let per = slots * width;
        Ok(Self {
            values: (0..layers)
                .map(|l| flat[l * per..(l + 1) * per].to_vec())
                .collect(),
            slots,
            width,
            meta,
        })
    }
}
