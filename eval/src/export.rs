//! Exported LIBERO tasks: what tools/libero_export.py writes per task (eval/EXPORT.md), read
//! and checked before a scene is built, and the call to the exporter when a task is missing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::controller::OscGains;
use crate::error::SimError;
use crate::goal::Goal;
use crate::suite::Suite;

/// `task.json`: one task's scene, constants, goal and protocol.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskSpec {
    /// The suite.
    pub suite: String,
    /// Index in LIBERO's benchmark order.
    pub task_index: usize,
    /// LIBERO's task name.
    pub task_name: String,
    /// The instruction.
    pub language: String,
    /// Folders that stand for `@NAME@` placeholders in scene.xml.
    pub asset_roots: BTreeMap<String, String>,
    /// Model sizes, checked after compiling.
    pub nq: usize,
    /// See `nq`.
    pub nv: usize,
    /// See `nq`.
    pub nu: usize,
    /// Physics timestep (s).
    pub timestep: f64,
    /// Policy steps per episode.
    pub max_steps: usize,
    /// Post-compile edits of model fields.
    #[serde(default)]
    pub patches: Vec<Patch>,
    /// Cameras by name and id.
    pub cameras: Vec<Camera>,
    /// The arm and gripper controller's constants and indices.
    pub controller: ControllerSpec,
    /// The controller's state cached at `env.reset()`.
    pub controller_cache_at_reset: ControllerCache,
    /// robosuite's rendering options.
    pub render: RenderSpec,
    /// Whether this is a libero-ood task (its episodes start from openpi's resets).
    #[serde(default)]
    pub ood: bool,
    /// State after `env.seed(0); env.reset()`.
    pub reset_state: SimState,
    /// Further resets (`env.seed(s); env.reset()`, s = 1…), for sampled starts.
    #[serde(default)]
    pub extra_resets: Vec<ResetRecord>,
    /// The compiled BDDL goal.
    pub goal: Goal,
    /// Sites whose colour follows a condition (the stove burner).
    #[serde(default)]
    pub visual_changes: Vec<VisualChange>,
}

/// One post-compile model edit: `field[index] = value`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Patch {
    /// The mjModel field (`body_pos`, `body_quat`, `site_rgba`, `geom_rgba`, …).
    pub field: String,
    /// Row index.
    pub index: usize,
    /// The object's name, for messages.
    #[serde(default)]
    pub name: Option<String>,
    /// New row.
    pub value: Vec<f64>,
}

/// A camera of the scene.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Camera {
    /// Its name.
    pub name: String,
    /// Its id.
    pub id: usize,
}

/// A simulation state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SimState {
    /// Simulation time.
    #[serde(default)]
    pub time: f64,
    /// Joint positions.
    pub qpos: Vec<f64>,
    /// Joint velocities.
    pub qvel: Vec<f64>,
}

/// The robot's controller as the exporter read it (robosuite's live objects).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ControllerSpec {
    /// Stiffness per axis.
    pub kp: [f64; 6],
    /// Damping per axis.
    pub kd: [f64; 6],
    /// Action input range.
    pub input_min: [f64; 6],
    /// See `input_min`.
    pub input_max: [f64; 6],
    /// Output range per control step (m, rad).
    pub output_min: [f64; 6],
    /// See `output_min`.
    pub output_max: [f64; 6],
    /// Nullspace posture stiffness.
    pub nullspace_kp: f64,
    /// Control frequency (Hz).
    pub control_freq: f64,
    /// Physics steps per control step.
    pub substeps: usize,
    /// The arm.
    pub arm: ArmSpec,
    /// The end-effector site.
    pub eef_site: Named,
    /// The gripper.
    pub gripper: GripperSpec,
}

impl ControllerSpec {
    /// The controller constants.
    pub fn gains(&self) -> OscGains {
        OscGains {
            kp: self.kp,
            kd: self.kd,
            input_min: self.input_min,
            input_max: self.input_max,
            output_min: self.output_min,
            output_max: self.output_max,
            nullspace_kp: self.nullspace_kp,
            gripper_speed: self.gripper.speed,
        }
    }
}

/// The 7 arm joints.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ArmSpec {
    /// qpos addresses.
    pub qpos_addrs: Vec<usize>,
    /// dof addresses.
    pub dof_addrs: Vec<usize>,
    /// Motor actuators.
    pub actuator_ids: Vec<usize>,
    /// Reset posture.
    pub init_qpos: Vec<f64>,
}

/// The Panda gripper.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GripperSpec {
    /// Finger joints' qpos addresses.
    pub qpos_addrs: Vec<usize>,
    /// Finger actuators.
    pub actuator_ids: Vec<usize>,
    /// Command change per substep.
    pub speed: f64,
}

/// A named model object.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Named {
    /// Name.
    pub name: String,
    /// Id.
    pub id: usize,
}

/// robosuite's controller state as `env.reset()` left it (the first substep after
/// `set_init_state` uses it).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ControllerCache {
    /// The arm controller's attributes.
    pub arm: ArmCache,
}

/// The arm controller's cached attributes.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct ArmCache {
    /// End-effector position.
    pub ee_pos: [f64; 3],
    /// End-effector orientation, rows.
    pub ee_ori_mat: [[f64; 3]; 3],
    /// Linear velocity.
    pub ee_pos_vel: [f64; 3],
    /// Angular velocity.
    pub ee_ori_vel: [f64; 3],
    /// Arm joints.
    pub joint_pos: [f64; 7],
    /// Arm joint velocities.
    pub joint_vel: [f64; 7],
    /// Position Jacobian, rows.
    pub J_pos: [[f64; 7]; 3],
    /// Rotation Jacobian, rows.
    pub J_ori: [[f64; 7]; 3],
    /// Arm inertia, rows.
    pub mass_matrix: [[f64; 7]; 7],
    /// Nullspace target.
    pub initial_joint: [f64; 7],
}

/// Rendering options robosuite used.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RenderSpec {
    /// mjvOption.geomgroup.
    pub vopt_geomgroup: [u8; 6],
    /// mjvOption.sitegroup.
    pub vopt_sitegroup: [u8; 6],
    /// mjvOption.flags.
    pub vopt_flags: Vec<u8>,
}

/// A reset LIBERO sampled, with the fixture placement it wrote into the model.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ResetRecord {
    /// Simulation time.
    #[serde(default)]
    pub time: f64,
    /// Joint positions.
    pub qpos: Vec<f64>,
    /// Joint velocities.
    pub qvel: Vec<f64>,
    /// The model rows this reset changed (fixture poses).
    #[serde(default)]
    pub patches: Vec<Patch>,
    /// Where it came from.
    #[serde(default)]
    pub label: String,
}

/// `openpi_resets.json`: the resets of openpi's evaluation (`env.seed(7)` once, then one
/// `env.reset()` per episode).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OpenpiResets {
    /// The seed.
    pub seed: u64,
    /// The resets, episode by episode.
    pub resets: Vec<ResetRecord>,
}

/// A site whose colour depends on a condition.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct VisualChange {
    /// The site.
    pub site: usize,
    /// Colour while the condition holds.
    pub rgba_on: [f64; 4],
    /// Colour otherwise.
    pub rgba_off: [f64; 4],
    /// The condition.
    pub when: Goal,
}

/// An exported task folder: its spec, the scene with resolved paths, and the init states.
#[derive(Clone, Debug)]
pub struct TaskExport {
    /// The folder.
    pub dir: PathBuf,
    /// task.json.
    pub spec: TaskSpec,
    /// scene.xml with `@ROOT@` placeholders replaced.
    pub xml: String,
    /// The 50 init states, `[time, qpos, qvel]` rows.
    pub init_states: Vec<Vec<f64>>,
    /// openpi's per-episode resets (fixture placement per episode), if exported.
    pub openpi_resets: Option<OpenpiResets>,
}

impl TaskExport {
    /// Reads and checks an export folder.
    pub fn load(dir: &Path) -> Result<Self, SimError> {
        let spec: TaskSpec = read_json(&dir.join("task.json"))?;
        let scene = dir.join("scene.xml");
        let mut xml = std::fs::read_to_string(&scene).map_err(|e| SimError::io(&scene, e))?;
        for (name, root) in &spec.asset_roots {
            if !Path::new(root).is_dir() {
                return Err(SimError::export(
                    dir.join("task.json"),
                    format!("asset root {name} = {root} does not exist (re-run the export)"),
                ));
            }
            xml = xml.replace(name.as_str(), root);
        }
        if let Some(pos) = xml.find("file=\"@") {
            let tail: String = xml[pos..].chars().take(60).collect();
            return Err(SimError::export(
                &scene,
                format!("unresolved asset root in {tail}"),
            ));
        }
        let init_path = dir.join("init_states.json");
        let init_states: Vec<Vec<f64>> = read_json(&init_path)?;
        let width = 1 + spec.nq + spec.nv;
        if init_states.is_empty() {
            return Err(SimError::export(&init_path, "no init states"));
        }
        if let Some((i, row)) = init_states
            .iter()
            .enumerate()
            .find(|(_, r)| r.len() != width)
        {
            return Err(SimError::export(
                &init_path,
                format!(
                    "init state {i} has {} values, expected 1 + nq + nv = {width}",
                    row.len()
                ),
            ));
        }
        if init_states.iter().flatten().any(|v| !v.is_finite()) {
            return Err(SimError::export(
                &init_path,
                "non-finite value in the init states",
            ));
        }
        let c = &spec.controller;
        let a = &c.arm;
        if a.qpos_addrs.len() != 7
            || a.dof_addrs.len() != 7
            || a.actuator_ids.len() != 7
            || a.init_qpos.len() != 7
        {
            return Err(SimError::export(
                dir.join("task.json"),
                "controller.arm: the arm must have 7 joints",
            ));
        }
        if c.gripper.actuator_ids.len() != 2 || c.gripper.qpos_addrs.len() != 2 {
            return Err(SimError::export(
                dir.join("task.json"),
                "controller.gripper: expected 2 fingers",
            ));
        }
        let resets_path = dir.join("openpi_resets.json");
        let openpi_resets: Option<OpenpiResets> = if resets_path.exists() {
            Some(read_json(&resets_path)?)
        } else {
            None
        };
        Ok(TaskExport {
            dir: dir.to_path_buf(),
            spec,
            xml,
            init_states,
            openpi_resets,
        })
    }
}

/// A suite's `index.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SuiteIndex {
    /// The tasks in benchmark order.
    pub tasks: Vec<IndexEntry>,
}

/// One row of a suite's `index.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IndexEntry {
    /// Benchmark index.
    pub index: usize,
    /// Task name.
    pub name: String,
    /// Instruction.
    pub language: String,
    /// Export folder, relative to the suite folder (`None` until exported).
    pub folder: Option<String>,
}

/// Where exports live: `$PI0_SIM_HOME/exports` (default `~/.cache/pi0-sim/exports`).
pub fn exports_root() -> PathBuf {
    sim_home().join("exports")
}

/// `$PI0_SIM_HOME`, default `~/.cache/pi0-sim`.
pub fn sim_home() -> PathBuf {
    std::env::var_os("PI0_SIM_HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| home().join(".cache/pi0-sim"))
}

fn home() -> PathBuf {
    std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// A suite's exported tasks, exporting the missing ones first (Python, once per machine).
pub fn suite_index(
    root: &Path,
    suite: Suite,
    tasks: Option<&[usize]>,
) -> Result<Vec<IndexEntry>, SimError> {
    let index_path = root.join(suite.name()).join("index.json");
    let have: Vec<IndexEntry> = if index_path.exists() {
        read_json::<SuiteIndex>(&index_path)?.tasks
    } else {
        Vec::new()
    };
    let exported = |e: &IndexEntry| {
        e.folder
            .as_ref()
            .is_some_and(|f| root.join(suite.name()).join(f).join("task.json").exists())
    };
    let complete = |entries: &[IndexEntry]| match tasks {
        Some(t) => t
            .iter()
            .all(|i| entries.iter().any(|e| e.index == *i && exported(e))),
        None => !entries.is_empty() && entries.iter().all(exported),
    };
    if complete(&have) {
        return Ok(have);
    }
    // One exporter at a time per machine: the lock is held until this function returns.
    std::fs::create_dir_all(root).map_err(|e| SimError::io(root, e))?;
    let lock_path = root.join(".export.lock");
    let lock = std::fs::File::create(&lock_path).map_err(|e| SimError::io(&lock_path, e))?;
    lock.lock().map_err(|e| SimError::io(&lock_path, e))?;
    let have: Vec<IndexEntry> = if index_path.exists() {
        read_json::<SuiteIndex>(&index_path)?.tasks
    } else {
        Vec::new()
    };
    if complete(&have) {
        return Ok(have);
    }
    if let (Some(t), false) = (tasks, have.is_empty()) {
        if let Some(bad) = t.iter().find(|i| !have.iter().any(|e| e.index == **i)) {
            return Err(SimError::UnknownTask {
                suite: suite.name().into(),
                task: bad.to_string(),
                count: have.len(),
            });
        }
    }
    run_exporter(root, suite, tasks)?;
    let have: Vec<IndexEntry> = read_json::<SuiteIndex>(&index_path)?.tasks;
    if !complete(&have) {
        return Err(SimError::Exporter {
            suite: suite.name().into(),
            message: format!(
                "{} still lacks tasks after the export",
                index_path.display()
            ),
        });
    }
    Ok(have)
}

/// Loads task `task` (benchmark index) of `suite`, exporting it if needed.
pub fn load_task(root: &Path, suite: Suite, task: usize) -> Result<TaskExport, SimError> {
    let entries = suite_index(root, suite, Some(&[task]))?;
    let entry = entries
        .iter()
        .find(|e| e.index == task)
        .ok_or_else(|| SimError::UnknownTask {
            suite: suite.name().into(),
            task: task.to_string(),
            count: entries.len(),
        })?;
    let folder = entry.folder.as_deref().unwrap_or_default();
    TaskExport::load(&root.join(suite.name()).join(folder))
}

/// Runs tools/libero_export.py in the export venv.
pub fn run_exporter(root: &Path, suite: Suite, tasks: Option<&[usize]>) -> Result<(), SimError> {
    let python = sim_home().join("venv/bin/python");
    if !python.exists() {
        return Err(SimError::Exporter {
            suite: suite.name().into(),
            message: format!(
                "{} not found: run scripts/setup_sim.sh first",
                python.display()
            ),
        });
    }
    let script = exporter_script();
    let mut cmd = std::process::Command::new(&python);
    cmd.arg(&script)
        .args(["--suite", suite.name()])
        .arg("--out")
        .arg(root);
    if let Some(t) = tasks {
        let list: Vec<String> = t.iter().map(|i| i.to_string()).collect();
        cmd.args(["--tasks", &list.join(",")]);
    }
    if let Some(ood) = ood_dir() {
        cmd.arg("--ood-dir").arg(ood);
    }
    cmd.env("MUJOCO_GL", "egl");
    tracing::info!(
        "exporting {suite} tasks {tasks:?} with {}",
        script.display()
    );
    let out = cmd.output().map_err(|e| SimError::io(&python, e))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(15).collect();
        return Err(SimError::Exporter {
            suite: suite.name().into(),
            message: tail.into_iter().rev().collect::<Vec<_>>().join("\n"),
        });
    }
    Ok(())
}

/// tools/libero_export.py of this checkout (`PI0_EXPORTER` overrides).
pub fn exporter_script() -> PathBuf {
    if let Some(p) = std::env::var_os("PI0_EXPORTER") {
        return PathBuf::from(p);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/libero_export.py")
}

/// The libero-ood BDDL folder (`PI0_LIBERO_OOD`, else ../shared/libero-ood beside the checkout).
pub fn ood_dir() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("PI0_LIBERO_OOD") {
        return Some(PathBuf::from(p));
    }
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/libero-ood");
    p.is_dir().then_some(p)
}

/// Reads a JSON file into `T`, naming the file on failure.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, SimError> {
    let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
    serde_json::from_str(&text).map_err(|source| SimError::Json {
        path: path.to_path_buf(),
        source,
    })
}
