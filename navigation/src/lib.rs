//! Walker navigation (paper II-E, II-F): RRT* over a traversability grid with a circular
//! footprint, grid-search references on the same objective, the 90° path-trim rule and a PID
//! path follower that runs in the odometry frame.
//!
//! Data path: a traversability [`terrain::Grid<f32>`] → [`TraversabilityCost`] (validity and
//! cost, OMPL-style traits) → [`RrtStar`] → [`Plan`] in the map frame → the caller transforms
//! it into the odometry frame → [`trim_passed_poses`] → [`PathFollower`] →
//! [`VelocityCommand`].

pub mod cost;
pub mod follower;
pub mod footprint;
pub mod grid_search;
pub mod ompl_peer;
pub mod rrt_star;
mod spatial;
pub mod trim;

pub use cost::{
    Cost, OptimizationObjective, ParamsError, StateValidityChecker, TraversabilityCost,
    TraversabilityParams,
};
pub use follower::{
    FollowStatus, FollowUpdate, FollowerConfig, PathFollower, PidGains, Pose2, VelocityCommand,
};
pub use grid_search::{
    GridPath, GridSearchError, grid_optimal_path, shortest_feasible_length, shortest_feasible_path,
};
pub use rrt_star::{
    Plan, PlannerConfigError, PlannerStatus, RrtStar, RrtStarConfig, Termination, path_cost,
};
pub use trim::trim_passed_poses;
