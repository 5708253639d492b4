//! π0: the algorithm on top of the towers. Mirrors openpi's `pi0.py`: `embed_prefix`,
//! `embed_suffix`, `compute_loss`, `sample_actions`, with `denoise_step` on its own so that
//! evaluation and steering can drive single steps.
//!
//! Flow-matching convention: t = 1 is noise, t = 0 is data; `x_t = t·ε + (1−t)·a`, the model
//! predicts the velocity `u = ε − a`, and sampling integrates from t = 1 with `dt = −1/N`.
//! Paper: Black et al., "π0: A Vision-Language-Action Flow Model for General Robot Control".

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::{Bool, DType, Device, Int, Tensor};

use crate::config::Pi0Config;
use crate::error::ModelError;
use crate::gemma::{AttentionShape, Gemma, KvCache, MixtureInput, mixture_forward};
use crate::hooks::LayerHook;
use crate::mask::{make_attn_mask, mask_to_bias_in, positions_from_pad};
use crate::observation::Observation;
use crate::siglip::SiglipVision;
use crate::timestep::time_embedding;

/// The π0 model: SigLIP + projector, PaliGemma's Gemma, the action expert and the action heads.
#[derive(Module, Debug)]
pub struct Pi0 {
    /// SigLIP vision tower.
    pub vision: SiglipVision,
    /// PaliGemma's multi-modal projector (vision width → VLM width).
    pub projector: Linear,
    /// PaliGemma's language model: the prefix expert.
    pub vlm: Gemma,
    /// The action expert: the suffix expert.
    pub expert: Gemma,
    /// State → one suffix token.
    pub state_proj: Linear,
    /// Noisy action → expert width.
    pub action_in_proj: Linear,
    /// [action, time] → expert width.
    pub action_time_mlp_in: Linear,
    /// Second layer of the action-time MLP.
    pub action_time_mlp_out: Linear,
    /// Expert output → velocity.
    pub action_out_proj: Linear,
    /// The configuration the model was built from.
    #[module(skip)]
    pub config: Pi0Config,
}

/// Embedded prefix tokens and their masks.
#[derive(Debug, Clone)]
pub struct Prefix {
    /// `[B, P, Wvlm]`: camera tokens then scaled text embeddings.
    pub embs: Tensor<3>,
    /// `[B, P]`: valid tokens.
    pub pad: Tensor<2, Bool>,
    /// `[B, P]`: block starts (all false: the prefix is one bidirectional block).
    pub ar: Tensor<2, Bool>,
}

/// Embedded suffix tokens and their masks.
#[derive(Debug, Clone)]
pub struct Suffix {
    /// `[B, 1 + H, Wexp]`: the state token, then the action tokens.
    pub embs: Tensor<3>,
    /// `[B, 1 + H]`: all valid.
    pub pad: Tensor<2, Bool>,
    /// `[B, 1 + H]`: true for the state and the first action token.
    pub ar: Tensor<2, Bool>,
}

/// Everything the training forward computes.
#[derive(Debug, Clone)]
pub struct TrainOutput {
    /// Noisy actions `[B, H, A]`.
    pub x_t: Tensor<3>,
    /// Target velocity `ε − a`.
    pub u_t: Tensor<3>,
    /// Predicted velocity.
    pub v_t: Tensor<3>,
    /// `(v − u)²` per element, `[B, H, A]`.
    pub loss_elementwise: Tensor<3>,
}

impl TrainOutput {
    /// The scalar loss: mean over every element.
    pub fn loss(&self) -> Tensor<1> {
        self.loss_elementwise.clone().mean()
    }
}

/// One Euler step of sampling.
#[derive(Debug, Clone)]
pub struct DenoiseStep {
    /// The time at which the velocity was evaluated.
    pub t: f32,
    /// The input of the step `[B, H, A]`.
    pub x_t: Tensor<3>,
    /// The velocity `[B, H, A]`.
    pub v_t: Tensor<3>,
}

/// The sampled action chunk and the trajectory that led to it.
#[derive(Debug, Clone)]
pub struct SampleOutput {
    /// `[B, H, A]`, still normalised and padded to `max_action_dim`.
    pub actions: Tensor<3>,
    /// Every Euler step in order.
    pub steps: Vec<DenoiseStep>,
}

impl Pi0Config {
    /// Builds π0 with Burn's default initialisers (random weights).
    pub fn init(&self, device: &Device) -> Pi0 {
        let we = self.expert.width;
        let linear = |i, o| LinearConfig::new(i, o).init(device);
        Pi0 {
            vision: self.vision.init(device),
            projector: linear(self.vision.hidden_size, self.vlm.width),
            vlm: self.vlm.init(device),
            expert: self.expert.init(device),
            state_proj: linear(self.max_state_dim, we),
            action_in_proj: linear(self.max_action_dim, we),
            action_time_mlp_in: linear(2 * we, we),
            action_time_mlp_out: linear(we, we),
            action_out_proj: linear(we, self.max_action_dim),
            config: self.clone(),
        }
    }
}

impl Pi0 {
    fn attention_shape(&self) -> AttentionShape {
        AttentionShape::from(&self.config.vlm)
    }

    /// SigLIP + projector for a batch of images of one camera.
    ///
    /// # Shapes
    /// - `images`: `[B, 3, S, S]` → `[B, tokens_per_image, Wvlm]`
    pub fn embed_image(&self, images: Tensor<4>) -> Tensor<3> {
        let vision_dtype = self.projector.weight.val().dtype();
        self.projector
            .forward(self.vision.forward(images.cast(vision_dtype)))
            .cast(self.compute_dtype())
    }

    /// Token embeddings scaled by `sqrt(Wvlm)` (the scale rounded to the weight dtype first).
    pub fn embed_language(&self, tokens: Tensor<2, Int>) -> Tensor<3> {
        let embed = self
            .vlm
            .embed_tokens
            .as_ref()
            .expect("the VLM always has an embedding table");
        let scale = (self.config.vlm.width as f32).sqrt();
        embed.forward(tokens) * scale
    }

    /// Camera tokens (all cameras through SigLIP in one batch) followed by the text tokens.
    pub fn embed_prefix(&self, obs: &Observation) -> Prefix {
        let b = obs.batch_size();
        let cams = obs.images.len();
        let tokens_per_image = self.config.vision.tokens_per_image();
        let all = self.embed_image(Tensor::cat(obs.images.clone(), 0));
        let mut embs: Vec<Tensor<3>> = all.chunk(cams, 0);
        let mut pad: Vec<Tensor<2, Bool>> = obs
            .image_masks
            .iter()
            .map(|m| m.clone().reshape([b, 1]).expand([b, tokens_per_image]))
            .collect();
        embs.push(self.embed_language(obs.tokens.clone()));
        pad.push(obs.token_mask.clone());
        let embs = Tensor::cat(embs, 1);
        let pad = Tensor::cat(pad, 1);
        let ar = pad.clone().bool_and(pad.clone().bool_not());
        Prefix { embs, pad, ar }
    }

    /// The state token and the action tokens `mlp_out(silu(mlp_in([in_proj(x_t), emb(t)])))`.
    ///
    /// # Shapes
    /// - `state`: `[B, max_state_dim]`; `x_t`: `[B, H, A]`; `time`: one value per sample
    pub fn embed_suffix(&self, state: Tensor<2>, x_t: Tensor<3>, time: &[f32]) -> Suffix {
        let [b, h, _] = x_t.dims();
        let we = self.config.expert.width;
        let device = x_t.device();
        let dtype = self.compute_dtype();
        let state_token = self
            .state_proj
            .forward(state.cast(dtype))
            .reshape([b, 1, we]);
        let action = self.action_in_proj.forward(x_t.cast(dtype));
        let temb = time_embedding(
            time,
            we,
            self.config.min_period,
            self.config.max_period,
            &device,
        )
        .cast(action.dtype())
        .reshape([b, 1, we])
        .expand([b, h, we]);
        let fused = self
            .action_time_mlp_in
            .forward(Tensor::cat(vec![action, temb], 2));
        let action_tokens = self.action_time_mlp_out.forward(silu(fused));
        let embs = Tensor::cat(vec![state_token, action_tokens], 1);
        let pad = Tensor::<2, Bool>::full([b, 1 + h], true, &device);
        let ar_row: Vec<bool> = (0..=h).map(|i| i <= 1).collect();
        let ar = Tensor::<1, Bool>::from_data(ar_row.as_slice(), &device)
            .reshape([1, 1 + h])
            .expand([b, 1 + h]);
        Suffix { embs, pad, ar }
    }

    /// The training forward at given noise and times: one joint prefix + suffix pass.
    ///
    /// # Shapes
    /// - `actions`, `noise`: `[B, H, A]`; `time`: `B` values in (0, 1]
    pub fn forward_train(
        &self,
        obs: &Observation,
        actions: Tensor<3>,
        noise: Tensor<3>,
        time: &[f32],
        hook: Option<&mut (dyn LayerHook + '_)>,
    ) -> TrainOutput {
        let [b, h, a] = actions.dims();
        let device = actions.device();
        let t = Tensor::<1>::from_floats(time, &device)
            .cast(actions.dtype())
            .reshape([b, 1, 1]);
        let x_t = noise.clone() * t.clone() + actions.clone() * (t.neg() + 1.0);
        let u_t = noise - actions;
        let prefix = self.embed_prefix(obs);
        let suffix = self.embed_suffix(obs.state.clone(), x_t.clone(), time);
        let pad = Tensor::cat(vec![prefix.pad, suffix.pad], 1);
        let ar = Tensor::cat(vec![prefix.ar, suffix.ar], 1);
        let bias = mask_to_bias_in(make_attn_mask(pad.clone(), ar), prefix.embs.dtype());
        let out = mixture_forward(
            [&self.vlm, &self.expert],
            self.attention_shape(),
            MixtureInput {
                prefix: Some(prefix.embs),
                suffix: Some(suffix.embs),
                bias,
                positions: positions_from_pad(pad),
                past: None,
                store_kv: false,
            },
            hook,
        );
        let suffix_out = out.suffix.expect("suffix stream was given");
        let v_t = self.velocity(suffix_out, h);
        let v_t = v_t.slice([0..b, 0..h, 0..a]);
        let loss_elementwise = (v_t.clone() - u_t.clone()).square();
        TrainOutput {
            x_t,
            u_t,
            v_t,
            loss_elementwise,
        }
    }

    /// The mean flow-matching loss at given noise and times.
    pub fn compute_loss(
        &self,
        obs: &Observation,
        actions: Tensor<3>,
        noise: Tensor<3>,
        time: &[f32],
    ) -> Tensor<1> {
        self.forward_train(obs, actions, noise, time, None).loss()
    }

    fn velocity(&self, suffix_out: Tensor<3>, horizon: usize) -> Tensor<3> {
        let [b, s, w] = suffix_out.dims();
        let actions = suffix_out.slice([0..b, s - horizon..s, 0..w]);
        self.action_out_proj.forward(actions.cast(DType::F32))
    }

    /// Runs the prefix once and returns its per-layer keys/values (after RoPE) with its pad mask.
    pub fn prefill(
        &self,
        obs: &Observation,
        hook: Option<&mut (dyn LayerHook + '_)>,
    ) -> (KvCache, Tensor<2, Bool>) {
        let prefix = self.embed_prefix(obs);
        let bias = mask_to_bias_in(
            make_attn_mask(prefix.pad.clone(), prefix.ar),
            prefix.embs.dtype(),
        );
        let out = mixture_forward(
            [&self.vlm, &self.expert],
            self.attention_shape(),
            MixtureInput {
                prefix: Some(prefix.embs),
                suffix: None,
                bias,
                positions: positions_from_pad(prefix.pad.clone()),
                past: None,
                store_kv: true,
            },
            hook,
        );
        (out.kv.expect("store_kv was set"), prefix.pad)
    }

    /// One velocity evaluation of the expert over the suffix against a cached prefix.
    ///
    /// # Shapes
    /// - `state`: `[B, max_state_dim]`; `prefix_pad`: `[B, P]`; `x_t`: `[B, H, A]` → `[B, H, A]`
    /// - `time`: one value per sample
    pub fn denoise_step(
        &self,
        state: Tensor<2>,
        prefix_pad: &Tensor<2, Bool>,
        cache: &KvCache,
        x_t: Tensor<3>,
        time: &[f32],
        hook: Option<&mut (dyn LayerHook + '_)>,
    ) -> Tensor<3> {
        let [b, h, a] = x_t.dims();
        let [_, p] = prefix_pad.dims();
        let suffix = self.embed_suffix(state, x_t, time);
        let s = 1 + h;
        let to_prefix = prefix_pad.clone().reshape([b, 1, p]).expand([b, s, p]);
        let within = make_attn_mask(suffix.pad.clone(), suffix.ar);
        let bias = mask_to_bias_in(Tensor::cat(vec![to_prefix, within], 2), suffix.embs.dtype());
        let offset = prefix_pad.clone().int().sum_dim(1);
        let positions = positions_from_pad(suffix.pad) + offset;
        let out = mixture_forward(
            [&self.vlm, &self.expert],
            self.attention_shape(),
            MixtureInput {
                prefix: None,
                suffix: Some(suffix.embs),
                bias,
                positions,
                past: Some(cache),
                store_kv: false,
            },
            hook,
        );
        let v = self.velocity(out.suffix.expect("suffix stream was given"), h);
        v.slice([0..b, 0..h, 0..a])
    }

    /// Integrates the flow from `noise` (t = 1) to t = 0 in `num_inference_steps` Euler steps,
    /// running the prefix once. The hook sees the prefix pass and then every step's suffix pass.
    pub fn sample_actions(
        &self,
        obs: &Observation,
        noise: Tensor<3>,
        mut hook: Option<&mut (dyn LayerHook + '_)>,
    ) -> SampleOutput {
        let n = self.config.num_inference_steps;
        let dt = -1.0 / n as f32;
        let (cache, prefix_pad) = self.prefill(obs, hook.as_deref_mut());
        let mut x = noise;
        let mut steps = Vec::with_capacity(n);
        let b = obs.batch_size();
        for step in 0..n {
            // t = 1 + step·dt in f64, rounded once to f32, as the reference records it.
            let t = (1.0 - step as f64 / n as f64) as f32;
            let v = self.denoise_step(
                obs.state.clone(),
                &prefix_pad,
                &cache,
                x.clone(),
                &vec![t; b],
                hook.as_deref_mut(),
            );
            steps.push(DenoiseStep {
                t,
                x_t: x.clone(),
                v_t: v.clone(),
            });
            x = x + v * dt;
        }
        SampleOutput { actions: x, steps }
    }

    /// Standard-normal noise of the action chunk's shape for a batch of `b`.
    pub fn sample_noise(&self, b: usize, device: &Device) -> Tensor<3> {
        Tensor::random(
            [b, self.config.chunk_size, self.config.max_action_dim],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            device,
        )
    }

    /// Validates an observation against this model's config.
    pub fn check_observation(&self, obs: &Observation) -> Result<(), ModelError> {
        obs.validate(&self.config)
    }
}
