//! Sparse bundle adjustment for Tandem's map-server: keyframe poses, landmarks,
//! reprojection residuals with a robust loss and odometry priors between keyframes,
//! solved by Levenberg-Marquardt with the Schur complement on the points and embedded
//! point iterations (each point re-solved after every step), on as many threads as
//! [`SolverOptions::threads`] asks.
//!
//! [`bal`] reads and writes BAL files and makes seeded hard starts from them; [`ceres`]
//! runs Ceres' own `bundle_adjuster` on the same files, the peer of the benchmarks.
//!
//! Pose convention: every pose is `camera_from_world` (a world point `X` is seen at
//! `P = R X + t` in the camera frame), the convention of the BAL files, so a BAL camera is
//! a pose as read. Tandem's `vision::Camera` frame is x right, y down, z forward.

pub mod bal;
pub mod ceres;
mod geometry;
mod loss;
mod parallel;
mod problem;
mod projection;
mod schur;
mod skyline;
mod solver;

pub use loss::RobustLoss;
pub use problem::{PointId, PoseId, Problem, ProblemError};
pub use projection::{BalCamera, MAX_INTRINSICS, Projection};
pub use solver::{SolverOptions, Summary, Termination};
