//! `pi0 dataset info|stats DIR`.

use std::path::PathBuf;

use pi0_data::LeRobotDataset;
use pi0_data::stats::{compute_stats, stats_to_json};

/// Subcommands of `pi0 dataset`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Version, fps, episodes, frames, tasks and features with shapes.
    Info {
        /// Dataset root (holds meta/ and data/).
        dir: PathBuf,
    },
    /// Normalisation statistics as JSON in LeRobot's stats.json shape.
    Stats {
        /// Dataset root.
        dir: PathBuf,
        /// Also write them to DIR/meta/stats.json (atomically).
        #[arg(long)]
        write: bool,
    },
}

/// Runs a dataset subcommand.
pub fn run(cmd: Command) -> anyhow::Result<i32> {
    match cmd {
        Command::Info { dir } => {
            let ds = LeRobotDataset::open(&dir)?;
            println!("dataset: {}", dir.display());
            println!("version: {} ({:?})", ds.info.codebase_version, ds.version);
            println!("fps: {}", ds.info.fps);
            println!("episodes: {}", ds.episodes.len());
            println!("frames: {}", ds.num_frames());
            println!("tasks ({}):", ds.tasks.len());
            for (i, t) in ds.tasks.iter().enumerate() {
                println!("  {i}: {t}");
            }
            println!("features:");
            for (name, f) in &ds.info.features {
                println!("  {name:<32} {:<8} {:?}", f.dtype, f.shape);
            }
        }
        Command::Stats { dir, write } => {
            let ds = LeRobotDataset::open(&dir)?;
            let json = serde_json::to_string_pretty(&stats_to_json(&compute_stats(&ds)?))?;
            println!("{json}");
            if write {
                let path = dir.join("meta/stats.json");
                pi0_model::checkpoint::write_atomic(&path, json.as_bytes())?;
                eprintln!("wrote {}", path.display());
            }
        }
    }
    Ok(0)
}
