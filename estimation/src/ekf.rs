//! Error-state EKF on IMU and leg kinematics with the stance footholds in the state
//! (Bloesch et al., RSS 2012), in a gravity-aligned odometry frame.
//!
//! The filter estimates the IMU frame; the body pose is derived through
//! [`EkfParams::body_from_imu`], so the lever arm needs no angular-acceleration term.
//! Errors are right-invariant (Hartley et al. 2018): `R = Exp(θ) R̂`, `v = Exp(θ) v̂ + δv`,
//! `p = Exp(θ) p̂ + δp`, `f = Exp(θ) f̂ + δf`, biases additive. With this choice the
//! unobservable directions of [17]'s analysis (position and yaw) do not depend on the
//! estimate, so the linearised filter cannot gain spurious yaw information — the
//! inconsistency [17] points out for the standard parametrisation.

use nalgebra::{
    Isometry3, Matrix3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use crate::sensors::{FOOT_COUNT, ImuSample, LegKinematics};

/// Error-state dimension: p, v, θ, b_a, b_g and one 3-D foothold per foot.
pub const ERROR_DIM: usize = 15 + 3 * FOOT_COUNT;
/// Offsets of the blocks in the error state.
pub const IP: usize = 0;
pub const IV: usize = 3;
pub const ITH: usize = 6;
pub const IBA: usize = 9;
pub const IBG: usize = 12;
pub const IF: usize = 15;

/// Error-state covariance.
pub type Cov = SMatrix<f64, ERROR_DIM, ERROR_DIM>;
/// Error-state vector.
pub type ErrorVec = SVector<f64, ERROR_DIM>;
type ColStrip = SMatrix<f64, ERROR_DIM, 3>;

/// Variance given to a foothold whose foot is in swing: it is decoupled and unused.
const SWING_VARIANCE: f64 = 1.0;
/// Longest IMU gap integrated as one step; longer gaps are an input fault.
const MAX_IMU_GAP_S: f64 = 0.5;
/// The error's rotation centre follows the IMU once it is this far away, m.
const RECENTER_M: f64 = 0.25;

/// Noise model and geometry. Densities are continuous-time (per √Hz or per √s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EkfParams {
    pub gravity: f64,
    /// Pose of the IMU in the body frame.
    pub body_from_imu: Isometry3<f64>,
    /// rad/s/√Hz.
    pub gyro_noise: f64,
    /// m/s²/√Hz.
    pub accel_noise: f64,
    /// rad/s/√s.
    pub gyro_bias_walk: f64,
    /// m/s²/√s.
    pub accel_bias_walk: f64,
    /// Slow slip of a stance foot, m/√s.
    pub foothold_walk: f64,
    /// Standard deviation of a measured foot position along the body axes, m.
    pub kinematics_sigma: Vector3<f64>,
    /// Chi-square (3 dof) above which a stance foot is taken to have slipped and its
    /// foothold is re-initialised instead of being used as a measurement. High, because
    /// at 400 Hz a 99.9 % gate would reset a good foothold about once a second.
    pub slip_gate_chi2: f64,
    /// Pins the unobservable absolute yaw after every kinematics update (see
    /// [`LeggedEkf::fix_yaw_gauge`]): off gives the textbook filter.
    pub fix_yaw_gauge: bool,
}

impl Default for EkfParams {
    /// The noise of gtsam's legged example for the same kind of robot.
    fn default() -> Self {
        Self {
            gravity: 9.81,
            body_from_imu: Isometry3::identity(),
            gyro_noise: 8e-4,
            accel_noise: 2e-2,
            gyro_bias_walk: 1e-4,
            accel_bias_walk: 5e-3,
            foothold_walk: 1e-4,
            kinematics_sigma: Vector3::new(0.03, 0.03, 0.02),
            slip_gate_chi2: 30.0,
            fix_yaw_gauge: true,
        }
    }
}

/// Nominal state; pose and velocity are the IMU's, in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NominalState {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub orientation: UnitQuaternion<f64>,
    pub accel_bias: Vector3<f64>,
    pub gyro_bias: Vector3<f64>,
    pub footholds: [Vector3<f64>; FOOT_COUNT],
}

/// Prior standard deviations of the initial state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InitialSigmas {
    pub position: f64,
    pub velocity: f64,
    pub roll_pitch: f64,
    pub yaw: f64,
    pub accel_bias: f64,
    pub gyro_bias: f64,
}

impl Default for InitialSigmas {
    fn default() -> Self {
        Self {
            position: 1e-3,
            velocity: 0.1,
            roll_pitch: 0.03,
            yaw: 1e-3,
            accel_bias: 0.1,
            gyro_bias: 0.01,
        }
    }
}

/// Errors from sensor input the filter cannot use.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EkfError {
    #[error("non-finite {0} at t = {1} s")]
    NonFinite(&'static str, f64),
    #[error("foot index {0} out of range (0..{FOOT_COUNT})")]
    BadFoot(usize),
    #[error("IMU gap of {0} s at t = {1} s")]
    ImuGap(f64, f64),
}

/// What one kinematics update did, for logs and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct KinematicsOutcome {
    pub used: usize,
    pub touchdowns: usize,
    pub slips: usize,
}

/// Odometry-frame body pose with its covariance over (position, rotation vector), standard
/// errors (`p − p̂`, `Log(R R̂ᵀ)`), for the map alignment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OdomPose {
    pub time_s: f64,
    pub odom_from_body: Isometry3<f64>,
    pub covariance: SMatrix<f64, 6, 6>,
}

/// The legged EKF.
#[derive(Debug, Clone)]
pub struct LeggedEkf {
    params: EkfParams,
    state: NominalState,
    cov: Cov,
    time_s: f64,
    held_imu: Option<ImuSample>,
    in_stance: [bool; FOOT_COUNT],
    dense_reference: bool,
    /// Absolute-yaw variance taken out of `cov` by the gauge fixes, rad².
    gauge_yaw_variance: f64,
    /// The point the rotation error turns about (odometry frame), kept near the IMU.
    center: Vector3<f64>,
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    v.cross_matrix()
}

impl LeggedEkf {
    /// Starts from `state` (the IMU frame) at `time_s` with prior `sigmas`; footholds are
    /// unknown until their feet report stance.
    pub fn new(params: EkfParams, state: NominalState, sigmas: InitialSigmas, time_s: f64) -> Self {
        let mut cov = Cov::zeros();
        let diag = [
            (IP, sigmas.position),
            (IP + 1, sigmas.position),
            (IP + 2, sigmas.position),
            (ITH, sigmas.roll_pitch),
            (ITH + 1, sigmas.roll_pitch),
            (ITH + 2, sigmas.yaw),
        ];
        for (i, s) in diag {
            cov[(i, i)] = s * s;
        }
        for k in 0..3 {
            cov[(IV + k, IV + k)] = sigmas.velocity.powi(2);
            cov[(IBA + k, IBA + k)] = sigmas.accel_bias.powi(2);
            cov[(IBG + k, IBG + k)] = sigmas.gyro_bias.powi(2);
        }
        for i in 0..FOOT_COUNT {
            cov.fixed_view_mut::<3, 3>(IF + 3 * i, IF + 3 * i)
                .copy_from(&(Matrix3::identity() * SWING_VARIANCE));
        }
        Self {
            center: Vector3::zeros(),
            params,
            state,
            cov,
            time_s,
            held_imu: None,
            in_stance: [false; FOOT_COUNT],
            dense_reference: false,
            gauge_yaw_variance: 0.0,
        }
    }

    /// Starts with the body at `odom_from_body` (at rest) and the IMU at its mounting.
    pub fn from_body_pose(
        params: EkfParams,
        odom_from_body: Isometry3<f64>,
        sigmas: InitialSigmas,
        time_s: f64,
    ) -> Self {
        let imu = odom_from_body * params.body_from_imu;
        let state = NominalState {
            position: imu.translation.vector,
            velocity: Vector3::zeros(),
            orientation: imu.rotation,
            accel_bias: Vector3::zeros(),
            gyro_bias: Vector3::zeros(),
            footholds: [Vector3::zeros(); FOOT_COUNT],
        };
        Self::new(params, state, sigmas, time_s)
    }

    pub fn params(&self) -> &EkfParams {
        &self.params
    }
    pub fn state(&self) -> &NominalState {
        &self.state
    }
    pub fn covariance(&self) -> &Cov {
        &self.cov
    }
    pub fn time_s(&self) -> f64 {
        self.time_s
    }
    pub fn in_stance(&self) -> [bool; FOOT_COUNT] {
        self.in_stance
    }

    fn gravity(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, -self.params.gravity)
    }

    /// The control-frame pose of the IMU.
    pub fn odom_from_imu(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.state.position),
            self.state.orientation,
        )
    }

    /// The control-frame pose of the body: continuous, never moved by map poses.
    pub fn odom_from_body(&self) -> Isometry3<f64> {
        self.odom_from_imu() * self.params.body_from_imu.inverse()
    }

    /// Body velocity in the odometry frame (rigid-body transfer from the IMU).
    pub fn body_velocity(&self) -> Vector3<f64> {
        let omega = self
            .held_imu
            .map_or(Vector3::zeros(), |s| s.angular_velocity)
            - self.state.gyro_bias;
        let r = self.state.orientation.to_rotation_matrix();
        let imu_to_body = -(self
            .params
            .body_from_imu
            .inverse_transform_vector(&self.params.body_from_imu.translation.vector));
        self.state.velocity + r * omega.cross(&imu_to_body)
    }

    /// Covariance of (p, v, θ) of the IMU in standard errors (`p − p̂`, `v − v̂`,
    /// `Log(R R̂ᵀ)`), the form a ground-truth comparison uses.
    pub fn standard_pvt_covariance(&self) -> SMatrix<f64, 9, 9> {
        let mut j = SMatrix::<f64, 9, 9>::identity();
        j.fixed_view_mut::<3, 3>(0, 6)
            .copy_from(&-skew(&self.lever(&self.state.position)));
        j.fixed_view_mut::<3, 3>(3, 6)
            .copy_from(&-skew(&self.state.velocity));
        let block = self.cov.fixed_view::<9, 9>(0, 0).into_owned();
        let mut cov = j * block * j.transpose();
        cov[(ITH + 2, ITH + 2)] += self.gauge_yaw_variance;
        cov
    }

    /// Body pose covariance over (position, rotation vector), standard errors, odometry
    /// frame.
    pub fn body_pose_covariance(&self) -> SMatrix<f64, 6, 6> {
        let pb = self.lever(&self.odom_from_body().translation.vector);
        let mut j = SMatrix::<f64, 6, ERROR_DIM>::zeros();
        j.fixed_view_mut::<3, 3>(0, IP)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, ITH).copy_from(&-skew(&pb));
        j.fixed_view_mut::<3, 3>(3, ITH)
            .copy_from(&Matrix3::identity());
        let mut cov = j * self.cov * j.transpose();
        cov[(5, 5)] += self.gauge_yaw_variance;
        cov
    }

    /// The control-frame body pose with its covariance.
    pub fn odom_pose(&self) -> OdomPose {
        OdomPose {
            time_s: self.time_s,
            odom_from_body: self.odom_from_body(),
            covariance: self.body_pose_covariance(),
        }
    }

    /// Feeds one IMU sample: integrates the held sample up to its time, then holds it.
    pub fn add_imu(&mut self, imu: &ImuSample) -> Result<(), EkfError> {
        let finite = imu.time_s.is_finite()
            && imu.angular_velocity.iter().all(|x| x.is_finite())
            && imu.specific_force.iter().all(|x| x.is_finite());
        if !finite {
            return Err(EkfError::NonFinite("IMU sample", imu.time_s));
        }
        self.propagate_to(imu.time_s)?;
        self.held_imu = Some(*imu);
        Ok(())
    }

    /// Integrates the held IMU sample up to `time_s` (no-op before the first sample and for
    /// times already passed: late kinematics are applied at the filter's time).
    pub fn propagate_to(&mut self, time_s: f64) -> Result<(), EkfError> {
        let dt = time_s - self.time_s;
        let Some(imu) = self.held_imu else {
            self.time_s = self.time_s.max(time_s);
            return Ok(());
        };
        if dt <= 0.0 {
            return Ok(());
        }
        if dt > MAX_IMU_GAP_S {
            return Err(EkfError::ImuGap(dt, time_s));
        }
        let omega = imu.angular_velocity - self.state.gyro_bias;
        let accel = imu.specific_force - self.state.accel_bias;
        let r = *self.state.orientation.to_rotation_matrix().matrix();
        let phi = self.transition(&r, dt);
        if self.dense_reference {
            self.dense_propagate(&phi, &r, dt);
        } else {
            // P Φᵀ, transposed in place (P is symmetric, so that is Φ P), times Φᵀ again.
            apply_transition(&mut self.cov, &phi);
            self.cov.transpose_mut();
            apply_transition(&mut self.cov, &phi);
            self.add_process_noise(dt);
        }
        self.integrate_nominal(&r, &omega, &accel, dt);
        self.time_s = time_s;
        Ok(())
    }

    fn integrate_nominal(
        &mut self,
        r: &Matrix3<f64>,
        omega: &Vector3<f64>,
        accel: &Vector3<f64>,
        dt: f64,
    ) {
        // The held sample covers the interval: rotate it with the mid-interval attitude.
        let r_mid = r * Rotation3::from_scaled_axis(omega * (0.5 * dt)).matrix();
        let a_world = r_mid * accel + self.gravity();
        let s = &mut self.state;
        s.position += s.velocity * dt + a_world * (0.5 * dt * dt);
        s.velocity += a_world * dt;
        s.orientation *= UnitQuaternion::from_scaled_axis(omega * dt);
        s.orientation.renormalize_fast();
    }

    /// The non-identity blocks of the discrete transition (second order in `dt`).
    fn transition(&self, r: &Matrix3<f64>, dt: f64) -> Transition {
        let g = skew(&self.gravity());
        let pv = skew(&self.lever(&self.state.position)) * r;
        let vv = skew(&self.state.velocity) * r;
        let dt2 = 0.5 * dt * dt;
        let mut feet = [None; FOOT_COUNT];
        for (i, foot) in feet.iter_mut().enumerate() {
            if self.in_stance[i] {
                *foot = Some(-skew(&self.lever(&self.state.footholds[i])) * r * dt);
            }
        }
        Transition {
            p_v: dt,
            p_th: g * dt2,
            p_ba: -r * dt2,
            p_bg: -pv * dt - vv * dt2 - g * r * (dt * dt * dt / 6.0),
            v_th: g * dt,
            v_ba: -r * dt,
            v_bg: -vv * dt - g * r * dt2,
            th_bg: -r * dt,
            f_bg: feet,
        }
    }

    fn add_process_noise(&mut self, dt: f64) {
        let p = &self.params;
        let qa = p.accel_noise.powi(2) * dt;
        let qg = p.gyro_noise.powi(2) * dt;
        for k in 0..3 {
            self.cov[(IV + k, IV + k)] += qa;
            self.cov[(IP + k, IP + k)] += qa * dt * dt / 3.0;
            self.cov[(IP + k, IV + k)] += qa * dt / 2.0;
            self.cov[(IV + k, IP + k)] += qa * dt / 2.0;
            self.cov[(IBA + k, IBA + k)] += p.accel_bias_walk.powi(2) * dt;
            self.cov[(IBG + k, IBG + k)] += p.gyro_bias_walk.powi(2) * dt;
        }
        // Gyro noise enters every invariant block through −[x̂]× R̂: a rank-3 term.
        let mut blocks = [(0, Matrix3::zeros()); 3 + FOOT_COUNT];
        blocks[0] = (IP, skew(&self.lever(&self.state.position)));
        blocks[1] = (IV, skew(&self.state.velocity));
        blocks[2] = (ITH, Matrix3::identity());
        let mut used = 3;
        for i in 0..FOOT_COUNT {
            if self.in_stance[i] {
                blocks[used] = (IF + 3 * i, skew(&self.lever(&self.state.footholds[i])));
                used += 1;
                let qf = p.foothold_walk.powi(2) * dt;
                for k in 0..3 {
                    self.cov[(IF + 3 * i + k, IF + 3 * i + k)] += qf;
                }
            }
        }
        // Each off-diagonal block once and its transpose mirrored: Q is symmetric.
        let blocks = &blocks[..used];
        for (a, (ia, ca)) in blocks.iter().enumerate() {
            let ca = ca * qg;
            for (ib, cb) in &blocks[a..] {
                let q = ca * cb.transpose();
                let mut view = self.cov.fixed_view_mut::<3, 3>(*ia, *ib);
                view += q;
                if ia != ib {
                    let mut view = self.cov.fixed_view_mut::<3, 3>(*ib, *ia);
                    view += q.transpose();
                }
            }
        }
    }

    /// Fuses the stance feet's kinematics; propagates to their time first.
    pub fn update_kinematics(
        &mut self,
        kin: &LegKinematics,
    ) -> Result<KinematicsOutcome, EkfError> {
        self.propagate_to(kin.time_s)?;
        let mut listed = [None; FOOT_COUNT];
        for foot in &kin.stance {
            if foot.foot >= FOOT_COUNT {
                return Err(EkfError::BadFoot(foot.foot));
            }
            if !foot.position_body.iter().all(|x| x.is_finite()) {
                return Err(EkfError::NonFinite("foot position", kin.time_s));
            }
            listed[foot.foot] = Some(*foot);
        }
        let mut outcome = KinematicsOutcome::default();
        let r = *self.state.orientation.to_rotation_matrix().matrix();
        let mut pending: [Option<(Vector3<f64>, Matrix3<f64>)>; FOOT_COUNT] = [None; FOOT_COUNT];
        for i in 0..FOOT_COUNT {
            let Some(foot) = listed[i] else {
                if self.in_stance[i] {
                    self.lift_off(i);
                }
                continue;
            };
            let (y, noise) = self.foot_in_imu(&foot.position_body, &r);
            if foot.new_contact || !self.in_stance[i] {
                self.touch_down(i, &y, &noise);
                outcome.touchdowns += 1;
                continue;
            }
            let residual = r * y - (self.state.footholds[i] - self.state.position);
            let d2 = self.slip_distance2(i, &residual, &noise);
            if d2 > self.params.slip_gate_chi2 {
                tracing::debug!(foot = i, d2, t = kin.time_s, "foot slipped: foothold reset");
                self.touch_down(i, &y, &noise);
                outcome.slips += 1;
                continue;
            }
            pending[i] = Some((residual, noise));
            outcome.used += 1;
        }
        self.fuse_feet(&pending);
        if (self.state.position - self.center).norm() > RECENTER_M {
            self.recenter();
        }
        if self.params.fix_yaw_gauge {
            self.fix_yaw_gauge();
        }
        Ok(outcome)
    }

    /// A point relative to the error's rotation centre.
    fn lever(&self, x: &Vector3<f64>) -> Vector3<f64> {
        x - self.center
    }

    /// Moves the error's rotation centre to the IMU: `δx' = δx − [Δ]× θ` for the
    /// position and stance footholds (an exact change of coordinates, `T P Tᵀ`). The
    /// invariant error rotates about its centre; far from it a small heading correction
    /// is a large translation that the covariance must cancel to many digits, and the
    /// linearisation stops holding once `|p| σ_ψ` reaches centimetres.
    fn recenter(&mut self) {
        let delta = self.state.position - self.center;
        let a = -skew(&delta);
        let mut blocks = vec![IP];
        blocks.extend(
            (0..FOOT_COUNT)
                .filter(|i| self.in_stance[*i])
                .map(|i| IF + 3 * i),
        );
        let th_rows = self.cov.fixed_rows::<3>(ITH).into_owned();
        for &b in &blocks {
            let mut rows = self.cov.fixed_rows_mut::<3>(b);
            rows += a * th_rows;
        }
        let th_cols = self.cov.fixed_columns::<3>(ITH).into_owned();
        for &b in &blocks {
            let mut cols = self.cov.fixed_columns_mut::<3>(b);
            cols += th_cols * a.transpose();
        }
        self.center = self.state.position;
    }

    /// Moves the absolute yaw's uncertainty out of the filter. Yaw about the odometry
    /// origin is unobservable from IMU and legs (in the invariant error it is exactly the
    /// `θ_z` coordinate), so its variance only grows, and through its correlation with
    /// the gyro bias every bias correction would rotate the whole estimate about the
    /// origin: far from it, the body jumps by `|p| δψ` in one step. Zeroing that row and
    /// column re-defines the odometry frame's heading as the current one (a gauge choice,
    /// `T P Tᵀ` with `T` removing the unobservable direction); the drift it carried is
    /// kept aside for [`Self::body_pose_covariance`], and the map alignment follows it.
    pub fn fix_yaw_gauge(&mut self) {
        let k = ITH + 2;
        self.gauge_yaw_variance += self.cov[(k, k)];
        self.cov.row_mut(k).fill(0.0);
        self.cov.column_mut(k).fill(0.0);
    }

    /// Measured foot in the IMU frame and its noise rotated into the odometry frame.
    fn foot_in_imu(
        &self,
        position_body: &Vector3<f64>,
        r: &Matrix3<f64>,
    ) -> (Vector3<f64>, Matrix3<f64>) {
        let y = self
            .params
            .body_from_imu
            .inverse_transform_point(&(*position_body).into())
            .coords;
        let rot = r * self
            .params
            .body_from_imu
            .rotation
            .to_rotation_matrix()
            .matrix()
            .transpose();
        let sigma = Matrix3::from_diagonal(&self.params.kinematics_sigma.map(|s| s * s));
        (y, rot * sigma * rot.transpose())
    }

    fn slip_distance2(&self, i: usize, residual: &Vector3<f64>, noise: &Matrix3<f64>) -> f64 {
        let f = IF + 3 * i;
        let c = &self.cov;
        let s =
            c.fixed_view::<3, 3>(f, f) - c.fixed_view::<3, 3>(f, IP) - c.fixed_view::<3, 3>(IP, f)
                + c.fixed_view::<3, 3>(IP, IP)
                + noise;
        s.cholesky()
            .map_or(f64::INFINITY, |ch| residual.dot(&ch.solve(residual)))
    }

    /// New foothold from the measurement: its invariant error is `δp − R̂ n`.
    fn touch_down(&mut self, i: usize, y: &Vector3<f64>, noise: &Matrix3<f64>) {
        let f = IF + 3 * i;
        let r = self.state.orientation.to_rotation_matrix();
        self.state.footholds[i] = self.state.position + r * y;
        let row = self.cov.fixed_rows::<3>(IP).into_owned();
        self.cov.fixed_rows_mut::<3>(f).copy_from(&row);
        let col = self.cov.fixed_columns::<3>(IP).into_owned();
        self.cov.fixed_columns_mut::<3>(f).copy_from(&col);
        let pp = self.cov.fixed_view::<3, 3>(IP, IP).into_owned();
        self.cov
            .fixed_view_mut::<3, 3>(f, f)
            .copy_from(&(pp + noise));
        self.in_stance[i] = true;
    }

    fn lift_off(&mut self, i: usize) {
        let f = IF + 3 * i;
        self.cov.fixed_rows_mut::<3>(f).fill(0.0);
        self.cov.fixed_columns_mut::<3>(f).fill(0.0);
        self.cov
            .fixed_view_mut::<3, 3>(f, f)
            .fill_diagonal(SWING_VARIANCE);
        self.in_stance[i] = false;
    }

    /// Joint update of all feet as sequential 3-D updates on one accumulated correction.
    /// Between the feet only the lower triangle of `P` is kept (half the downdate's
    /// work); it is mirrored once at the end, so `P` leaves exactly symmetric.
    fn fuse_feet(&mut self, pending: &[Option<(Vector3<f64>, Matrix3<f64>)>; FOOT_COUNT]) {
        let mut dx = ErrorVec::zeros();
        let mut any = false;
        for (i, item) in pending.iter().enumerate() {
            let Some((residual, noise)) = item else {
                continue;
            };
            let f = IF + 3 * i;
            let (pg, s) = if self.dense_reference {
                let h = foot_jacobian(i);
                let pg = self.cov * h.transpose();
                (pg, h * pg + noise)
            } else {
                let pg = lower_columns(&self.cov, f) - lower_columns(&self.cov, IP);
                let s = pg.fixed_rows::<3>(f) - pg.fixed_rows::<3>(IP) + noise;
                (pg, s)
            };
            let Some(l_inv) = s.cholesky().and_then(|ch| ch.l().try_inverse()) else {
                continue;
            };
            let innovation = residual - (dx.fixed_rows::<3>(f) - dx.fixed_rows::<3>(IP));
            // S = L Lᵀ, W = PGᵀ L⁻ᵀ: K = W L⁻¹ and P −= W Wᵀ.
            let w = pg * l_inv.transpose();
            dx += w * (l_inv * innovation);
            if self.dense_reference {
                self.dense_foot_update(i, &(w * l_inv).transpose());
            } else {
                lower_downdate(&mut self.cov, &w);
            }
            any = true;
        }
        if any {
            if self.dense_reference {
                symmetrize(&mut self.cov);
            } else {
                mirror_lower(&mut self.cov);
            }
            self.inject(&dx);
        }
    }

    /// Applies the right-invariant correction `X = exp(δ) X̂` (first order).
    fn inject(&mut self, dx: &ErrorVec) {
        let th = Vector3::new(dx[ITH], dx[ITH + 1], dx[ITH + 2]);
        let rot = Rotation3::from_scaled_axis(th);
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        let s = &mut self.state;
        s.orientation = q * s.orientation;
        s.orientation.renormalize_fast();
        let c = self.center;
        s.position = c + rot * (s.position - c) + dx.fixed_rows::<3>(IP);
        s.velocity = rot * s.velocity + dx.fixed_rows::<3>(IV);
        s.accel_bias += dx.fixed_rows::<3>(IBA);
        s.gyro_bias += dx.fixed_rows::<3>(IBG);
        for i in 0..FOOT_COUNT {
            if self.in_stance[i] {
                s.footholds[i] = c + rot * (s.footholds[i] - c) + dx.fixed_rows::<3>(IF + 3 * i);
            }
        }
    }

    /// Switches to naive dense linear algebra for the same filter (27×27 Φ P Φᵀ + G Q Gᵀ,
    /// dense H and (I − K H) P): the reference the block-structured code is checked and
    /// benchmarked against.
    pub fn set_dense_reference(&mut self, on: bool) {
        self.dense_reference = on;
    }

    fn dense_propagate(&mut self, t: &Transition, r: &Matrix3<f64>, dt: f64) {
        let phi = t.dense();
        let p = &self.params;
        // Noise inputs: accel, gyro, accel bias, gyro bias, one walk per stance foot.
        let mut g = SMatrix::<f64, ERROR_DIM, { 12 + 3 * FOOT_COUNT }>::zeros();
        let mut qc = SVector::<f64, { 12 + 3 * FOOT_COUNT }>::zeros();
        g.fixed_view_mut::<3, 3>(IV, 0).copy_from(&-r);
        g.fixed_view_mut::<3, 3>(IP, 3)
            .copy_from(&(-skew(&self.lever(&self.state.position)) * r));
        g.fixed_view_mut::<3, 3>(IV, 3)
            .copy_from(&(-skew(&self.state.velocity) * r));
        g.fixed_view_mut::<3, 3>(ITH, 3).copy_from(&-r);
        g.fixed_view_mut::<3, 3>(IBA, 6)
            .copy_from(&Matrix3::identity());
        g.fixed_view_mut::<3, 3>(IBG, 9)
            .copy_from(&Matrix3::identity());
        let walks = [
            p.accel_noise,
            p.gyro_noise,
            p.accel_bias_walk,
            p.gyro_bias_walk,
        ];
        for (k, w) in walks.iter().enumerate() {
            qc.fixed_rows_mut::<3>(3 * k).fill(w * w * dt);
        }
        for i in 0..FOOT_COUNT {
            if self.in_stance[i] {
                let f = IF + 3 * i;
                g.fixed_view_mut::<3, 3>(f, 3)
                    .copy_from(&(-skew(&self.lever(&self.state.footholds[i])) * r));
                g.fixed_view_mut::<3, 3>(f, 12 + 3 * i)
                    .copy_from(&Matrix3::identity());
                qc.fixed_rows_mut::<3>(12 + 3 * i)
                    .fill(p.foothold_walk.powi(2) * dt);
            }
        }
        let mut q = g * SMatrix::from_diagonal(&qc) * g.transpose();
        let qa = p.accel_noise.powi(2) * dt;
        for k in 0..3 {
            q[(IP + k, IP + k)] += qa * dt * dt / 3.0;
            q[(IP + k, IV + k)] += qa * dt / 2.0;
            q[(IV + k, IP + k)] += qa * dt / 2.0;
        }
        self.cov = phi * self.cov * phi.transpose() + q;
    }

    /// `P ← (I − K H) P` with dense `H` for one foot.
    fn dense_foot_update(&mut self, i: usize, kt: &SMatrix<f64, 3, ERROR_DIM>) {
        let h = foot_jacobian(i);
        let ikh = Cov::identity() - kt.transpose() * h;
        self.cov = ikh * self.cov;
    }
}

/// The non-identity blocks of Φ = I + N; N has rows p, v, θ, stance feet and columns
/// v, θ, b_a, b_g only.
#[derive(Debug, Clone, Copy)]
struct Transition {
    p_v: f64,
    p_th: Matrix3<f64>,
    p_ba: Matrix3<f64>,
    p_bg: Matrix3<f64>,
    v_th: Matrix3<f64>,
    v_ba: Matrix3<f64>,
    v_bg: Matrix3<f64>,
    th_bg: Matrix3<f64>,
    f_bg: [Option<Matrix3<f64>>; FOOT_COUNT],
}

impl Transition {
    fn dense(&self) -> Cov {
        let mut phi = Cov::identity();
        let mut set =
            |r: usize, c: usize, m: &Matrix3<f64>| phi.fixed_view_mut::<3, 3>(r, c).copy_from(m);
        set(IP, IV, &(Matrix3::identity() * self.p_v));
        set(IP, ITH, &self.p_th);
        set(IP, IBA, &self.p_ba);
        set(IP, IBG, &self.p_bg);
        set(IV, ITH, &self.v_th);
        set(IV, IBA, &self.v_ba);
        set(IV, IBG, &self.v_bg);
        set(ITH, IBG, &self.th_bg);
        for (i, m) in self.f_bg.iter().enumerate() {
            if let Some(m) = m {
                set(IF + 3 * i, IBG, m);
            }
        }
        phi
    }
}

/// `m ← m Φᵀ` by column blocks (contiguous in nalgebra's column-major storage); columns
/// are rewritten in an order where every source column is still unmodified (p reads v,
/// θ; v reads θ; θ and feet read b_g, which never change).
fn apply_transition(m: &mut Cov, t: &Transition) {
    // Each block reads only columns written after it, so all of it works in place.
    add_columns_scaled(m, IP, IV, t.p_v);
    add_columns_times(m, IP, ITH, &t.p_th);
    add_columns_times(m, IP, IBA, &t.p_ba);
    add_columns_times(m, IP, IBG, &t.p_bg);
    add_columns_times(m, IV, ITH, &t.v_th);
    add_columns_times(m, IV, IBA, &t.v_ba);
    add_columns_times(m, IV, IBG, &t.v_bg);
    add_columns_times(m, ITH, IBG, &t.th_bg);
    for (i, fb) in t.f_bg.iter().enumerate() {
        if let Some(fb) = fb {
            add_columns_times(m, IF + 3 * i, IBG, fb);
        }
    }
}

/// `m[:, dst..dst + 3] += m[:, src..src + 3] tᵀ` (disjoint column blocks) as contiguous
/// axpys, which the compiler vectorises and the generic small-matrix product does not.
fn add_columns_times(m: &mut Cov, dst: usize, src: usize, t: &Matrix3<f64>) {
    const N: usize = ERROR_DIM;
    let data = m.as_mut_slice();
    let (d, s) = if dst < src {
        let (low, high) = data.split_at_mut(src * N);
        (&mut low[dst * N..(dst + 3) * N], &high[..3 * N])
    } else {
        let (low, high) = data.split_at_mut(dst * N);
        (&mut high[..3 * N], &low[src * N..(src + 3) * N])
    };
    let (s0, rest) = s.split_at(N);
    let (s1, s2) = rest.split_at(N);
    for (c, col) in d.chunks_exact_mut(N).enumerate() {
        let (a0, a1, a2) = (t[(c, 0)], t[(c, 1)], t[(c, 2)]);
        for (((x, y0), y1), y2) in col.iter_mut().zip(s0).zip(s1).zip(s2) {
            *x += y0 * a0 + y1 * a1 + y2 * a2;
        }
    }
}

/// `m[:, dst..dst + 3] += s m[:, src..src + 3]` (disjoint column blocks, `src > dst`):
/// [`add_columns_times`] for a multiple of the identity, a third of its work.
fn add_columns_scaled(m: &mut Cov, dst: usize, src: usize, s: f64) {
    const N: usize = ERROR_DIM;
    debug_assert!(dst + 3 <= src);
    let (low, high) = m.as_mut_slice().split_at_mut(src * N);
    for (x, y) in low[dst * N..(dst + 3) * N].iter_mut().zip(&high[..3 * N]) {
        *x += s * y;
    }
}

/// Jacobian of the rotated foot residual `R̂ y − (f̂ − p̂)` with respect to the error state.
fn foot_jacobian(i: usize) -> SMatrix<f64, 3, ERROR_DIM> {
    let mut h = SMatrix::<f64, 3, ERROR_DIM>::zeros();
    h.fixed_view_mut::<3, 3>(0, IP)
        .copy_from(&-Matrix3::identity());
    h.fixed_view_mut::<3, 3>(0, IF + 3 * i)
        .copy_from(&Matrix3::identity());
    h
}

/// Columns `c..c + 3` of the symmetric `m` read from its lower triangle only: above
/// the diagonal from row `j`, on and below it from column `j` itself.
fn lower_columns(m: &Cov, c: usize) -> ColStrip {
    let mut out = ColStrip::zeros();
    for k in 0..3 {
        let j = c + k;
        for i in 0..j {
            out[(i, k)] = m[(j, i)];
        }
        let below = ERROR_DIM - j;
        out.view_mut((j, k), (below, 1))
            .copy_from(&m.view((j, j), (below, 1)));
    }
    out
}

/// `m −= w wᵀ` on and below the diagonal, column by column: contiguous axpys the
/// compiler vectorises, where the generic small-matrix product does not.
fn lower_downdate(m: &mut Cov, w: &ColStrip) {
    let w = w.as_slice();
    let (w0, rest) = w.split_at(ERROR_DIM);
    let (w1, w2) = rest.split_at(ERROR_DIM);
    for (j, col) in m.as_mut_slice().chunks_exact_mut(ERROR_DIM).enumerate() {
        let (b0, b1, b2) = (w0[j], w1[j], w2[j]);
        let below = col[j..]
            .iter_mut()
            .zip(&w0[j..])
            .zip(&w1[j..])
            .zip(&w2[j..]);
        for (((c, x0), x1), x2) in below {
            *c -= x0 * b0 + x1 * b1 + x2 * b2;
        }
    }
}

/// Copies the lower triangle onto the upper one.
fn mirror_lower(m: &mut Cov) {
    for j in 0..ERROR_DIM {
        for i in 0..j {
            m[(i, j)] = m[(j, i)];
        }
    }
}

/// Averages the two triangles in place (rounding makes them drift apart).
fn symmetrize(m: &mut Cov) {
    for j in 0..ERROR_DIM {
        for i in 0..j {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}
