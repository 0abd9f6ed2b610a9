//! Robot → map-server keyframes: what the landmark map is built from. Drones and walkers
//! send the same message.

use crate::common::{PoseWithCovariance, Sequenced};
use crate::envelope::{MessageKind, WireMessage};
use crate::ids::{RobotId, Seq};
use crate::validate::{Validate, ValidationError, at_most, finite};
use serde::{Deserialize, Serialize};

/// Most keypoint observations in one keyframe.
pub const MAX_OBSERVATIONS: usize = 8192;

/// Calibration of the camera a keyframe was taken with (pinhole with radial-tangential
/// distortion; pixels, origin at the image's top-left corner).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraWire {
    pub width_px: u32,
    pub height_px: u32,
    /// fx, fy, cx, cy in pixels.
    pub projection: [f64; 4],
    /// k1, k2, p1, p2.
    pub distortion: [f64; 4],
    /// Largest undistorted radius (x/z, y/z) the lens images.
    pub max_radius: f64,
}

impl Validate for CameraWire {
    fn validate(&self) -> Result<(), ValidationError> {
        finite("camera", self.projection.into_iter().chain(self.distortion))?;
        finite("camera.max_radius", [self.max_radius])?;
        let [fx, fy, cx, cy] = self.projection;
        let (w, h) = (f64::from(self.width_px), f64::from(self.height_px));
        let sane = fx > 0.0
            && fy > 0.0
            && (0.0..=w).contains(&cx)
            && (0.0..=h).contains(&cy)
            && self.width_px > 0
            && self.height_px > 0
            && self.width_px <= 16384
            && self.height_px <= 16384
            && self.max_radius > 0.0;
        if sane {
            Ok(())
        } else {
            Err(ValidationError::Inconsistent("camera calibration"))
        }
    }
}

/// One keypoint: where it is, what it looks like, the front end's track it belongs to,
/// and its metric depth where a stereo pair matched it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObservationWire {
    pub pixel: [f32; 2],
    pub descriptor: [u64; 4],
    pub track: u64,
    pub inverse_depth: Option<InverseDepthWire>,
}

/// A keypoint's inverse depth `1/z` in its camera and its standard deviation, 1/m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InverseDepthWire {
    pub per_m: f32,
    pub sigma_per_m: f32,
}

impl InverseDepthWire {
    /// In front of the camera, with a usable standard deviation.
    fn is_usable(&self) -> bool {
        self.per_m.is_finite()
            && self.per_m > 0.0
            && self.sigma_per_m.is_finite()
            && self.sigma_per_m > 0.0
    }
}

/// A keyframe: the odometry pose estimate with covariance and the keypoints seen there.
/// Never ground truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Keyframe {
    pub robot: RobotId,
    /// The stream's sequence number (stamped by the reliable sender).
    pub seq: Seq,
    /// The robot's own keyframe number, 0, 1, 2, … in capture order: what depth frames
    /// anchor to and what the server keeps the keyframe under.
    pub index: u64,
    pub stamp_secs: f64,
    /// Camera pose in the robot's gravity-aligned odometry frame.
    pub odom_from_camera: PoseWithCovariance,
    pub camera: CameraWire,
    pub observations: Vec<ObservationWire>,
    /// The last keyframe of this robot's run: nothing follows.
    pub final_keyframe: bool,
}

/// A camera frame picked as a keyframe, before it is on the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeCapture {
    /// The robot's own keyframe number (see [`Keyframe::index`]).
    pub index: u64,
    pub stamp_secs: f64,
    pub odom_from_camera: nalgebra::Isometry3<f64>,
    /// Of `odom_from_camera`, in the order of [`PoseWithCovariance`].
    pub covariance: [f64; 36],
    pub tracked: Vec<vision::TrackedKeypoint>,
}

impl Keyframe {
    /// The wire form of `robot`'s capture (the reliable sender stamps `seq`).
    pub fn from_capture(
        robot: RobotId,
        camera: &vision::Camera,
        capture: &KeyframeCapture,
    ) -> Self {
        Keyframe {
            robot,
            seq: Seq(0),
            index: capture.index,
            stamp_secs: capture.stamp_secs,
            odom_from_camera: crate::convert::pose_with_covariance(
                &capture.odom_from_camera,
                capture.covariance,
            ),
            camera: crate::convert::camera_to_wire(camera),
            observations: capture
                .tracked
                .iter()
                .map(|o| ObservationWire {
                    pixel: [o.pixel.x as f32, o.pixel.y as f32],
                    descriptor: o.descriptor.0,
                    track: o.track_id,
                    inverse_depth: o.inverse_depth.map(|d| InverseDepthWire {
                        per_m: d.per_m as f32,
                        sigma_per_m: d.sigma_per_m as f32,
                    }),
                })
                .collect(),
            final_keyframe: false,
        }
    }

    /// The marker that ends `robot`'s keyframe stream: the last pose, no keypoints.
    pub fn final_marker(
        robot: RobotId,
        camera: &vision::Camera,
        index: u64,
        stamp_secs: f64,
        odom_from_camera: &nalgebra::Isometry3<f64>,
    ) -> Self {
        Keyframe {
            robot,
            seq: Seq(0),
            index,
            stamp_secs,
            odom_from_camera: crate::convert::pose_with_covariance(odom_from_camera, [0.0; 36]),
            camera: crate::convert::camera_to_wire(camera),
            observations: Vec::new(),
            final_keyframe: true,
        }
    }
}

impl Validate for Keyframe {
    fn validate(&self) -> Result<(), ValidationError> {
        self.robot.check()?;
        finite("stamp_secs", [self.stamp_secs])?;
        self.odom_from_camera.validate()?;
        self.camera.validate()?;
        at_most("observations", self.observations.len(), MAX_OBSERVATIONS)?;
        let (w, h) = (self.camera.width_px as f32, self.camera.height_px as f32);
        let on_image = |o: &ObservationWire| {
            let [u, v] = o.pixel;
            u.is_finite() && v.is_finite() && (0.0..w).contains(&u) && (0.0..h).contains(&v)
        };
        if !self.observations.iter().all(on_image) {
            return Err(ValidationError::Inconsistent(
                "observation pixel off the image",
            ));
        }
        let usable_depth = |o: &ObservationWire| o.inverse_depth.is_none_or(|d| d.is_usable());
        if self.observations.iter().all(usable_depth) {
            Ok(())
        } else {
            Err(ValidationError::Inconsistent(
                "observation depth not finite and positive",
            ))
        }
    }
}

impl WireMessage for Keyframe {
    const KIND: MessageKind = MessageKind::Keyframe;
    const MAX_PAYLOAD_BYTES: usize = MAX_OBSERVATIONS * 64 + 4096;
}

impl Sequenced for Keyframe {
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
