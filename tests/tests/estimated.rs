//! Missions on the robots' own estimates (drifting VIO on the drone, EKF and visual
//! localization on the walker, no prior on the walker's pose), graded against ground
//! truth.

use link::cli::PoseSource;
use tandem::{MissionOptions, run_in_process};
use walker_agent::{MissionReport, Mode};

async fn estimated(seed: u64, mode: Mode) -> MissionReport {
    let opts = MissionOptions {
        scenario: "scaffold".into(),
        seed,
        mode,
        poses: PoseSource::Estimated,
        ..Default::default()
    };
    run_in_process(&opts).await.expect("mission runs")
}

/// The scaffold mission with no ground truth on board: the walker localizes in the
/// drone's map with no prior, walks on its EKF and reaches the goal; the control frame
/// never steps by more than the 1 cm.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scaffold_succeeds_on_estimated_poses() {
    let report = estimated(1, Mode::Sequential).await;
    let summary = serde_json::to_string_pretty(&report).unwrap_or_default();
    assert!(report.success, "mission failed: {summary}");
    let loc = report.localization.as_ref().expect("localization ran");
    assert!(loc.queries > 50, "{summary}");
    assert!(
        loc.successes as f64 >= 0.8 * loc.queries as f64,
        "localized {} of {} frames: {summary}",
        loc.successes,
        loc.queries
    );
    assert_eq!(loc.wrong_poses, 0, "{summary}");
    let rmse = loc.position_rmse_m.expect("some frames localized");
    assert!(rmse < 0.1, "localization RMSE {rmse} m: {summary}");
    let yaw = loc.yaw_rmse_deg.expect("some frames localized");
    assert!(yaw < 1.0, "localization yaw RMSE {yaw}°: {summary}");
    let estimation = report.estimation.as_ref().expect("the EKF ran");
    let est = estimation.position_rmse_m.expect("map-frame estimates");
    assert!(est < 0.1, "EKF map-frame RMSE {est} m: {summary}");
    assert!(
        estimation.max_control_jump_m < 0.01,
        "control frame stepped {} m: {summary}",
        estimation.max_control_jump_m
    );
    let mapping = report.mapping.as_ref().expect("the harness grades the map");
    let before = mapping.drone_ate_before_ba_m.expect("keyframes");
    let after = mapping.drone_ate_after_ba_m.expect("adjusted keyframes");
    assert!(
        after < 0.5 * before,
        "bundle adjustment left ATE {after} m of {before} m"
    );
    assert!(mapping.landmarks_served < mapping.landmarks_before_prune);
}
