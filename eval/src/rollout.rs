//! Episodes and evaluations: openpi's LIBERO protocol (warm-up no-ops, replan every k actions,
//! the suite's step limit) over many episodes in parallel — one environment and one policy per
//! worker thread — with results appended per episode so that a crashed run resumes.

use std::collections::{BTreeSet, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::env::{LiberoEnv, Reset};
use crate::error::SimError;
use crate::export::TaskExport;
use crate::policy::{EpisodeInfo, Policy};
use crate::suite::{NOOP_ACTION, Protocol, Suite};

/// One finished episode, one JSON line in `episodes.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EpisodeResult {
    /// Suite.
    pub suite: String,
    /// Task index.
    pub task: usize,
    /// Task name.
    pub task_name: String,
    /// Trial number within the task.
    pub trial: usize,
    /// Start state.
    pub reset: Reset,
    /// Whether the goal was reached.
    pub success: bool,
    /// Policy steps taken (after the warm-up).
    pub steps: usize,
    /// Wall time of the episode.
    pub wall_s: f64,
    /// Why the episode was cut short (bad action, divergence, policy error), if it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// An episode's camera frames (agentview | wrist side by side), when recorded.
pub type Frames = Vec<RgbImage>;

/// Runs one episode. `prompt` overrides the task's instruction; `record` keeps a frame per step.
pub fn run_episode(
    env: &mut LiberoEnv,
    policy: &mut dyn Policy,
    protocol: &Protocol,
    reset: Reset,
    prompt: Option<&str>,
    seed: u64,
    record: bool,
) -> (EpisodeResult, Frames) {
    let start = Instant::now();
    let spec = env.task().spec.clone();
    let info = EpisodeInfo {
        suite: spec.suite.clone(),
        task_index: spec.task_index,
        prompt: prompt.unwrap_or(&spec.language).to_string(),
        reset,
        seed,
    };
    let mut frames = Vec::new();
    let mut steps = 0;
    let outcome = (|| -> Result<bool, SimError> {
        policy.reset(&info)?;
        let images = policy.needs_images();
        let mut obs = env.reset(reset, images || record)?;
        keep_frame(record, &obs.images, &mut frames);
        for t in 0..protocol.warmup_steps {
            let last = t + 1 == protocol.warmup_steps;
            obs = env
                .step(&NOOP_ACTION, record || (images && last))?
                .observation;
            keep_frame(record, &obs.images, &mut frames);
        }
        let max = protocol.max_steps.unwrap_or(spec.max_steps);
        let mut plan: VecDeque<[f64; 7]> = VecDeque::new();
        while steps < max {
            if plan.is_empty() {
                let chunk = policy.act(&obs, env)?;
                if chunk.is_empty() {
                    return Err(SimError::Policy("empty action chunk".into()));
                }
                plan.extend(chunk.into_iter().take(protocol.replan_every.max(1)));
            }
            let action = plan.pop_front().unwrap();
            let look = record || (images && plan.is_empty());
            let out = env.step(&action, look)?;
            steps += 1;
            keep_frame(record, &out.observation.images, &mut frames);
            obs = out.observation;
            if out.success {
                return Ok(true);
            }
        }
        Ok(false)
    })();
    let (success, error) = match outcome {
        Ok(s) => (s, None),
        Err(e) => (false, Some(e.to_string())),
    };
    let result = EpisodeResult {
        suite: spec.suite.clone(),
        task: spec.task_index,
        task_name: spec.task_name.clone(),
        trial: 0,
        reset,
        success,
        steps,
        wall_s: start.elapsed().as_secs_f64(),
        error,
    };
    (result, frames)
}

fn keep_frame(record: bool, images: &[RgbImage], frames: &mut Frames) {
    if record && !images.is_empty() {
        frames.push(side_by_side(images));
    }
}

/// Camera images next to each other, left to right.
pub fn side_by_side(images: &[RgbImage]) -> RgbImage {
    let h = images.iter().map(|i| i.height()).max().unwrap_or(0);
    let w = images.iter().map(|i| i.width()).sum();
    let mut out = RgbImage::new(w, h);
    let mut x = 0;
    for img in images {
        image::imageops::replace(&mut out, img, x as i64, 0);
        x += img.width();
    }
    out
}

/// One episode to run.
#[derive(Clone, Debug)]
pub struct Job {
    /// Which task.
    pub task: Arc<TaskExport>,
    /// Trial number.
    pub trial: usize,
    /// Start state.
    pub reset: Reset,
    /// Policy seed.
    pub seed: u64,
    /// Whether to save a video.
    pub record: bool,
}

/// An evaluation: tasks × trials, run by `workers` threads.
pub struct Evaluation {
    /// Episode protocol.
    pub protocol: Protocol,
    /// Worker threads (one environment and policy each).
    pub workers: usize,
    /// Output folder: episodes.jsonl, results.json, results.md, videos/.
    pub out: PathBuf,
    /// Prompt override for every task (e.g. a libero-ood instruction or a blank prompt).
    pub prompt: Option<String>,
}

impl Evaluation {
    /// Runs the jobs not already in `out/episodes.jsonl`; returns every result (old and new).
    pub fn run(
        &self,
        jobs: Vec<Job>,
        make_policy: &(dyn Fn(usize) -> Result<Box<dyn Policy>, SimError> + Sync),
    ) -> Result<Vec<EpisodeResult>, SimError> {
        std::fs::create_dir_all(&self.out).map_err(|e| SimError::io(&self.out, e))?;
        let log_path = self.out.join("episodes.jsonl");
        let mut results = read_results(&log_path)?;
        let done: BTreeSet<(String, usize, usize)> = results
            .iter()
            .map(|r| (r.suite.clone(), r.task, r.trial))
            .collect();
        let todo: VecDeque<Job> = jobs
            .into_iter()
            .filter(|j| {
                !done.contains(&(j.task.spec.suite.clone(), j.task.spec.task_index, j.trial))
            })
            .collect();
        if !done.is_empty() {
            tracing::info!(
                "resuming: {} episodes done, {} to run",
                done.len(),
                todo.len()
            );
        }
        let total = todo.len();
        let queue = Mutex::new(todo);
        let log = Mutex::new(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&log_path)
                .map_err(|e| SimError::io(&log_path, e))?,
        );
        let fresh = Mutex::new(Vec::new());
        let first_error: Mutex<Option<SimError>> = Mutex::new(None);
        let finished = std::sync::atomic::AtomicUsize::new(0);
        let video_dir = self.out.join("videos");
        std::thread::scope(|s| {
            for w in 0..self.workers.max(1).min(total.max(1)) {
                let (queue, log, fresh, first_error, finished) =
                    (&queue, &log, &fresh, &first_error, &finished);
                let video_dir = &video_dir;
                s.spawn(move || {
                    let mut policy = match make_policy(w) {
                        Ok(p) => p,
                        Err(e) => {
                            first_error.lock().unwrap().get_or_insert(e);
                            return;
                        }
                    };
                    let mut envs: Vec<(PathBuf, LiberoEnv)> = Vec::new();
                    loop {
                        let Some(job) = queue.lock().unwrap().pop_front() else {
                            break;
                        };
                        let pos = match envs.iter().position(|(d, _)| *d == job.task.dir) {
                            Some(p) => p,
                            None => {
                                match LiberoEnv::new(job.task.clone(), self.protocol.image_size) {
                                    Ok(env) => {
                                        envs.push((job.task.dir.clone(), env));
                                        envs.len() - 1
                                    }
                                    Err(e) => {
                                        first_error.lock().unwrap().get_or_insert(e);
                                        return;
                                    }
                                }
                            }
                        };
                        let env = &mut envs[pos].1;
                        let (mut r, frames) = run_episode(
                            env,
                            policy.as_mut(),
                            &self.protocol,
                            job.reset,
                            self.prompt.as_deref(),
                            job.seed,
                            job.record,
                        );
                        r.trial = job.trial;
                        if job.record && !frames.is_empty() {
                            let name = format!(
                                "{}_{:02}_trial{:02}_{}.gif",
                                r.suite,
                                r.task,
                                r.trial,
                                if r.success { "success" } else { "failure" }
                            );
                            if let Err(e) =
                                crate::video::write_gif(&video_dir.join(name), &frames, 10)
                            {
                                tracing::warn!("video: {e}");
                            }
                        }
                        let line = serde_json::to_string(&r).expect("serialisable result");
                        {
                            let mut f = log.lock().unwrap();
                            let _ = writeln!(f, "{line}");
                            let _ = f.flush();
                        }
                        let n = finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                        tracing::info!(
                            "[{n}/{total}] {} task {} trial {}: {}{} in {} steps, {:.1} s",
                            r.suite,
                            r.task,
                            r.trial,
                            if r.success { "success" } else { "failure" },
                            r.error
                                .as_deref()
                                .map(|e| format!(" ({e})"))
                                .unwrap_or_default(),
                            r.steps,
                            r.wall_s
                        );
                        fresh.lock().unwrap().push(r);
                    }
                });
            }
        });
        if let Some(e) = first_error.into_inner().unwrap() {
            return Err(e);
        }
        results.extend(fresh.into_inner().unwrap());
        results.sort_by(|a, b| (&a.suite, a.task, a.trial).cmp(&(&b.suite, b.task, b.trial)));
        Ok(results)
    }
}

/// Reads `episodes.jsonl`, ignoring a torn last line (a crash mid-write).
pub fn read_results(path: &Path) -> Result<Vec<EpisodeResult>, SimError> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        match serde_json::from_str(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() => {
                tracing::warn!("{}: ignoring a torn last line", path.display())
            }
            Err(source) => {
                return Err(SimError::Json {
                    path: path.to_path_buf(),
                    source,
                });
            }
        }
    }
    Ok(out)
}

/// The jobs of an evaluation: for each task, `trials` episodes over its init states in order.
pub fn plan_jobs(
    tasks: &[Arc<TaskExport>],
    trials: usize,
    seed: u64,
    videos_per_task: usize,
) -> Vec<Job> {
    let mut jobs = Vec::new();
    for task in tasks {
        let n = task.init_states.len().max(1);
        for trial in 0..trials {
            jobs.push(Job {
                task: task.clone(),
                trial,
                reset: Reset::Init(trial % n),
                seed: seed.wrapping_add((task.spec.task_index * 1000 + trial) as u64),
                record: trial < videos_per_task,
            });
        }
    }
    jobs
}

/// The suite an export belongs to.
pub fn suite_of(task: &TaskExport) -> Result<Suite, SimError> {
    Suite::parse(&task.spec.suite)
}
