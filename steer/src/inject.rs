//! Interventions on the prefix pass: adding latents at chosen layers, replacing the text
//! embeddings (layer 0), TLI and TEI, blank and mask prompts. A [`Steerer`] applies one
//! [`Intervention`] on every inference call of a rollout, advancing its α schedule per call.

use std::collections::BTreeMap;

use burn::tensor::{Device, Int, Tensor, TensorData};
use pi0_model::{LayerHook, Observation, Pi0, SampleOutput, Stream};
use serde::{Deserialize, Serialize};

use crate::capture::text_offset;
use crate::error::SteerError;
use crate::latent::TextLatent;
use crate::schedule::{Alpha, tli_coefficient};

/// Which text slots a latent is applied to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SlotRule {
    /// BOS and the first 8 prompt tokens, whatever the prompt length (the reference code).
    #[default]
    Nine,
    /// As many slots as the target prompt has tokens; rows past the latent's own prompt are
    /// zero (the paper's "truncate or zero-pad").
    Prompt,
}

/// Rewrites the prefix stream entering chosen VLM layers.
#[derive(Debug, Clone, Default)]
pub struct SteerHook {
    /// First text position in the prefix.
    pub text_offset: usize,
    /// Per layer ≥ 1: `[1, S, width]` added to the first `S` text slots.
    pub add: BTreeMap<usize, Tensor<3>>,
    /// `[1 or B, text_len, width]` replacing all text embeddings at layer 0.
    pub replace_text: Option<Tensor<3>>,
}

impl LayerHook for SteerHook {
    fn layer_input(&mut self, stream: Stream, layer: usize, hidden: Tensor<3>) -> Tensor<3> {
        if stream != Stream::Prefix {
            return hidden;
        }
        let [b, _, w] = hidden.dims();
        let o = self.text_offset;
        let mut hidden = hidden;
        if layer == 0
            && let Some(r) = &self.replace_text
        {
            let [_, n, _] = r.dims();
            let r = r.clone().cast(hidden.dtype()).expand([b, n, w]);
            hidden = hidden.slice_assign([0..b, o..o + n, 0..w], r);
        }
        if let Some(d) = self.add.get(&layer) {
            let [_, s, _] = d.dims();
            let region = hidden.clone().slice([0..b, o..o + s, 0..w]);
            let region = region + d.clone().cast(hidden.dtype()).expand([b, s, w]);
            hidden = hidden.slice_assign([0..b, o..o + s, 0..w], region);
        }
        hidden
    }
}

/// Every real prompt token except the last ("\n") becomes BOS; mask and length unchanged.
pub fn blank_prompt(obs: &Observation, bos: i64) -> Observation {
    let ids: Vec<i64> = obs
        .tokens
        .clone()
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .expect("ids");
    let mask: Vec<bool> = obs
        .token_mask
        .clone()
        .into_data()
        .try_into_vec()
        .expect("mask");
    let [b, l] = obs.tokens.dims();
    let mut out = ids.clone();
    for i in 0..b {
        let row = &mask[i * l..(i + 1) * l];
        let real = row.iter().filter(|m| **m).count();
        for j in 0..real.saturating_sub(1) {
            out[i * l + j] = bos;
        }
    }
    let mut obs = obs.clone();
    obs.tokens = Tensor::<2, Int>::from_data(TensorData::new(out, [b, l]), &obs.tokens.device());
    obs
}

/// The whole text mask false: the tokens stay but cannot be attended to.
pub fn mask_prompt(obs: &Observation) -> Observation {
    let mut obs = obs.clone();
    obs.token_mask = obs
        .token_mask
        .clone()
        .bool_and(obs.token_mask.clone().bool_not());
    obs
}

/// Which layers an addition applies to.
fn check_layers(layers: &[usize], depth: usize) -> Result<(), SteerError> {
    if let Some(l) = layers.iter().find(|l| **l >= depth) {
        return Err(SteerError::Config(format!(
            "layer {l} is out of range: the VLM has layers 0..{}",
            depth - 1
        )));
    }
    Ok(())
}

/// One intervention, as written in a steering TOML (`kind = …`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Intervention {
    /// Nothing (plain π0).
    None,
    /// Every prompt token but the last becomes BOS.
    BlankPrompt,
    /// The text mask is all false.
    MaskPrompt,
    /// Add `scale · 𝒯` at `layers` (layer 0 replaces the text embeddings), optionally with a
    /// blank prompt (blank + 𝒯).
    Add {
        /// Latent file.
        latent: String,
        /// Layers (default 1..depth).
        #[serde(default)]
        layers: Option<Vec<usize>>,
        /// Multiplier.
        #[serde(default = "one")]
        scale: f64,
        /// Blank the prompt as well.
        #[serde(default)]
        blank: bool,
        /// Slot rule.
        #[serde(default)]
        slots: SlotRule,
    },
    /// TLI: add `(1 − 2α)(𝒯ᴬ − 𝒯ᴮ)` at `layers` (default 1..depth; one layer = the
    /// single-layer ablation); `tei` also interpolates the text embeddings (π0-TLI⁺).
    Tli {
        /// Base task A's latent.
        a: String,
        /// Base task B's latent.
        b: String,
        /// α schedule, e.g. `{ schedule = "per_call", n = 24 }`.
        alpha: Alpha,
        /// Layers.
        #[serde(default)]
        layers: Option<Vec<usize>>,
        /// Blank the prompt as well.
        #[serde(default)]
        blank: bool,
        /// Also TEI between the two latents' prompts.
        #[serde(default)]
        tei: bool,
        /// Slot rule.
        #[serde(default)]
        slots: SlotRule,
    },
    /// TEI: the text embeddings become `(1 − α)·E_A + α·E_B` (prompts of the two latents).
    Tei {
        /// Base task A's latent (its prompt ids are used).
        a: String,
        /// Base task B's latent.
        b: String,
        /// α schedule, e.g. `{ schedule = "per_call", n = 24 }`.
        alpha: Alpha,
    },
    /// Prompt A's ids until the given call, then prompt B's (π0ˢ).
    Switch {
        /// Latent (or any file with prompt ids) of A.
        a: String,
        /// Of B.
        b: String,
        /// The call from which B is used.
        at_call: usize,
    },
}

fn one() -> f64 {
    1.0
}

/// Applies an intervention call after call.
pub struct Steerer {
    intervention: Intervention,
    latents: BTreeMap<String, TextLatent>,
    /// Inference calls made since [`Steerer::reset`].
    pub calls: usize,
    bos: i64,
}

impl Steerer {
    /// Loads the latents `intervention` names and checks them against `model`.
    pub fn new(model: &Pi0, intervention: Intervention, bos: u32) -> Result<Self, SteerError> {
        let depth = model.config.vlm.depth;
        let mut files = Vec::new();
        match &intervention {
            Intervention::Add { latent, layers, .. } => {
                files.push(latent.clone());
                check_layers(layers.as_deref().unwrap_or(&[]), depth)?;
            }
            Intervention::Tli { a, b, layers, .. } => {
                files.extend([a.clone(), b.clone()]);
                check_layers(layers.as_deref().unwrap_or(&[]), depth)?;
            }
            Intervention::Tei { a, b, .. } | Intervention::Switch { a, b, .. } => {
                files.extend([a.clone(), b.clone()])
            }
            _ => {}
        }
        let mut latents = BTreeMap::new();
        for f in files {
            let path = std::path::Path::new(&f);
            let latent = TextLatent::load(path)?;
            latent.check_fits(&model.config, path)?;
            latents.insert(f, latent);
        }
        Ok(Self {
            intervention,
            latents,
            calls: 0,
            bos: bos as i64,
        })
    }

    /// Starts a new rollout (α back to its start).
    pub fn reset(&mut self) {
        self.calls = 0;
    }

    /// The observation and hook of the next call (at environment step `step`).
    pub fn prepare(&self, model: &Pi0, obs: &Observation, step: usize) -> (Observation, SteerHook) {
        let c = &model.config;
        let device = obs.state.device();
        let offset = text_offset(model);
        let mut hook = SteerHook {
            text_offset: offset,
            ..Default::default()
        };
        let all_layers: Vec<usize> = (1..c.vlm.depth).collect();
        let prompt_len = |o: &Observation| -> usize {
            let m: Vec<bool> = o
                .token_mask
                .clone()
                .slice([0..1, 0..c.tokenizer_max_length])
                .into_data()
                .try_into_vec()
                .expect("mask");
            m.iter().filter(|x| **x).count()
        };
        let slots_for = |rule: SlotRule, o: &Observation| match rule {
            SlotRule::Nine => 9.min(c.tokenizer_max_length),
            SlotRule::Prompt => prompt_len(o),
        };
        let rows = |lat: &TextLatent, layer: usize, n: usize, rule: SlotRule| -> Vec<f32> {
            let mut r = lat.text_rows(layer, offset, n);
            if rule == SlotRule::Prompt {
                let keep = lat.meta.prompt_ids.len().min(n);
                r[keep * lat.width..].iter_mut().for_each(|v| *v = 0.0);
            }
            r
        };
        let tensor = |v: Vec<f32>, n: usize, device: &Device| {
            Tensor::<3>::from_data(TensorData::new(v, [1, n, c.vlm.width]), device)
        };
        let mut obs = obs.clone();
        match &self.intervention {
            Intervention::None => {}
            Intervention::BlankPrompt => obs = blank_prompt(&obs, self.bos),
            Intervention::MaskPrompt => obs = mask_prompt(&obs),
            Intervention::Add {
                latent,
                layers,
                scale,
                blank,
                slots,
            } => {
                let lat = &self.latents[latent];
                let n = slots_for(*slots, &obs);
                for &l in layers.as_ref().unwrap_or(&all_layers) {
                    let mut r = rows(lat, l, n, *slots);
                    r.iter_mut().for_each(|v| *v *= *scale as f32);
                    if l == 0 {
                        // Layer 0: the text embeddings are replaced (zero past the slots).
                        r.resize(c.tokenizer_max_length * c.vlm.width, 0.0);
                        hook.replace_text = Some(tensor(r, c.tokenizer_max_length, &device));
                    } else {
                        hook.add.insert(l, tensor(r, n, &device));
                    }
                }
                if *blank {
                    obs = blank_prompt(&obs, self.bos);
                }
            }
            Intervention::Tli {
                a,
                b,
                alpha,
                layers,
                blank,
                tei,
                slots,
            } => {
                let (la, lb) = (&self.latents[a], &self.latents[b]);
                let alpha = alpha.at(self.calls, step);
                let k = tli_coefficient(alpha) as f32;
                let n = slots_for(*slots, &obs);
                for &l in layers.as_ref().unwrap_or(&all_layers) {
                    let (ra, rb) = (rows(la, l, n, *slots), rows(lb, l, n, *slots));
                    let d: Vec<f32> = ra.iter().zip(&rb).map(|(x, y)| k * (x - y)).collect();
                    hook.add.insert(l, tensor(d, n, &device));
                }
                if *tei {
                    hook.replace_text = Some(self.tei_embeddings(model, la, lb, alpha, &device));
                }
                if *blank {
                    obs = blank_prompt(&obs, self.bos);
                }
            }
            Intervention::Tei { a, b, alpha } => {
                let alpha = alpha.at(self.calls, step);
                hook.replace_text = Some(self.tei_embeddings(
                    model,
                    &self.latents[a],
                    &self.latents[b],
                    alpha,
                    &device,
                ));
            }
            Intervention::Switch { a, b, at_call } => {
                let ids = if self.calls < *at_call {
                    &self.latents[a].meta.prompt_ids
                } else {
                    &self.latents[b].meta.prompt_ids
                };
                obs = with_prompt(&obs, ids, c.tokenizer_max_length);
            }
        }
        (obs, hook)
    }

    /// `(1 − α)·E_A + α·E_B` over the whole text budget (scaled embeddings, zero-padded ids).
    fn tei_embeddings(
        &self,
        model: &Pi0,
        a: &TextLatent,
        b: &TextLatent,
        alpha: f64,
        device: &Device,
    ) -> Tensor<3> {
        let l = model.config.tokenizer_max_length;
        let embed = |ids: &[u32]| {
            let mut v: Vec<i64> = ids.iter().map(|i| *i as i64).collect();
            v.resize(l, 0);
            model.embed_language(Tensor::<2, Int>::from_data(
                TensorData::new(v, [1, l]),
                device,
            ))
        };
        let (ea, eb) = (embed(&a.meta.prompt_ids), embed(&b.meta.prompt_ids));
        ea * (1.0 - alpha) + eb * alpha
    }

    /// One steered inference call: prepares, samples, advances the call counter.
    pub fn sample(
        &mut self,
        model: &Pi0,
        obs: &Observation,
        noise: Tensor<3>,
        step: usize,
    ) -> SampleOutput {
        let (obs, mut hook) = self.prepare(model, obs, step);
        let out = model.sample_actions(&obs, noise, Some(&mut hook));
        self.calls += 1;
        out
    }
}

/// `obs` with every sample's prompt replaced by `ids` (padded with 0, mask on the real ids).
pub fn with_prompt(obs: &Observation, ids: &[u32], len: usize) -> Observation {
    let b = obs.batch_size();
    let n = ids.len().min(len);
    let mut t = vec![0i64; b * len];
    let mut m = vec![false; b * len];
    for i in 0..b {
        for j in 0..n {
            t[i * len + j] = ids[j] as i64;
            m[i * len + j] = true;
        }
    }
    let device = obs.tokens.device();
    let mut obs = obs.clone();
    obs.tokens = Tensor::<2, Int>::from_data(TensorData::new(t, [b, len]), &device);
    obs.token_mask = Tensor::from_data(TensorData::new(m, [b, len]), &device);
    obs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interventions_read_from_toml() {
        let tli: Intervention = toml::from_str(
            "kind = \"tli\"\na = \"a.safetensors\"\nb = \"b.safetensors\"\nalpha = { schedule = \"per_call\", n = 24 }\nlayers = [5]\n",
        )
        .unwrap();
        assert_eq!(
            tli,
            Intervention::Tli {
                a: "a.safetensors".into(),
                b: "b.safetensors".into(),
                alpha: Alpha::PerCall { n: 24 },
                layers: Some(vec![5]),
                blank: false,
                tei: false,
                slots: SlotRule::Nine,
            }
        );
        let blank: Intervention = toml::from_str("kind = \"blank_prompt\"").unwrap();
        assert_eq!(blank, Intervention::BlankPrompt);
        let add: Intervention = toml::from_str(
            "kind = \"add\"\nlatent = \"t.safetensors\"\nblank = true\nslots = \"prompt\"",
        )
        .unwrap();
        assert!(matches!(
            add,
            Intervention::Add {
                blank: true,
                slots: SlotRule::Prompt,
                ..
            }
        ));
        assert!(
            toml::from_str::<Intervention>("kind = \"add\"\nlatent = \"t\"\nstrength = 2").is_err()
        );
        assert!(toml::from_str::<Intervention>("kind = \"warp\"").is_err());
    }
}
