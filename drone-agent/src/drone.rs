//! The drone's onboard loop in simulated time: fly the plan, take a depth frame at 5 Hz,
//! package it with the pose it was taken at. No networking here.

use nalgebra::Isometry3;
use protocol::{DepthBatch, RobotId, Seq};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use terrain::{QuadraticSigma, RangeNoiseModel};

/// The drone's pose estimate: ground truth with a fixed covariance until the visual-inertial
/// odometry lands behind this same function.
fn estimated_map_from_camera(flight: &sim::DroneFlight, t_s: f64) -> (Isometry3<f64>, [f64; 36]) {
    let mut covariance = [0.0; 36];
    for i in 0..6 {
        covariance[i * 7] = if i < 3 {
            1e-4
        } else {
            0.5f64.to_radians().powi(2)
        };
    }
    (flight.camera_pose_at(t_s), covariance)
}

#[derive(Debug, thiserror::Error)]
pub enum DroneError {
    #[error("the scenario has no drone flight plan")]
    NoFlightPlan,
    #[error(transparent)]
    World(#[from] sim::WorldError),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneConfig {
    pub seed: u64,
    pub frame_period_s: f64,
}

impl Default for DroneConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            frame_period_s: 0.2,
        }
    }
}

pub struct Drone {
    robot: RobotId,
    world: sim::World,
    flight: sim::DroneFlight,
    camera: sim::DepthCamera,
    rng: ChaCha8Rng,
    config: DroneConfig,
    next_frame_s: f64,
    frames: u64,
}

impl Drone {
    /// Errors when the scenario has no flight plan or its world cannot be built.
    pub fn new(
        robot: RobotId,
        scenario: &sim::Scenario,
        config: DroneConfig,
    ) -> Result<Self, DroneError> {
        let plan = scenario.drone.as_ref().ok_or(DroneError::NoFlightPlan)?;
        Ok(Self {
            robot,
            world: sim::World::new(scenario)?,
            flight: sim::DroneFlight::new(plan, scenario.floor.height_m),
            camera: sim::DepthCamera::default(),
            rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0xd20e),
            config,
            next_frame_s: 0.0,
            frames: 0,
        })
    }

    pub fn flight_duration_s(&self) -> f64 {
        self.flight.duration_s()
    }

    pub fn frame_period_s(&self) -> f64 {
        self.config.frame_period_s
    }

    pub fn frames_taken(&self) -> u64 {
        self.frames
    }

    /// The depth frame due at or before `now_s`, if any (one per call, in order).
    pub fn next_frame(&mut self, now_s: f64) -> Option<DepthBatch> {
        if self.next_frame_s > now_s || self.next_frame_s > self.flight.duration_s() {
            return None;
        }
        let t_s = self.next_frame_s;
        self.next_frame_s += self.config.frame_period_s;
        let map_from_camera_true = self.flight.camera_pose_at(t_s);
        let frame = self
            .camera
            .capture(&self.world, &map_from_camera_true, &mut self.rng);
        let (map_from_camera, covariance) = estimated_map_from_camera(&self.flight, t_s);
        self.frames += 1;
        Some(DepthBatch {
            robot: self.robot.clone(),
            seq: Seq(0),
            stamp_secs: t_s,
            map_from_sensor: protocol::convert::pose_with_covariance(&map_from_camera, covariance),
            noise: protocol::convert::noise_params(&self.noise_model()),
            max_height_m: None,
            points_in_sensor: frame.points_in_camera,
            flight_complete: false,
        })
    }

    /// The noise model of this drone's depth sensor, as the map-server must weigh it:
    /// along the ray the camera's own model, laterally one pixel's footprint.
    pub fn noise_model(&self) -> RangeNoiseModel {
        let config = &self.camera.config;
        RangeNoiseModel {
            along_ray: QuadraticSigma {
                c0_m: config.noise.sigma0_m as f32,
                c1: 0.0,
                c2_per_m: config.noise.quadratic_per_m as f32,
            },
            lateral: QuadraticSigma {
                c0_m: 0.001,
                c1: (1.0 / config.camera.focal_px) as f32,
                c2_per_m: 0.0,
            },
        }
    }

    /// The marker that ends the flight's stream: no points, `flight_complete` set.
    pub fn completion_marker(&self) -> DepthBatch {
        DepthBatch {
            robot: self.robot.clone(),
            seq: Seq(0),
            stamp_secs: self.flight.duration_s(),
            map_from_sensor: protocol::convert::pose_with_covariance(
                &Isometry3::identity(),
                [0.0; 36],
            ),
            noise: protocol::convert::noise_params(&RangeNoiseModel::stereo_depth()),
            max_height_m: None,
            points_in_sensor: Vec::new(),
            flight_complete: true,
        }
    }

    /// True once every frame of the flight has been taken.
    pub fn flight_done(&self) -> bool {
        self.next_frame_s > self.flight.duration_s()
    }
}
