//! `pi0`: one command line over the framework. Each subcommand is a thin wrapper over a
//! library function; see `pi0 help <command>`.

mod bench;
mod config;
mod dataset;
mod demos;
mod eval;
mod info;
mod parity;
mod sample;
mod sim;
mod steer;
mod sweep;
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
    /// Text-latent steering: collect task latents, decode them with the logit lens.
    #[command(subcommand)]
    Steer(steer::Command),
    /// Inspect LeRobot datasets (v2.1, v3.0) and compute their normalisation statistics.
    #[command(subcommand)]
    Dataset(dataset::Command),
    /// LIBERO tasks in MuJoCo: export them from Python LIBERO, replay actions, time the simulator.
    #[command(subcommand)]
    Sim(sim::Command),
    /// Roll a policy out over LIBERO tasks: success tables, episode lengths, videos.
    Eval(eval::Args),
    /// Expert demonstrations from the simulator, written as LeRobot datasets.
    #[command(subcommand)]
    Demos(demos::Command),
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
    /// Weight and activation precision for inference: f32, bf16 or f16 (SigLIP, the projector,
    /// norms and the action head stay f32). bf16 needs a backend that has it (cuda, flex).
    #[arg(long, default_value = "f32")]
    pub dtype: String,
}

impl BackendArgs {
    /// The selected inference precision.
    pub fn dtype(&self) -> anyhow::Result<burn::tensor::DType> {
        use burn::tensor::DType;
        Ok(match self.dtype.as_str() {
            "f32" => DType::F32,
            "bf16" => DType::BF16,
            "f16" => DType::F16,
            other => anyhow::bail!("--dtype {other}: expected f32, bf16 or f16"),
        })
    }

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
        Command::Steer(c) => steer::run(c),
        Command::Plot(a) => train::plot(a),
        Command::Sim(c) => sim::run(c),
        Command::Eval(a) => eval::run(a),
        Command::Demos(c) => demos::run(c),
    };
    match result {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(2);
        }
    }
}
