//! Keyframes from a camera's front end: a new keyframe when the camera has moved or turned
//! enough on the robot's odometry since the last one, so the map-server gets parallax for
//! triangulation without a keyframe per frame. Both robots send them.

use nalgebra::{Isometry3, Point2};

use crate::{Descriptor, Keypoint};

/// A keypoint with the id of the track it belongs to (a KLT or descriptor front end's
/// output): the same landmark seen in consecutive frames keeps its id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedKeypoint {
    pub pixel: Point2<f64>,
    pub descriptor: Descriptor,
    pub track_id: u64,
    /// Where a stereo pair matched the keypoint: its metric depth.
    pub inverse_depth: Option<InverseDepth>,
}

/// A keypoint's inverse depth `1/z` in its camera, 1/m, with its standard deviation: a
/// rectified stereo pair measures it as disparity over focal length times baseline, with
/// noise constant in disparity and therefore in inverse depth.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InverseDepth {
    pub per_m: f64,
    pub sigma_per_m: f64,
}

impl TrackedKeypoint {
    /// The keypoint without its track, as localization takes it.
    pub fn keypoint(&self) -> Keypoint {
        Keypoint {
            pixel: self.pixel,
            descriptor: self.descriptor,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframePolicy {
    pub min_distance_m: f64,
    pub min_rotation_rad: f64,
}

impl KeyframePolicy {
    /// About a fifth of a 3.5 m flight altitude, so consecutive keyframes overlap by far
    /// more than half an image and still give a few degrees of parallax.
    pub fn aerial() -> Self {
        Self {
            min_distance_m: 0.6,
            min_rotation_rad: 15f64.to_radians(),
        }
    }

    /// A walker's camera half a metre up sees the ground one to four metres ahead: a
    /// third of a metre of walking gives those points a few degrees of parallax.
    pub fn ground() -> Self {
        Self {
            min_distance_m: 0.35,
            min_rotation_rad: 15f64.to_radians(),
        }
    }
}

/// Remembers the last keyframe's odometry pose.
#[derive(Debug, Clone)]
pub struct KeyframeSelector {
    policy: KeyframePolicy,
    last: Option<Isometry3<f64>>,
}

impl KeyframeSelector {
    pub fn new(policy: KeyframePolicy) -> Self {
        Self { policy, last: None }
    }

    /// Makes the next offered frame a keyframe (a robot whose frames in between were not
    /// sent anchors what follows to one that is).
    pub fn restart(&mut self) {
        self.last = None;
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
        let mut selector = KeyframeSelector::new(KeyframePolicy::aerial());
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
