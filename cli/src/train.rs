//! `pi0 train`: fine-tune π0 from a recipe; `pi0 plot RUN`: draw a run's curves.

use std::io::IsTerminal;
use std::path::PathBuf;

use pi0_train::{Recipe, RunOptions, Trainer};

use crate::BackendArgs;

/// Arguments of `pi0 train`.
#[derive(clap::Args)]
pub struct Args {
    /// A recipe TOML, or `builtin:NAME` (tiny, pi0_libero, pi0_libero_lerobot, pi0_libero_lora).
    /// Default: the run's own recipe with --resume, else builtin:tiny.
    #[arg(long)]
    recipe: Option<String>,
    /// Run folder (checkpoints, metrics.jsonl, the generated dataset of builtin:synthetic).
    #[arg(long, default_value = "runs/tiny")]
    run: PathBuf,
    /// Continue the newest checkpoint in the run folder (the stored recipe is used).
    #[arg(long)]
    resume: bool,
    /// Initialise from a checkpoint folder (model.safetensors + pi0.toml or config.json).
    #[arg(long)]
    init: Option<PathBuf>,
    /// LeRobot dataset folder, overriding the recipe's.
    #[arg(long)]
    dataset: Option<String>,
    /// Total optimiser steps, overriding the recipe's (e.g. to extend a finished run).
    #[arg(long)]
    steps: Option<u64>,
    /// Print the parsed recipe (`--recipe`, default builtin:tiny) and exit.
    #[arg(long)]
    print_recipe: bool,
    #[command(flatten)]
    backend: BackendArgs,
}

/// Runs training and prints a one-line JSON summary.
pub fn run(args: Args) -> anyhow::Result<i32> {
    let recipe = args.recipe.as_deref().map(Recipe::load).transpose()?;
    if args.print_recipe {
        let shown = match &recipe {
            Some(r) => r.clone(),
            None => Recipe::load("builtin:tiny")?,
        };
        print!("{}", shown.to_toml_string());
        return Ok(0);
    }
    let opts = RunOptions {
        run_dir: args.run.clone(),
        resume: args.resume,
        init: args.init,
        dataset: args.dataset,
        steps: args.steps,
        device: args.backend.device()?,
        progress: std::io::stderr().is_terminal(),
    };
    let mut trainer = Trainer::prepare(recipe, opts)?;
    let summary = trainer.run()?;
    let val = trainer.validate()?;
    println!(
        "{}",
        serde_json::json!({
            "run": args.run,
            "steps_run": summary.steps,
            "step": trainer.step,
            "seconds": summary.seconds,
            "loss": summary.last.map(|s| s.loss),
            "val_loss": val.map(|v| v.0),
            "val_action_mse": val.map(|v| v.1),
            "checkpoint": summary.checkpoint,
        })
    );
    Ok(0)
}

/// Arguments of `pi0 plot`.
#[derive(clap::Args)]
pub struct PlotArgs {
    /// Run folder (with metrics.jsonl) or a metrics.jsonl file.
    run: PathBuf,
    /// Output PNG. Default: RUN/curves.png.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Renders the curves.
pub fn plot(args: PlotArgs) -> anyhow::Result<i32> {
    let (metrics, dir) = if args.run.is_dir() {
        (args.run.join("metrics.jsonl"), args.run.clone())
    } else {
        let dir = args.run.parent().map(PathBuf::from).unwrap_or_default();
        (args.run.clone(), dir)
    };
    let out = args.out.unwrap_or_else(|| dir.join("curves.png"));
    pi0_train::plot::plot_metrics(&metrics, &out)?;
    println!("{}", out.display());
    Ok(0)
}
