//! The one seam through which the walker learns where it is.
//!
//! Today the estimate is the simulator's ground truth with a fixed covariance; the visual
//! localization and the EKF will replace [`GroundTruthPose`] behind the same trait. Plans
//! live in the map frame, control in the odometry frame; `map_from_odom` links them.

use nalgebra::{Isometry2, Isometry3, Point2, Vector2};
use navigation::Pose2;

/// A pose estimate with its covariance over `(x, y, z, roll, pitch, yaw)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    pub map_from_body: Isometry3<f64>,
    pub odom_from_body: Isometry3<f64>,
    pub covariance: [f64; 36],
}

impl PoseEstimate {
    pub fn position_in_map(&self) -> Point2<f64> {
        let t = self.map_from_body.translation.vector;
        Point2::new(t.x, t.y)
    }

    /// Planar body pose in the odometry (control) frame.
    pub fn odom_pose2(&self) -> Pose2 {
        let t = self.odom_from_body.translation.vector;
        let (_, _, yaw_rad) = self.odom_from_body.rotation.euler_angles();
        Pose2 {
            x_m: t.x,
            y_m: t.y,
            yaw_rad,
        }
    }

    /// Planar `odom_from_map`, from the two body poses (gravity-aligned frames).
    fn odom_from_map_2d(&self) -> Isometry2<f64> {
        let planar = |iso: &Isometry3<f64>| {
            let t = iso.translation.vector;
            Isometry2::new(Vector2::new(t.x, t.y), iso.rotation.euler_angles().2)
        };
        planar(&self.odom_from_body) * planar(&self.map_from_body).inverse()
    }

    /// Map-frame points in the odometry frame.
    pub fn map_to_odom(&self, points_in_map: &[Point2<f64>]) -> Vec<Point2<f64>> {
        let odom_from_map = self.odom_from_map_2d();
        points_in_map.iter().map(|p| odom_from_map * p).collect()
    }
}

/// Anything that tells the walker its pose at a time.
pub trait PoseSource {
    fn estimate(&self, body: &crate::body::SimulatedWalker, now_s: f64) -> PoseEstimate;
}

/// Ground truth as the estimate, with the odometry frame equal to the map frame.
pub struct GroundTruthPose {
    pub covariance: [f64; 36],
}

impl PoseSource for GroundTruthPose {
    fn estimate(&self, body: &crate::body::SimulatedWalker, _now_s: f64) -> PoseEstimate {
        let pose = body.map_from_body();
        PoseEstimate {
            map_from_body: pose,
            odom_from_body: pose,
            covariance: self.covariance,
        }
    }
}

/// Ground truth with 1 cm / 0.5° standard deviations on the diagonal.
pub fn ground_truth_source() -> Box<dyn PoseSource + Send> {
    let mut covariance = [0.0; 36];
    let (position_var, angle_var) = (1e-4, (0.5f64.to_radians()).powi(2));
    for i in 0..6 {
        covariance[i * 7] = if i < 3 { position_var } else { angle_var };
    }
    Box::new(GroundTruthPose { covariance })
}
