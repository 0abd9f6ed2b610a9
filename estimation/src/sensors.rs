//! Sensor data the filter consumes, the same from a real quadruped's drivers and from the
//! simulator.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Legs of a quadruped, indexed FL, FR, RL, RR.
pub const FOOT_COUNT: usize = 4;

/// One IMU sample in the IMU frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    pub time_s: f64,
    /// Angular velocity, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// Specific force (acceleration minus gravity, as an accelerometer reads it), m/s².
    pub specific_force: Vector3<f64>,
}

/// A foot on the ground, measured by forward kinematics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FootInStance {
    /// 0..FOOT_COUNT: FL, FR, RL, RR.
    pub foot: usize,
    /// True at touchdown: the filter starts a new foothold state.
    pub new_contact: bool,
    /// Foot position in the body frame, m.
    pub position_body: Vector3<f64>,
}

/// The stance feet at one instant; feet not listed are in swing.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LegKinematics {
    pub time_s: f64,
    pub stance: Vec<FootInStance>,
}
