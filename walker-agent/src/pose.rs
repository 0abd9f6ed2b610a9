//! The walker's pose as its estimator gives it. Plans live in the map frame, control in
//! the odometry frame; `map_from_odom` links them and is the only thing a map correction
//! moves.

use nalgebra::{Isometry2, Isometry3, Point2, Vector2};
use navigation::Pose2;

/// A pose estimate with its covariance over `(x, y, z, roll, pitch, yaw)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    pub map_from_body: Isometry3<f64>,
    pub odom_from_body: Isometry3<f64>,
    pub covariance: [f64; 36],
}

/// The gravity-aligned planar part (x, y, yaw) of a pose.
pub fn planar(iso: &Isometry3<f64>) -> Isometry2<f64> {
    let t = iso.translation.vector;
    Isometry2::new(Vector2::new(t.x, t.y), iso.rotation.euler_angles().2)
}

impl PoseEstimate {
    pub fn position_in_map(&self) -> Point2<f64> {
        let t = self.map_from_body.translation.vector;
        Point2::new(t.x, t.y)
    }

    /// The larger of the roll and pitch variances, rad² (the covariance is over
    /// position and rotation vector in the map frame, gravity aligned).
    pub fn tilt_variance_rad2(&self) -> f64 {
        self.covariance[3 * 6 + 3].max(self.covariance[4 * 6 + 4])
    }

    /// The variance of the body's height in the map, m².
    pub fn height_variance_m2(&self) -> f64 {
        self.covariance[2 * 6 + 2]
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

    /// Planar `map_from_odom`, from the two body poses (gravity-aligned frames).
    pub fn map_from_odom_2d(&self) -> Isometry2<f64> {
        planar(&self.map_from_body) * planar(&self.odom_from_body).inverse()
    }

    /// Map-frame points in the odometry frame.
    pub fn map_to_odom(&self, points_in_map: &[Point2<f64>]) -> Vec<Point2<f64>> {
        let odom_from_map = self.map_from_odom_2d().inverse();
        points_in_map.iter().map(|p| odom_from_map * p).collect()
    }
}
