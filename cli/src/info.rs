//! `pi0 info --checkpoint DIR`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use pi0_model::checkpoint::{key_plan, load_checkpoint_config, read_header};
use pi0_model::params::param_infos;

/// Arguments of `pi0 info`.
#[derive(clap::Args)]
pub struct Args {
    /// Checkpoint folder (model.safetensors with pi0.toml or LeRobot's config.json).
    #[arg(long)]
    checkpoint: PathBuf,
}

/// Prints the config, parameters per part and the detected key layout; nothing is allocated
/// for the weights (shapes are read from the header and the lazily built model).
pub fn run(args: Args) -> anyhow::Result<i32> {
    let (config, source) = load_checkpoint_config(&args.checkpoint)?;
    println!("config source: {source:?}");
    println!("{}", config.to_toml_string());
    let model = config.init(&burn::tensor::Device::flex());
    let mut parts: BTreeMap<String, usize> = BTreeMap::new();
    let mut total = 0usize;
    let infos = param_infos(&model);
    for p in &infos {
        let part = p.path.split('.').next().unwrap_or("").to_string();
        *parts.entry(part).or_default() += p.numel();
        total += p.numel();
    }
    println!("parameters:");
    for (part, n) in &parts {
        println!("  {part:<22} {n:>14}");
    }
    println!("  {:<22} {total:>14}", "total");
    let weights = args.checkpoint.join("model.safetensors");
    if weights.exists() {
        let header = read_header(&weights)?;
        let plan = key_plan(&header.keys().cloned().collect());
        let mut dtypes: BTreeMap<&str, usize> = BTreeMap::new();
        for h in header.values() {
            *dtypes.entry(h.dtype.as_str()).or_default() += 1;
        }
        println!(
            "layout: {} ({} tensors, dtypes {dtypes:?})",
            plan.layout,
            header.len()
        );
        if !plan.ignored.is_empty() {
            println!("ignored (unused by π0): {}", plan.ignored.join(", "));
        }
        let report = pi0_model::checkpoint::mismatch_report(
            &header,
            &plan,
            &pi0_model::checkpoint::expected_shapes(&model),
        );
        if report.is_empty() {
            println!(
                "keys: all {} model parameters present with matching shapes",
                infos.len()
            );
        } else {
            println!("keys: MISMATCH\n{report}");
            return Ok(1);
        }
    } else {
        println!("no model.safetensors in {}", args.checkpoint.display());
    }
    Ok(0)
}
