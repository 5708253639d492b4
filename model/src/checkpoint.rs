//! Checkpoints: the safetensors key layouts of openpi-PyTorch and LeRobot, loading with a full
//! mismatch report, and atomic saving.
//!
//! Every name mapping lives in [`PARTS`]: one row per model part, giving the Burn prefix and
//! the prefix each layout uses. Within a part the sub-names are the same everywhere; the
//! per-parameter differences (Linear weights transposed, LayerNorm `gamma`/`beta`) are
//! burn-store's `PyTorchToBurnAdapter`. Tied embeddings and the unused `lm_head`s are the only
//! special cases, handled in [`key_plan`].

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use burn::tensor::DType;
use burn_store::{
    BurnToPyTorchAdapter, FloatCastAdapter, KeyRemapper, ModuleAdapter, ModuleSnapshot,
    PyTorchToBurnAdapter, SafetensorsStore,
};
use serde_json::Value;

use crate::config::Pi0Config;
use crate::error::ModelError;
use crate::params::param_infos;
use crate::pi0::Pi0;

/// The key layouts π0 checkpoints come in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointLayout {
    /// openpi's PyTorch `model.safetensors`: `paligemma_with_expert.paligemma.model.…`, no prefix.
    OpenPi,
    /// LeRobot ≥ 0.4 / transformers ≥ 4.52: the openpi keys under `model.`.
    LeRobot,
    /// Older LeRobot (`lerobot/pi0`): `paligemma.language_model.model.…`, `paligemma.vision_tower.…`.
    LeRobotLegacy,
}

impl std::fmt::Display for CheckpointLayout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::OpenPi => "openpi",
            Self::LeRobot => "lerobot",
            Self::LeRobotLegacy => "lerobot-legacy",
        })
    }
}

impl std::str::FromStr for CheckpointLayout {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "openpi" => Ok(Self::OpenPi),
            "lerobot" => Ok(Self::LeRobot),
            "lerobot-legacy" => Ok(Self::LeRobotLegacy),
            other => Err(ModelError::Config(format!(
                "unknown checkpoint layout `{other}` (known: openpi, lerobot, lerobot-legacy)"
            ))),
        }
    }
}

/// `(Burn prefix, openpi/LeRobot prefix, legacy LeRobot prefix)`; LeRobot adds `model.` to both.
const PARTS: &[(&str, &str, &str)] = &[
    (
        "vision.",
        "paligemma_with_expert.paligemma.model.vision_tower.vision_model.",
        "paligemma_with_expert.paligemma.vision_tower.vision_model.",
    ),
    (
        "projector.",
        "paligemma_with_expert.paligemma.model.multi_modal_projector.linear.",
        "paligemma_with_expert.paligemma.multi_modal_projector.linear.",
    ),
    (
        "vlm.",
        "paligemma_with_expert.paligemma.model.language_model.",
        "paligemma_with_expert.paligemma.language_model.model.",
    ),
    (
        "expert.",
        "paligemma_with_expert.gemma_expert.model.",
        "paligemma_with_expert.gemma_expert.model.",
    ),
    ("state_proj.", "state_proj.", "state_proj."),
    ("action_in_proj.", "action_in_proj.", "action_in_proj."),
    (
        "action_time_mlp_in.",
        "action_time_mlp_in.",
        "action_time_mlp_in.",
    ),
    (
        "action_time_mlp_out.",
        "action_time_mlp_out.",
        "action_time_mlp_out.",
    ),
    ("action_out_proj.", "action_out_proj.", "action_out_proj."),
];

/// Older LeRobot files name the time MLP `time_mlp_*`: `(old, current)` Burn prefixes.
const ALIASES: &[(&str, &str)] = &[
    ("time_mlp_in.", "action_time_mlp_in."),
    ("time_mlp_out.", "action_time_mlp_out."),
];

/// Language-model heads that π0 never uses; with no `embed_tokens` in the file the first one
/// present is the (tied) embedding table.
const LM_HEADS: &[&str] = &[
    "paligemma_with_expert.paligemma.lm_head.weight",
    "paligemma_with_expert.paligemma.language_model.lm_head.weight",
];
const EXPERT_LM_HEAD: &str = "paligemma_with_expert.gemma_expert.lm_head.weight";
const EMBED_TOKENS: &str = "vlm.embed_tokens.weight";

impl CheckpointLayout {
    fn root(self) -> &'static str {
        match self {
            Self::OpenPi => "",
            Self::LeRobot | Self::LeRobotLegacy => "model.",
        }
    }

    fn file_prefix(self, part: &(&str, &'static str, &'static str)) -> String {
        let body = match self {
            Self::LeRobotLegacy => part.2,
            _ => part.1,
        };
        format!("{}{}", self.root(), body)
    }

    /// Detects the layout from a file's keys.
    pub fn detect<'a>(keys: impl IntoIterator<Item = &'a str> + Clone) -> Self {
        let lerobot = keys.clone().into_iter().any(|k| k.starts_with("model."));
        let legacy = keys.into_iter().any(|k| {
            k.contains("paligemma.language_model.model.") || k.contains("paligemma.vision_tower.")
        });
        match (lerobot, legacy) {
            (_, true) => Self::LeRobotLegacy,
            (true, false) => Self::LeRobot,
            (false, false) => Self::OpenPi,
        }
    }

    /// The file key of a Burn parameter path (torch-side name, e.g. LayerNorm `weight`).
    pub fn file_key(self, burn_key: &str) -> String {
        for part in PARTS {
            if let Some(rest) = burn_key.strip_prefix(part.0) {
                return format!("{}{rest}", self.file_prefix(part));
            }
        }
        burn_key.to_string()
    }

    /// The Burn path of a file key, or `None` for keys of no known part.
    pub fn burn_key(self, file_key: &str) -> Option<String> {
        for part in PARTS {
            if let Some(rest) = file_key.strip_prefix(&self.file_prefix(part)) {
                return Some(format!("{}{rest}", part.0));
            }
        }
        let rest = file_key.strip_prefix(self.root())?;
        ALIASES
            .iter()
            .find_map(|(old, new)| rest.strip_prefix(old).map(|r| format!("{new}{r}")))
    }
}

/// Name, shape and dtype of one tensor in a safetensors header.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorHeader {
    /// Shape.
    pub shape: Vec<usize>,
    /// safetensors dtype name, e.g. `F32`, `BF16`.
    pub dtype: String,
}

/// Reads only the header of a safetensors file, with clear errors for truncated or corrupt files.
pub fn read_header(path: &Path) -> Result<BTreeMap<String, TensorHeader>, ModelError> {
    use std::io::Read;
    let bad = |message: String| ModelError::Safetensors {
        path: path.to_path_buf(),
        message,
    };
    let mut file = std::fs::File::open(path).map_err(|e| ModelError::io(path, e))?;
    let file_len = file.metadata().map_err(|e| ModelError::io(path, e))?.len();
    let mut len_bytes = [0u8; 8];
    file.read_exact(&mut len_bytes)
        .map_err(|_| bad(format!("file is {file_len} bytes, too short for a header")))?;
    let header_len = u64::from_le_bytes(len_bytes);
    if header_len > 100_000_000 || 8 + header_len > file_len {
        return Err(bad(format!(
            "header length {header_len} does not fit in a file of {file_len} bytes (truncated?)"
        )));
    }
    let mut header = vec![0u8; header_len as usize];
    file.read_exact(&mut header)
        .map_err(|e| bad(format!("reading header: {e}")))?;
    let json: Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("header is not JSON: {e}")))?;
    let obj = json
        .as_object()
        .ok_or_else(|| bad("header is not a JSON object".into()))?;
    let data_len = file_len - 8 - header_len;
    let mut out = BTreeMap::new();
    for (name, entry) in obj {
        if name == "__metadata__" {
            continue;
        }
        let dtype = entry["dtype"]
            .as_str()
            .ok_or_else(|| bad(format!("tensor `{name}` has no dtype")))?
            .to_string();
        let shape: Vec<usize> = entry["shape"]
            .as_array()
            .ok_or_else(|| bad(format!("tensor `{name}` has no shape")))?
            .iter()
            .map(|d| d.as_u64().map(|d| d as usize))
            .collect::<Option<_>>()
            .ok_or_else(|| bad(format!("tensor `{name}` has a malformed shape")))?;
        let end = entry["data_offsets"][1]
            .as_u64()
            .ok_or_else(|| bad(format!("tensor `{name}` has no data_offsets")))?;
        if end > data_len {
            return Err(bad(format!(
                "tensor `{name}` ends at byte {end} of a {data_len}-byte data section (truncated)"
            )));
        }
        out.insert(name.clone(), TensorHeader { shape, dtype });
    }
    Ok(out)
}

/// How each file key maps onto the model.
#[derive(Debug, Clone)]
pub struct KeyPlan {
    /// The layout that was detected.
    pub layout: CheckpointLayout,
    /// File key → Burn path, for every tensor that will be loaded.
    pub load: BTreeMap<String, String>,
    /// File keys that are known and deliberately not loaded (unused `lm_head`s).
    pub ignored: Vec<String>,
}

/// Maps the keys of a file onto Burn paths, resolving the tied embedding.
pub fn key_plan(keys: &BTreeSet<String>) -> KeyPlan {
    let layout = CheckpointLayout::detect(keys.iter().map(String::as_str));
    let mut load = BTreeMap::new();
    let mut ignored = Vec::new();
    let has_embed = keys
        .iter()
        .any(|k| layout.burn_key(k).as_deref() == Some(EMBED_TOKENS));
    let mut tied_done = false;
    for key in keys {
        let bare = key.strip_prefix(layout.root()).unwrap_or(key);
        if LM_HEADS.contains(&bare) {
            if !has_embed && !tied_done {
                load.insert(key.clone(), EMBED_TOKENS.to_string());
                tied_done = true;
            } else {
                ignored.push(key.clone());
            }
            continue;
        }
        if bare == EXPERT_LM_HEAD {
            ignored.push(key.clone());
            continue;
        }
        if let Some(burn) = layout.burn_key(key) {
            load.insert(key.clone(), burn);
        }
    }
    KeyPlan {
        layout,
        load,
        ignored,
    }
}

/// The Burn path → expected (torch-layout) shape of every parameter of a model.
pub fn expected_shapes(model: &Pi0) -> BTreeMap<String, Vec<usize>> {
    param_infos(model)
        .iter()
        .map(|p| {
            let (torch_path, shape) = p.torch_form();
            (torch_path, shape)
        })
        .collect()
}

/// Compares a file's header with a model: every missing, unexpected and mis-shaped key, one
/// per line, in file-key names. Empty when they match.
pub fn mismatch_report(
    header: &BTreeMap<String, TensorHeader>,
    plan: &KeyPlan,
    expected: &BTreeMap<String, Vec<usize>>,
) -> String {
    let mut report = String::new();
    let mut seen = BTreeSet::new();
    for (file_key, burn_key) in &plan.load {
        let found = &header[file_key];
        match expected.get(burn_key) {
            None => {
                let _ = writeln!(
                    report,
                    "unexpected: {file_key} {:?} {}",
                    found.shape, found.dtype
                );
            }
            Some(shape) if *shape != found.shape => {
                let _ = writeln!(
                    report,
                    "wrong shape: {file_key}: file {:?}, model {:?}",
                    found.shape, shape
                );
            }
            Some(_) => {}
        }
        if !found.dtype.starts_with('F') && found.dtype != "BF16" {
            let _ = writeln!(report, "unsupported dtype: {file_key} is {}", found.dtype);
        }
        seen.insert(burn_key.clone());
    }
    for key in header.keys() {
        if !plan.load.contains_key(key) && !plan.ignored.contains(key) {
            let h = &header[key];
            let _ = writeln!(report, "unexpected: {key} {:?} {}", h.shape, h.dtype);
        }
    }
    for (burn_key, shape) in expected {
        if !seen.contains(burn_key) {
            let _ = writeln!(
                report,
                "missing: {} {:?}",
                plan.layout.file_key(burn_key),
                shape
            );
        }
    }
    report
}

/// File → Burn renames for burn-store: the layout's part prefixes, the old time-MLP names,
/// and the tied `lm_head` when it stands in for the embedding.
fn remapper(plan: &KeyPlan) -> KeyRemapper {
    let layout = plan.layout;
    let mut patterns: Vec<(String, String)> = PARTS
        .iter()
        .map(|part| {
            (
                format!("^{}", regex_escape(&layout.file_prefix(part))),
                part.0.to_string(),
            )
        })
        .collect();
    for (old, new) in ALIASES {
        patterns.push((
            format!("^{}{}", regex_escape(layout.root()), regex_escape(old)),
            new.to_string(),
        ));
    }
    for (file_key, burn_key) in &plan.load {
        if layout.burn_key(file_key).as_deref() != Some(burn_key.as_str()) {
            patterns.push((format!("^{}$", regex_escape(file_key)), burn_key.clone()));
        }
    }
    KeyRemapper::from_patterns(patterns).expect("escaped keys are valid regexes")
}

fn regex_escape(s: &str) -> String {
    s.chars()
        .flat_map(|c| {
            if "\\.+*?()|[]{}^$".contains(c) {
                vec!['\\', c]
            } else {
                vec![c]
            }
        })
        .collect()
}

/// Loads a safetensors checkpoint in any supported layout into `model`, casting every tensor
/// to `dtype`. The header is checked against the model first, so that a mismatch lists every
/// missing, unexpected and mis-shaped key with the detected layout before anything is loaded.
pub fn load_checkpoint(
    model: &mut Pi0,
    path: &Path,
    dtype: DType,
) -> Result<CheckpointLayout, ModelError> {
    let header = read_header(path)?;
    let keys: BTreeSet<String> = header.keys().cloned().collect();
    let plan = key_plan(&keys);
    let report = mismatch_report(&header, &plan, &expected_shapes(model));
    if !report.is_empty() {
        return Err(ModelError::CheckpointMismatch {
            path: path.to_path_buf(),
            layout: plan.layout.to_string(),
            report,
        });
    }
    let adapter = PyTorchToBurnAdapter.chain(FloatCastAdapter::to(dtype));
    let mut store = SafetensorsStore::from_file(path)
        .remap(remapper(&plan))
        .with_from_adapter(adapter)
        .allow_partial(true)
        .validate(true);
    let result = model
        .load_from(&mut store)
        .map_err(|e| ModelError::Safetensors {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    if !result.missing.is_empty() || !result.errors.is_empty() {
        let mut report = String::new();
        for (key, why) in &result.missing {
            let _ = writeln!(report, "missing: {key} ({why})");
        }
        for e in &result.errors {
            let _ = writeln!(report, "error: {e}");
        }
        return Err(ModelError::CheckpointMismatch {
            path: path.to_path_buf(),
            layout: plan.layout.to_string(),
            report,
        });
    }
    Ok(plan.layout)
}

/// Writes `model` as safetensors in `layout` (torch conventions: Linear weights `[out, in]`),
/// atomically: a temporary file in the same folder, then a rename.
pub fn save_checkpoint(
    model: &Pi0,
    path: &Path,
    layout: CheckpointLayout,
) -> Result<(), ModelError> {
    let patterns: Vec<(String, String)> = PARTS
        .iter()
        .map(|part| {
            (
                format!("^{}", regex_escape(part.0)),
                layout.file_prefix(part),
            )
        })
        .collect();
    let remap = KeyRemapper::from_patterns(patterns).expect("escaped prefixes are valid regexes");
    let tmp = temp_path(path);
    let mut store = SafetensorsStore::from_file(&tmp)
        .with_to_adapter(BurnToPyTorchAdapter)
        .remap(remap)
        .metadata("format", "pt")
        .metadata("pi0_layout", layout.to_string());
    let result = model.save_into(&mut store);
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(ModelError::Safetensors {
            path: path.to_path_buf(),
            message: format!("saving: {e}"),
        });
    }
    std::fs::rename(&tmp, path).map_err(|e| ModelError::io(path, e))
}

/// `dir/.name.tmp-PID`: the temporary twin of `path` used for atomic writes.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Writes `text` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    let tmp = temp_path(path);
    std::fs::write(&tmp, bytes).map_err(|e| ModelError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| ModelError::io(path, e))
}

/// Where a checkpoint folder's config comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigSource {
    /// The project's own `pi0.toml`.
    Pi0Toml,
    /// LeRobot's `config.json` with tower sizes from a fixture `manifest.json`.
    LeRobotJsonWithManifest,
    /// LeRobot's `config.json` alone (variant presets).
    LeRobotJson,
}

/// Finds the config of a checkpoint folder: `pi0.toml` if present, else LeRobot's
/// `config.json`, whose tower sizes are replaced by a reference manifest's `hf_configs` when
/// `manifest.json` sits in the folder or its parent (the fixture layout).
pub fn load_checkpoint_config(dir: &Path) -> Result<(Pi0Config, ConfigSource), ModelError> {
    let toml_path = dir.join("pi0.toml");
    if toml_path.exists() {
        let text =
            std::fs::read_to_string(&toml_path).map_err(|e| ModelError::io(&toml_path, e))?;
        return Ok((
            Pi0Config::from_toml_str(&text, &toml_path.display().to_string())?,
            ConfigSource::Pi0Toml,
        ));
    }
    let json_path = dir.join("config.json");
    let json = read_json(&json_path)?;
    let config = Pi0Config::from_lerobot_json(&json)
        .map_err(|e| ModelError::Config(format!("{}: {e}", json_path.display())))?;
    let manifest = [dir.join("manifest.json"), dir.join("../manifest.json")]
        .into_iter()
        .find(|p| p.exists());
    if let Some(manifest) = manifest {
        let m = read_json(&manifest)?;
        if let Some(hf) = m.get("hf_configs") {
            let config = config
                .with_hf_configs(hf)
                .map_err(|e| ModelError::Config(format!("{}: {e}", manifest.display())))?;
            config
                .validate()
                .map_err(|e| ModelError::Config(format!("{}: {e}", manifest.display())))?;
            return Ok((config, ConfigSource::LeRobotJsonWithManifest));
        }
    }
    config
        .validate()
        .map_err(|e| ModelError::Config(format!("{}: {e}", json_path.display())))?;
    Ok((config, ConfigSource::LeRobotJson))
}

/// Reads and parses a JSON file.
pub fn read_json(path: &Path) -> Result<Value, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|e| ModelError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| ModelError::Config(format!("{}: {e}", path.display())))
}

/// Builds π0 from a checkpoint folder (`model.safetensors` + config) on `device`.
pub fn load_pretrained(
    dir: &Path,
    device: &burn::tensor::Device,
    dtype: DType,
) -> Result<(Pi0, CheckpointLayout), ModelError> {
    let (config, _) = load_checkpoint_config(dir)?;
    let mut model = config.init(device);
    let layout = load_checkpoint(&mut model, &dir.join("model.safetensors"), dtype)?;
    Ok((model, layout))
}

/// Saves a checkpoint folder: `model.safetensors` in `layout` and `pi0.toml`.
pub fn save_pretrained(
    model: &Pi0,
    dir: &Path,
    layout: CheckpointLayout,
) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|e| ModelError::io(dir, e))?;
    save_checkpoint(model, &dir.join("model.safetensors"), layout)?;
    write_atomic(
        &dir.join("pi0.toml"),
        model.config.to_toml_string().as_bytes(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_round_trip_every_part() {
        for layout in [
            CheckpointLayout::OpenPi,
            CheckpointLayout::LeRobot,
            CheckpointLayout::LeRobotLegacy,
        ] {
            for burn in [
                "vision.encoder.layers.3.mlp.fc1.weight",
                "vlm.embed_tokens.weight",
                "expert.norm.weight",
                "action_out_proj.bias",
            ] {
                let file = layout.file_key(burn);
                assert_eq!(
                    layout.burn_key(&file).as_deref(),
                    Some(burn),
                    "{layout} {file}"
                );
                let detected = CheckpointLayout::detect([file.as_str(), "x"]);
                if burn.starts_with("vision") || burn.starts_with("vlm") {
                    assert_eq!(detected, layout, "{file}");
                }
            }
        }
        assert_eq!(
            CheckpointLayout::LeRobot
                .burn_key("model.time_mlp_in.weight")
                .as_deref(),
            Some("action_time_mlp_in.weight")
        );
    }

    #[test]
    fn tied_lm_head_becomes_the_embedding() {
        let keys: BTreeSet<String> = [
            "model.paligemma_with_expert.paligemma.lm_head.weight",
            "model.paligemma_with_expert.gemma_expert.lm_head.weight",
            "model.state_proj.weight",
        ]
        .into_iter()
        .map(String::from)
        .collect();
        let plan = key_plan(&keys);
        assert_eq!(plan.layout, CheckpointLayout::LeRobot);
        assert_eq!(
            plan.load["model.paligemma_with_expert.paligemma.lm_head.weight"],
            EMBED_TOKENS
        );
        assert_eq!(
            plan.ignored,
            ["model.paligemma_with_expert.gemma_expert.lm_head.weight"]
        );
    }
}
