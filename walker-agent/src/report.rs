//! The mission report: what a person or a test needs to judge a run, measured against
//! the simulator's ground truth. A field whose part does not exist is left out.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// `report.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct MissionReport {
    pub scenario: String,
    pub seed: u64,
    pub mode: String,
    /// Goal reached within the tolerance, no fall, no collision, nothing given up.
    pub success: bool,
    /// How the walker's mission ended: `reachedgoal`, `fell`, `collided`, `timedout`,
    /// `goalunreachable` or `neverstarted` (empty if it did not end).
    #[serde(default)]
    pub outcome: String,
    /// Why, where the outcome has a reason (what never came, what blocks the goal).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub outcome_detail: Option<String>,
    pub reached_goal: bool,
    pub falls: u32,
    pub collisions: u32,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub walker: WalkerSummary,
    pub map: MapSummary,
    /// Left out when the walker ran on ground-truth poses.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub localization: Option<LocalizationSummary>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub estimation: Option<EstimationSummary>,
    /// The map-server's back end, graded against the drone's true keyframes; only known
    /// to a harness that ran the map-server and the drone.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub mapping: Option<MappingReport>,
    pub events: Vec<MissionEvent>,
    /// Bytes and messages per stream, keyed by stream name (`drone/depth`, …).
    pub network: BTreeMap<String, StreamSummary>,
    /// Controls switched off or replaced for this run (`walker_laser: off`, …).
    #[serde(skip_serializing_if = "BTreeMap::is_empty", default)]
    pub controls: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct WalkerSummary {
    pub path_length_m: f64,
    /// Shortest feasible path for the footprint on ground-truth terrain.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub optimal_length_m: Option<f64>,
    pub replans: u32,
    /// Smallest distance from the walker's centre to untraversable ground truth.
    pub min_clearance_m: f64,
    pub final_distance_to_goal_m: f64,
    pub batches_received: u32,
    pub batches_fetched: u32,
    pub stopped_for_stale_map_s: f64,
    /// Time the walker stood or slowed because the ground under its footprint ahead was
    /// not yet seen by its laser or the server's map.
    #[serde(default)]
    pub held_for_unseen_ground_s: f64,
    /// The longest the control loop fell behind the clock, wall seconds: its own work
    /// (planning rounds) and the machine's load, never the network.
    #[serde(default)]
    pub max_loop_lag_s: f64,
    /// The longest the loop spent in one turn's network hand-offs, wall seconds: it never
    /// waits on the network, so this stays far below a control period on any link.
    #[serde(default)]
    pub max_network_wait_s: f64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct MapSummary {
    /// Fraction of ground-truth traversable cells that hold data in the walker's map.
    pub coverage: f64,
    /// RMSE of measured heights against ground truth.
    pub elevation_rmse_m: f64,
    pub measured_cells: u64,
}

/// Visual localization of the walker's camera frames against the served map.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LocalizationSummary {
    pub queries: u64,
    pub successes: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub median_query_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p99_query_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_rmse_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yaw_rmse_deg: Option<f64>,
    /// Accepted poses more than 0.5 m from the truth.
    pub wrong_poses: u64,
}

/// The EKF's map-frame estimate against the truth, and the control frame's smoothness.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct EstimationSummary {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_rmse_m: Option<f64>,
    pub max_position_error_m: f64,
    /// Largest step of the control-frame position between two 400 Hz steps.
    pub max_control_jump_m: f64,
}

/// The landmark map the map-server built.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct MappingReport {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drone_ate_before_ba_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drone_ate_after_ba_m: Option<f64>,
    pub landmarks_before_prune: u64,
    pub landmarks_served: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ba_final_rms_px: Option<f64>,
    /// Inliers of each trajectory merge (empty with one drone: its frame is the map's).
    pub merge_inliers: Vec<u64>,
}

/// Something that happened, at simulated time `t_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionEvent {
    pub t_s: f64,
    pub kind: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// One stream's traffic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StreamSummary {
    pub messages: u64,
    pub bytes: u64,
    #[serde(skip_serializing_if = "is_zero", default)]
    pub resends: u64,
    /// Messages given up: data lost. Any makes the run fail.
    #[serde(default)]
    pub given_up: u64,
    /// Messages not acknowledged when the program stopped (kept in its outbox).
    #[serde(skip_serializing_if = "is_zero", default)]
    pub unacked: u64,
    /// Messages the producer did not make because the stream was full (backpressure).
    #[serde(skip_serializing_if = "is_zero", default)]
    pub thinned: u64,
}

impl StreamSummary {
    /// A reliable stream's figures.
    pub fn of(stats: &link::StreamStats) -> Self {
        Self {
            messages: stats.messages,
            bytes: stats.bytes,
            resends: stats.resends,
            given_up: stats.given_up,
            unacked: stats.unacked,
            thinned: 0,
        }
    }
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}
