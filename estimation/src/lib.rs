//! Legged state estimation for the walker: an EKF fusing the IMU and leg kinematics in a
//! gravity-aligned odometry frame, with map poses coupled loosely through the
//! odometry→map transform.

pub mod sensors;

pub use sensors::{FOOT_COUNT, FootInStance, ImuSample, LegKinematics};
