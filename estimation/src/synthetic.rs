//! Seeded synthetic legged motion with exact ground truth: a smooth body trajectory, a trot
//! with footholds fixed during stance, and the IMU and kinematics a real robot would
//! measure (white noise, bias random walk). Tests and benchmarks run the filter on it.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::sensors::{FOOT_COUNT, FootInStance, ImuSample, LegKinematics};

/// Hip positions of FL, FR, RL, RR in the body frame (x forward, y left), m.
const HIPS: [[f64; 2]; FOOT_COUNT] = [[0.3, 0.15], [0.3, -0.15], [-0.3, 0.15], [-0.3, -0.15]];
/// Trot: FL with RR, FR with RL, half a period apart.
const PHASE_OFFSET: [f64; FOOT_COUNT] = [0.0, 0.5, 0.5, 0.0];

/// Motion and sensor model. Noise densities as in [`crate::EkfParams`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SyntheticConfig {
    pub seed: u64,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub gravity: f64,
    pub body_from_imu: Isometry3<f64>,
    /// Mean forward speed, m/s.
    pub speed_mps: f64,
    /// Mean yaw rate, rad/s.
    pub turn_rate: f64,
    pub body_height_m: f64,
    pub gait_period_s: f64,
    /// Fraction of the period a foot is in stance; 1 keeps all feet down.
    pub duty: f64,
    pub gyro_noise: f64,
    pub accel_noise: f64,
    pub gyro_bias_walk: f64,
    pub accel_bias_walk: f64,
    /// Standard deviation of the initial biases.
    pub gyro_bias_sigma: f64,
    pub accel_bias_sigma: f64,
    /// Isotropic foot-position noise, m.
    pub kinematics_sigma: f64,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            duration_s: 10.0,
            rate_hz: 400.0,
            gravity: 9.81,
            body_from_imu: Isometry3::translation(0.1, 0.0, 0.05),
            speed_mps: 0.4,
            turn_rate: 0.1,
            body_height_m: 0.5,
            gait_period_s: 0.5,
            duty: 0.6,
            gyro_noise: 1e-3,
            accel_noise: 1e-2,
            gyro_bias_walk: 1e-5,
            accel_bias_walk: 1e-4,
            gyro_bias_sigma: 2e-3,
            accel_bias_sigma: 0.05,
            kinematics_sigma: 0.005,
        }
    }
}

/// True IMU-frame state (what the filter estimates) and the body pose at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthSample {
    pub time_s: f64,
    pub odom_from_body: Isometry3<f64>,
    pub imu_position: Vector3<f64>,
    pub imu_velocity: Vector3<f64>,
    pub imu_orientation: UnitQuaternion<f64>,
    pub accel_bias: Vector3<f64>,
    pub gyro_bias: Vector3<f64>,
}

/// Sensor streams and truth, one entry of each per step.
#[derive(Debug, Clone)]
pub struct SyntheticRun {
    pub config: SyntheticConfig,
    pub imu: Vec<ImuSample>,
    pub kinematics: Vec<LegKinematics>,
    pub truth: Vec<TruthSample>,
}

/// Smooth body motion: sums of sines with seeded phases on a forward walk and a turn.
#[derive(Debug, Clone, Copy)]
struct Trajectory {
    phases: [f64; 6],
    speed: f64,
    turn: f64,
    height: f64,
}

impl Trajectory {
    fn body(&self, t: f64) -> Isometry3<f64> {
        let ph = &self.phases;
        let yaw = self.turn * t + 0.3 * (0.5 * t + ph[3]).sin();
        let roll = 0.04 * (2.1 * t + ph[4]).sin();
        let pitch = 0.05 * (1.7 * t + ph[5]).sin();
        let heading = Rotation3::from_axis_angle(&Vector3::z_axis(), self.turn * t);
        let arc = if self.turn.abs() > 1e-9 {
            let r = self.speed / self.turn;
            let a = self.turn * t;
            Vector3::new(r * a.sin(), r * (1.0 - a.cos()), 0.0)
        } else {
            Vector3::new(self.speed * t, 0.0, 0.0)
        };
        let sway = Vector3::new(
            0.05 * (1.3 * t + ph[0]).sin(),
            0.2 * (0.6 * t + ph[1]).sin(),
            0.0,
        );
        let xy = arc + heading * sway;
        let heading = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let z = self.height + 0.02 * (4.0 * t + ph[2]).sin();
        let p = Vector3::new(xy.x, xy.y, z);
        let rot = heading * Rotation3::from_euler_angles(roll, pitch, 0.0);
        Isometry3::from_parts(
            Translation3::from(p),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn noise3(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
    Vector3::new(normal(rng), normal(rng), normal(rng)) * sigma
}

/// Generates one run.
pub fn generate(config: &SyntheticConfig) -> SyntheticRun {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let phases = std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU));
    let traj = Trajectory {
        phases,
        speed: config.speed_mps,
        turn: config.turn_rate,
        height: config.body_height_m,
    };
    let dt = 1.0 / config.rate_hz;
    let steps = (config.duration_s * config.rate_hz).round() as usize + 1;
    let mut bg = noise3(&mut rng, config.gyro_bias_sigma);
    let mut ba = noise3(&mut rng, config.accel_bias_sigma);
    let mut gait = Gait::new(config);
    let mut run = SyntheticRun {
        config: config.clone(),
        imu: Vec::new(),
        kinematics: Vec::new(),
        truth: Vec::new(),
    };
    for k in 0..steps {
        let t = k as f64 * dt;
        let imu_truth = imu_kinematics(&traj, config, t);
        run.truth.push(TruthSample {
            accel_bias: ba,
            gyro_bias: bg,
            ..imu_truth
        });
        // A held sample covers the next interval: take the rates at its midpoint.
        let (omega, force) = imu_rates(&traj, config, t + 0.5 * dt);
        run.imu.push(ImuSample {
            time_s: t,
            angular_velocity: omega + bg + noise3(&mut rng, config.gyro_noise / dt.sqrt()),
            specific_force: force + ba + noise3(&mut rng, config.accel_noise / dt.sqrt()),
        });
        run.kinematics.push(gait.measure(&traj, t, &mut rng));
        bg += noise3(&mut rng, config.gyro_bias_walk * dt.sqrt());
        ba += noise3(&mut rng, config.accel_bias_walk * dt.sqrt());
    }
    run
}

fn imu_pose(traj: &Trajectory, config: &SyntheticConfig, t: f64) -> Isometry3<f64> {
    traj.body(t) * config.body_from_imu
}

fn imu_kinematics(traj: &Trajectory, config: &SyntheticConfig, t: f64) -> TruthSample {
    let h = 1e-4;
    let pose = imu_pose(traj, config, t);
    let v = (imu_pose(traj, config, t + h).translation.vector
        - imu_pose(traj, config, t - h).translation.vector)
        / (2.0 * h);
    TruthSample {
        time_s: t,
        odom_from_body: traj.body(t),
        imu_position: pose.translation.vector,
        imu_velocity: v,
        imu_orientation: pose.rotation,
        accel_bias: Vector3::zeros(),
        gyro_bias: Vector3::zeros(),
    }
}

/// True angular rate and specific force in the IMU frame.
fn imu_rates(traj: &Trajectory, config: &SyntheticConfig, t: f64) -> (Vector3<f64>, Vector3<f64>) {
    let h = 1e-3;
    let (a, b, c) = (
        imu_pose(traj, config, t - h),
        imu_pose(traj, config, t),
        imu_pose(traj, config, t + h),
    );
    let omega = (a.rotation.inverse() * c.rotation).scaled_axis() / (2.0 * h);
    let acc = (a.translation.vector - 2.0 * b.translation.vector + c.translation.vector) / (h * h);
    let g = Vector3::new(0.0, 0.0, -config.gravity);
    (omega, b.rotation.inverse() * (acc - g))
}

/// Trot state: where each stance foot stands.
struct Gait {
    period: f64,
    duty: f64,
    sigma: f64,
    footholds: [Option<Vector3<f64>>; FOOT_COUNT],
}

impl Gait {
    fn new(config: &SyntheticConfig) -> Self {
        Self {
            period: config.gait_period_s,
            duty: config.duty,
            sigma: config.kinematics_sigma,
            footholds: [None; FOOT_COUNT],
        }
    }

    fn in_stance(&self, foot: usize, t: f64) -> bool {
        self.duty >= 1.0 || (t / self.period + PHASE_OFFSET[foot]).fract() < self.duty
    }

    fn measure(&mut self, traj: &Trajectory, t: f64, rng: &mut ChaCha8Rng) -> LegKinematics {
        let body = traj.body(t);
        let mut stance = Vec::new();
        let reach = 0.5 * self.duty.min(1.0) * self.period;
        for (foot, hip) in HIPS.iter().enumerate() {
            if !self.in_stance(foot, t) {
                self.footholds[foot] = None;
                continue;
            }
            let new_contact = self.footholds[foot].is_none();
            let f = *self.footholds[foot].get_or_insert_with(|| {
                // Put the foot under its hip as the body will be mid-stance.
                let under = traj.body(t + reach) * nalgebra::Point3::new(hip[0], hip[1], 0.0);
                Vector3::new(under.x, under.y, 0.0)
            });
            let position_body =
                body.inverse_transform_point(&f.into()).coords + noise3(rng, self.sigma);
            stance.push(FootInStance {
                foot,
                new_contact,
                position_body,
            });
        }
        LegKinematics { time_s: t, stance }
    }
}
