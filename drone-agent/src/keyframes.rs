//! Keyframe selection on the drone's odometry: a new keyframe when the camera has moved
//! or turned enough since the last one, so the map-server gets parallax for triangulation
//! without a keyframe per frame.

use nalgebra::Isometry3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframePolicy {
    pub min_distance_m: f64,
    pub min_rotation_rad: f64,
}

impl Default for KeyframePolicy {
    /// About a fifth of the 3.5 m flight altitude, so consecutive keyframes overlap by
    /// far more than half an image and still give a few degrees of parallax.
    fn default() -> Self {
        Self {
            min_distance_m: 0.6,
            min_rotation_rad: 15f64.to_radians(),
        }
    }
}

/// Remembers the last keyframe's odometry pose.
#[derive(Debug, Clone, Default)]
pub struct KeyframeSelector {
    policy: KeyframePolicy,
    last: Option<Isometry3<f64>>,
}

impl KeyframeSelector {
    pub fn new(policy: KeyframePolicy) -> Self {
        Self { policy, last: None }
    }

    /// True when `odom_from_camera` should become a keyframe; it then is the new reference.
    pub fn offer(&mut self, odom_from_camera: &Isometry3<f64>) -> bool {
        let due = self.last.is_none_or(|last| {
            let delta = last.inverse() * odom_from_camera;
            delta.translation.vector.norm() >= self.policy.min_distance_m
                || delta.rotation.angle() >= self.policy.min_rotation_rad
        });
        if due {
            self.last = Some(*odom_from_camera);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn keyframes_follow_distance_and_rotation() {
        let mut selector = KeyframeSelector::new(KeyframePolicy::default());
        let at = |x: f64, yaw_deg: f64| {
            Isometry3::from_parts(
                Translation3::new(x, 0.0, 3.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
            )
        };
        assert!(selector.offer(&at(0.0, 0.0)));
        assert!(!selector.offer(&at(0.3, 0.0)));
        assert!(selector.offer(&at(0.6, 0.0)));
        assert!(!selector.offer(&at(0.7, 10.0)));
        assert!(selector.offer(&at(0.7, 16.0)));
    }
}
