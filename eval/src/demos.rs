//! Demonstrations from the scripted expert: roll it out from chosen starts, keep the successful
//! episodes — both cameras as the policy sees them, the 8-d LIBERO state and the 7-d action at
//! every control step — and hand them to `pi0-data`'s writer as a LeRobot v3.0 dataset in the
//! `physical-intelligence/libero` layout. Each kept episode is staged on disk as it finishes
//! (a one-episode dataset in the staging folder), so an interrupted generation resumes: staged
//! episodes are kept and their starts not rolled out again.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use image::RgbImage;
use pi0_data::dataset::LeRobotDataset;
use pi0_data::frames::{FeatureMapping, FrameStore};
use pi0_data::writer::{DatasetSpec, NewEpisode, NewFrame, episodes_of, write_v30};

use crate::camera::to_policy_view;
use crate::env::{LiberoEnv, Reset};
use crate::error::SimError;
use crate::expert::ScriptedExpert;
use crate::export::TaskExport;
use crate::policy::{EpisodeInfo, Policy};
use crate::suite::{NOOP_ACTION, Protocol};

/// How demonstrations are recorded.
#[derive(Clone, Debug)]
pub struct DemoConfig {
    /// Successful episodes wanted per task.
    pub per_task: usize,
    /// Camera side in pixels.
    pub image_side: u32,
    /// Worker threads (one environment each).
    pub workers: usize,
    /// JPEG quality of the stored images (1–100); `None` stores PNG.
    pub jpeg_quality: Option<u8>,
    /// The rollout protocol (warm-up no-ops, which are not recorded, and the step limit).
    pub protocol: Protocol,
    /// Folder of staged episodes (created; reused by a resumed generation).
    pub staging: PathBuf,
}

impl DemoConfig {
    /// The dataset layout the episodes are written in.
    pub fn spec(&self) -> DatasetSpec {
        DatasetSpec::libero(self.image_side as usize)
    }
}

/// Staged episode of start `i` of `task` (a one-episode dataset), and the marker of a failed
/// start.
fn staged(cfg: &DemoConfig, task: &TaskExport, i: usize) -> (PathBuf, PathBuf) {
    let name = format!("{}_{:03}_{:03}", task.spec.suite, task.spec.task_index, i);
    (
        cfg.staging.join(&name),
        cfg.staging.join(format!("{name}.failed")),
    )
}

/// Reads a staged one-episode dataset back.
fn load_staged(dir: &Path, spec: &DatasetSpec) -> Result<NewEpisode, SimError> {
    let err = |e: pi0_data::error::DataError| {
        SimError::Policy(format!("staged demo {}: {e}", dir.display()))
    };
    let ds = LeRobotDataset::open(dir).map_err(err)?;
    let mapping = FeatureMapping {
        cameras: spec.image_keys.iter().cloned().map(Some).collect(),
        state: spec.state.0.clone(),
        actions: spec.action.0.clone(),
    };
    let store = FrameStore::load(&ds, &mapping).map_err(err)?;
    episodes_of(&ds, &store)
        .pop()
        .ok_or_else(|| SimError::Policy(format!("staged demo {}: no episode", dir.display())))
}

/// The starts tried for a task, in order: its init states, then the exporter's sampled resets.
pub fn starts(task: &TaskExport) -> Vec<Reset> {
    (0..task.init_states.len())
        .map(Reset::Init)
        .chain((0..task.spec.extra_resets.len()).map(Reset::Sampled))
        .collect()
}

/// What one task's generation gave.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TaskDemos {
    /// Task index in its suite.
    pub task: usize,
    /// The instruction stored with the episodes.
    pub language: String,
    /// Starts tried.
    pub attempts: usize,
    /// Episodes kept (successes, at most `per_task`).
    pub kept: usize,
    /// Failures and errors, with the start and the reason.
    pub failures: Vec<String>,
}

fn encode(img: &RgbImage, jpeg_quality: Option<u8>) -> Result<Vec<u8>, SimError> {
    let view = to_policy_view(img);
    let mut out = std::io::Cursor::new(Vec::new());
    let r = match jpeg_quality {
        Some(q) => view.write_with_encoder(image::codecs::jpeg::JpegEncoder::new_with_quality(
            &mut out, q,
        )),
        None => view.write_to(&mut out, image::ImageFormat::Png),
    };
    r.map_err(|e| SimError::Render(format!("encoding a frame: {e}")))?;
    Ok(out.into_inner())
}

/// Rolls the expert out once from `reset`, recording every control step; `Ok(None)` when the
/// episode did not succeed within the step limit.
pub fn record_episode(
    env: &mut LiberoEnv,
    expert: &mut ScriptedExpert,
    reset: Reset,
    cfg: &DemoConfig,
) -> Result<Option<NewEpisode>, SimError> {
    let spec = env.task().spec.clone();
    expert.reset(&EpisodeInfo {
        suite: spec.suite.clone(),
        task_index: spec.task_index,
        prompt: spec.language.clone(),
        reset,
        seed: 0,
    })?;
    let mut obs = env.reset(reset, cfg.protocol.warmup_steps == 0)?;
    for t in 0..cfg.protocol.warmup_steps {
        let last = t + 1 == cfg.protocol.warmup_steps;
        obs = env.step(&NOOP_ACTION, last)?.observation;
    }
    let max = cfg.protocol.max_steps.unwrap_or(spec.max_steps);
    let mut frames = Vec::new();
    for _ in 0..max {
        let action = expert.act(&obs, env)?[0];
        frames.push(NewFrame {
            images: obs
                .images
                .iter()
                .map(|i| encode(i, cfg.jpeg_quality))
                .collect::<Result<_, _>>()?,
            state: obs.state.iter().map(|&v| v as f32).collect(),
            action: action.iter().map(|&v| v as f32).collect(),
        });
        let out = env.step(&action, true)?;
        obs = out.observation;
        if out.success {
            return Ok(Some(NewEpisode {
                task: spec.language.clone(),
                frames,
            }));
        }
    }
    Ok(None)
}

/// Records `cfg.per_task` successful episodes of every task (trying its starts in order, on
/// `cfg.workers` threads, staging each as it succeeds); returns the episodes, task by task in
/// start order, and a summary.
pub fn generate(
    tasks: &[Arc<TaskExport>],
    cfg: &DemoConfig,
) -> Result<(Vec<NewEpisode>, Vec<TaskDemos>), SimError> {
    // Refuse a task the expert cannot do before rolling anything out.
    for task in tasks {
        crate::expert::check_task(&LiberoEnv::new(task.clone(), cfg.image_side)?)?;
    }
    std::fs::create_dir_all(&cfg.staging).map_err(|e| SimError::io(&cfg.staging, e))?;
    let spec = cfg.spec();
    let mut episodes = Vec::new();
    let mut report = Vec::new();
    for task in tasks {
        let starts = starts(task);
        // What an interrupted run already did.
        let done: Vec<usize> = (0..starts.len())
            .filter(|&i| staged(cfg, task, i).0.join("meta/info.json").exists())
            .collect();
        let skip: Vec<usize> = (0..starts.len())
            .filter(|&i| done.contains(&i) || staged(cfg, task, i).1.exists())
            .collect();
        if !done.is_empty() {
            tracing::info!(
                "{} task {}: {} demos staged by an earlier run",
                task.spec.suite,
                task.spec.task_index,
                done.len()
            );
        }
        let kept: Mutex<Vec<usize>> = Mutex::new(done);
        let failures: Mutex<Vec<String>> = Mutex::new(Vec::new());
        let next = AtomicUsize::new(0);
        let fatal: Mutex<Option<SimError>> = Mutex::new(None);
        let label = format!("{} task {}", task.spec.suite, task.spec.task_index);
        std::thread::scope(|s| {
            for _ in 0..cfg.workers.max(1) {
                s.spawn(|| {
                    let mut env = match LiberoEnv::new(task.clone(), cfg.image_side) {
                        Ok(e) => e,
                        Err(e) => {
                            *fatal.lock().unwrap() = Some(e);
                            return;
                        }
                    };
                    let mut expert = ScriptedExpert::default();
                    loop {
                        if kept.lock().unwrap().len() >= cfg.per_task
                            || fatal.lock().unwrap().is_some()
                        {
                            return;
                        }
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        let Some(&reset) = starts.get(i) else { return };
                        if skip.contains(&i) {
                            continue;
                        }
                        let (dir, failed) = staged(cfg, task, i);
                        let reason = match record_episode(&mut env, &mut expert, reset, cfg) {
                            Ok(Some(ep)) => {
                                if let Err(e) = write_v30(&dir, &spec, &[ep]) {
                                    *fatal.lock().unwrap() =
                                        Some(SimError::Policy(format!("{}: {e}", dir.display())));
                                    return;
                                }
                                let mut k = kept.lock().unwrap();
                                k.push(i);
                                tracing::info!("{label}: demo {} from {reset:?}", k.len());
                                continue;
                            }
                            Ok(None) => "step limit".to_string(),
                            Err(e) => e.to_string(),
                        };
                        tracing::warn!("{label}: {reset:?}: {reason}");
                        let _ = std::fs::write(&failed, &reason);
                        failures
                            .lock()
                            .unwrap()
                            .push(format!("{reset:?}: {reason}"));
                    }
                });
            }
        });
        if let Some(e) = fatal.into_inner().unwrap() {
            return Err(e);
        }
        let mut kept = kept.into_inner().unwrap();
        kept.sort();
        kept.truncate(cfg.per_task);
        let failures = failures.into_inner().unwrap();
        report.push(TaskDemos {
            task: task.spec.task_index,
            language: task.spec.language.clone(),
            attempts: next.load(Ordering::SeqCst).min(starts.len()),
            kept: kept.len(),
            failures,
        });
        if kept.len() < cfg.per_task {
            return Err(SimError::Policy(format!(
                "{label}: only {} of {} demos succeeded from its {} starts",
                kept.len(),
                cfg.per_task,
                starts.len()
            )));
        }
        for i in kept {
            episodes.push(load_staged(&staged(cfg, task, i).0, &spec)?);
        }
    }
    Ok((episodes, report))
}
