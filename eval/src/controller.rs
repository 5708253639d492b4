//! robosuite 1.4's `OSC_POSE` operational-space controller and the Panda gripper, ported in f64
//! so that a replay agrees with Python LIBERO to rounding: the same order of operations, the same
//! cached-state rule (`new_update`) and the f32 quaternion-to-matrix conversion that robosuite's
//! numba-compiled `quat2mat` performs.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// 7-vector of arm joint quantities.
pub type Vec7 = SVector<f64, 7>;
/// 7×7 arm joint-space matrix.
pub type Mat7 = SMatrix<f64, 7, 7>;
/// 3×7 Jacobian block.
pub type Jac3 = SMatrix<f64, 3, 7>;
/// 6×7 full Jacobian (position rows first).
pub type Jac6 = SMatrix<f64, 6, 7>;

/// The controller's constants (robosuite's `osc_pose.json` and the Panda defaults), as exported.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct OscGains {
    /// Stiffness of the 3 position and 3 orientation axes.
    pub kp: [f64; 6],
    /// Damping (2·√kp·damping_ratio).
    pub kd: [f64; 6],
    /// Input range of the 6 arm action components (clipped to it).
    pub input_min: [f64; 6],
    /// See `input_min`.
    pub input_max: [f64; 6],
    /// Output range: metres and radians per control step.
    pub output_min: [f64; 6],
    /// See `output_min`.
    pub output_max: [f64; 6],
    /// Nullspace joint stiffness (the posture term pulls towards the reset posture).
    pub nullspace_kp: f64,
    /// Gripper fingertip command change per substep.
    pub gripper_speed: f64,
}

impl OscGains {
    /// robosuite 1.4's defaults for the Panda in LIBERO.
    pub fn libero() -> Self {
        let kp = [150.0; 6];
        OscGains {
            kp,
            kd: kp.map(|k| 2.0 * k.sqrt() * 1.0),
            input_min: [-1.0; 6],
            input_max: [1.0; 6],
            output_min: [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
            output_max: [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
            nullspace_kp: 10.0,
            gripper_speed: 0.01,
        }
    }

    /// robosuite's `scale_action`: clip to the input range, then map it affinely onto the output range.
    pub fn scale(&self, action: &[f64; 6]) -> [f64; 6] {
        std::array::from_fn(|i| {
            let (imin, imax) = (self.input_min[i], self.input_max[i]);
            let (omin, omax) = (self.output_min[i], self.output_max[i]);
            let scale = (omax - omin).abs() / (imax - imin).abs();
            let out_tf = (omax + omin) / 2.0;
            let in_tf = (imax + imin) / 2.0;
            (action[i].clamp(imin, imax) - in_tf) * scale + out_tf
        })
    }
}

/// What the controller reads from the simulation in `update()`.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmState {
    /// End-effector (grip site) position.
    pub ee_pos: Vector3<f64>,
    /// End-effector orientation (site frame, world coordinates).
    pub ee_ori: Matrix3<f64>,
    /// Linear velocity of the site: `jacp · qvel` over all dofs.
    pub ee_pos_vel: Vector3<f64>,
    /// Angular velocity of the site: `jacr · qvel`.
    pub ee_ori_vel: Vector3<f64>,
    /// Arm joint positions.
    pub q: Vec7,
    /// Arm joint velocities.
    pub qd: Vec7,
    /// Position Jacobian on the arm dofs.
    pub jp: Jac3,
    /// Rotation Jacobian on the arm dofs.
    pub jo: Jac3,
    /// Joint-space inertia on the arm dofs.
    pub mass: Mat7,
}

/// `OSC_POSE` with delta input and uncoupled position/orientation, plus its cache flag.
#[derive(Clone, Debug)]
pub struct OscPose {
    /// Constants.
    pub gains: OscGains,
    /// The state read at the last `update()`; reused until `run` sets `new_update`.
    pub cached: ArmState,
    /// Whether the next `update()` re-reads the simulation (robosuite's `new_update`).
    pub new_update: bool,
    /// Posture target of the nullspace term: the arm joints at reset.
    pub initial_joint: Vec7,
    /// Position goal.
    pub goal_pos: Vector3<f64>,
    /// Orientation goal.
    pub goal_ori: Matrix3<f64>,
}

impl OscPose {
    /// The controller as `env.reset()` leaves it: state read at the reset posture, goals at the
    /// current pose, and `new_update` false — so the first substep after `set_init_state` still
    /// uses this reset-time state (robosuite quirk).
    pub fn at_reset(gains: OscGains, state: ArmState) -> Self {
        OscPose {
            gains,
            initial_joint: state.q,
            goal_pos: state.ee_pos,
            goal_ori: state.ee_ori,
            cached: state,
            new_update: false,
        }
    }

    /// robosuite's `update()`: re-read the arm only when flagged.
    fn update(&mut self, read: &mut dyn FnMut() -> ArmState) {
        if self.new_update {
            self.cached = read();
            self.new_update = false;
        }
    }

    /// `set_goal` on the first substep of a control step: position goal relative to the current
    /// end effector, orientation goal rotated by the axis-angle delta (kept when it is exactly zero).
    pub fn set_goal(&mut self, action: &[f64; 6], read: &mut dyn FnMut() -> ArmState) {
        self.update(read);
        let delta = self.gains.scale(action);
        if delta[3..].iter().any(|&e| e != 0.0) {
            let rot = quat2mat_f32(&axisangle2quat(&[delta[3], delta[4], delta[5]]));
            self.goal_ori = rot * self.cached.ee_ori;
        }
        self.goal_pos = self.cached.ee_pos + Vector3::new(delta[0], delta[1], delta[2]);
    }

    /// `run_controller`: joint torques before clipping, given the live bias forces of the arm dofs.
    pub fn run(&mut self, read: &mut dyn FnMut() -> ArmState, qfrc_bias: &Vec7) -> Vec7 {
        self.update(read);
        let s = &self.cached;
        let g = &self.gains;
        let ori_err = orientation_error(&self.goal_ori, &s.ee_ori);
        let pos_err = self.goal_pos - s.ee_pos;
        let force = Vector3::from_fn(|i, _| pos_err[i] * g.kp[i] + (-s.ee_pos_vel[i]) * g.kd[i]);
        let torque =
            Vector3::from_fn(|i, _| ori_err[i] * g.kp[3 + i] + (-s.ee_ori_vel[i]) * g.kd[3 + i]);
        let mut j = Jac6::zeros();
        j.fixed_rows_mut::<3>(0).copy_from(&s.jp);
        j.fixed_rows_mut::<3>(3).copy_from(&s.jo);
        let m_inv = s.mass.try_inverse().unwrap_or_else(Mat7::zeros);
        let lam_full = pinv(&(j * m_inv * j.transpose()));
        let lam_pos = pinv(&(s.jp * m_inv * s.jp.transpose()));
        let lam_ori = pinv(&(s.jo * m_inv * s.jo.transpose()));
        let jbar = (m_inv * j.transpose()) * lam_full;
        let nullspace = Mat7::identity() - jbar * j;
        let fp = lam_pos * force;
        let fo = lam_ori * torque;
        let wrench = SVector::<f64, 6>::from_fn(|i, _| if i < 3 { fp[i] } else { fo[i - 3] });
        let mut tau = j.transpose() * wrench + qfrc_bias;
        let kv = g.nullspace_kp.sqrt() * 2.0;
        let posture = s.mass * ((self.initial_joint - s.q) * g.nullspace_kp - s.qd * kv);
        tau += nullspace.transpose() * posture;
        self.new_update = true;
        tau
    }
}

/// The Panda gripper's command: fingers move by `speed` per substep in the action's sign.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Gripper {
    /// Normalised finger commands in [−1, 1] (left, right).
    pub current: [f64; 2],
}

impl Gripper {
    /// One substep: accumulate the command and map it onto the actuators' control ranges.
    pub fn step(&mut self, action: f64, speed: f64, ranges: &[[f64; 2]; 2]) -> [f64; 2] {
        let sign = if action > 0.0 {
            1.0
        } else if action < 0.0 {
            -1.0
        } else {
            0.0
        };
        let dir = [-1.0, 1.0];
        for i in 0..2 {
            self.current[i] = (self.current[i] + dir[i] * speed * sign).clamp(-1.0, 1.0);
        }
        std::array::from_fn(|i| {
            let [lo, hi] = ranges[i];
            0.5 * (hi + lo) + 0.5 * (hi - lo) * self.current[i]
        })
    }
}

/// `½ Σᵢ current[:,i] × desired[:,i]`, robosuite's orientation error (same summation order).
pub fn orientation_error(desired: &Matrix3<f64>, current: &Matrix3<f64>) -> Vector3<f64> {
    let c = |i: usize| current.column(i).into_owned();
    let d = |i: usize| desired.column(i).into_owned();
    (c(0).cross(&d(0)) + c(1).cross(&d(1)) + c(2).cross(&d(2))) * 0.5
}

/// Axis-angle to quaternion (x, y, z, w), identity for a zero angle.
pub fn axisangle2quat(v: &[f64; 3]) -> [f64; 4] {
    let angle = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if angle == 0.0 {
        return [0.0, 0.0, 0.0, 1.0];
    }
    let s = (angle / 2.0).sin();
    [
        v[0] / angle * s,
        v[1] / angle * s,
        v[2] / angle * s,
        (angle / 2.0).cos(),
    ]
}

/// robosuite's `quat2mat` (x, y, z, w) as its numba kernel computes it: the quaternion in f32,
/// the norm accumulated in f64 from f32 squares, products in f32, diagonals in f64.
pub fn quat2mat_f32(quat: &[f64; 4]) -> Matrix3<f64> {
    let [x, y, z, w] = quat.map(|v| v as f32);
    let q = [w, x, y, z];
    let n = (((q[0] * q[0]) as f64 + (q[1] * q[1]) as f64)
        + (q[2] * q[2]) as f64
        + (q[3] * q[3]) as f64) as f32;
    if (n as f64) < f64::EPSILON * 4.0 {
        return Matrix3::identity();
    }
    let s = (2.0 / n as f64).sqrt();
    let q = q.map(|v| (v as f64 * s) as f32);
    let o = |i: usize, j: usize| q[i] * q[j];
    let f = |v: f32| v as f64;
    Matrix3::new(
        1.0 - f(o(2, 2)) - f(o(3, 3)),
        f(o(1, 2) - o(3, 0)),
        f(o(1, 3) + o(2, 0)),
        f(o(1, 2) + o(3, 0)),
        1.0 - f(o(1, 1)) - f(o(3, 3)),
        f(o(2, 3) - o(1, 0)),
        f(o(1, 3) - o(2, 0)),
        f(o(2, 3) + o(1, 0)),
        1.0 - f(o(1, 1)) - f(o(2, 2)),
    )
}

/// Moore–Penrose pseudo-inverse by SVD with numpy's default cut-off (1e-15 of the largest value).
fn pinv<const N: usize>(a: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    let svd = nalgebra::DMatrix::from_column_slice(N, N, a.as_slice()).svd(true, true);
    let max = svd.singular_values.max();
    match svd.pseudo_inverse(1e-15 * max) {
        Ok(p) => SMatrix::from_column_slice(p.as_slice()),
        Err(_) => SMatrix::zeros(),
    }
}

/// Quaternion (w, x, y, z) to the axis-angle vector, robosuite's `quat2axisangle` (the LIBERO
/// state's rotation part); takes x, y, z, w like robosuite.
pub fn quat2axisangle(q: &[f64; 4]) -> [f64; 3] {
    let w = q[3].clamp(-1.0, 1.0);
    let den = (1.0 - w * w).sqrt();
    if den == 0.0 {
        return [0.0; 3];
    }
    let acos = w.acos();
    [0, 1, 2].map(|i| q[i] * 2.0 * acos / den)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_maps_unit_input_to_five_centimetres_and_half_a_radian() {
        let g = OscGains::libero();
        let out = g.scale(&[1.0, -1.0, 2.0, 0.5, 0.0, -3.0]);
        assert_eq!(out, [0.05, -0.05, 0.05, 0.25, 0.0, -0.5]);
    }

    #[test]
    fn quaternion_conversions_round_trip() {
        let v = [0.1, -0.2, 0.3];
        let q = axisangle2quat(&v);
        let back = quat2axisangle(&q);
        for i in 0..3 {
            assert!((back[i] - v[i]).abs() < 1e-12);
        }
        let r = quat2mat_f32(&q);
        assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-6);
        assert_eq!(quat2mat_f32(&[0.0, 0.0, 0.0, 1.0]), Matrix3::identity());
    }

    #[test]
    fn gripper_moves_one_hundredth_per_substep_and_saturates() {
        let mut g = Gripper::default();
        let r = [[-0.04, 0.04]; 2];
        let c = g.step(1.0, 0.01, &r);
        assert_eq!(g.current, [-0.01, 0.01]);
        assert!((c[0] + 0.0004).abs() < 1e-15);
        for _ in 0..300 {
            g.step(1.0, 0.01, &r);
        }
        assert_eq!(g.current, [-1.0, 1.0]);
        g.step(0.0, 0.01, &r);
        assert_eq!(g.current, [-1.0, 1.0]);
    }
}
