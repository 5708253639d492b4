//! `pi0 eval`: roll a policy out over LIBERO tasks and write success tables and videos.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use pi0_eval::export::{exports_root, load_task, suite_index};
use pi0_eval::pi0_policy::Pi0Policy;
use pi0_eval::policy::{Policy, ReplayPolicy};
use pi0_eval::rollout::{Evaluation, plan_jobs};
use pi0_eval::{Protocol, SimError, Suite, report};
use pi0_steer::preset::{Experiment, OodPreset};
use serde_json::json;

use crate::BackendArgs;

/// Arguments of `pi0 eval`.
#[derive(clap::Args, Clone)]
pub struct Args {
    /// The suite.
    #[arg(long)]
    pub suite: String,
    /// Task indices (comma-separated); default all of the suite.
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<usize>>,
    /// `pi0` (needs --checkpoint), `expert` (the scripted pick-and-place expert) or `replay`
    /// (needs --actions).
    #[arg(long, default_value = "pi0")]
    pub policy: String,
    /// π0 checkpoint folder.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// JSON list of 7-d actions for `--policy replay`.
    #[arg(long)]
    pub actions: Option<PathBuf>,
    /// Steering on every inference call: an intervention file (TOML, `kind = …`; see steer/) for
    /// all tasks, or an experiment preset — blank, mask, blank_latent, libero_ood_tli,
    /// libero_ood_tli_tei, libero_ood_blank_tli, libero_ood_switch — set per task from
    /// steer/presets/libero_ood.toml and the latents in --latents.
    #[arg(long)]
    pub steer: Option<PathBuf>,
    /// Folder of base-task latents `<id>.safetensors` (ids in the 40-task LIBERO order) for the
    /// experiment presets of --steer.
    #[arg(long)]
    pub latents: Option<PathBuf>,
    /// Instruction given instead of each task's own.
    #[arg(long)]
    pub prompt: Option<String>,
    /// Episodes per task (over the init states in order).
    #[arg(long, default_value_t = 50)]
    pub trials: usize,
    /// Worker threads, one environment and one policy each.
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// GIF videos of the first K trials of each task.
    #[arg(long, default_value_t = 0)]
    pub videos: usize,
    /// Policy steps per episode (default: the suite's limit).
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// Actions executed per chunk before replanning.
    #[arg(long, default_value_t = 5)]
    pub replan: usize,
    /// Seed of the policy's sampling noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (episodes.jsonl, results.md, results.json, videos/); re-running resumes.
    #[arg(long)]
    pub out: PathBuf,
    /// Delta dims made absolute for checkpoints without a training recipe (openpi pi0_libero: 6).
    #[arg(long, default_value_t = 6)]
    pub delta_dims: usize,
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// What `pi0 eval` steers with.
#[derive(Clone, Debug)]
pub enum Steering {
    /// Nothing.
    None,
    /// One intervention on every task.
    All(pi0_steer::Intervention),
    /// An experiment preset, resolved per task.
    Experiment(Experiment),
}

impl Steering {
    /// `--steer`: an intervention file, or a preset name.
    pub fn parse(a: &Args) -> anyhow::Result<Self> {
        let Some(p) = &a.steer else {
            return Ok(Steering::None);
        };
        if p.is_file() {
            let text = std::fs::read_to_string(p).with_context(|| p.display().to_string())?;
            let i = toml::from_str(&text)
                .with_context(|| format!("{}: not a steering intervention", p.display()))?;
            return Ok(Steering::All(i));
        }
        let name = p.display().to_string();
        let Some(e) = Experiment::parse(&name) else {
            let names: Vec<&str> = Experiment::NAMES.iter().map(|(n, _)| *n).collect();
            bail!(
                "--steer {name}: no such file, and not a preset ({})",
                names.join(", ")
            );
        };
        if e.needs_latents() && a.latents.is_none() {
            bail!("--steer {name} needs --latents DIR (base-task latents <id>.safetensors)");
        }
        Ok(Steering::Experiment(e))
    }
}

/// Runs `pi0 eval`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let steering = Steering::parse(&a)?;
    let (rows, title) = evaluate(&a, steering, &a.out)?;
    print!("{}", report::markdown(&rows, &title));
    Ok(0)
}

/// One evaluation of `a`'s tasks and policy with `intervention`, written to `out`; returns the
/// table rows (task rows, then the suite's) and its title.
pub fn evaluate(
    a: &Args,
    steering: Steering,
    out: &std::path::Path,
) -> anyhow::Result<(Vec<report::Row>, String)> {
    let suite = Suite::parse(&a.suite)?;
    let root = exports_root();
    let index = suite_index(&root, suite, a.tasks.as_deref())?;
    let wanted: Vec<usize> = match &a.tasks {
        Some(t) => t.clone(),
        None => index.iter().map(|e| e.index).collect(),
    };
    let mut tasks = Vec::new();
    for t in &wanted {
        tasks.push(Arc::new(load_task(&root, suite, *t)?));
    }
    let protocol = Protocol {
        replan_every: a.replan,
        max_steps: a.max_steps,
        ..Protocol::default()
    };
    let jobs = plan_jobs(&tasks, a.trials, a.seed, a.videos);
    // Per-task interventions of an experiment preset, resolved (and their latents named) now.
    let per_task = match &steering {
        Steering::Experiment(e) => {
            let ood = OodPreset::libero_ood();
            let latents = a.latents.clone().unwrap_or_default();
            let mut plan = Vec::new();
            for t in &tasks {
                let s = &t.spec;
                let prompt = s.task_name.replace('_', " ");
                let i = e
                    .intervention(&s.suite, s.task_index, &prompt, &ood, &latents)
                    .with_context(|| format!("{} task {}", s.suite, s.task_index))?;
                plan.push(((s.suite.clone(), s.task_index), i));
            }
            plan
        }
        _ => Vec::new(),
    };
    let intervention = match &steering {
        Steering::All(i) => Some(i.clone()),
        _ => None,
    };
    let device = a.backend.device()?;
    let dtype = a.backend.dtype()?;
    match a.policy.as_str() {
        "pi0" if a.checkpoint.is_none() => bail!("--policy pi0 needs --checkpoint DIR"),
        "replay" if a.actions.is_none() => bail!("--policy replay needs --actions FILE"),
        "pi0" | "replay" | "expert" => {}
        other => bail!("--policy {other}: expected pi0, expert or replay"),
    }
    let make = |_worker: usize| -> Result<Box<dyn Policy>, SimError> {
        Ok(match a.policy.as_str() {
            "pi0" => {
                let p =
                    Pi0Policy::load(a.checkpoint.as_ref().unwrap(), &device, dtype, a.delta_dims)?;
                match &intervention {
                    Some(i) => Box::new(p.with_steering(i.clone())?),
                    None if !per_task.is_empty() => {
                        Box::new(p.with_steering_per_task(per_task.clone())?)
                    }
                    None => Box::new(p),
                }
            }
            "replay" => Box::new(ReplayPolicy::from_file(a.actions.as_ref().unwrap())?),
            _ => Box::new(pi0_eval::expert::ScriptedExpert::default()),
        })
    };
    let eval = Evaluation {
        protocol,
        workers: a.workers,
        out: out.to_path_buf(),
        prompt: a.prompt.clone(),
    };
    let start = Instant::now();
    let results = eval.run(jobs, &make)?;
    let wall = start.elapsed().as_secs_f64();
    let title = format!("{} — {} policy", suite.name(), a.policy);
    let rows = report::write(
        out,
        &results,
        &title,
        json!({"suite": suite.name(), "policy": a.policy, "checkpoint": a.checkpoint,
               "intervention": intervention,
               "steer_preset": match &steering { Steering::Experiment(e) => Some(e.name()), _ => None },
               "latents": a.latents, "prompt": a.prompt, "trials": a.trials, "seed": a.seed,
               "workers": a.workers, "wall_s_this_invocation": wall}),
    )?;
    Ok((rows, title))
}
