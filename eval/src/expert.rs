//! A scripted pick-and-place expert with privileged state (object and target poses from the
//! simulator): approach above the object, descend, grasp, lift, carry above the target, lower,
//! release, retreat. Which object goes where comes from the task's compiled goal; grasp points
//! come from the objects' collision boxes. It generates the demonstrations of `pi0 demos`.
//!
//! Actions are closed-loop OSC_POSE deltas: position error over the controller's 5 cm output
//! scale, capped in norm (a calm, demo-like speed), and the rotation back to the orientation at
//! the first call (top-down in LIBERO), so the gripper never turns.

use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::env::{LiberoEnv, Observation};
use crate::error::SimError;
use crate::goal::{Goal, joins};
use crate::policy::{Action, EpisodeInfo, Policy};

/// Tunables of the scripted expert (defaults: 300/300 on libero_goal's six pick-and-place
/// tasks from their 50 init states).
#[derive(Clone, Debug)]
pub struct ExpertConfig {
    /// Largest position command (norm of the 3 action components, ≤ 1).
    pub max_speed: f64,
    /// Height of the approach point above the grasp point (m).
    pub hover: f64,
    /// Clearance of the carried object above everything it passes (m).
    pub carry_clearance: f64,
    /// Control steps the gripper closes before lifting.
    pub grip_steps: usize,
    /// Control steps the gripper opens before retreating.
    pub release_steps: usize,
    /// Objects wider than this across the fingers are grasped at their rim (m).
    pub max_grasp_width: f64,
    /// Grasp attempts before giving up (a failed lift goes back to the approach).
    pub attempts: usize,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            max_speed: 1.0,
            hover: 0.10,
            carry_clearance: 0.08,
            grip_steps: 12,
            release_steps: 20,
            max_grasp_width: 0.07,
            attempts: 3,
        }
    }
}

/// The scripted expert (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct ScriptedExpert {
    config: ExpertConfig,
    episode: Option<Episode>,
}

impl ScriptedExpert {
    /// An expert with the given tunables.
    pub fn new(config: ExpertConfig) -> Self {
        ScriptedExpert {
            config,
            episode: None,
        }
    }
}

/// Where the expert is in its script.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Move above the grasp point, gripper open.
    Hover,
    /// Go down to the grasp point.
    Descend,
    /// Close the gripper in place.
    Close,
    /// Lift straight up to the carrying height.
    Lift,
    /// Move at the carrying height until the object is above the target.
    Carry,
    /// Lower the object onto the target.
    Lower,
    /// Open the gripper in place.
    Release,
    /// Move up and away; stay there.
    Retreat,
}

/// What the task asks: which object, onto or into what.
#[derive(Clone, Debug)]
struct Placement {
    /// The body whose origin the goal tests.
    object: usize,
    object_geoms: Vec<usize>,
    target_geoms: Vec<usize>,
    /// The site (region) the object must reach, else the target body's origin.
    target_site: Option<usize>,
    target_body: usize,
}

#[derive(Clone, Debug)]
struct Episode {
    placement: Placement,
    fingers: (usize, usize),
    phase: Phase,
    steps_in_phase: usize,
    attempts: usize,
    /// Orientation to hold (the site's at the first call).
    orientation: Option<Matrix3<f64>>,
    /// Where the gripper stays while it closes or opens.
    hold: Vector3<f64>,
    /// Integral of the position error near the goal.
    integral: Vector3<f64>,
    /// Added to the target after a placement missed.
    correction: Vector3<f64>,
    /// The grasp point when the descent began.
    grasp_at: Option<Vector3<f64>>,
    /// Gripper minus object origin when the lift starts.
    grasp_offset: Option<Vector3<f64>>,
    /// Carrying height of the gripper, fixed when the lift starts.
    carry_z: Option<f64>,
    /// Object bottom when the lift started (to see whether it came along).
    lift_start: Option<(f64, f64)>,
}

/// The body at the top of `b`'s tree (the object a geom or site belongs to).
fn root_body(m: &MjModel, b: usize) -> usize {
    m.body_rootid()[b] as usize
}

/// Collision geoms of the object whose tree holds body `root`.
fn collision_geoms(m: &MjModel, root: usize) -> Vec<usize> {
    let (body, ct, ca) = (m.geom_bodyid(), m.geom_contype(), m.geom_conaffinity());
    (0..body.len())
        .filter(|&g| (ct[g] != 0 || ca[g] != 0) && root_body(m, body[g] as usize) == root)
        .collect()
}

/// The 8 world-frame corners of geom `g`'s local bounding box.
fn geom_corners(d: &MjData<Box<MjModel>>, g: usize) -> impl Iterator<Item = Vector3<f64>> {
    let b = d.model().geom_aabb()[g];
    let r = Matrix3::from_row_slice(&d.geom_xmat()[g]);
    let p = Vector3::from(d.geom_xpos()[g]);
    (0..8).map(move |corner| {
        let s = |i: usize| if corner >> i & 1 == 1 { 1.0 } else { -1.0 };
        p + r * Vector3::new(b[0] + s(0) * b[3], b[1] + s(1) * b[4], b[2] + s(2) * b[5])
    })
}

/// Axis-aligned box around points.
fn bounds(points: impl Iterator<Item = Vector3<f64>>) -> (Vector3<f64>, Vector3<f64>) {
    points.fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(&p), hi.sup(&p)),
    )
}

/// World axis-aligned box around `geoms` (from MuJoCo's per-geom local boxes).
fn world_box(d: &MjData<Box<MjModel>>, geoms: &[usize]) -> (Vector3<f64>, Vector3<f64>) {
    bounds(geoms.iter().flat_map(|&g| geom_corners(d, g)))
}

/// Whether the expert can do `env`'s task (a pick-and-place goal); the error says why not.
pub fn check_task(env: &LiberoEnv) -> Result<(), SimError> {
    placement(env).map(|_| ())
}

/// An object counts as tilted when its up axis is this far from vertical (cos 25°).
const TILTED: f64 = 0.906;

/// Box around `geoms` in the frame of `body` (e.g. a bowl's rim height and radius).
fn body_box(
    d: &MjData<Box<MjModel>>,
    body: usize,
    geoms: &[usize],
) -> (Vector3<f64>, Vector3<f64>) {
    let rb = Matrix3::from_row_slice(&d.xmat()[body]).transpose();
    let pb = Vector3::from(d.xpos()[body]);
    bounds(
        geoms
            .iter()
            .flat_map(|&g| geom_corners(d, g))
            .map(|w| rb * (w - pb)),
    )
}

/// Whether a geom of `a` touches one of `b`.
fn touching(d: &MjData<Box<MjModel>>, a: &[usize], b: &[usize]) -> bool {
    d.contact()
        .iter()
        .any(|c| joins((c.geom[0] as usize, c.geom[1] as usize), a, b))
}

fn placement(env: &LiberoEnv) -> Result<Placement, SimError> {
    let goal = &env.task().spec.goal;
    let leaves = goal.leaves();
    let not_pick_place = || {
        SimError::Policy(format!(
            "the scripted expert does pick-and-place only; task `{}` has another goal",
            env.task().spec.task_name
        ))
    };
    if leaves.iter().any(|g| matches!(g, Goal::Joint { .. })) {
        return Err(not_pick_place());
    }
    let m = env.data().model();
    let site_body = |s: usize| root_body(m, m.site_bodyid()[s] as usize);
    let (object, target_site, target_body) = leaves
        .iter()
        .find_map(|g| match g {
            Goal::SiteUnder { site, body, .. } | Goal::SiteInBox { site, body, .. } => {
                Some((*body, Some(*site), site_body(*site)))
            }
            Goal::BodyAbove {
                lower_body,
                upper_body,
                ..
            } => Some((*upper_body, None, root_body(m, *lower_body))),
            _ => None,
        })
        .ok_or_else(not_pick_place)?;
    let object_geoms = collision_geoms(m, root_body(m, object));
    let target_geoms = collision_geoms(m, target_body);
    if object_geoms.is_empty() {
        return Err(SimError::Policy(format!(
            "body {object} has no collision geoms to grasp"
        )));
    }
    Ok(Placement {
        object,
        object_geoms,
        target_geoms,
        target_site,
        target_body,
    })
}

fn body_id(env: &LiberoEnv, name: &str) -> Result<usize, SimError> {
    env.data()
        .model()
        .name_to_id(MjtObjBase::mjOBJ_BODY, name)
        .ok_or_else(|| {
            SimError::export(env.task().dir.join("scene.xml"), format!("no body {name}"))
        })
}

impl Policy for ScriptedExpert {
    fn name(&self) -> String {
        "expert".into()
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn reset(&mut self, _: &EpisodeInfo) -> Result<(), SimError> {
        self.episode = None;
        Ok(())
    }
    fn act(&mut self, _: &Observation, env: &LiberoEnv) -> Result<Vec<Action>, SimError> {
        if self.episode.is_none() {
            self.episode = Some(Episode {
                placement: placement(env)?,
                fingers: (
                    body_id(env, "gripper0_leftfinger")?,
                    body_id(env, "gripper0_rightfinger")?,
                ),
                phase: Phase::Hover,
                steps_in_phase: 0,
                attempts: 0,
                orientation: None,
                hold: Vector3::zeros(),
                carry_z: None,
                grasp_offset: None,
                grasp_at: None,
                correction: Vector3::zeros(),
                integral: Vector3::zeros(),
                lift_start: None,
            });
        }
        let ep = self.episode.as_mut().unwrap();
        Ok(vec![ep.step(&self.config, env)?])
    }
}

impl Episode {
    /// Starts the next attempt from the approach, or gives up.
    fn retry(&mut self, cfg: &ExpertConfig) -> Result<(), SimError> {
        self.attempts += 1;
        if self.attempts >= cfg.attempts {
            return Err(SimError::Policy(format!(
                "the scripted expert did not place the object in {} attempts",
                cfg.attempts
            )));
        }
        self.carry_z = None;
        self.grasp_offset = None;
        self.lift_start = None;
        self.enter(Phase::Hover);
        Ok(())
    }

    fn enter(&mut self, phase: Phase) {
        self.phase = phase;
        self.integral = Vector3::zeros();
        self.steps_in_phase = 0;
    }

    /// One action of the script from the current state.
    fn step(&mut self, cfg: &ExpertConfig, env: &LiberoEnv) -> Result<Action, SimError> {
        let d = env.data();
        let site = env.task().spec.controller.eef_site.id;
        let eef = Vector3::from(d.site_xpos()[site]);
        let rot = Matrix3::from_row_slice(&d.site_xmat()[site]);
        let hold_ori = *self.orientation.get_or_insert(rot);
        let (lo, hi) = world_box(d, &self.placement.object_geoms);
        let centre = (lo + hi) / 2.0;
        let size = hi - lo;
        let mut across =
            Vector3::from(d.xpos()[self.fingers.1]) - Vector3::from(d.xpos()[self.fingers.0]);
        across.z = 0.0;
        let across = across.try_normalize(1e-9).unwrap_or_else(Vector3::y);
        // Width of the object along the fingers' closing direction.
        let width = size.x * across.x.abs() + size.y * across.y.abs();
        let object = self.placement.object;
        let up = Matrix3::from_row_slice(&d.xmat()[object])
            .column(2)
            .into_owned();
        let grasp = if width > cfg.max_grasp_width && up.z < TILTED {
            // A bowl-like object lying tilted: its rim is highest on the side away from the
            // lean; straddle the wall there.
            let side = if up.dot(&across) > 0.0 { -1.0 } else { 1.0 };
            let (blo, bhi) = body_box(d, object, &self.placement.object_geoms);
            let origin = Vector3::from(d.xpos()[object]);
            let rim_centre = origin + up * bhi.z;
            let mut in_plane = across * side - up * (up.dot(&across) * side);
            in_plane.normalize_mut();
            let radius = (bhi.x - blo.x).max(bhi.y - blo.y) / 2.0;
            rim_centre + in_plane * (radius - 0.015) - Vector3::z() * 0.02
        } else if width > cfg.max_grasp_width {
            // A bowl-like object: straddle its wall on the side the right finger points to.
            let mut g = centre + across * (width / 2.0 - 0.015);
            g.z = hi.z - 0.025;
            g
        } else {
            Vector3::new(centre.x, centre.y, (hi.z - 0.03).max(lo.z + 0.015))
        };
        self.steps_in_phase += 1;
        let t = self.steps_in_phase;
        let mut grip = -1.0;
        let goal = match self.phase {
            Phase::Hover => {
                let g = grasp + Vector3::z() * cfg.hover;
                if (g - eef).norm() < 0.01 {
                    self.enter(Phase::Descend);
                    self.grasp_at = Some(grasp);
                }
                self.hold = eef;
                g
            }
            Phase::Descend => {
                // Aim where the grasp point was when the descent began: a finger brushing the
                // object must not drag the target along.
                let grasp = self.grasp_at.unwrap_or(grasp);
                if (grasp - eef).norm() < 0.006 || t > 30 {
                    self.enter(Phase::Close);
                }
                self.hold = eef;
                grasp
            }
            Phase::Close => {
                grip = 1.0;
                if t > cfg.grip_steps {
                    self.enter(Phase::Lift);
                }
                self.hold
            }
            phase => {
                let (_, thi) = world_box(d, &self.placement.target_geoms);
                let target = match self.placement.target_site {
                    Some(s) => Vector3::from(d.site_xpos()[s]),
                    None => Vector3::from(d.xpos()[self.placement.target_body]),
                };
                let aim = target + self.correction;
                // The goal tests the object's origin: bring that above the target, where it
                // was relative to the gripper when grasped at rest (a held bowl tilts, and
                // levels again when released).
                let origin = Vector3::from(d.xpos()[self.placement.object]);
                let offset = *self.grasp_offset.get_or_insert(eef - origin);
                let carry_z = *self
                    .carry_z
                    .get_or_insert(thi.z.max(hi.z) + cfg.carry_clearance + (eef.z - lo.z));
                grip = 1.0;
                tracing::trace!(
                    "expert {phase:?}: object origin − target = {:.4?}",
                    (origin - target).as_slice()
                );
                match phase {
                    Phase::Lift => {
                        let (z0, e0) = *self.lift_start.get_or_insert((lo.z, eef.z));
                        if eef.z - e0 > 0.04 && lo.z - z0 < 0.01 {
                            // The object stayed behind: open and try again.
                            self.retry(cfg)?;
                        } else if (eef.z - carry_z).abs() < 0.02 {
                            self.enter(Phase::Carry);
                        }
                        self.hold = eef;
                        Vector3::new(eef.x, eef.y, carry_z)
                    }
                    Phase::Carry => {
                        let g = Vector3::new(aim.x + offset.x, aim.y + offset.y, carry_z);
                        if (g - eef).norm() < 0.015 || t > 50 {
                            self.enter(Phase::Lower);
                        }
                        self.hold = eef;
                        g
                    }
                    Phase::Lower => {
                        // Aim the object's bottom just below the target's top and let go at
                        // the first touch: a held bowl hangs tilted, and set down tilted it
                        // levels without sliding.
                        let g = Vector3::new(
                            aim.x + offset.x,
                            aim.y + offset.y,
                            thi.z - 0.01 + (eef.z - lo.z),
                        );
                        if touching(
                            d,
                            &self.placement.object_geoms,
                            &self.placement.target_geoms,
                        ) || (g - eef).norm() < 0.005
                            || t > 60
                        {
                            self.enter(Phase::Release);
                        }
                        self.hold = eef;
                        g
                    }
                    Phase::Release => {
                        grip = -1.0;
                        if t > cfg.release_steps {
                            self.enter(Phase::Retreat);
                        }
                        self.hold
                    }
                    _ => {
                        grip = -1.0;
                        if t > 20 && !env.success() {
                            // Placed but the goal does not hold (the object settled off the
                            // mark): grasp it again, aiming off by how far it missed.
                            let miss = origin - target;
                            self.correction -= Vector3::new(miss.x, miss.y, 0.0);
                            self.retry(cfg)?;
                        }
                        self.hold + Vector3::z() * 0.1
                    }
                }
            }
        };
        // Proportional-integral on the position while placing: the integral removes the
        // controller's steady-state offset near the goal (under the held object's weight).
        let e = goal - eef;
        if matches!(self.phase, Phase::Carry | Phase::Lower) && e.norm() < 0.03 {
            self.integral += e * 0.2;
            let n = self.integral.norm();
            if n > 0.03 {
                self.integral *= 0.03 / n;
            }
        } else {
            self.integral = Vector3::zeros();
        }
        let mut dp = ((e + self.integral) / 0.05).map(|v| v.clamp(-1.0, 1.0));
        let n = dp.norm();
        if n > cfg.max_speed {
            dp *= cfg.max_speed / n;
        }
        let err = Rotation3::from_matrix_unchecked(hold_ori * rot.transpose()).scaled_axis();
        let dr = (err / 0.5).map(|v| v.clamp(-1.0, 1.0));
        tracing::trace!(
            "expert {:?} t={t} eef={:.3?} object box=[{:.3?}, {:.3?}] goal={:.3?} leaves={:?}",
            self.phase,
            eef.as_slice(),
            lo.as_slice(),
            hi.as_slice(),
            goal.as_slice(),
            env.goal_leaves()
        );
        Ok([dp.x, dp.y, dp.z, dr.x, dr.y, dr.z, grip])
    }
}
