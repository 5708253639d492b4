//! `pi0 parity --fixture DIR`.

use std::path::PathBuf;

use crate::BackendArgs;

/// Arguments of `pi0 parity`.
#[derive(clap::Args)]
pub struct Args {
    /// Fixture folder: checkpoint/, inputs.safetensors, outputs.safetensors, grads.safetensors, manifest.json.
    #[arg(long)]
    fixture: PathBuf,
    /// Largest accepted norm-wise relative error.
    #[arg(long, default_value_t = 1e-4)]
    tolerance: f64,
    #[command(flatten)]
    backend: BackendArgs,
}

/// Prints the table and exits 0 only when every tensor is within tolerance.
pub fn run(args: Args) -> anyhow::Result<i32> {
    let device = args.backend.device()?;
    let report = pi0_model::parity::run_parity(&args.fixture, &device, args.tolerance)?;
    println!("{}", report.render());
    Ok(if report.failed() == 0 { 0 } else { 1 })
}
