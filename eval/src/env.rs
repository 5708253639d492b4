//! One LIBERO environment stepped by MuJoCo: robosuite 1.4's `env.step` re-implemented —
//! 25 physics substeps per 20 Hz action, each `mj_forward` → controller → `mj_step`, the
//! observation sampled on robosuite's observable timer — so that a replay agrees with Python.

use std::sync::Arc;

use image::RgbImage;
use mujoco_rs::mujoco_c::{mj_jacSite, mjModel};
use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Vector3};

use crate::camera::Cameras;
use crate::controller::{ArmState, Gripper, Jac3, Mat7, OscPose, Vec7, quat2axisangle};
use crate::error::SimError;
use crate::export::{SimState, TaskExport};
use crate::goal::GoalState;
use crate::scene::{build_model, ensure_offscreen_size, task_label};

/// The two cameras LIBERO policies use, in the order of the LIBERO datasets' image features.
pub const CAMERAS: [&str; 2] = ["agentview", "robot0_eye_in_hand"];

/// How an episode starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reset {
    /// `env.seed(0); env.reset(); env.set_init_state(init_states[k])` (the replay protocol).
    Init(usize),
    /// Episode `k` of openpi's evaluation: `env.seed(7)` once, `k + 1` resets (which place the
    /// fixtures), then `set_init_state(init_states[k])`; libero-ood tasks start from that reset.
    Episode(usize),
    /// The exported `env.seed(s); env.reset()` sample `k` (s = k + 1), for varied starts.
    Sampled(usize),
}

/// What the policy sees after a step.
#[derive(Clone, Debug)]
pub struct Observation {
    /// The LIBERO 8-d state: end-effector position, axis-angle orientation, two finger joints.
    pub state: [f64; 8],
    /// Camera images in the order of [`CAMERAS`], upright; empty when not asked for.
    pub images: Vec<RgbImage>,
}

/// The result of one control step.
#[derive(Clone, Debug)]
pub struct StepOutcome {
    /// The observation robosuite would return.
    pub observation: Observation,
    /// Whether the task's goal holds after the step.
    pub success: bool,
}

/// robosuite's `Observable` sampling timer (all LIBERO observables share its phase).
#[derive(Clone, Debug, Default)]
struct ObsTimer {
    since: f64,
    sampled: bool,
}

impl ObsTimer {
    fn update(&mut self, dt: f64, period: f64, force: bool) -> bool {
        self.since += dt;
        let take = (!self.sampled && period - 0.0 >= self.since) || force;
        if take {
            self.sampled = true;
        }
        if self.since >= period {
            self.since %= period;
            self.sampled = false;
        }
        take
    }
}

/// Model indices the step needs, resolved once.
#[derive(Clone, Debug)]
struct Indices {
    arm_q: [usize; 7],
    arm_v: [usize; 7],
    arm_act: [usize; 7],
    torque_lo: Vec7,
    torque_hi: Vec7,
    grip_act: [usize; 2],
    grip_ranges: [[f64; 2]; 2],
    grip_q: [usize; 2],
    site: usize,
    hand: usize,
    cameras: Vec<usize>,
}

/// A LIBERO task ready to run: the model, its data, the controller and (lazily) the cameras.
pub struct LiberoEnv {
    task: Arc<TaskExport>,
    data: MjData<Box<MjModel>>,
    idx: Indices,
    controller_at_reset: OscPose,
    controller: OscPose,
    gripper: Gripper,
    timer: ObsTimer,
    cameras: Option<Cameras>,
    image_side: u32,
    step: usize,
    jacp: Vec<f64>,
    jacr: Vec<f64>,
    full_m: Vec<f64>,
}

impl LiberoEnv {
    /// Builds the environment; cameras render at `image_side` pixels when asked for.
    pub fn new(task: Arc<TaskExport>, image_side: u32) -> Result<Self, SimError> {
        let mut model = build_model(&task)?;
        ensure_offscreen_size(&mut model, image_side);
        let c = &task.spec.controller;
        let label = task_label(&task);
        let hand = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "robot0_right_hand")
            .ok_or_else(|| {
                SimError::export(task.dir.join("scene.xml"), "no body robot0_right_hand")
            })?;
        let ranges = model.actuator_ctrlrange().to_vec();
        let nu = ranges.len();
        let bad = |m: String| SimError::export(task.dir.join("task.json"), m);
        let check = |what: &str, ids: &[usize], n: usize| -> Result<(), SimError> {
            match ids.iter().find(|&&i| i >= n) {
                Some(i) => Err(bad(format!(
                    "controller: {what} index {i} out of range ({n})"
                ))),
                None => Ok(()),
            }
        };
        let ffi = model.ffi();
        let (arm, grip) = (&c.arm, &c.gripper);
        check("arm actuator", &arm.actuator_ids, nu)?;
        check("gripper actuator", &grip.actuator_ids, nu)?;
        check("arm qpos", &arm.qpos_addrs, ffi.nq as usize)?;
        check("gripper qpos", &grip.qpos_addrs, ffi.nq as usize)?;
        check("arm dof", &arm.dof_addrs, ffi.nv as usize)?;
        check("site", &[c.eef_site.id], ffi.nsite as usize)?;
        let arr7 = |v: &[usize]| -> [usize; 7] { std::array::from_fn(|i| v[i]) };
        let arm_act = arr7(&arm.actuator_ids);
        let mut cameras = Vec::new();
        for name in CAMERAS {
            let cam = task
                .spec
                .cameras
                .iter()
                .find(|k| k.name == name)
                .ok_or_else(|| bad(format!("no camera `{name}`")))?;
            check("camera", &[cam.id], ffi.ncam as usize)?;
            cameras.push(cam.id);
        }
        let idx = Indices {
            arm_q: arr7(&arm.qpos_addrs),
            arm_v: arr7(&arm.dof_addrs),
            arm_act,
            torque_lo: Vec7::from_fn(|i, _| ranges[arm_act[i]][0]),
            torque_hi: Vec7::from_fn(|i, _| ranges[arm_act[i]][1]),
            grip_act: [grip.actuator_ids[0], grip.actuator_ids[1]],
            grip_ranges: [ranges[grip.actuator_ids[0]], ranges[grip.actuator_ids[1]]],
            grip_q: [grip.qpos_addrs[0], grip.qpos_addrs[1]],
            site: c.eef_site.id,
            hand,
            cameras,
        };
        let nv = ffi.nv as usize;
        let data = MjData::new(Box::new(model));
        let (jacp, jacr, full_m) = (vec![0.0; 3 * nv], vec![0.0; 3 * nv], vec![0.0; nv * nv]);
        let controller_at_reset = OscPose::at_reset(c.gains(), cached_arm_state(&task));
        tracing::debug!("{label}: environment built");
        Ok(LiberoEnv {
            controller: controller_at_reset.clone(),
            controller_at_reset,
            task,
            data,
            idx,
            gripper: Gripper::default(),
            timer: ObsTimer::default(),
            cameras: None,
            image_side,
            step: 0,
            jacp,
            jacr,
            full_m,
        })
    }

    /// The task.
    pub fn task(&self) -> &TaskExport {
        &self.task
    }

    /// Control steps since the last reset.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Python's `env.seed(0); env.reset(); env.set_init_state(s)`: the state is set, the
    /// controller keeps what reset cached. Returns the first observation.
    pub fn reset(&mut self, reset: Reset, render: bool) -> Result<Observation, SimError> {
        let spec = &self.task.spec;
        let init = |k: usize| -> Result<SimState, SimError> {
            let row = self.task.init_states.get(k).ok_or_else(|| {
                SimError::export(
                    self.task.dir.join("init_states.json"),
                    format!(
                        "no init state {k} (there are {})",
                        self.task.init_states.len()
                    ),
                )
            })?;
            Ok(SimState {
                time: row[0],
                qpos: row[1..1 + spec.nq].to_vec(),
                qvel: row[1 + spec.nq..].to_vec(),
            })
        };
        let (state, patches): (SimState, &[crate::export::Patch]) = match reset {
            Reset::Init(k) => (init(k)?, &[]),
            Reset::Episode(k) => {
                let resets = self.task.openpi_resets.as_ref().ok_or_else(|| {
                    SimError::export(
                        self.task.dir.join("openpi_resets.json"),
                        "missing (re-run the export)",
                    )
                })?;
                let r = resets.resets.get(k).ok_or_else(|| {
                    SimError::export(
                        self.task.dir.join("openpi_resets.json"),
                        format!("no episode {k} (there are {})", resets.resets.len()),
                    )
                })?;
                (init(k)?, &r.patches)
            }
            Reset::Sampled(k) => {
                let r = spec.extra_resets.get(k).ok_or_else(|| {
                    SimError::export(
                        self.task.dir.join("task.json"),
                        format!(
                            "no sampled reset {k} (there are {})",
                            spec.extra_resets.len()
                        ),
                    )
                })?;
                let s = SimState {
                    time: r.time,
                    qpos: r.qpos.clone(),
                    qvel: r.qvel.clone(),
                };
                (s, &r.patches)
            }
        };
        let task = self.task.clone();
        // SAFETY: patches write rows of existing model arrays (checked in `apply_patches`).
        let model = unsafe { self.data.model_mut() };
        crate::scene::apply_patches(model, &task.spec.patches)
            .and_then(|_| crate::scene::apply_patches(model, patches))
            .map_err(|m| SimError::export(task.dir.join("task.json"), m))?;
        self.set_state(&state)?;
        self.controller = self.controller_at_reset.clone();
        self.gripper = Gripper::default();
        self.timer = ObsTimer::default();
        let (dt, period) = self.timing();
        self.timer.update(dt, period, true);
        self.timer.update(dt, period, true);
        self.step = 0;
        self.update_visuals();
        let state = self.proprio();
        let images = if render {
            self.render_all()?
        } else {
            Vec::new()
        };
        Ok(Observation { state, images })
    }

    /// Sets qpos, qvel and time on freshly reset data and runs `mj_forward`.
    pub fn set_state(&mut self, s: &SimState) -> Result<(), SimError> {
        let spec = &self.task.spec;
        if s.qpos.len() != spec.nq || s.qvel.len() != spec.nv {
            return Err(SimError::export(
                &self.task.dir,
                format!(
                    "state with {}/{} values for nq/nv {}/{}",
                    s.qpos.len(),
                    s.qvel.len(),
                    spec.nq,
                    spec.nv
                ),
            ));
        }
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(&s.qpos);
        self.data.qvel_mut().copy_from_slice(&s.qvel);
        self.data.set_time(s.time);
        self.data.forward();
        Ok(())
    }

    fn timing(&self) -> (f64, f64) {
        let c = &self.task.spec.controller;
        (self.task.spec.timestep, 1.0 / c.control_freq)
    }

    /// One 20 Hz control step with a 7-d action (6 arm deltas in [−1, 1], gripper sign).
    /// `render` asks for the cameras in the returned observation.
    pub fn step(&mut self, action: &[f64], render: bool) -> Result<StepOutcome, SimError> {
        if action.len() != 7 {
            return Err(SimError::BadAction {
                step: self.step,
                message: format!("{} values, expected 7", action.len()),
            });
        }
        if let Some(i) = action.iter().position(|v| !v.is_finite()) {
            return Err(SimError::BadAction {
                step: self.step,
                message: format!("component {i} is {}", action[i]),
            });
        }
        let arm: [f64; 6] = std::array::from_fn(|i| action[i]);
        let grip = action[6];
        let substeps = self.task.spec.controller.substeps;
        let (dt, period) = self.timing();
        let mut sample: Option<Observation> = None;
        let warnings_before = self.instability_warnings();
        for i in 0..substeps {
            self.data.forward();
            let Self {
                data,
                idx,
                jacp,
                jacr,
                full_m,
                controller,
                ..
            } = self;
            let mut read = || read_arm(data, idx, jacp, jacr, full_m);
            if i == 0 {
                controller.set_goal(&arm, &mut read);
            }
            let bias = Vec7::from_fn(|k, _| data.qfrc_bias()[idx.arm_v[k]]);
            let tau = controller.run(&mut read, &bias);
            let tau = Vec7::from_fn(|k, _| tau[k].clamp(idx.torque_lo[k], idx.torque_hi[k]));
            let g = self.gripper.step(
                grip,
                self.controller.gains.gripper_speed,
                &self.idx.grip_ranges,
            );
            let ctrl = self.data.ctrl_mut();
            for k in 0..2 {
                ctrl[self.idx.grip_act[k]] = g[k];
            }
            for k in 0..7 {
                ctrl[self.idx.arm_act[k]] = tau[k];
            }
            self.data.step();
            if self.timer.update(dt, period, false) {
                // Kinematics here are from before this mj_step: robosuite observes them too.
                let state = self.proprio();
                let images = if render {
                    self.render_all()?
                } else {
                    Vec::new()
                };
                sample = Some(Observation { state, images });
            }
        }
        self.step += 1;
        self.check_finite(warnings_before)?;
        let success = self.success();
        self.update_visuals();
        let observation = match sample {
            Some(s) => s,
            None => Observation {
                state: self.proprio(),
                images: if render {
                    self.render_all()?
                } else {
                    Vec::new()
                },
            },
        };
        Ok(StepOutcome {
            observation,
            success,
        })
    }

    /// Whether the goal holds on the current data (as after the last `mj_step`, like LIBERO).
    pub fn success(&self) -> bool {
        self.task.spec.goal.holds(&DataView(&self.data))
    }

    /// Per-leaf verdicts of the goal, depth-first.
    pub fn goal_leaves(&self) -> Vec<bool> {
        let view = DataView(&self.data);
        self.task
            .spec
            .goal
            .leaves()
            .iter()
            .map(|g| g.holds(&view))
            .collect()
    }

    /// The MuJoCo model and data (privileged access for scripted policies).
    pub(crate) fn data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// Current qpos.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Current qvel.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The LIBERO 8-d state from the data's current kinematics.
    pub fn proprio(&self) -> [f64; 8] {
        let pos = self.data.site_xpos()[self.idx.site];
        let wxyz = self.data.xquat()[self.idx.hand];
        let aa = quat2axisangle(&[wxyz[1], wxyz[2], wxyz[3], wxyz[0]]);
        let q = self.data.qpos();
        [
            pos[0],
            pos[1],
            pos[2],
            aa[0],
            aa[1],
            aa[2],
            q[self.idx.grip_q[0]],
            q[self.idx.grip_q[1]],
        ]
    }

    /// Renders both cameras from the current kinematics (building the renderer on first use).
    pub fn render_all(&mut self) -> Result<Vec<RgbImage>, SimError> {
        if self.cameras.is_none() {
            let r = &self.task.spec.render;
            self.cameras = Some(Cameras::new(
                self.data.model(),
                self.image_side,
                self.idx.cameras[0],
                r,
            )?);
        }
        let cams = self.cameras.as_mut().unwrap();
        self.idx
            .cameras
            .iter()
            .map(|&id| cams.render(&mut self.data, id))
            .collect()
    }

    /// MuJoCo's counts of bad qpos/qvel/qacc warnings (it resets the data when they fire).
    fn instability_warnings(&self) -> i32 {
        let w = &self.data.ffi().warning;
        (3..=5).map(|i| w[i].number).sum()
    }

    fn check_finite(&self, warnings_before: i32) -> Result<(), SimError> {
        if self.instability_warnings() > warnings_before {
            return Err(SimError::Diverged {
                step: self.step,
                message:
                    "MuJoCo reported a NaN, infinite or huge qpos/qvel/qacc and reset the state"
                        .into(),
            });
        }
        let bad_q = self.data.qpos().iter().position(|v| !v.is_finite());
        let bad_v = self
            .data
            .qvel()
            .iter()
            .position(|v| !v.is_finite() || v.abs() > 1e4);
        if let Some(i) = bad_q {
            return Err(SimError::Diverged {
                step: self.step,
                message: format!("qpos[{i}] = {}", self.data.qpos()[i]),
            });
        }
        if let Some(i) = bad_v {
            return Err(SimError::Diverged {
                step: self.step,
                message: format!("qvel[{i}] = {}", self.data.qvel()[i]),
            });
        }
        Ok(())
    }

    /// Colours the sites whose look follows a condition (the stove burner glows when on).
    fn update_visuals(&mut self) {
        if self.task.spec.visual_changes.is_empty() {
            return;
        }
        let on: Vec<bool> = {
            let view = DataView(&self.data);
            self.task
                .spec
                .visual_changes
                .iter()
                .map(|v| v.when.holds(&view))
                .collect()
        };
        // SAFETY: writes rgba rows of existing sites; sizes do not change.
        let model = unsafe { self.data.model_mut() };
        let rgba = model.site_rgba_mut();
        for (v, on) in self.task.spec.visual_changes.iter().zip(on) {
            let c = if on { v.rgba_on } else { v.rgba_off };
            if let Some(row) = rgba.get_mut(v.site) {
                *row = c.map(|x| x as f32);
            }
        }
    }
}

/// The controller state robosuite cached at `env.reset()`, as exported.
fn cached_arm_state(task: &TaskExport) -> ArmState {
    let a = &task.spec.controller_cache_at_reset.arm;
    let v3 = |v: &[f64; 3]| Vector3::new(v[0], v[1], v[2]);
    ArmState {
        ee_pos: v3(&a.ee_pos),
        ee_ori: Matrix3::from_fn(|r, c| a.ee_ori_mat[r][c]),
        ee_pos_vel: v3(&a.ee_pos_vel),
        ee_ori_vel: v3(&a.ee_ori_vel),
        q: Vec7::from_fn(|i, _| a.joint_pos[i]),
        qd: Vec7::from_fn(|i, _| a.joint_vel[i]),
        jp: Jac3::from_fn(|r, c| a.J_pos[r][c]),
        jo: Jac3::from_fn(|r, c| a.J_ori[r][c]),
        mass: Mat7::from_fn(|r, c| a.mass_matrix[r][c]),
    }
}

/// Reads the arm's state for the controller (robosuite's `update()` after `mj_forward`).
fn read_arm(
    data: &MjData<Box<MjModel>>,
    idx: &Indices,
    jacp: &mut [f64],
    jacr: &mut [f64],
    full_m: &mut [f64],
) -> ArmState {
    let m: *const mjModel = data.model().ffi();
    let nv = jacp.len() / 3;
    // SAFETY: buffers are 3·nv long; the site id was range-checked at construction.
    unsafe {
        mj_jacSite(
            m,
            data.ffi(),
            jacp.as_mut_ptr(),
            jacr.as_mut_ptr(),
            idx.site as i32,
        )
    };
    data.full_m(full_m).expect("mass matrix buffer sized nv·nv");
    let qvel = data.qvel();
    let dot = |row: &[f64]| row.iter().zip(qvel).fold(0.0, |a, (x, v)| a + x * v);
    let ee_pos_vel = Vector3::from_fn(|r, _| dot(&jacp[r * nv..(r + 1) * nv]));
    let ee_ori_vel = Vector3::from_fn(|r, _| dot(&jacr[r * nv..(r + 1) * nv]));
    let p = data.site_xpos()[idx.site];
    let x = data.site_xmat()[idx.site];
    let q = data.qpos();
    ArmState {
        ee_pos: Vector3::new(p[0], p[1], p[2]),
        ee_ori: Matrix3::from_row_slice(&x),
        ee_pos_vel,
        ee_ori_vel,
        q: Vec7::from_fn(|i, _| q[idx.arm_q[i]]),
        qd: Vec7::from_fn(|i, _| qvel[idx.arm_v[i]]),
        jp: Jac3::from_fn(|r, c| jacp[r * nv + idx.arm_v[c]]),
        jo: Jac3::from_fn(|r, c| jacr[r * nv + idx.arm_v[c]]),
        mass: Mat7::from_fn(|r, c| full_m[idx.arm_v[r] * nv + idx.arm_v[c]]),
    }
}

/// Goal checks read MuJoCo data through this view.
struct DataView<'a>(&'a MjData<Box<MjModel>>);

impl GoalState for DataView<'_> {
    fn body_pos(&self, body: usize) -> [f64; 3] {
        self.0.xpos()[body]
    }
    fn site_pos(&self, site: usize) -> [f64; 3] {
        self.0.site_xpos()[site]
    }
    fn site_mat(&self, site: usize) -> [f64; 9] {
        self.0.site_xmat()[site]
    }
    fn qpos(&self, addr: usize) -> f64 {
        self.0.qpos()[addr]
    }
    fn contacts(&self) -> Vec<(usize, usize)> {
        self.0
            .contact()
            .iter()
            .map(|c| (c.geom[0] as usize, c.geom[1] as usize))
            .collect()
    }
}
