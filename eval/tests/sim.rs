//! The simulator against Python LIBERO: replaying the exporter's reference actions must give
//! the same states (≤ 1e-6), proprio states, success flags and camera images (≤ 1/255 mean),
//! and the compiled goals must give Python's verdicts on every probe state — for one task of
//! each suite and three libero-ood tasks. Tasks are exported on first use (scripts/setup_sim.sh
//! installs the export venv). Plus bad input, rollouts, resuming and reports.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use pi0_eval::env::{CAMERAS, LiberoEnv, Reset};
use pi0_eval::export::{SimState, TaskExport, exports_root, load_task, read_json};
use pi0_eval::policy::{Policy, ReplayPolicy};
use pi0_eval::rollout::{Evaluation, plan_jobs, read_results};
use pi0_eval::{Protocol, SimError, Suite, camera, report};
use serde::Deserialize;

/// The tasks checked against Python: (suite, task index).
const CHECKED: [(&str, usize); 9] = [
    ("libero_goal", 0),
    ("libero_goal", 1),
    ("libero_spatial", 0),
    ("libero_object", 0),
    ("libero_10", 0),
    ("libero_90", 0),
    ("libero_goal_ood", 8),
    ("libero_spatial_ood", 0),
    ("libero_object_ood", 0),
];

#[derive(Deserialize)]
struct Reference {
    state8_step0: Vec<f64>,
    steps: Vec<RefStep>,
    images: Vec<RefImage>,
    probes: Vec<Probe>,
}

#[derive(Deserialize)]
struct RefStep {
    step: usize,
    action: Vec<f64>,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    success: bool,
    state8: Vec<f64>,
}

#[derive(Deserialize)]
struct RefImage {
    camera: String,
    step: usize,
    file: String,
}

#[derive(Deserialize)]
struct Probe {
    how: String,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    leaves: Vec<bool>,
    success: bool,
}

/// Exports run one at a time (each is a Python process).
fn task(suite: &str, index: usize) -> Arc<TaskExport> {
    static LOCK: OnceLock<std::sync::Mutex<()>> = OnceLock::new();
    let _guard = LOCK.get_or_init(Default::default).lock().unwrap();
    let suite = Suite::parse(suite).unwrap();
    Arc::new(
        load_task(&exports_root(), suite, index).unwrap_or_else(|e| panic!("{suite} {index}: {e}")),
    )
}

fn max_abs(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn mean_abs_u8(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let s: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| x.abs_diff(*y) as u64)
        .sum();
    s as f64 / a.as_raw().len() as f64
}

fn replay_matches(suite: &str, index: usize) {
    let t = task(suite, index);
    let r: Reference = read_json(&t.dir.join("reference.json")).unwrap();
    let mut env = LiberoEnv::new(t.clone(), 256).unwrap();
    let obs = env.reset(Reset::Init(0), true).unwrap();
    let image_at = |step: usize, cam: &str| -> Option<image::RgbImage> {
        let f = r
            .images
            .iter()
            .find(|i| i.step == step && i.camera == cam)?;
        Some(image::open(t.dir.join(&f.file)).unwrap().to_rgb8())
    };
    let check_images = |step: usize, images: &[image::RgbImage]| {
        for (img, cam) in images.iter().zip(CAMERAS) {
            if let Some(reference) = image_at(step, cam) {
                let d = mean_abs_u8(&camera::to_robosuite_raw(img), &reference);
                assert!(
                    d <= 1.0,
                    "{suite} {index} step {step} {cam}: mean |Δ| = {d}/255"
                );
            }
        }
    };
    assert!(
        max_abs(&obs.state, &r.state8_step0) < 1e-9,
        "{suite} {index}: state after set_init_state"
    );
    check_images(0, &obs.images);
    let (mut worst_q, mut worst_v) = (0.0f64, 0.0f64);
    for s in &r.steps {
        let wants = r.images.iter().any(|i| i.step == s.step);
        let out = env.step(&s.action, wants).unwrap();
        worst_q = worst_q.max(max_abs(env.qpos(), &s.qpos));
        worst_v = worst_v.max(max_abs(env.qvel(), &s.qvel));
        assert!(
            max_abs(&out.observation.state, &s.state8) < 1e-6,
            "{suite} {index} step {}: state8 {:?} vs {:?}",
            s.step,
            out.observation.state,
            s.state8
        );
        assert_eq!(
            out.success, s.success,
            "{suite} {index} step {}: success",
            s.step
        );
        if wants {
            check_images(s.step, &out.observation.images);
        }
    }
    // qpos agrees to 1e-6 at every step and qvel at the end; mid-rollout, a finger's friction
    // switching between stick and slip can amplify last-bit differences of BLAS summation order
    // in qvel for a step or two (seen up to ~1e-5), hence the looser per-step bound.
    let last = r.steps.last().unwrap();
    let final_v = max_abs(env.qvel(), &last.qvel);
    assert!(worst_q < 1e-6, "{suite} {index}: |Δqpos| {worst_q:e}");
    assert!(
        final_v < 1e-6 && worst_v < 1e-4,
        "{suite} {index}: |Δqvel| final {final_v:e}, worst {worst_v:e}"
    );
    eprintln!(
        "{suite} {index}: {} steps, |Δqpos| ≤ {worst_q:.1e}, |Δqvel| ≤ {worst_v:.1e}",
        r.steps.len()
    );

    // Goal verdicts on the probe states, leaf by leaf.
    let (mut positives, mut negatives) = (0, 0);
    for p in &r.probes {
        env.set_state(&SimState {
            time: 0.0,
            qpos: p.qpos.clone(),
            qvel: p.qvel.clone(),
        })
        .unwrap();
        assert_eq!(
            env.goal_leaves(),
            p.leaves,
            "{suite} {index} probe {}: leaves",
            p.how
        );
        assert_eq!(
            env.success(),
            p.success,
            "{suite} {index} probe {}: success",
            p.how
        );
        if p.success {
            positives += 1
        } else {
            negatives += 1
        }
    }
    assert!(negatives > 0, "{suite} {index}: no negative probe");
    eprintln!(
        "{suite} {index}: {} probes agree ({positives} successes)",
        r.probes.len()
    );
}

#[test]
fn libero_goal_replays_like_python() {
    replay_matches(CHECKED[0].0, CHECKED[0].1);
    replay_matches(CHECKED[1].0, CHECKED[1].1);
}

#[test]
fn libero_spatial_replays_like_python() {
    replay_matches(CHECKED[2].0, CHECKED[2].1);
}

#[test]
fn libero_object_replays_like_python() {
    replay_matches(CHECKED[3].0, CHECKED[3].1);
}

#[test]
fn libero_10_replays_like_python() {
    replay_matches(CHECKED[4].0, CHECKED[4].1);
}

#[test]
fn libero_90_replays_like_python() {
    replay_matches(CHECKED[5].0, CHECKED[5].1);
}

#[test]
fn libero_ood_replays_like_python() {
    for (s, i) in &CHECKED[6..] {
        replay_matches(s, *i);
    }
}

#[test]
fn unknown_suite_and_task_are_refused() {
    let e = Suite::parse("libero_100").unwrap_err();
    assert!(
        e.to_string().contains("libero_100") && e.to_string().contains("libero_goal"),
        "{e}"
    );
    let _ = task("libero_goal", 0); // the index exists
    let e = load_task(&exports_root(), Suite::LiberoGoal, 10).unwrap_err();
    assert!(matches!(e, SimError::UnknownTask { .. }), "{e}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pi0-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn corrupt_exports_are_refused_with_the_file_named() {
    let t = task("libero_goal", 1);
    let dir = temp_dir("corrupt");
    copy_dir(&t.dir, &dir);
    // Truncated task.json.
    let text = std::fs::read_to_string(dir.join("task.json")).unwrap();
    std::fs::write(dir.join("task.json"), &text[..text.len() / 2]).unwrap();
    let e = TaskExport::load(&dir).unwrap_err().to_string();
    assert!(e.contains("task.json"), "{e}");
    std::fs::write(dir.join("task.json"), &text).unwrap();
    // An init state of the wrong width.
    let mut init: Vec<Vec<f64>> = read_json(&dir.join("init_states.json")).unwrap();
    init[3].pop();
    std::fs::write(
        dir.join("init_states.json"),
        serde_json::to_string(&init).unwrap(),
    )
    .unwrap();
    let e = TaskExport::load(&dir).unwrap_err().to_string();
    assert!(
        e.contains("init_states.json") && e.contains("init state 3"),
        "{e}"
    );
    std::fs::copy(t.dir.join("init_states.json"), dir.join("init_states.json")).unwrap();
    // A goal naming a body the model lacks.
    let broken = text.replacen("\"body\": ", "\"body\": 9999", 1);
    std::fs::write(dir.join("task.json"), broken).unwrap();
    let e = match TaskExport::load(&dir).and_then(|t| LiberoEnv::new(Arc::new(t), 64)) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("accepted a goal with body 9999…"),
    };
    assert!(e.contains("task.json") && e.contains("out of range"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn nan_actions_and_diverging_states_are_reported() {
    let t = task("libero_goal", 1);
    let mut env = LiberoEnv::new(t.clone(), 64).unwrap();
    env.reset(Reset::Init(0), false).unwrap();
    let e = env
        .step(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, -1.0], false)
        .unwrap_err();
    assert!(
        matches!(e, SimError::BadAction { .. }) && e.to_string().contains("NaN"),
        "{e}"
    );
    assert!(
        env.step(&[0.0; 6], false).is_err(),
        "a 6-d action was accepted"
    );
    // A state with an absurd arm velocity blows up within a step.
    let mut s = SimState {
        time: 0.0,
        qpos: env.qpos().to_vec(),
        qvel: env.qvel().to_vec(),
    };
    s.qvel[0] = 1e9;
    env.set_state(&s).unwrap();
    let e = env.step(&[0.0; 7], false).unwrap_err();
    assert!(matches!(e, SimError::Diverged { .. }), "{e}");
}

#[test]
fn evaluations_resume_and_report() {
    let t = task("libero_goal", 1);
    let out = temp_dir("eval");
    let noops = vec![[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]; 3];
    let make = |_: usize| -> Result<Box<dyn Policy>, SimError> {
        Ok(Box::new(ReplayPolicy::new(noops.clone())))
    };
    let eval = Evaluation {
        protocol: Protocol {
            max_steps: Some(6),
            warmup_steps: 2,
            ..Protocol::default()
        },
        workers: 2,
        out: out.clone(),
        prompt: None,
    };
    let first = eval.run(plan_jobs(&[t.clone()], 3, 0, 1), &make).unwrap();
    assert_eq!(first.len(), 3);
    assert!(
        first
            .iter()
            .all(|r| !r.success && r.steps == 6 && r.error.is_none()),
        "{first:?}"
    );
    assert!(
        out.join("videos").read_dir().unwrap().count() == 1,
        "one video for trial 0"
    );
    // A torn last line (a crash mid-write) is ignored; finished episodes are not redone.
    let log = out.join("episodes.jsonl");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("{\"suite\": \"libero_go");
    std::fs::write(&log, text).unwrap();
    assert_eq!(read_results(&log).unwrap().len(), 3);
    let again = eval.run(plan_jobs(&[t.clone()], 4, 0, 0), &make).unwrap();
    assert_eq!(again.len(), 4);
    assert_eq!(again[..3], first[..], "finished episodes were redone");
    let rows = report::write(&out, &again, "test", serde_json::json!({})).unwrap();
    assert_eq!(rows.len(), 2, "one task row and one suite row");
    assert_eq!(rows[1].episodes, 4);
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("0.0 % (0/4)"), "{md}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// The scripted expert on libero_goal's pick-and-place goals: a bowl onto a region (task 1),
/// into-a-bowl (6) and onto-another-object (8), each from its first 10 init states, two
/// workers; and a clear refusal on a drawer task. (`pi0 eval --policy expert` on all six
/// pick-and-place tasks × 50 init states: README, "Simulator and evaluation".)
#[test]
fn scripted_expert_places_objects_from_the_init_states() {
    let tasks: Vec<_> = [1, 6, 8].iter().map(|&i| task("libero_goal", i)).collect();
    let out = temp_dir("expert");
    let make = |_: usize| -> Result<Box<dyn Policy>, SimError> {
        Ok(Box::new(pi0_eval::expert::ScriptedExpert::default()))
    };
    let eval = Evaluation {
        protocol: Protocol::default(),
        workers: 2,
        out: out.clone(),
        prompt: None,
    };
    let results = eval.run(plan_jobs(&tasks, 10, 0, 0), &make).unwrap();
    assert_eq!(results.len(), 30);
    let failed: Vec<_> = results.iter().filter(|r| !r.success).collect();
    assert!(failed.is_empty(), "expert failed: {failed:?}");
    std::fs::remove_dir_all(&out).unwrap();

    let drawer = task("libero_goal", 0);
    let mut env = LiberoEnv::new(drawer, 128).unwrap();
    let obs = env.reset(Reset::Init(0), false).unwrap();
    let mut expert = pi0_eval::expert::ScriptedExpert::default();
    let e = expert.act(&obs, &env).unwrap_err();
    assert!(e.to_string().contains("pick-and-place"), "{e}");
}
