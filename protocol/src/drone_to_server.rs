//! Drone → map-server messages.

use crate::common::{PoseWithCovariance, Sequenced};
use crate::envelope::{MessageKind, WireMessage};
use crate::ids::{RobotId, Seq};
use crate::validate::{Validate, ValidationError, at_most, finite};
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

/// A quadratic standard deviation must be finite and never negative for ranges >= 0:
/// `c0 >= 0`, `c2 >= 0`, and when `c1 < 0` the minimum `c0 - c1²/(4 c2)` is >= 0 (a model
/// expanded from `a + b (r - r0)²` has a negative linear term).
fn quadratic_sigma(field: &'static str, c: [f32; 3]) -> Result<(), ValidationError> {
    finite(field, c.map(f64::from))?;
    let [c0, c1, c2] = c.map(f64::from);
    let minimum = if c1 >= 0.0 {
        c0
    } else if c2 > 0.0 {
        c0 - c1 * c1 / (4.0 * c2)
    } else {
        f64::NEG_INFINITY
    };
    if c0 < 0.0 || c2 < 0.0 || minimum < -1e-9 {
        return Err(ValidationError::Negative {
            field,
            value: minimum.min(c0).min(c2),
        });
    }
    Ok(())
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
    /// The keyframe this frame was taken after, so the server can re-anchor the points
    /// when bundle adjustment moves that keyframe. `None` for frames with no keyframe.
    pub anchor: Option<DepthAnchor>,
}

/// A depth frame's pose relative to a keyframe of the same robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthAnchor {
    /// [`crate::Keyframe::index`] of the keyframe.
    pub keyframe: u64,
    /// `keyframe_camera_from_sensor`: translation (m) and unit quaternion (w, x, y, z).
    pub translation_m: [f64; 3],
    pub rotation: [f64; 4],
}

impl Validate for DepthBatch {
    fn validate(&self) -> Result<(), ValidationError> {
        self.robot.check()?;
        finite("stamp_secs", [self.stamp_secs])?;
        self.map_from_sensor.validate()?;
        quadratic_sigma("noise.along", self.noise.along)?;
        quadratic_sigma("noise.lateral", self.noise.lateral)?;
        finite("max_height_m", self.max_height_m.map(f64::from))?;
        if let Some(anchor) = &self.anchor {
            crate::common::check_rigid("anchor", anchor.translation_m, anchor.rotation)?;
        }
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
