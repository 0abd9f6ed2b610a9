//! A MEMS IMU on the walker: angular velocity and specific force of the true body motion
//! in the IMU frame, with white noise and bias random walks.
//!
//! Noise model (continuous densities, discretised at the sample interval `Δt`):
//! measurement = truth + bias + white noise of standard deviation `density / √Δt`; the
//! bias performs a random walk with `random_walk · √Δt` per sample, starting from a
//! turn-on bias drawn with `initial_*_bias_sigma`. Defaults are the ADIS16448 of the
//! VI-Sensor as calibrated for EuRoC: gyro 1.7e-4 rad/s/√Hz and 1.9e-5 rad/s²/√Hz,
//! accelerometer 2.0e-3 m/s²/√Hz and 3.0e-3 m/s³/√Hz.
//!
//! The true motion comes from the simulated body poses: [`MotionDifferentiator`] turns a
//! 400 Hz stream of poses into velocities and accelerations by central differences (one
//! sample of latency), and [`ImuSimulator::measure`] applies the lever arm of the IMU.

use std::collections::VecDeque;

use estimation::ImuSample;
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Standard gravity, m/s², along −z of the world.
pub const GRAVITY_MPS2: f64 = 9.81;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuParams {
    pub rate_hz: f64,
    /// rad/s/√Hz.
    pub gyro_noise_density: f64,
    /// rad/s²/√Hz.
    pub gyro_bias_random_walk: f64,
    /// m/s²/√Hz.
    pub accel_noise_density: f64,
    /// m/s³/√Hz.
    pub accel_bias_random_walk: f64,
    /// Turn-on bias per axis, rad/s.
    pub initial_gyro_bias_sigma: f64,
    /// Turn-on bias per axis, m/s².
    pub initial_accel_bias_sigma: f64,
}

impl Default for ImuParams {
    fn default() -> Self {
        Self {
            rate_hz: 400.0,
            gyro_noise_density: 1.6968e-4,
            gyro_bias_random_walk: 1.9393e-5,
            accel_noise_density: 2.0e-3,
            accel_bias_random_walk: 3.0e-3,
            initial_gyro_bias_sigma: 0.002,
            initial_accel_bias_sigma: 0.03,
        }
    }
}

impl ImuParams {
    /// A perfect IMU at the same rate: for tests of integration.
    pub fn noise_free() -> Self {
        Self {
            gyro_noise_density: 0.0,
            gyro_bias_random_walk: 0.0,
            accel_noise_density: 0.0,
            accel_bias_random_walk: 0.0,
            initial_gyro_bias_sigma: 0.0,
            initial_accel_bias_sigma: 0.0,
            ..Self::default()
        }
    }
}

/// True motion of the body at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyMotion {
    pub time_s: f64,
    pub world_from_body: Isometry3<f64>,
    /// World frame, m/s.
    pub velocity: Vector3<f64>,
    /// World frame, m/s².
    pub acceleration: Vector3<f64>,
    /// Body frame, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// Body frame, rad/s².
    pub angular_acceleration: Vector3<f64>,
}

/// Velocities and accelerations of a pose stream by three-point central differences.
#[derive(Debug, Clone, Default)]
pub struct MotionDifferentiator {
    poses: VecDeque<(f64, Isometry3<f64>)>,
}

impl MotionDifferentiator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the pose at `time_s` (strictly after the previous one, else ignored) and
    /// returns the motion at the previous pose once three poses are known.
    pub fn push(&mut self, time_s: f64, world_from_body: Isometry3<f64>) -> Option<BodyMotion> {
        if self.poses.back().is_some_and(|(t, _)| time_s <= *t) {
            return None;
        }
        self.poses.push_back((time_s, world_from_body));
        if self.poses.len() > 3 {
            self.poses.pop_front();
        }
        let [(t0, a), (t1, b), (t2, c)] = [
            *self.poses.front()?,
            *self.poses.get(1)?,
            *self.poses.get(2)?,
        ];
        let (h1, h2) = (t1 - t0, t2 - t1);
        let (pa, pb, pc) = (
            a.translation.vector,
            b.translation.vector,
            c.translation.vector,
        );
        // Body-frame rotation increments over each interval, as rates.
        let w1 = (a.rotation.inverse() * b.rotation).scaled_axis() / h1;
        let w2 = (b.rotation.inverse() * c.rotation).scaled_axis() / h2;
        Some(BodyMotion {
            time_s: t1,
            world_from_body: b,
            velocity: (pc - pa) / (h1 + h2),
            acceleration: ((pc - pb) / h2 - (pb - pa) / h1) * (2.0 / (h1 + h2)),
            angular_velocity: (w1 * h2 + w2 * h1) / (h1 + h2),
            angular_acceleration: (w2 - w1) * (2.0 / (h1 + h2)),
        })
    }
}

/// The IMU: measures the motion of its mount point with noise and drifting biases.
#[derive(Debug, Clone)]
pub struct ImuSimulator {
    params: ImuParams,
    body_from_imu: Isometry3<f64>,
    rng: ChaCha8Rng,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    last_time_s: Option<f64>,
}

impl ImuSimulator {
    pub fn new(params: ImuParams, body_from_imu: Isometry3<f64>, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gyro_bias = gaussian3(&mut rng) * params.initial_gyro_bias_sigma;
        let accel_bias = gaussian3(&mut rng) * params.initial_accel_bias_sigma;
        Self {
            params,
            body_from_imu,
            rng,
            gyro_bias,
            accel_bias,
            last_time_s: None,
        }
    }

    pub fn body_from_imu(&self) -> &Isometry3<f64> {
        &self.body_from_imu
    }

    /// The sample for the body motion at `motion.time_s`. The bias walks by the time since
    /// the previous sample; white noise uses the nominal rate.
    pub fn measure(&mut self, motion: &BodyMotion) -> ImuSample {
        let p = self.params;
        let nominal_dt = 1.0 / p.rate_hz;
        let dt = self
            .last_time_s
            .map_or(0.0, |t| (motion.time_s - t).max(0.0));
        self.last_time_s = Some(motion.time_s);
        self.gyro_bias += gaussian3(&mut self.rng) * (p.gyro_bias_random_walk * dt.sqrt());
        self.accel_bias += gaussian3(&mut self.rng) * (p.accel_bias_random_walk * dt.sqrt());

        let (w, alpha) = (motion.angular_velocity, motion.angular_acceleration);
        let r = self.body_from_imu.translation.vector;
        let rot = motion.world_from_body.rotation;
        // Acceleration of the IMU point: body origin plus the rigid lever-arm terms.
        let a_imu = motion.acceleration + rot * (alpha.cross(&r) + w.cross(&w.cross(&r)));
        let f_body = rot.inverse() * (a_imu + Vector3::z() * GRAVITY_MPS2);
        let imu_from_body = self.body_from_imu.rotation.inverse();
        let white = 1.0 / nominal_dt.sqrt();
        let gyro_noise = gaussian3(&mut self.rng) * (p.gyro_noise_density * white);
        let accel_noise = gaussian3(&mut self.rng) * (p.accel_noise_density * white);
        ImuSample {
            time_s: motion.time_s,
            angular_velocity: imu_from_body * w + self.gyro_bias + gyro_noise,
            specific_force: imu_from_body * f_body + self.accel_bias + accel_noise,
        }
    }

    /// Ground-truth biases (gyro, accelerometer) in the IMU frame: for scoring only.
    pub fn truth_biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.gyro_bias, self.accel_bias)
    }
}

fn gaussian3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A smooth 3-D motion: a circle with vertical bobbing, turning yaw and rocking roll.
    fn truth(t: f64) -> Isometry3<f64> {
        let p = Vector3::new(
            1.5 * (0.8 * t).cos(),
            1.5 * (0.8 * t).sin(),
            0.5 + 0.1 * (3.0 * t).sin(),
        );
        let q = UnitQuaternion::from_euler_angles(0.2 * (2.0 * t).sin(), 0.1 * t.cos(), 0.8 * t);
        Isometry3::from_parts(Translation3::from(p), q)
    }

    fn mount() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.1, -0.05, 0.08),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        )
    }

    #[test]
    fn noise_free_samples_integrate_back_to_the_true_trajectory() {
        let dt = 1.0 / 400.0;
        let mut diff = MotionDifferentiator::new();
        let mut imu = ImuSimulator::new(ImuParams::noise_free(), mount(), 1);
        let samples: Vec<ImuSample> = (0..=1600)
            .filter_map(|k| diff.push(k as f64 * dt, truth(k as f64 * dt)))
            .map(|m| imu.measure(&m))
            .collect();
        // Strapdown in the IMU frame from the true initial state.
        let imu_pose = |t: f64| truth(t) * mount();
        let t0 = samples[0].time_s;
        let h = 1e-5;
        let mut v =
            (imu_pose(t0 + h).translation.vector - imu_pose(t0 - h).translation.vector) / (2.0 * h);
        let mut pose = imu_pose(t0);
        let g = Vector3::new(0.0, 0.0, -GRAVITY_MPS2);
        for w in samples.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            let acc_a = pose.rotation * a.specific_force + g;
            let rotation = pose.rotation
                * UnitQuaternion::from_scaled_axis(
                    (a.angular_velocity + b.angular_velocity) * 0.5 * dt,
                );
            let acc_b = rotation * b.specific_force + g;
            let v_next = v + (acc_a + acc_b) * 0.5 * dt;
            let p = pose.translation.vector + (v + v_next) * 0.5 * dt;
            pose = Isometry3::from_parts(Translation3::from(p), rotation);
            v = v_next;
        }
        let end = imu_pose(samples.last().expect("samples").time_s);
        let dp = (pose.translation.vector - end.translation.vector).norm();
        let dr = (pose.rotation.inverse() * end.rotation).angle();
        assert!(dp < 0.01, "position error after 4 s: {dp} m");
        assert!(dr < 1e-3, "attitude error after 4 s: {dr} rad");
    }

    #[test]
    fn a_resting_imu_reads_gravity_with_the_configured_noise_and_bias_walk() {
        let params = ImuParams::default();
        let dt = 1.0 / params.rate_hz;
        let rest = BodyMotion {
            time_s: 0.0,
            world_from_body: Isometry3::identity(),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            angular_acceleration: Vector3::zeros(),
        };
        let (seeds, samples) = (60, 8000);
        let (mut gyro_sq, mut accel_sq, mut n) = (0.0, 0.0, 0.0);
        let (mut gyro_walk_sq, mut accel_walk_sq) = (0.0, 0.0);
        for seed in 0..seeds {
            let mut imu = ImuSimulator::new(params, Isometry3::identity(), seed);
            let (bg0, ba0) = imu.truth_biases();
            for k in 0..samples {
                let s = imu.measure(&BodyMotion {
                    time_s: k as f64 * dt,
                    ..rest
                });
                let (bg, ba) = imu.truth_biases();
                gyro_sq += (s.angular_velocity - bg).norm_squared();
                accel_sq += (s.specific_force - Vector3::z() * GRAVITY_MPS2 - ba).norm_squared();
                n += 3.0;
            }
            let (bg, ba) = imu.truth_biases();
            gyro_walk_sq += (bg - bg0).norm_squared();
            accel_walk_sq += (ba - ba0).norm_squared();
        }
        let white = params.rate_hz.sqrt();
        let gyro_sigma = (gyro_sq / n).sqrt();
        let accel_sigma = (accel_sq / n).sqrt();
        assert!((gyro_sigma / (params.gyro_noise_density * white) - 1.0).abs() < 0.02);
        assert!((accel_sigma / (params.accel_noise_density * white) - 1.0).abs() < 0.02);
        // Bias change variance per axis = rw² · T; 180 samples: ±35 %.
        let duration = (samples - 1) as f64 * dt;
        let axes = 3.0 * seeds as f64;
        let g = gyro_walk_sq / axes / (params.gyro_bias_random_walk.powi(2) * duration);
        let a = accel_walk_sq / axes / (params.accel_bias_random_walk.powi(2) * duration);
        assert!((0.65..1.35).contains(&g), "{g}");
        assert!((0.65..1.35).contains(&a), "{a}");
    }
}
