//! What a robot sends the back end: keyframes in its own odometry frame. The protocol
//! crate converts its wire messages to these.

use nalgebra::{Isometry3, Matrix6, Point2};
use serde::{Deserialize, Serialize};
use vision::{Descriptor, InverseDepth};

/// Names one robot's trajectory; each robot's odometry frame is its own until merged.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct RobotId(pub String);

impl From<&str> for RobotId {
    fn from(s: &str) -> Self {
        Self(s.to_owned())
    }
}

impl std::fmt::Display for RobotId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// One keypoint of a keyframe; `track_id` ties it to the same keypoint in the robot's
/// other keyframes (the front end's feature tracker), which is what triangulation groups.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeyframeObservation {
    pub pixel: nalgebra::Point2<f64>,
    pub descriptor: Descriptor,
    pub track_id: u64,
    /// Stereo depth, which holds the map's scale in bundle adjustment.
    pub inverse_depth: Option<InverseDepth>,
}

impl KeyframeObservation {
    /// A keypoint without depth, for generators and converters.
    pub fn new(pixel: Point2<f64>, descriptor: Descriptor, track_id: u64) -> Self {
        Self {
            pixel,
            descriptor,
            track_id,
            inverse_depth: None,
        }
    }
}

/// A keyframe as estimated on board: pose in the robot's gravity-aligned odometry frame.
///
/// `covariance` is that pose's covariance, ordered (translation x, y, z, rotation x, y, z)
/// in the odometry frame; it grows with the odometry's drift, so the difference between
/// two keyframes' covariances is the uncertainty of their relative motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Keyframe {
    pub robot: RobotId,
    pub seq: u64,
    pub time_s: f64,
    pub odom_from_camera: Isometry3<f64>,
    pub covariance: Matrix6<f64>,
    pub observations: Vec<KeyframeObservation>,
}

impl Keyframe {
    /// True when every number is finite: data from the network that is not would poison
    /// every estimate it touches.
    pub fn is_finite(&self) -> bool {
        let pose = &self.odom_from_camera;
        pose.translation.vector.iter().all(|v| v.is_finite())
            && pose.rotation.coords.iter().all(|v| v.is_finite())
            && self.covariance.iter().all(|v| v.is_finite())
            && self.time_s.is_finite()
            && self
                .observations
                .iter()
                .all(|o| o.pixel.x.is_finite() && o.pixel.y.is_finite())
    }
}
