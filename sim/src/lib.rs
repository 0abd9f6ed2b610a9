//! The embedded-default simulator: scenario files, the ground-truth world, sensor
//! models, the walking base and the judge. It owns ground truth; algorithms elsewhere see
//! only what the sensor models return. Ground truth is for scoring a run.
//!
//! Start with [`Scenario::resolve`], build a [`World`], then fly a [`DroneFlight`] with a
//! [`DepthCamera`] or walk a [`WalkingBase`] with a [`RotatingLaser`]. Frames and units:
//! map x east, y north, z up; body x forward, y left, z up; metres, seconds, radians.

pub mod drone;
pub mod gait;
pub mod heightfield;
pub mod imu;
pub mod judge;
pub mod landmarks;
pub mod rubble;
pub mod scenario;
pub mod sensors;
pub mod stereo;
pub mod truth;
pub mod vio;
pub mod vision_sensor;
pub mod walker;
pub mod world;

pub use drone::DroneFlight;
pub use judge::{Incident, IncidentKind, Judge, JudgeLimits};
pub use scenario::{Scenario, ScenarioError};
pub use sensors::{
    DepthCamera, DepthFrame, LaserScan, RotatingLaser, drone_camera_mount, walker_laser_mount,
};
pub use truth::{TruthCriteria, TruthMap};
pub use walker::{BaseState, StepOutcome, VelocityCommand, WalkerLimits, WalkingBase};
pub use world::{RayHit, World, WorldError};
