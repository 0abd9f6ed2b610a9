//! The walker's typed configuration; defaults suit the bundled scenarios.

use navigation::FollowerConfig;
use serde::{Deserialize, Serialize};
use terrain::TraversabilityParams;

use crate::estimator::EstimatorConfig;
use crate::navigator::NavigatorConfig;

pub use link::cli::PoseSource;

/// How the walker's start relates to the drone's flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The drone covers everything first; the walker starts on the complete map.
    Sequential,
    /// The walker starts on the first terrain batch and plans through unknown cells.
    Concurrent,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Sequential => "sequential",
            Mode::Concurrent => "concurrent",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WalkerConfig {
    pub mode: Mode,
    pub seed: u64,
    pub poses: PoseSource,
    pub control_period_s: f64,
    /// Estimator steps per control period (4 × 100 Hz: the IMU's 400 Hz).
    pub estimator_substeps: usize,
    pub camera_period_s: f64,
    #[serde(skip)]
    pub estimator: EstimatorConfig,
    pub laser_period_s: f64,
    pub laser_enabled: bool,
    /// Laser points farther than this are not fused: far hits come at grazing incidence,
    /// where the pose's heading and position errors move them across cell and edge
    /// boundaries, and the walker's own cells are never overwritten by the server's.
    pub laser_fusion_range_m: f64,
    /// The walker stands still when its newest terrain is older than this.
    pub max_map_age_s: f64,
    /// A run succeeds when the true position ends within this distance of the goal.
    pub success_radius_m: f64,
    /// On estimated poses, how far the walker may walk on odometry alone since its last
    /// accepted localization before it stands and waits for the next: leg odometry drifts
    /// with distance, and a walker keeping pace with a drone still mapping walked past
    /// the landmarks served so far and arrived 0.5 m off its goal (rubble, concurrent).
    #[serde(default = "default_max_walk_without_fix_m")]
    pub max_walk_without_fix_m: f64,
    /// Walking time after which the mission counts as failed.
    pub time_limit_s: f64,
    /// How the walker keeps to ground that has been seen.
    pub seen_ground: SeenGroundGuard,
    pub patch_period_s: f64,
    /// Radius around an unknown cell in which known heights reveal a hidden step.
    pub hidden_step_radius_m: f64,
    pub traversability: TraversabilityParams,
    pub navigator: NavigatorConfig,
    pub follower: FollowerConfig,
}

impl Default for WalkerConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Concurrent,
            seed: 1,
            poses: PoseSource::GroundTruth,
            control_period_s: 0.01,
            estimator_substeps: 4,
            camera_period_s: 0.2,
            estimator: EstimatorConfig::default(),
            laser_period_s: 0.1,
            laser_enabled: true,
            laser_fusion_range_m: 3.0,
            max_map_age_s: 0.5,
            success_radius_m: 0.3,
            max_walk_without_fix_m: default_max_walk_without_fix_m(),
            time_limit_s: 400.0,
            seen_ground: SeenGroundGuard::default(),
            patch_period_s: 0.5,
            hidden_step_radius_m: 0.36,
            traversability: TraversabilityParams::default(),
            navigator: NavigatorConfig::default(),
            // Arrival is judged on the estimate, which is good to a few centimetres
            // on estimated poses: a tighter tolerance leaves the walker hunting for it.
            follower: FollowerConfig {
                goal_tolerance_m: 0.1,
                ..FollowerConfig::default()
            },
        }
    }
}

/// The rule that a thin map never makes the walker unsafe: it plans through unknown
/// cells, but steps only where its laser or the server's map has seen the ground under
/// its footprint, and slows so that it can always stop on seen ground.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeenGroundGuard {
    /// Deceleration the walker can count on, m/s² (below its base's limit).
    pub decel_mps2: f64,
    /// Seen ground kept beyond the stopping distance, for the control period's delay
    /// and the pose's error.
    pub margin_m: f64,
    /// How long the walker stands before unseen ground for its laser to see it, before
    /// that ground counts as blocked.
    pub wait_for_laser_s: f64,
    /// How far past the last seen ground the blocked footprint is put.
    pub block_step_m: f64,
    /// Radius of the circle whose cells must be seen before a foot may land in it: the
    /// feet (±0.25, ±0.15 m) lie 0.29 m from the centre, beyond the planner's 0.28 m
    /// footprint, and a cell counts by its centre, half a 4 cm cell's diagonal from its
    /// edge. On the planner's radius a rear foot stepped off the walkway's unseen edge
    /// while the map was thin.
    #[serde(default = "default_feet_radius_m")]
    pub feet_radius_m: f64,
}

fn default_max_walk_without_fix_m() -> f64 {
    1.0
}

fn default_feet_radius_m() -> f64 {
    0.32
}

impl Default for SeenGroundGuard {
    fn default() -> Self {
        Self {
            decel_mps2: 0.4,
            margin_m: 0.08,
            wait_for_laser_s: 3.0,
            block_step_m: 0.08,
            feet_radius_m: default_feet_radius_m(),
        }
    }
}

impl SeenGroundGuard {
    /// Seen ground needed ahead at `speed_mps`: stopping distance plus the margin.
    pub fn stopping_distance_m(&self, speed_mps: f64) -> f64 {
        speed_mps * speed_mps / (2.0 * self.decel_mps2) + self.margin_m
    }

    /// The fastest speed that stops within `seen_m` of seen ground (0 within the margin).
    pub fn speed_to_stop_within(&self, seen_m: f64) -> f64 {
        let room = (seen_m - self.margin_m).max(0.0);
        (2.0 * self.decel_mps2 * room).sqrt()
    }
}
