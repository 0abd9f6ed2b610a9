//! Drifting visual-inertial odometry for the drone, as a VIO front end (OKVIS, ROVIO)
//! would report it: a gravity-aligned odometry frame in which position and yaw drift as
//! random walks, while roll and pitch stay observable through gravity (small bounded
//! error, no drift).
//!
//! Error model, per update with travelled distance `Δs` and elapsed time `Δt`:
//! - yaw error ψ: random walk, variance `yaw_rw_per_sqrt_m²·Δs + yaw_rw_per_sqrt_s²·Δt`;
//! - position: the true displacement rotated by the current yaw error (so yaw drift bends
//!   the estimated path as it does in a real VIO), plus a random walk of variance
//!   `position_rw_per_sqrt_m²·Δs + position_rw_per_sqrt_s²·Δt` per axis;
//! - roll and pitch errors: first-order Gauss-Markov processes of standard deviation
//!   `roll_pitch_sigma_rad` and correlation time `roll_pitch_correlation_s`.
//!
//! Defaults: 3 cm/√m position and 0.1°/√m yaw, which over the scaffold flight (about 45 m)
//! gives an RMS end-point error of roughly 1 % of the distance flown (the yaw part bending
//! the path contributes about half). The reported covariance is propagated with the same
//! model linearised in ψ, so the error is consistent with it.
//!
//! Frames: the odometry frame is the true world frame at the first update (position and
//! heading exact at start), so the map frame built from this odometry is the drone's
//! start frame, unknown to anybody else.

use nalgebra::{Isometry3, Matrix4, Matrix6, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Standard gravity, m/s².
const GRAVITY_MPS2: f64 = 9.81;

/// Drift rates and attitude noise (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VioParams {
    /// Position random walk per axis, m/√m of distance travelled.
    pub position_rw_per_sqrt_m: f64,
    /// Position random walk per axis, m/√s (drift while hovering).
    pub position_rw_per_sqrt_s: f64,
    /// Yaw random walk, rad/√m.
    pub yaw_rw_per_sqrt_m: f64,
    /// Yaw random walk, rad/√s.
    pub yaw_rw_per_sqrt_s: f64,
    /// Stationary standard deviation of the roll and pitch errors, rad.
    pub roll_pitch_sigma_rad: f64,
    pub roll_pitch_correlation_s: f64,
}

impl Default for VioParams {
    fn default() -> Self {
        Self {
            position_rw_per_sqrt_m: 0.03,
            position_rw_per_sqrt_s: 0.002,
            yaw_rw_per_sqrt_m: 0.1f64.to_radians(),
            yaw_rw_per_sqrt_s: 0.005f64.to_radians(),
            roll_pitch_sigma_rad: 0.2f64.to_radians(),
            roll_pitch_correlation_s: 5.0,
        }
    }
}

/// What the VIO reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryEstimate {
    pub time_s: f64,
    pub odom_from_body: Isometry3<f64>,
    /// Covariance of the error `[δp; δθ]` with `p_est = p + δp` and
    /// `R_est = Exp(δθ)·R` (δθ in the odometry frame): position x, y, z, then rotation
    /// about x, y, z.
    pub covariance: Matrix6<f64>,
    /// Gravity as the estimate sees it in the body frame, m/s² (`R_estᵀ·(0, 0, −g)`).
    pub gravity_in_body: Vector3<f64>,
}

/// A drifting odometry fed with the true pose.
#[derive(Debug, Clone)]
pub struct VisualInertialOdometry {
    params: VioParams,
    rng: ChaCha8Rng,
    /// Time and true pose of the previous update.
    last: Option<(f64, Isometry3<f64>)>,
    position_estimate: Vector3<f64>,
    yaw_error: f64,
    roll_pitch_error: Vector2<f64>,
    /// Covariance of (δp, ψ).
    covariance: Matrix4<f64>,
}

impl VisualInertialOdometry {
    pub fn new(params: VioParams, seed: u64) -> Self {
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            last: None,
            position_estimate: Vector3::zeros(),
            yaw_error: 0.0,
            roll_pitch_error: Vector2::zeros(),
            covariance: Matrix4::zeros(),
        }
    }

    /// The estimate at `t_s` for the true `world_from_body`. Updates must come in time
    /// order; an earlier time is treated as no elapsed time.
    pub fn update(&mut self, t_s: f64, world_from_body: &Isometry3<f64>) -> OdometryEstimate {
        let p = world_from_body.translation.vector;
        match self.last {
            None => {
                self.position_estimate = p;
                let sigma = self.params.roll_pitch_sigma_rad;
                self.roll_pitch_error = Vector2::new(self.normal(), self.normal()) * sigma;
            }
            Some((t_prev, pose_prev)) => {
                let dt = (t_s - t_prev).max(0.0);
                self.propagate(p - pose_prev.translation.vector, dt);
            }
        }
        self.last = Some((t_s, *world_from_body));
        self.estimate(t_s, world_from_body)
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    fn propagate(&mut self, displacement: Vector3<f64>, dt: f64) {
        let k = self.params;
        let distance = displacement.norm();
        let q_p =
            k.position_rw_per_sqrt_m.powi(2) * distance + k.position_rw_per_sqrt_s.powi(2) * dt;
        let q_psi = k.yaw_rw_per_sqrt_m.powi(2) * distance + k.yaw_rw_per_sqrt_s.powi(2) * dt;
        // Linearised: δp' = δp + ψ·(e_z × d) + w_p, ψ' = ψ + w_ψ.
        let j = Vector3::z().cross(&displacement);
        let mut f = Matrix4::identity();
        f.fixed_view_mut::<3, 1>(0, 3).copy_from(&j);
        let q = Matrix4::from_diagonal(&nalgebra::Vector4::new(q_p, q_p, q_p, q_psi));
        self.covariance = f * self.covariance * f.transpose() + q;

        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_error);
        let w_p = Vector3::new(self.normal(), self.normal(), self.normal()) * q_p.sqrt();
        self.position_estimate += yaw * displacement + w_p;
        self.yaw_error += self.normal() * q_psi.sqrt();

        let a = (-dt / k.roll_pitch_correlation_s.max(1e-9)).exp();
        let kick = (1.0 - a * a).sqrt() * k.roll_pitch_sigma_rad;
        let n = Vector2::new(self.normal(), self.normal());
        self.roll_pitch_error = self.roll_pitch_error * a + n * kick;
    }

    fn estimate(&self, t_s: f64, world_from_body: &Isometry3<f64>) -> OdometryEstimate {
        let e = &self.roll_pitch_error;
        let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(e.x, e.y, self.yaw_error))
            * world_from_body.rotation;
        let mut covariance = Matrix6::zeros();
        let c = &self.covariance;
        covariance
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&c.fixed_view::<3, 3>(0, 0));
        covariance
            .fixed_view_mut::<3, 1>(0, 5)
            .copy_from(&c.fixed_view::<3, 1>(0, 3));
        covariance
            .fixed_view_mut::<1, 3>(5, 0)
            .copy_from(&c.fixed_view::<1, 3>(3, 0));
        covariance[(5, 5)] = c[(3, 3)];
        let rp = self.params.roll_pitch_sigma_rad.powi(2);
        covariance[(3, 3)] = rp;
        covariance[(4, 4)] = rp;
        OdometryEstimate {
            time_s: t_s,
            odom_from_body: Isometry3::from_parts(
                Translation3::from(self.position_estimate),
                rotation,
            ),
            covariance,
            gravity_in_body: rotation.inverse() * Vector3::new(0.0, 0.0, -GRAVITY_MPS2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DroneFlight, Scenario};

    fn flight() -> DroneFlight {
        let s = Scenario::builtin("scaffold", 0).expect("builtin");
        DroneFlight::new(s.drone.as_ref().expect("plan"), 0.0)
    }

    /// Runs one seed over the scaffold flight at 10 Hz; returns (estimate, truth) pairs
    /// at the middle and the end, and the largest roll/pitch error.
    fn run(seed: u64, f: &DroneFlight) -> ([(OdometryEstimate, Isometry3<f64>); 2], f64) {
        let mut vio = VisualInertialOdometry::new(VioParams::default(), seed);
        let steps = (f.duration_s() * 10.0) as usize;
        let mut mid = None;
        let mut max_tilt: f64 = 0.0;
        let mut last = None;
        for k in 0..=steps {
            let t = k as f64 * 0.1;
            let truth = f.pose_at(t);
            let est = vio.update(t, &truth);
            let err = est.odom_from_body.rotation * truth.rotation.inverse();
            let v = err.scaled_axis();
            max_tilt = max_tilt.max(v.x.abs()).max(v.y.abs());
            if k == steps / 2 {
                mid = Some((est, truth));
            }
            last = Some((est, truth));
        }
        ([mid.expect("mid"), last.expect("end")], max_tilt)
    }

    fn position_nees(est: &OdometryEstimate, truth: &Isometry3<f64>) -> f64 {
        let e = est.odom_from_body.translation.vector - truth.translation.vector;
        let p = est.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        (e.transpose() * p.try_inverse().expect("positive definite") * e)[0]
    }

    #[test]
    fn the_odometry_starts_at_the_true_pose() {
        let f = flight();
        let mut vio = VisualInertialOdometry::new(VioParams::default(), 1);
        let est = vio.update(0.0, &f.pose_at(0.0));
        let truth = f.pose_at(0.0);
        assert!((est.odom_from_body.translation.vector - truth.translation.vector).norm() < 1e-12);
        assert!(est.covariance.fixed_view::<3, 3>(0, 0).norm() == 0.0);
        // Level flight: gravity points down the body z axis up to the attitude error.
        assert!((est.gravity_in_body.normalize() + Vector3::z()).norm() < 0.02);
    }

    #[test]
    fn drift_is_consistent_with_the_reported_covariance() {
        let f = flight();
        let seeds = 300;
        let (mut nees_end, mut nees_mid, mut yaw_nees) = (0.0, 0.0, 0.0);
        let (mut sq_mid, mut sq_end, mut max_tilt): (f64, f64, f64) = (0.0, 0.0, 0.0);
        for seed in 0..seeds {
            let ([(em, tm), (ee, te)], tilt) = run(seed, &f);
            nees_mid += position_nees(&em, &tm);
            nees_end += position_nees(&ee, &te);
            let yaw_err = (ee.odom_from_body.rotation * te.rotation.inverse())
                .scaled_axis()
                .z;
            yaw_nees += yaw_err * yaw_err / ee.covariance[(5, 5)];
            sq_mid += (em.odom_from_body.translation.vector - tm.translation.vector).norm_squared();
            sq_end += (ee.odom_from_body.translation.vector - te.translation.vector).norm_squared();
            max_tilt = max_tilt.max(tilt);
        }
        let n = seeds as f64;
        let (nees_mid, nees_end, yaw_nees) = (nees_mid / n, nees_end / n, yaw_nees / n);
        // Mean of 300 χ²(3): 3 ± 3·√(6/300) = 3 ± 0.42; χ²(1): 1 ± 3·√(2/300).
        assert!((2.58..3.42).contains(&nees_mid), "{nees_mid}");
        assert!((2.58..3.42).contains(&nees_end), "{nees_end}");
        assert!((0.76..1.24).contains(&yaw_nees), "{yaw_nees}");
        // Drift grows with distance; roll and pitch stay bounded.
        let (rms_mid, rms_end) = ((sq_mid / n).sqrt(), (sq_end / n).sqrt());
        assert!(rms_end > 1.2 * rms_mid, "{rms_mid} {rms_end}");
        assert!(
            max_tilt < 6.0 * VioParams::default().roll_pitch_sigma_rad,
            "{max_tilt}"
        );
        let distance = flight_length(&f);
        let ratio = rms_end / distance;
        println!(
            "scaffold flight {distance:.1} m: RMS end error {rms_end:.3} m = {:.2} %",
            100.0 * ratio
        );
        assert!((0.003..0.03).contains(&ratio), "{ratio}");
    }

    fn flight_length(f: &DroneFlight) -> f64 {
        let track = f.ground_track(0.1);
        track.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
    }
}
