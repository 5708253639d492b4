//! `pi0 sim export|replay|bench`: LIBERO tasks in MuJoCo.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use pi0_eval::env::{LiberoEnv, Reset};
use pi0_eval::export::{exports_root, load_task, suite_index};
use pi0_eval::policy::read_actions;
use pi0_eval::{Suite, camera};
use serde_json::json;

/// `pi0 sim …`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Export a suite's tasks from Python LIBERO (once per machine; cached by content hash).
    Export(ExportArgs),
    /// Replay a JSON list of 7-d actions exactly as Python LIBERO does after
    /// `env.seed(0); env.reset(); env.set_init_state(init_states[K])`.
    Replay(ReplayArgs),
    /// Environment steps per second: no cameras, both cameras every 5th step, every step.
    Bench(BenchArgs),
}

/// Arguments of `pi0 sim export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// libero_goal, libero_spatial, libero_object, libero_10, libero_90, libero_goal_ood,
    /// libero_spatial_ood, libero_object_ood.
    #[arg(long)]
    suite: String,
    /// Task indices (comma-separated); default all.
    #[arg(long, value_delimiter = ',')]
    tasks: Option<Vec<usize>>,
}

/// Arguments of `pi0 sim replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The suite.
    #[arg(long)]
    suite: String,
    /// Task index in LIBERO's benchmark order.
    #[arg(long)]
    task: usize,
    /// Init state index.
    #[arg(long, default_value_t = 0)]
    init: usize,
    /// JSON list of 7-d actions.
    #[arg(long)]
    actions: PathBuf,
    /// Output JSON `{"qpos", "qvel", "success", "steps"}`; printed when omitted.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write the final cameras (robosuite's raw orientation) as PNGs into this folder.
    #[arg(long)]
    images: Option<PathBuf>,
    /// Camera side in pixels (with --images).
    #[arg(long, default_value_t = 256)]
    image_size: u32,
}

/// Arguments of `pi0 sim bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// The suite.
    #[arg(long, default_value = "libero_goal")]
    suite: String,
    /// Task index.
    #[arg(long, default_value_t = 0)]
    task: usize,
    /// Timed steps per mode.
    #[arg(long, default_value_t = 100)]
    steps: usize,
    /// Camera side.
    #[arg(long, default_value_t = 256)]
    image_size: u32,
    /// Environments stepped in parallel (one per thread).
    #[arg(long, default_value_t = 1)]
    workers: usize,
}

/// Runs a `pi0 sim` command.
pub fn run(cmd: Command) -> anyhow::Result<i32> {
    match cmd {
        Command::Export(a) => {
            let suite = Suite::parse(&a.suite)?;
            let root = exports_root();
            let entries = suite_index(&root, suite, a.tasks.as_deref())?;
            for e in entries
                .iter()
                .filter(|e| a.tasks.as_ref().is_none_or(|t| t.contains(&e.index)))
            {
                let folder = e.folder.as_ref().map(|f| root.join(suite.name()).join(f));
                println!(
                    "{}",
                    json!({"suite": suite.name(), "task": e.index, "name": e.name, "folder": folder})
                );
            }
            Ok(0)
        }
        Command::Replay(a) => replay(a),
        Command::Bench(a) => bench(a),
    }
}

fn replay(a: ReplayArgs) -> anyhow::Result<i32> {
    let suite = Suite::parse(&a.suite)?;
    let task = Arc::new(load_task(&exports_root(), suite, a.task)?);
    let actions = read_actions(&a.actions)?;
    let mut env = LiberoEnv::new(task, a.image_size)?;
    env.reset(Reset::Init(a.init), false)?;
    let mut success = false;
    let n = actions.len();
    for (i, action) in actions.iter().enumerate() {
        let out = env.step(action, a.images.is_some() && i + 1 == n)?;
        success = out.success;
        if let Some(dir) = &a.images
            && i + 1 == n
        {
            std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
            for (img, name) in out.observation.images.iter().zip(pi0_eval::env::CAMERAS) {
                let p = dir.join(format!("{name}.png"));
                camera::to_robosuite_raw(img)
                    .save(&p)
                    .with_context(|| p.display().to_string())?;
            }
        }
    }
    let v = json!({"qpos": env.qpos(), "qvel": env.qvel(), "success": success, "steps": n});
    match &a.out {
        Some(p) => pi0_model::checkpoint::write_atomic(p, serde_json::to_string(&v)?.as_bytes())?,
        None => println!("{v}"),
    }
    Ok(0)
}

fn bench(a: BenchArgs) -> anyhow::Result<i32> {
    let suite = Suite::parse(&a.suite)?;
    let task = Arc::new(load_task(&exports_root(), suite, a.task)?);
    let mut results = serde_json::Map::new();
    // Never, every 5th step (what a policy replanning every 5 actions asks for), every step.
    for every in [0usize, 5, 1] {
        let start = Instant::now();
        let per_worker: Vec<anyhow::Result<(f64, f64)>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..a.workers.max(1))
                .map(|w| {
                    let task = task.clone();
                    let (steps, side) = (a.steps, a.image_size);
                    s.spawn(move || -> anyhow::Result<(f64, f64)> {
                        let t0 = Instant::now();
                        let mut env = LiberoEnv::new(task, side)?;
                        env.reset(Reset::Init(w % 50), every > 0)?;
                        let build = t0.elapsed().as_secs_f64();
                        let t1 = Instant::now();
                        for i in 0..steps {
                            let f = (i as f64 * 0.37).sin();
                            let action = [
                                0.3 * f,
                                -0.3 * f,
                                0.2 * f,
                                0.0,
                                0.0,
                                0.1 * f,
                                if i % 40 < 20 { -1.0 } else { 1.0 },
                            ];
                            env.step(&action, every > 0 && (i + 1) % every == 0)?;
                        }
                        Ok((build, t1.elapsed().as_secs_f64()))
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("bench worker panicked"))
                .collect()
        });
        let mut build = 0.0f64;
        let mut busy = 0.0f64;
        for r in per_worker {
            let (b, t) = r?;
            build = build.max(b);
            busy = busy.max(t);
        }
        let total_steps = (a.steps * a.workers.max(1)) as f64;
        let key = match every {
            0 => "no_cameras",
            1 => "cameras_every_step",
            _ => "cameras_every_5th_step",
        };
        results.insert(
            key.into(),
            json!({"steps_per_s": total_steps / busy, "setup_s": build, "wall_s": start.elapsed().as_secs_f64()}),
        );
    }
    let v = json!({"suite": suite.name(), "task": a.task, "workers": a.workers, "steps": a.steps,
        "image_size": a.image_size, "cameras": pi0_eval::env::CAMERAS, "results": results});
    println!("{v}");
    Ok(0)
}
