//! `pi0 sample --checkpoint DIR --obs FILE`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use burn::tensor::{Bool, DType, Device, Int, Tensor, TensorData};
use pi0_model::checkpoint::load_pretrained;
use pi0_model::observation::Observation;
use pi0_model::preprocess::{image_to_tensor, read_image};
use pi0_model::tensor_io::{TensorFile, to_vec, write_f32_tensors};
use pi0_model::{Pi0, PromptTokenizer};
use serde_json::Value;

use crate::BackendArgs;

/// Arguments of `pi0 sample`.
#[derive(clap::Args)]
pub struct Args {
    /// Checkpoint folder (model.safetensors + pi0.toml or config.json); `builtin:tiny` for a
    /// random tiny model.
    #[arg(long)]
    checkpoint: String,
    /// The observation: a `.safetensors` file (image_{i} [B,3,S,S] in [-1,1], image_mask_{i},
    /// lang_tokens, lang_masks, state, optional noise) or a `.json` file
    /// `{"prompt": "...", "state": [...], "images": ["a.png", null, ...]}`; omit to use a
    /// synthetic observation (all cameras grey, empty prompt, zero state).
    #[arg(long)]
    obs: Option<PathBuf>,
    /// Seed of the sampling noise (ignored when the observation file holds `noise`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the chunk here (`.json` or `.safetensors`) instead of printing JSON.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    backend: BackendArgs,
}

/// Samples and prints (or writes) the normalised, padded action chunk `[B, H, A]`.
pub fn run(args: Args) -> anyhow::Result<i32> {
    let device = args.backend.device()?;
    let (model, tokenizer_dir) = if let Some(preset) = args.checkpoint.strip_prefix("builtin:") {
        device.seed(args.seed);
        (pi0_model::Pi0Config::preset(preset)?.init(&device), None)
    } else {
        let dir = PathBuf::from(&args.checkpoint);
        let (model, layout) = load_pretrained(&dir, &device, DType::F32)?;
        tracing::info!("loaded {} ({layout} layout)", dir.display());
        (model, Some(dir))
    };
    let model = model.with_dtype(args.backend.dtype()?);
    let (obs, noise) = match &args.obs {
        Some(path) if path.extension().is_some_and(|e| e == "safetensors") => {
            read_safetensors_obs(&model, path, &device)?
        }
        Some(path) => (
            read_json_obs(&model, path, tokenizer_dir.as_deref(), &device)?,
            None,
        ),
        None => (synthetic_obs(&model, &device), None),
    };
    model.check_observation(&obs)?;
    let noise = match noise {
        Some(n) => n,
        None => {
            device.seed(args.seed);
            model.sample_noise(obs.batch_size(), &device)
        }
    };
    let start = std::time::Instant::now();
    let actions = model.sample_actions(&obs, noise, None).actions;
    let dims = actions.dims();
    let values = to_vec(actions);
    tracing::info!("sampled {dims:?} in {:.3} s", start.elapsed().as_secs_f64());
    match &args.out {
        Some(path) if path.extension().is_some_and(|e| e == "safetensors") => {
            let mut m = BTreeMap::new();
            m.insert("actions".to_string(), (dims.to_vec(), values));
            write_f32_tensors(path, &m)?;
        }
        Some(path) => {
            let text = serde_json::to_string(&chunk_json(&values, dims))?;
            pi0_model::checkpoint::write_atomic(path, text.as_bytes())?;
        }
        None => println!("{}", serde_json::to_string(&chunk_json(&values, dims))?),
    }
    Ok(0)
}

fn chunk_json(values: &[f32], [b, h, a]: [usize; 3]) -> Value {
    let batch: Vec<Vec<Vec<f32>>> = (0..b)
        .map(|i| {
            (0..h)
                .map(|t| values[(i * h + t) * a..(i * h + t + 1) * a].to_vec())
                .collect()
        })
        .collect();
    serde_json::json!({ "actions": batch })
}

fn read_safetensors_obs(
    model: &Pi0,
    path: &Path,
    device: &Device,
) -> anyhow::Result<(Observation, Option<Tensor<3>>)> {
    let file = TensorFile::open(path)?;
    let inputs = pi0_model::parity::read_inputs_partial(&file, model.config.num_cameras, device)?;
    Ok(inputs)
}

fn synthetic_obs(model: &Pi0, device: &Device) -> Observation {
    let c = &model.config;
    let s = c.vision.image_size;
    let mut token_mask = vec![false; c.tokenizer_max_length];
    token_mask[0] = true;
    let mut tokens = vec![0i64; c.tokenizer_max_length];
    tokens[0] = PromptTokenizer::PALIGEMMA_BOS as i64 % c.vlm.vocab_size as i64;
    Observation {
        images: (0..c.num_cameras)
            .map(|_| Tensor::zeros([1, 3, s, s], device))
            .collect(),
        image_masks: (0..c.num_cameras)
            .map(|_| Tensor::<1, Bool>::full([1], true, device))
            .collect(),
        tokens: Tensor::<2, Int>::from_data(
            TensorData::new(tokens, [1, c.tokenizer_max_length]),
            device,
        ),
        token_mask: Tensor::<2, Bool>::from_data(
            TensorData::new(token_mask, [1, c.tokenizer_max_length]),
            device,
        ),
        state: Tensor::zeros([1, c.max_state_dim], device),
    }
}

fn read_json_obs(
    model: &Pi0,
    path: &Path,
    tokenizer_dir: Option<&Path>,
    device: &Device,
) -> anyhow::Result<Observation> {
    let c = &model.config;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let prompt = v["prompt"]
        .as_str()
        .with_context(|| format!("{}: missing string field `prompt`", path.display()))?;
    let Some(dir) = tokenizer_dir else {
        bail!("a JSON observation needs a tokenizer: use a checkpoint folder with tokenizer.json");
    };
    let tok = PromptTokenizer::from_file(&dir.join("tokenizer.json"), c.tokenizer_max_length)?;
    let p = tok.encode(prompt)?;
    let state: Vec<f32> = v["state"]
        .as_array()
        .with_context(|| format!("{}: missing array field `state`", path.display()))?
        .iter()
        .map(|x| x.as_f64().map(|x| x as f32))
        .collect::<Option<_>>()
        .with_context(|| format!("{}: `state` must hold numbers", path.display()))?;
    if state.len() > c.max_state_dim {
        bail!(
            "{}: state has {} values, the model takes at most {}",
            path.display(),
            state.len(),
            c.max_state_dim
        );
    }
    let mut padded = state.clone();
    padded.resize(c.max_state_dim, 0.0);
    let images = v["images"].as_array().cloned().unwrap_or_default();
    if images.len() > c.num_cameras {
        bail!(
            "{}: {} images for {} camera slots",
            path.display(),
            images.len(),
            c.num_cameras
        );
    }
    let s = c.vision.image_size;
    let mut tensors = Vec::new();
    let mut masks = Vec::new();
    for i in 0..c.num_cameras {
        match images.get(i).and_then(Value::as_str) {
            Some(file) => {
                let img = read_image(&base.join(file))?;
                tensors.push(image_to_tensor(&img, s as u32, device).unsqueeze::<4>());
                masks.push(true);
            }
            None => {
                tensors.push(Tensor::<4>::full([1, 3, s, s], -1.0, device));
                masks.push(false);
            }
        }
    }
    let l = c.tokenizer_max_length;
    let ids: Vec<i64> = p.ids.iter().map(|x| *x as i64).collect();
    Ok(Observation {
        images: tensors,
        image_masks: masks
            .into_iter()
            .map(|m| Tensor::<1, Bool>::full([1], m, device))
            .collect(),
        tokens: Tensor::<2, Int>::from_data(TensorData::new(ids, [1, l]), device),
        token_mask: Tensor::<2, Bool>::from_data(TensorData::new(p.mask, [1, l]), device),
        state: Tensor::<2>::from_data(TensorData::new(padded, [1, c.max_state_dim]), device),
    })
}
