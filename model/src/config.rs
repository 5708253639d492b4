//! Model configuration: π0's three towers and its flow-matching constants, with presets for the
//! public checkpoint and tiny variants for tests.
//!
//! Configs are plain serde structs so that they load from the project's TOML files (unknown
//! fields are rejected), from a LeRobot `config.json` (variant names such as `gemma_2b`) and
//! from Hugging Face sub-model configs (`text_config`, `vision_config`).

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::ModelError;

/// One Gemma decoder stack (PaliGemma's language model or the action expert).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GemmaConfig {
    /// Residual stream width. Gemma-2B: 2048, Gemma-300M: 1024.
    pub width: usize,
    /// Number of decoder layers. Default: 18.
    pub depth: usize,
    /// Hidden size of the GeGLU MLP. Gemma-2B: 16384, Gemma-300M: 4096.
    pub mlp_dim: usize,
    /// Query heads. Default: 8.
    pub num_heads: usize,
    /// Key/value heads (1 = multi-query attention). Default: 1.
    pub num_kv_heads: usize,
    /// Per-head width, shared by both experts of π0. Default: 256.
    pub head_dim: usize,
    /// Token embedding rows; 0 for the action expert, which has no embedding table.
    #[serde(default)]
    pub vocab_size: usize,
    /// RMSNorm epsilon. Default: 1e-6.
    #[serde(default = "default_norm_eps")]
    pub rms_norm_eps: f64,
    /// RoPE base. Default: 10000.
    #[serde(default = "default_rope_theta")]
    pub rope_theta: f64,
}

/// The SigLIP vision tower and its input resolution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiglipConfig {
    /// Token width. So400m: 1152.
    pub hidden_size: usize,
    /// MLP hidden size. So400m: 4304.
    pub intermediate_size: usize,
    /// Encoder layers. So400m: 27.
    pub num_layers: usize,
    /// Attention heads. So400m: 16.
    pub num_heads: usize,
    /// Square patch side in pixels. So400m/14: 14.
    pub patch_size: usize,
    /// Square input side in pixels. π0: 224.
    pub image_size: usize,
    /// LayerNorm epsilon. Default: 1e-6.
    #[serde(default = "default_norm_eps")]
    pub layer_norm_eps: f64,
}

/// Everything needed to build π0 and to run flow matching with it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pi0Config {
    /// PaliGemma's language model (prefix stream).
    pub vlm: GemmaConfig,
    /// The action expert (suffix stream).
    pub expert: GemmaConfig,
    /// The vision tower.
    pub vision: SiglipConfig,
    /// Number of camera slots in the prefix. π0: 3.
    pub num_cameras: usize,
    /// Text tokens in the prefix (prompts are padded/truncated to it). π0: 48.
    pub tokenizer_max_length: usize,
    /// Action horizon. π0: 50.
    pub chunk_size: usize,
    /// State vectors are zero-padded to this width. π0: 32.
    pub max_state_dim: usize,
    /// Action vectors are zero-padded to this width. π0: 32.
    pub max_action_dim: usize,
    /// Euler steps when sampling. Default: 10.
    #[serde(default = "default_steps")]
    pub num_inference_steps: usize,
    /// Shortest period of the sinusoidal time embedding. Default: 4e-3.
    #[serde(default = "default_min_period")]
    pub min_period: f64,
    /// Longest period of the sinusoidal time embedding. Default: 4.0.
    #[serde(default = "default_max_period")]
    pub max_period: f64,
    /// Training time distribution `Beta(alpha, beta) * scale + offset`. Default: 1.5.
    #[serde(default = "default_beta_alpha")]
    pub time_beta_alpha: f64,
    /// Default: 1.0.
    #[serde(default = "default_beta_beta")]
    pub time_beta_beta: f64,
    /// Default: 0.999.
    #[serde(default = "default_time_scale")]
    pub time_scale: f64,
    /// Default: 0.001.
    #[serde(default = "default_time_offset")]
    pub time_offset: f64,
}

fn default_norm_eps() -> f64 {
    1e-6
}
fn default_rope_theta() -> f64 {
    10_000.0
}
fn default_steps() -> usize {
    10
}
fn default_min_period() -> f64 {
    4e-3
}
fn default_max_period() -> f64 {
    4.0
}
fn default_beta_alpha() -> f64 {
    1.5
}
fn default_beta_beta() -> f64 {
    1.0
}
fn default_time_scale() -> f64 {
    0.999
}
fn default_time_offset() -> f64 {
    0.001
}

impl GemmaConfig {
    /// PaliGemma's Gemma-2B.
    pub fn gemma_2b() -> Self {
        Self {
            width: 2048,
            depth: 18,
            mlp_dim: 16_384,
            num_heads: 8,
            num_kv_heads: 1,
            head_dim: 256,
            vocab_size: 257_152,
            rms_norm_eps: 1e-6,
            rope_theta: 10_000.0,
        }
    }

    /// The Gemma-300M action expert (no embedding table).
    pub fn gemma_300m() -> Self {
        Self {
            width: 1024,
            mlp_dim: 4096,
            vocab_size: 0,
            ..Self::gemma_2b()
        }
    }

    /// openpi's "dummy" variant: 4 layers of width 64, for smoke runs.
    pub fn dummy() -> Self {
        Self {
            width: 64,
            depth: 4,
            mlp_dim: 128,
            num_heads: 8,
            num_kv_heads: 1,
            head_dim: 16,
            vocab_size: 257_152,
            rms_norm_eps: 1e-6,
            rope_theta: 10_000.0,
        }
    }

    /// A preset by the variant names LeRobot and openpi use.
    pub fn variant(name: &str) -> Result<Self, ModelError> {
        match name {
            "gemma_2b" => Ok(Self::gemma_2b()),
            "gemma_300m" => Ok(Self::gemma_300m()),
            "dummy" => Ok(Self::dummy()),
            other => Err(ModelError::Config(format!(
                "unknown Gemma variant `{other}` (known: gemma_2b, gemma_300m, dummy)"
            ))),
        }
    }

    /// Reads a Hugging Face Gemma `config.json` object (`hidden_size`, `num_hidden_layers`, ...).
    pub fn from_hf_json(v: &Value) -> Result<Self, ModelError> {
        let theta = v
            .get("rope_parameters")
            .and_then(|r| r.get("rope_theta"))
            .or_else(|| v.get("rope_theta"))
            .and_then(Value::as_f64)
            .unwrap_or(10_000.0);
        Ok(Self {
            width: json_usize(v, "hidden_size")?,
            depth: json_usize(v, "num_hidden_layers")?,
            mlp_dim: json_usize(v, "intermediate_size")?,
            num_heads: json_usize(v, "num_attention_heads")?,
            num_kv_heads: json_usize(v, "num_key_value_heads")?,
            head_dim: json_usize(v, "head_dim")?,
            vocab_size: json_usize(v, "vocab_size").unwrap_or(0),
            rms_norm_eps: v
                .get("rms_norm_eps")
                .and_then(Value::as_f64)
                .unwrap_or(1e-6),
            rope_theta: theta,
        })
    }

    /// Query projection width (`num_heads * head_dim`), which may differ from `width`.
    pub fn q_width(&self) -> usize {
        self.num_heads * self.head_dim
    }

    /// Key/value projection width (`num_kv_heads * head_dim`).
    pub fn kv_width(&self) -> usize {
        self.num_kv_heads * self.head_dim
    }
}

impl SiglipConfig {
    /// SigLIP So400m/14 at 224 px, as π0 uses it.
    pub fn so400m_14() -> Self {
        Self {
            hidden_size: 1152,
            intermediate_size: 4304,
            num_layers: 27,
            num_heads: 16,
            patch_size: 14,
            image_size: 224,
            layer_norm_eps: 1e-6,
        }
    }

    /// Reads a Hugging Face `vision_config` object.
    pub fn from_hf_json(v: &Value) -> Result<Self, ModelError> {
        Ok(Self {
            hidden_size: json_usize(v, "hidden_size")?,
            intermediate_size: json_usize(v, "intermediate_size")?,
            num_layers: json_usize(v, "num_hidden_layers")?,
            num_heads: json_usize(v, "num_attention_heads")?,
            patch_size: json_usize(v, "patch_size")?,
            image_size: json_usize(v, "image_size")?,
            layer_norm_eps: v
                .get("layer_norm_eps")
                .and_then(Value::as_f64)
                .unwrap_or(1e-6),
        })
    }

    /// Tokens one camera contributes to the prefix.
    pub fn tokens_per_image(&self) -> usize {
        (self.image_size / self.patch_size).pow(2)
    }
}

impl Pi0Config {
    /// The public π0: Gemma-2B + Gemma-300M + So400m/14, 3 cameras, 48 tokens, horizon 50, dims 32.
    pub fn pi0() -> Self {
        Self {
            vlm: GemmaConfig::gemma_2b(),
            expert: GemmaConfig::gemma_300m(),
            vision: SiglipConfig::so400m_14(),
            num_cameras: 3,
            tokenizer_max_length: 48,
            chunk_size: 50,
            max_state_dim: 32,
            max_action_dim: 32,
            num_inference_steps: default_steps(),
            min_period: default_min_period(),
            max_period: default_max_period(),
            time_beta_alpha: default_beta_alpha(),
            time_beta_beta: default_beta_beta(),
            time_scale: default_time_scale(),
            time_offset: default_time_offset(),
        }
    }

    /// A tiny π0 (well under a million parameters) that runs in milliseconds on a CPU: the
    /// built-in default for smoke runs and unit tests.
    pub fn tiny() -> Self {
        let vlm = GemmaConfig {
            width: 64,
            depth: 2,
            mlp_dim: 128,
            num_heads: 4,
            num_kv_heads: 1,
            head_dim: 16,
            vocab_size: 512,
            rms_norm_eps: 1e-6,
            rope_theta: 10_000.0,
        };
        Self {
            expert: GemmaConfig {
                width: 32,
                mlp_dim: 64,
                vocab_size: 0,
                ..vlm.clone()
            },
            vlm,
            vision: SiglipConfig {
                hidden_size: 32,
                intermediate_size: 64,
                num_layers: 2,
                num_heads: 4,
                patch_size: 8,
                image_size: 32,
                layer_norm_eps: 1e-6,
            },
            num_cameras: 2,
            tokenizer_max_length: 16,
            chunk_size: 8,
            max_state_dim: 8,
            max_action_dim: 8,
            ..Self::pi0()
        }
    }

    /// A preset by name: `pi0` or `tiny`.
    pub fn preset(name: &str) -> Result<Self, ModelError> {
        match name {
            "pi0" => Ok(Self::pi0()),
            "tiny" => Ok(Self::tiny()),
            other => Err(ModelError::Config(format!(
                "unknown model preset `{other}` (known: pi0, tiny)"
            ))),
        }
    }

    /// Parses a TOML model config; unknown fields are an error that names them.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ModelError> {
        let config: Self =
            toml::from_str(text).map_err(|e| ModelError::Config(format!("{origin}: {e}")))?;
        config.validate()?;
        Ok(config)
    }

    /// Serialises to TOML (the format of `configs/`).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a Pi0Config always serialises")
    }

    /// Builds a config from a LeRobot π0 `config.json` (`"type": "pi0"`): Gemma variants by name,
    /// the vision tower is So400m/14 at `image_resolution`, cameras are the VISUAL input
    /// features plus `empty_cameras`. Call [`Self::validate`] once all overrides are applied.
    pub fn from_lerobot_json(v: &Value) -> Result<Self, ModelError> {
        if let Some(kind) = v.get("type").and_then(Value::as_str)
            && kind != "pi0"
        {
            return Err(ModelError::Config(format!(
                "config.json is for policy type `{kind}`, not `pi0`"
            )));
        }
        let mut c = Self::pi0();
        if let Some(name) = v.get("paligemma_variant").and_then(Value::as_str) {
            c.vlm = GemmaConfig::variant(name)?;
        }
        if let Some(name) = v.get("action_expert_variant").and_then(Value::as_str) {
            c.expert = GemmaConfig::variant(name)?;
            c.expert.vocab_size = 0;
        }
        if let Some(res) = v.get("image_resolution").and_then(Value::as_array)
            && let Some(side) = res.first().and_then(Value::as_u64)
        {
            c.vision.image_size = side as usize;
        }
        if let Some(features) = v.get("input_features").and_then(Value::as_object) {
            let cameras = features
                .values()
                .filter(|f| f.get("type").and_then(Value::as_str) == Some("VISUAL"))
                .count();
            let empty = v.get("empty_cameras").and_then(Value::as_u64).unwrap_or(0) as usize;
            if cameras + empty > 0 {
                c.num_cameras = cameras + empty;
            }
        }
        let set = |key: &str, slot: &mut usize| {
            if let Some(x) = v.get(key).and_then(Value::as_u64) {
                *slot = x as usize;
            }
        };
        set("chunk_size", &mut c.chunk_size);
        set("max_state_dim", &mut c.max_state_dim);
        set("max_action_dim", &mut c.max_action_dim);
        set("num_inference_steps", &mut c.num_inference_steps);
        set("tokenizer_max_length", &mut c.tokenizer_max_length);
        let setf = |key: &str, slot: &mut f64| {
            if let Some(x) = v.get(key).and_then(Value::as_f64) {
                *slot = x;
            }
        };
        setf("min_period", &mut c.min_period);
        setf("max_period", &mut c.max_period);
        setf("time_sampling_beta_alpha", &mut c.time_beta_alpha);
        setf("time_sampling_beta_beta", &mut c.time_beta_beta);
        setf("time_sampling_scale", &mut c.time_scale);
        setf("time_sampling_offset", &mut c.time_offset);
        Ok(c)
    }

    /// Replaces the tower sizes with those of Hugging Face sub-configs, as a fixture manifest's
    /// `hf_configs` holds them (`paligemma.text_config`, `paligemma.vision_config`, `gemma_expert`).
    pub fn with_hf_configs(mut self, hf: &Value) -> Result<Self, ModelError> {
        let pali = hf.get("paligemma").unwrap_or(hf);
        if let Some(text) = pali.get("text_config") {
            self.vlm = GemmaConfig::from_hf_json(text)?;
        }
        if let Some(vision) = pali.get("vision_config") {
            self.vision = SiglipConfig::from_hf_json(vision)?;
        }
        if let Some(expert) = hf.get("gemma_expert") {
            self.expert = GemmaConfig::from_hf_json(expert)?;
            self.expert.vocab_size = 0;
        }
        Ok(self)
    }

    /// Checks the invariants the joint attention relies on.
    pub fn validate(&self) -> Result<(), ModelError> {
        let err = |m: String| Err(ModelError::Config(m));
        if self.vlm.depth != self.expert.depth {
            return err(format!(
                "vlm.depth ({}) must equal expert.depth ({}): the experts share every layer's attention",
                self.vlm.depth, self.expert.depth
            ));
        }
        if (self.vlm.num_heads, self.vlm.num_kv_heads, self.vlm.head_dim)
            != (
                self.expert.num_heads,
                self.expert.num_kv_heads,
                self.expert.head_dim,
            )
        {
            return err(
                "vlm and expert must have the same num_heads, num_kv_heads and head_dim".into(),
            );
        }
        for (name, g) in [("vlm", &self.vlm), ("expert", &self.expert)] {
            if g.num_kv_heads == 0 || g.num_heads % g.num_kv_heads != 0 {
                return err(format!(
                    "{name}.num_heads must be a multiple of num_kv_heads"
                ));
            }
            if g.head_dim % 2 != 0 {
                return err(format!(
                    "{name}.head_dim must be even (RoPE rotates halves)"
                ));
            }
        }
        if self.vlm.vocab_size == 0 {
            return err("vlm.vocab_size must be positive".into());
        }
        if self.vision.patch_size == 0 || self.vision.image_size % self.vision.patch_size != 0 {
            return err("vision.image_size must be a multiple of vision.patch_size".into());
        }
        if self.vision.num_heads == 0 || self.vision.hidden_size % self.vision.num_heads != 0 {
            return err("vision.hidden_size must be a multiple of vision.num_heads".into());
        }
        if self.expert.width % 2 != 0 {
            return err("expert.width must be even (sin/cos time embedding)".into());
        }
        if self.num_cameras == 0 || self.chunk_size == 0 || self.num_inference_steps == 0 {
            return err("num_cameras, chunk_size and num_inference_steps must be positive".into());
        }
        Ok(())
    }

    /// Prefix length: camera tokens plus text tokens.
    pub fn prefix_len(&self) -> usize {
        self.num_cameras * self.vision.tokens_per_image() + self.tokenizer_max_length
    }

    /// Suffix length: one state token plus the action tokens.
    pub fn suffix_len(&self) -> usize {
        1 + self.chunk_size
    }
}

fn json_usize(v: &Value, key: &str) -> Result<usize, ModelError> {
    v.get(key)
        .and_then(Value::as_u64)
        .map(|x| x as usize)
        .ok_or_else(|| ModelError::Config(format!("missing or non-integer field `{key}`")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_preset_has_spec_sequence_lengths() {
        let c = Pi0Config::pi0();
        assert_eq!(c.vision.tokens_per_image(), 256);
        assert_eq!(c.prefix_len(), 816);
        assert_eq!(c.suffix_len(), 51);
        c.validate().unwrap();
    }

    #[test]
    fn toml_round_trip_and_unknown_field() {
        let c = Pi0Config::tiny();
        let text = c.to_toml_string();
        assert_eq!(Pi0Config::from_toml_str(&text, "t").unwrap(), c);
        let bad = format!("{text}\nbogus_field = 3\n");
        let e = Pi0Config::from_toml_str(&bad, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bogus_field") && e.contains("bad.toml"), "{e}");
    }

    #[test]
    fn lerobot_json_reads_variants_and_cameras() {
        let v: Value = serde_json::json!({
            "type": "pi0", "paligemma_variant": "gemma_2b", "action_expert_variant": "gemma_300m",
            "chunk_size": 10, "max_state_dim": 16, "max_action_dim": 12, "image_resolution": [32, 32],
            "input_features": {"a": {"type": "VISUAL"}, "b": {"type": "VISUAL"}, "s": {"type": "STATE"}},
            "empty_cameras": 1
        });
        let c = Pi0Config::from_lerobot_json(&v).unwrap();
        assert_eq!((c.num_cameras, c.chunk_size, c.max_state_dim), (3, 10, 16));
        assert_eq!(c.vision.image_size, 32);
        assert_eq!(c.expert.vocab_size, 0);
        let bad = serde_json::json!({"type": "pi0", "paligemma_variant": "gemma_7b"});
        assert!(
            Pi0Config::from_lerobot_json(&bad)
                .unwrap_err()
                .to_string()
                .contains("gemma_7b")
        );
    }

    #[test]
    fn validation_rejects_mismatched_heads() {
        let mut c = Pi0Config::tiny();
        c.expert.head_dim = 8;
        assert!(c.validate().is_err());
    }
}
