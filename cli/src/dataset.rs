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
    /// Rewrite a v2.1 (or v3.0) dataset as v3.0: images, state, actions, tasks.
    Convert {
        /// Source dataset root.
        src: PathBuf,
        /// New dataset root (must not exist).
        dst: PathBuf,
    },
    /// Frames per second of the training loader (decode, resize to the model side, chunking).
    Bench {
        /// Dataset root.
        dir: PathBuf,
        /// Samples per batch.
        #[arg(long, default_value_t = 32)]
        batch: usize,
        /// Timed batches.
        #[arg(long, default_value_t = 20)]
        steps: u64,
        /// Decode threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Model image side.
        #[arg(long, default_value_t = 224)]
        image_size: u32,
        /// Apply the training augmentations.
        #[arg(long)]
        augment: bool,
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
        Command::Convert { src, dst } => {
            let ds = LeRobotDataset::open(&src)?;
            pi0_data::writer::convert_to_v30(&ds, &dst)?;
            eprintln!(
                "wrote {} ({} episodes, {} frames, v3.0)",
                dst.display(),
                ds.episodes.len(),
                ds.num_frames()
            );
        }
        Command::Bench {
            dir,
            batch,
            steps,
            threads,
            image_size,
            augment,
        } => bench(&dir, batch, steps, threads, image_size, augment)?,
    }
    Ok(0)
}

fn bench(
    dir: &std::path::Path,
    batch: usize,
    steps: u64,
    threads: usize,
    image_size: u32,
    augment: bool,
) -> anyhow::Result<()> {
    use pi0_data::frames::{FeatureMapping, FrameStore};
    use pi0_data::loader::{Loader, LoaderConfig};
    use pi0_data::transforms::Augment;
    let start = std::time::Instant::now();
    let ds = LeRobotDataset::open(dir)?;
    let mut mapping = FeatureMapping::libero();
    mapping
        .cameras
        .retain(|c| c.as_ref().is_none_or(|k| ds.info.features.contains_key(k)));
    let store = std::sync::Arc::new(FrameStore::load(&ds, &mapping)?);
    let load_s = start.elapsed().as_secs_f64();
    let aug = |crop_rotate| {
        augment.then_some(Augment {
            crop_rotate,
            color: true,
        })
    };
    let config = LoaderConfig {
        image_size,
        threads,
        augment: (0..mapping.cameras.len()).map(|i| aug(i == 0)).collect(),
        ..LoaderConfig::pi0_libero(batch, 0, false)
    };
    let loader = std::sync::Arc::new(Loader::new(store, config)?);
    let stream = loader.stream(0);
    stream.recv()??; // warm-up batch
    let t = std::time::Instant::now();
    for _ in 0..steps {
        stream.recv()??;
    }
    let secs = t.elapsed().as_secs_f64();
    let fps = (steps as usize * batch) as f64 / secs;
    println!(
        "{}",
        serde_json::json!({"impl": "pi0-data", "frames_per_s": fps, "batch": batch, "steps": steps, "threads": threads,
            "image_size": image_size, "augment": augment, "store_load_s": load_s, "cameras": mapping.cameras.len()})
    );
    Ok(())
}
