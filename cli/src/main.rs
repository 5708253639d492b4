//! `pi0`: one command line over the framework. Each subcommand is a thin wrapper over a
//! library function; see `pi0 help <command>`.

mod bench;
mod config;
mod dataset;
mod info;
mod parity;
mod sample;
mod train;

use clap::{Parser, Subcommand};

/// Train, evaluate and steer the π0 vision-language-action model.
#[derive(Parser)]
#[command(name = "pi0", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Recompute a reference dump (fixture folder) and report the error of every tensor.
    Parity(parity::Args),
    /// Sample an action chunk for one observation.
    Sample(sample::Args),
    /// Print a checkpoint's config, parameter counts per part and key layout.
    Info(info::Args),
    /// Time sampling and a training step; report peak memory.
    Bench(bench::Args),
    /// Print a model preset as TOML (the format of configs/).
    Config(config::Args),
    /// Fine-tune π0 from a recipe (default: the tiny model on the synthetic dataset).
    Train(train::Args),
    /// Draw a run's loss, validation and learning-rate curves to a PNG.
    Plot(train::PlotArgs),
    /// Inspect LeRobot datasets (v2.1, v3.0) and compute their normalisation statistics.
    #[command(subcommand)]
    Dataset(dataset::Command),
}

/// Compute backend and device index, shared by the commands that run the model.
#[derive(clap::Args, Clone, Debug)]
pub struct BackendArgs {
    /// flex (CPU, default), ndarray, wgpu or cuda; GPU backends need their cargo feature.
    #[arg(long, default_value = "flex")]
    pub backend: String,
    /// Device index for GPU backends.
    #[arg(long, default_value_t = 0)]
    pub device: usize,
}

impl BackendArgs {
    /// The selected Burn device.
    pub fn device(&self) -> anyhow::Result<burn::tensor::Device> {
        let backend: pi0_model::device::Backend = self.backend.parse()?;
        Ok(backend.device(self.device)?)
    }
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Parity(a) => parity::run(a),
        Command::Sample(a) => sample::run(a),
        Command::Info(a) => info::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Config(a) => config::run(a),
        Command::Dataset(c) => dataset::run(c),
        Command::Train(a) => train::run(a),
        Command::Plot(a) => train::plot(a),
    };
    match result {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(2);
        }
    }
}
