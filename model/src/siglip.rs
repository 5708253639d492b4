//! SigLIP vision tower (So400m/14 in π0) and PaliGemma's projector.
//!
//! Patchify with a strided convolution, add a learned position embedding, run pre-LayerNorm
//! encoder blocks with biases and a tanh-GELU MLP, finish with `post_layernorm`; no pooling
//! head. Reference: Hugging Face `SiglipVisionModel`, openpi `siglip.py`.

use crate::activation::gelu_tanh;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{
    Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig, PaddingConfig2d,
};
use burn::tensor::{Device, Int, Tensor};

use crate::attention::grouped_attention;
use crate::config::SiglipConfig;

/// Patch and position embeddings.
#[derive(Module, Debug)]
pub struct SiglipEmbeddings {
    /// `Conv2d(3 → hidden, kernel = stride = patch)`.
    pub patch_embedding: Conv2d,
    /// One learned vector per patch position.
    pub position_embedding: Embedding,
}

/// Multi-head self-attention with biases.
#[derive(Module, Debug)]
pub struct SiglipAttention {
    /// Query projection.
    pub q_proj: Linear,
    /// Key projection.
    pub k_proj: Linear,
    /// Value projection.
    pub v_proj: Linear,
    /// Output projection.
    pub out_proj: Linear,
    /// Number of heads.
    pub num_heads: usize,
}

/// The two-layer tanh-GELU MLP.
#[derive(Module, Debug)]
pub struct SiglipMlp {
    /// hidden → intermediate.
    pub fc1: Linear,
    /// intermediate → hidden.
    pub fc2: Linear,
}

/// One pre-norm encoder block.
#[derive(Module, Debug)]
pub struct SiglipLayer {
    /// Norm before attention.
    pub layer_norm1: LayerNorm,
    /// Self-attention.
    pub self_attn: SiglipAttention,
    /// Norm before the MLP.
    pub layer_norm2: LayerNorm,
    /// Feed-forward.
    pub mlp: SiglipMlp,
}

/// The encoder stack.
#[derive(Module, Debug)]
pub struct SiglipEncoder {
    /// Blocks in order.
    pub layers: Vec<SiglipLayer>,
}

/// SigLIP vision transformer without a pooling head.
#[derive(Module, Debug)]
pub struct SiglipVision {
    /// Patchify + positions.
    pub embeddings: SiglipEmbeddings,
    /// Encoder blocks.
    pub encoder: SiglipEncoder,
    /// Final LayerNorm.
    pub post_layernorm: LayerNorm,
}

impl SiglipConfig {
    /// Builds the tower with Burn's default initialisers (load a checkpoint for real weights).
    pub fn init(&self, device: &Device) -> SiglipVision {
        let h = self.hidden_size;
        let norm = || {
            LayerNormConfig::new(h)
                .with_epsilon(self.layer_norm_eps)
                .init(device)
        };
        let linear = |i, o| LinearConfig::new(i, o).init(device);
        let layers = (0..self.num_layers)
            .map(|_| SiglipLayer {
                layer_norm1: norm(),
                self_attn: SiglipAttention {
                    q_proj: linear(h, h),
                    k_proj: linear(h, h),
                    v_proj: linear(h, h),
                    out_proj: linear(h, h),
                    num_heads: self.num_heads,
                },
                layer_norm2: norm(),
                mlp: SiglipMlp {
                    fc1: linear(h, self.intermediate_size),
                    fc2: linear(self.intermediate_size, h),
                },
            })
            .collect();
        SiglipVision {
            embeddings: SiglipEmbeddings {
                patch_embedding: Conv2dConfig::new([3, h], [self.patch_size; 2])
                    .with_stride([self.patch_size; 2])
                    .with_padding(PaddingConfig2d::Valid)
                    .init(device),
                position_embedding: EmbeddingConfig::new(self.tokens_per_image(), h).init(device),
            },
            encoder: SiglipEncoder { layers },
            post_layernorm: norm(),
        }
    }
}

impl SiglipAttention {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, l, w] = x.dims();
        let d = w / self.num_heads;
        let heads = |t: Tensor<3>| t.reshape([b, l, self.num_heads, d]).swap_dims(1, 2);
        let q = heads(self.q_proj.forward(x.clone()));
        let k = heads(self.k_proj.forward(x.clone()));
        let v = heads(self.v_proj.forward(x));
        let out = grouped_attention(q, k, v, None, (d as f64).powf(-0.5));
        self.out_proj
            .forward(out.swap_dims(1, 2).reshape([b, l, w]))
    }
}

impl SiglipLayer {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.self_attn.forward(self.layer_norm1.forward(x));
        let h = gelu_tanh(self.mlp.fc1.forward(self.layer_norm2.forward(x.clone())));
        x + self.mlp.fc2.forward(h)
    }
}

impl SiglipVision {
    /// Encodes images to patch tokens.
    ///
    /// # Shapes
    /// - `images`: `[B, 3, S, S]` in `[-1, 1]`
    /// - returns `[B, (S/patch)², hidden]`
    pub fn forward(&self, images: Tensor<4>) -> Tensor<3> {
        let patches = self.embeddings.patch_embedding.forward(images);
        let [b, c, gh, gw] = patches.dims();
        let n = gh * gw;
        let tokens = patches.reshape([b, c, n]).swap_dims(1, 2);
        let ids = Tensor::<1, Int>::arange(0..n as i64, &tokens.device()).reshape([1, n]);
        let mut x = tokens + self.embeddings.position_embedding.forward(ids);
        for layer in &self.encoder.layers {
            x = layer.forward(x);
        }
        self.post_layernorm.forward(x)
    }
}
