//! `pi0 steer collect|decode`: text latents of a task from its demonstrations, and the logit
//! lens over them.

use std::path::PathBuf;

use burn::tensor::DType;
use pi0_data::frames::FeatureMapping;
use pi0_model::{PromptTokenizer, load_pretrained};
use pi0_steer::TextLatent;
use pi0_steer::capture::{CollectSpec, collect_latent};
use pi0_steer::lens::{decode_ids, obscure_prompt};

use crate::BackendArgs;

/// Steering commands.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Average the prefix residual stream over a task's demonstration frames into a latent.
    Collect(CollectArgs),
    /// Decode a latent's text slots at a layer into tokens (logit lens); write an obscure prompt.
    Decode(DecodeArgs),
    /// Single-layer TLI ablation: evaluate with the interpolation at each layer alone; writes a
    /// success-per-layer table and plot.
    Sweep(crate::sweep::Args),
}

/// Arguments of `pi0 steer collect`.
#[derive(clap::Args)]
pub struct CollectArgs {
    /// Checkpoint folder (model.safetensors, config, tokenizer.json).
    #[arg(long)]
    checkpoint: PathBuf,
    /// LeRobot dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// Task string, exactly as in the dataset.
    #[arg(long)]
    task: String,
    /// Episodes of the task, the first ones by index (paper: 20).
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Frames of each episode, START..END (paper: 0..120).
    #[arg(long, default_value = "0..120")]
    frames: String,
    /// `libero` or `libero_openpi` feature names.
    #[arg(long, default_value = "libero")]
    mapping: String,
    /// Frames per prefix pass.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Store every prefix position, not only the text slots.
    #[arg(long)]
    all_positions: bool,
    /// Output latent (.safetensors).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    backend: BackendArgs,
}

/// Arguments of `pi0 steer decode`.
#[derive(clap::Args)]
pub struct DecodeArgs {
    /// Checkpoint folder the latent was captured with.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Latent file.
    #[arg(long)]
    latent: PathBuf,
    /// Layer to decode (0 returns the prompt).
    #[arg(long, default_value_t = 1)]
    layer: usize,
    /// Slots to decode (default: the latent's prompt length).
    #[arg(long)]
    slots: Option<usize>,
    /// Write the obscure prompt (BOS + decoded ids + "\n") as JSON `{"prompt_ids": [...]}`.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    backend: BackendArgs,
}

/// Runs a steering command.
pub fn run(command: Command) -> anyhow::Result<i32> {
    match command {
        Command::Sweep(a) => crate::sweep::run(a),
        Command::Collect(a) => {
            let device = a.backend.device()?;
            let (model, _) = load_pretrained(&a.checkpoint, &device, DType::F32)?;
            let model = model.with_dtype(a.backend.dtype()?);
            let c = &model.config;
            let tok = PromptTokenizer::from_file(
                &a.checkpoint.join("tokenizer.json"),
                c.tokenizer_max_length,
            )?;
            let (start, end) = a
                .frames
                .split_once("..")
                .and_then(|(s, e)| Some((s.parse().ok()?, e.parse().ok()?)))
                .ok_or_else(|| anyhow::anyhow!("--frames {}: expected START..END", a.frames))?;
            let spec = CollectSpec {
                task: a.task.clone(),
                episodes: a.episodes,
                frames: (start, end),
                batch_size: a.batch,
                all_positions: a.all_positions,
            };
            let t0 = std::time::Instant::now();
            let latent = collect_latent(
                &model,
                &tok,
                &a.dataset,
                &FeatureMapping::preset(&a.mapping)?.with_slots(c.num_cameras)?,
                &spec,
                &device,
            )?;
            let secs = t0.elapsed().as_secs_f64();
            latent.save(&a.out)?;
            println!(
                "{}",
                serde_json::json!({
                    "out": a.out,
                    "frames": latent.meta.count,
                    "episodes": latent.meta.episodes,
                    "seconds": secs,
                    "frames_per_s": latent.meta.count as f64 / secs,
                    "shape": [latent.layers(), latent.slots, latent.width],
                })
            );
            Ok(0)
        }
        Command::Decode(a) => {
            let device = a.backend.device()?;
            let (model, _) = load_pretrained(&a.checkpoint, &device, DType::F32)?;
            let latent = TextLatent::load(&a.latent)?;
            latent.check_fits(&model.config, &a.latent)?;
            let slots = a.slots.unwrap_or(latent.meta.prompt_ids.len());
            let ids = decode_ids(&model, &latent, a.layer, slots)?;
            let tok = PromptTokenizer::from_file(
                &a.checkpoint.join("tokenizer.json"),
                model.config.tokenizer_max_length,
            )?;
            let text = tok.inner().decode(&ids, false).unwrap_or_default();
            let bos = latent
                .meta
                .prompt_ids
                .first()
                .copied()
                .unwrap_or(PromptTokenizer::PALIGEMMA_BOS);
            let newline = tok.inner().token_to_id("\n").unwrap_or(108);
            let prompt = obscure_prompt(&ids, bos, newline);
            if let Some(out) = &a.out {
                let json = serde_json::json!({ "prompt_ids": prompt, "layer": a.layer, "task": latent.meta.task });
                pi0_model::checkpoint::write_atomic(out, json.to_string().as_bytes())?;
            }
            println!(
                "{}",
                serde_json::json!({ "layer": a.layer, "ids": ids, "text": text, "task": latent.meta.task, "prompt_ids": prompt })
            );
            Ok(0)
        }
    }
}
