//! Drone → map-server messages.

use crate::common::{PoseWithCovariance, Sequenced};
use crate::envelope::{MessageKind, WireMessage};
use crate::ids::{RobotId, Seq};
use crate::validate::{Validate, ValidationError, at_most, finite, non_negative};
use serde::{Deserialize, Serialize};

/// Most points in one depth batch.
pub const MAX_DEPTH_POINTS: usize = 1 << 20;

/// Depth-sensor noise model: standard deviation `sigma(r) = c0 + c1 r + c2 r^2` metres at
/// range `r` metres, along the ray and lateral to it. Coefficients are non-negative.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseParams {
    pub along: [f32; 3],
    pub lateral: [f32; 3],
}

impl NoiseParams {
    /// Along-ray standard deviation in metres at `range_m`.
    pub fn along_sigma_m(&self, range_m: f32) -> f32 {
        quadratic(self.along, range_m)
    }

    /// Lateral standard deviation in metres at `range_m`.
    pub fn lateral_sigma_m(&self, range_m: f32) -> f32 {
        quadratic(self.lateral, range_m)
    }
}

fn quadratic(c: [f32; 3], r: f32) -> f32 {
    c[0] + c[1] * r + c[2] * r * r
}

/// Semi-dense depth from the drone's camera at one instant (about 5 Hz), with the pose
/// it was taken at; the server fuses it into the global elevation map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthBatch {
    pub robot: RobotId,
    pub seq: Seq,
    pub stamp_secs: f64,
    /// Pose of the depth sensor in the drone's map (odometry) frame, with covariance.
    pub map_from_sensor: PoseWithCovariance,
    pub noise: NoiseParams,
    /// Measurements above this map-frame height are to be dropped (the robot's base).
    pub max_height_m: Option<f32>,
    /// Points in the sensor frame, metres.
    pub points_in_sensor: Vec<[f32; 3]>,
    /// The last message of a flight: every frame before it has been sent. Carries no
    /// points; the map-server counts finished drones to know when the map is complete.
    pub flight_complete: bool,
}

impl Validate for DepthBatch {
    fn validate(&self) -> Result<(), ValidationError> {
        self.robot.check()?;
        finite("stamp_secs", [self.stamp_secs])?;
        self.map_from_sensor.validate()?;
        non_negative("noise.along", self.noise.along.map(f64::from))?;
        non_negative("noise.lateral", self.noise.lateral.map(f64::from))?;
        finite("max_height_m", self.max_height_m.map(f64::from))?;
        at_most(
            "points_in_sensor",
            self.points_in_sensor.len(),
            MAX_DEPTH_POINTS,
        )?;
        finite(
            "points_in_sensor",
            self.points_in_sensor
                .iter()
                .flatten()
                .map(|&v| f64::from(v)),
        )
    }
}

impl WireMessage for DepthBatch {
    const KIND: MessageKind = MessageKind::DepthBatch;
    const MAX_PAYLOAD_BYTES: usize = MAX_DEPTH_POINTS * 12 + 4096;
}

impl Sequenced for DepthBatch {
    fn robot(&self) -> &RobotId {
        &self.robot
    }
    fn seq(&self) -> Seq {
        self.seq
    }
    fn set_seq(&mut self, seq: Seq) {
        self.seq = seq;
    }
}
