//! The drone agent: flies its plan, takes semi-dense depth at 5 Hz and streams it, with
//! the pose it was taken at, to the map-server.
//!
//! [`drone::Drone`] is the onboard loop in simulated time (no networking);
//! [`runtime::run`] paces it on a clock and streams its frames.

pub mod drone;
pub mod runtime;

pub use drone::{Drone, DroneConfig};
pub use runtime::{DroneRunConfig, DroneSummary, run};
