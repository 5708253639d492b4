//! Gemma decoder layers and the *mixture of two experts* that π0 builds from them.
//!
//! Both experts (PaliGemma's Gemma-2B on the prefix, the action expert on the suffix) have
//! their own norms, projections and MLPs, but every layer runs one attention over the
//! concatenation of their tokens. Reference: openpi `gemma.py` (`Module(configs=[...])`),
//! LeRobot `PaliGemmaWithExpertModel`.
//!
//! Axis letters in the shape docs: B batch, L tokens, H query heads, KV key/value heads,
//! D head width, W model width.

use crate::activation::gelu_tanh;
use burn::module::Module;
use burn::nn::{Embedding, EmbeddingConfig, Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor};

use crate::attention::grouped_attention;
use crate::config::GemmaConfig;
use crate::hooks::{LayerHook, Stream};
use crate::norm::GemmaRmsNorm;
use crate::rope::RopeTables;

/// Bias-free attention projections; `q` and `o` are `num_heads · head_dim` wide.
#[derive(Module, Debug)]
pub struct GemmaAttention {
    /// W → H·D.
    pub q_proj: Linear,
    /// W → KV·D.
    pub k_proj: Linear,
    /// W → KV·D.
    pub v_proj: Linear,
    /// H·D → W.
    pub o_proj: Linear,
}

/// GeGLU feed-forward: `down(gelu_tanh(gate(x)) · up(x))`.
#[derive(Module, Debug)]
pub struct GemmaMlp {
    /// W → mlp.
    pub gate_proj: Linear,
    /// W → mlp.
    pub up_proj: Linear,
    /// mlp → W.
    pub down_proj: Linear,
}

impl GemmaMlp {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let gate = gelu_tanh(self.gate_proj.forward(x.clone()));
        self.down_proj.forward(gate * self.up_proj.forward(x))
    }
}

/// One decoder layer of one expert.
#[derive(Module, Debug)]
pub struct GemmaLayer {
    /// Pre-attention norm.
    pub input_layernorm: GemmaRmsNorm,
    /// Attention projections.
    pub self_attn: GemmaAttention,
    /// Pre-FFN norm (named as in the checkpoints).
    pub post_attention_layernorm: GemmaRmsNorm,
    /// Feed-forward.
    pub mlp: GemmaMlp,
}

/// A Gemma stack: optional token embedding, layers, final norm.
#[derive(Module, Debug)]
pub struct Gemma {
    /// Token embedding (absent for the action expert).
    pub embed_tokens: Option<Embedding>,
    /// Decoder layers.
    pub layers: Vec<GemmaLayer>,
    /// Final norm.
    pub norm: GemmaRmsNorm,
}

impl GemmaConfig {
    /// Builds the stack with Burn's default initialisers.
    pub fn init(&self, device: &Device) -> Gemma {
        let linear = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        let norm = || GemmaRmsNorm::new(self.width, self.rms_norm_eps, device);
        let layers = (0..self.depth)
            .map(|_| GemmaLayer {
                input_layernorm: norm(),
                self_attn: GemmaAttention {
                    q_proj: linear(self.width, self.q_width()),
                    k_proj: linear(self.width, self.kv_width()),
                    v_proj: linear(self.width, self.kv_width()),
                    o_proj: linear(self.q_width(), self.width),
                },
                post_attention_layernorm: norm(),
                mlp: GemmaMlp {
                    gate_proj: linear(self.width, self.mlp_dim),
                    up_proj: linear(self.width, self.mlp_dim),
                    down_proj: linear(self.mlp_dim, self.width),
                },
            })
            .collect();
        Gemma {
            embed_tokens: (self.vocab_size > 0)
                .then(|| EmbeddingConfig::new(self.vocab_size, self.width).init(device)),
            layers,
            norm: norm(),
        }
    }
}

/// Keys (after RoPE) and values of one layer.
///
/// # Shapes
/// - `k`, `v`: `[B, KV, L, D]`
#[derive(Debug, Clone)]
pub struct LayerKv {
    /// Rotated keys.
    pub k: Tensor<4>,
    /// Values.
    pub v: Tensor<4>,
}

/// Per-layer keys and values of a prefix, computed once and reused by every denoising step.
pub type KvCache = Vec<LayerKv>;

/// Attention geometry shared by both experts.
#[derive(Debug, Clone, Copy)]
pub struct AttentionShape {
    /// Query heads.
    pub num_heads: usize,
    /// Key/value heads.
    pub num_kv_heads: usize,
    /// Head width.
    pub head_dim: usize,
    /// RoPE base.
    pub rope_theta: f64,
}

impl From<&GemmaConfig> for AttentionShape {
    fn from(c: &GemmaConfig) -> Self {
        Self {
            num_heads: c.num_heads,
            num_kv_heads: c.num_kv_heads,
            head_dim: c.head_dim,
            rope_theta: c.rope_theta,
        }
    }
}

/// Inputs of one joint pass. Either stream may be absent: the prefix alone fills a KV cache,
/// the suffix alone attends to a cached prefix, both together is the training pass.
pub struct MixtureInput<'a> {
    /// Prefix hidden states `[B, Lp, Wp]` entering layer 0.
    pub prefix: Option<Tensor<3>>,
    /// Suffix hidden states `[B, Ls, Ws]` entering layer 0.
    pub suffix: Option<Tensor<3>>,
    /// Additive attention bias `[B, 1, Lnew, Lpast + Lnew]`.
    pub bias: Tensor<4>,
    /// Positions of the new tokens `[B, Lnew]`.
    pub positions: Tensor<2, Int>,
    /// Cached keys/values that precede the new tokens.
    pub past: Option<&'a KvCache>,
    /// Whether to return this pass's keys and values.
    pub store_kv: bool,
}

/// Outputs of one joint pass, after each expert's final norm.
pub struct MixtureOutput {
    /// Normed prefix output `[B, Lp, Wp]`.
    pub prefix: Option<Tensor<3>>,
    /// Normed suffix output `[B, Ls, Ws]`.
    pub suffix: Option<Tensor<3>>,
    /// Keys/values of the new tokens when `store_kv` was set.
    pub kv: Option<KvCache>,
}

/// Runs the two experts through their layers with one shared attention per layer.
pub fn mixture_forward(
    experts: [&Gemma; 2],
    shape: AttentionShape,
    input: MixtureInput<'_>,
    mut hook: Option<&mut (dyn LayerHook + '_)>,
) -> MixtureOutput {
    let streams = [Stream::Prefix, Stream::Suffix];
    let mut hidden = [input.prefix, input.suffix];
    let rope = RopeTables::new(&input.positions, shape.head_dim, shape.rope_theta);
    let scale = (shape.head_dim as f64).powf(-0.5);
    let depth = experts[0].layers.len();
    let mut kv_out = input.store_kv.then(|| Vec::with_capacity(depth));

    for layer_idx in 0..depth {
        if let Some(hook) = hook.as_deref_mut() {
            for (h, stream) in hidden.iter_mut().zip(streams) {
                if let Some(x) = h.take() {
                    *h = Some(hook.layer_input(stream, layer_idx, x));
                }
            }
        }
        let layers = [&experts[0].layers[layer_idx], &experts[1].layers[layer_idx]];

        // Project each present stream, then concatenate along the sequence.
        let mut qs = Vec::new();
        let mut ks = Vec::new();
        let mut vs = Vec::new();
        let mut lens = [0usize; 2];
        for e in 0..2 {
            let Some(x) = &hidden[e] else { continue };
            let [b, l, _] = x.dims();
            lens[e] = l;
            let attn = &layers[e].self_attn;
            let normed = layers[e].input_layernorm.forward(x.clone());
            let heads =
                |t: Tensor<3>, n: usize| t.reshape([b, l, n, shape.head_dim]).swap_dims(1, 2);
            qs.push(heads(attn.q_proj.forward(normed.clone()), shape.num_heads));
            ks.push(heads(
                attn.k_proj.forward(normed.clone()),
                shape.num_kv_heads,
            ));
            vs.push(heads(attn.v_proj.forward(normed), shape.num_kv_heads));
        }
        let q = rope.apply(Tensor::cat(qs, 2));
        let k = rope.apply(Tensor::cat(ks, 2));
        let v = Tensor::cat(vs, 2);
        if let Some(out) = kv_out.as_mut() {
            out.push(LayerKv {
                k: k.clone(),
                v: v.clone(),
            });
        }
        let (k, v) = match input.past {
            Some(past) => (
                Tensor::cat(vec![past[layer_idx].k.clone(), k], 2),
                Tensor::cat(vec![past[layer_idx].v.clone(), v], 2),
            ),
            None => (k, v),
        };
        let att = grouped_attention(q, k, v, Some(input.bias.clone()), scale);
        let [b, h, l_new, d] = att.dims();
        let att = att.swap_dims(1, 2).reshape([b, l_new, h * d]);

        // Split back; each expert applies its own output projection and MLP.
        let mut start = 0;
        for e in 0..2 {
            let Some(x) = hidden[e].take() else { continue };
            let part = att.clone().slice([0..b, start..start + lens[e], 0..h * d]);
            start += lens[e];
            let layer = layers[e];
            let x = x + layer.self_attn.o_proj.forward(part);
            let ffn = layer
                .mlp
                .forward(layer.post_attention_layernorm.forward(x.clone()));
            hidden[e] = Some(x + ffn);
        }
    }

    if let Some(hook) = hook.as_deref_mut() {
        for (h, stream) in hidden.iter_mut().zip(streams) {
            if let Some(x) = h.take() {
                *h = Some(hook.layer_input(stream, depth, x));
            }
        }
    }
    let [prefix, suffix] = hidden;
    MixtureOutput {
        prefix: prefix.map(|x| experts[0].norm.forward(x)),
        suffix: suffix.map(|x| experts[1].norm.forward(x)),
        kv: kv_out,
    }
}
