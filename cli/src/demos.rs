//! `pi0 demos generate`: demonstrations from the scripted expert, written as a LeRobot v3.0
//! dataset in the `physical-intelligence/libero` layout.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use pi0_data::writer::write_v30;
use pi0_eval::demos::{DemoConfig, generate};
use pi0_eval::export::{exports_root, load_task, suite_index};
use pi0_eval::{Protocol, Suite};
use serde_json::json;

/// `pi0 demos …`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Roll the scripted expert out and write its successful episodes as a dataset.
    Generate(GenerateArgs),
}

/// Arguments of `pi0 demos generate`.
#[derive(clap::Args)]
pub struct GenerateArgs {
    /// The suite (libero_goal, libero_spatial, …).
    #[arg(long)]
    suite: String,
    /// Task indices (comma-separated, required): pick-and-place tasks, e.g. libero_goal's
    /// 1,2,4,6,8,9; any other task is refused before anything runs.
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<usize>,
    /// Successful episodes per task (from the init states in order, then sampled resets).
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Camera side in pixels (LIBERO datasets: 256).
    #[arg(long, default_value_t = 256)]
    image_size: u32,
    /// Store images as PNG instead of JPEG (quality 95).
    #[arg(long)]
    png: bool,
    /// Worker threads.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// The dataset folder to create (must not exist). Episodes are staged in `OUT.partial/`
    /// as they succeed; running the same command again after an interruption resumes there.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `pi0 demos`.
pub fn run(c: Command) -> anyhow::Result<i32> {
    let Command::Generate(a) = c;
    if a.out.exists() {
        bail!("{} exists: pick a new dataset folder", a.out.display());
    }
    if a.tasks.is_empty() {
        bail!("--tasks: name the pick-and-place tasks (e.g. --tasks 1,2,4,6,8,9 for libero_goal)");
    }
    let suite = Suite::parse(&a.suite)?;
    let root = exports_root();
    suite_index(&root, suite, Some(&a.tasks))?;
    let tasks = a
        .tasks
        .iter()
        .map(|&t| load_task(&root, suite, t).map(Arc::new))
        .collect::<Result<Vec<_>, _>>()?;
    let cfg = DemoConfig {
        per_task: a.episodes,
        image_side: a.image_size,
        workers: a.workers,
        jpeg_quality: (!a.png).then_some(95),
        protocol: Protocol::default(),
        staging: PathBuf::from(format!("{}.partial", a.out.display())),
    };
    let start = Instant::now();
    let (episodes, report) = generate(&tasks, &cfg)?;
    let frames: usize = episodes.iter().map(|e| e.frames.len()).sum();
    write_v30(&a.out, &cfg.spec(), &episodes)?;
    std::fs::remove_dir_all(&cfg.staging)
        .with_context(|| format!("removing {}", cfg.staging.display()))?;
    println!(
        "{}",
        json!({"out": a.out, "suite": suite.name(), "episodes": episodes.len(), "frames": frames,
               "seconds": start.elapsed().as_secs_f64(), "tasks": report})
    );
    Ok(0)
}
