//! Legged state estimation for the walker: an EKF fusing the IMU and leg kinematics in a
//! gravity-aligned odometry frame, with map poses coupled loosely through the
//! odometry→map transform.

pub mod ekf;
pub mod map_alignment;
pub mod replay;
pub mod sensors;
pub mod synthetic;

pub use ekf::{
    EkfError, EkfParams, InitialSigmas, KinematicsOutcome, LeggedEkf, NominalState, OdomPose,
};
pub use map_alignment::{MapAlignment, MapAlignmentParams, MapPose, MapUpdateOutcome};
pub use replay::{ReplayError, ReplaySummary, replay_dir};
pub use sensors::{FOOT_COUNT, FootInStance, ImuSample, LegKinematics};
