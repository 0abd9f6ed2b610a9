//! Missions on the robots' own estimates (drifting VIO on the drone, EKF and visual
//! localization on the walker, no prior on the walker's pose), graded against ground
//! truth. These check the parts that work today; the scaffold does not yet succeed on
//! estimated poses every time (see the README's status).

use link::cli::PoseSource;
use tandem::{MissionOptions, run_in_process};
use walker_agent::{MissionReport, Mode};

async fn estimated() -> MissionReport {
    let opts = MissionOptions {
        scenario: "scaffold".into(),
        seed: 1,
        mode: Mode::Sequential,
        poses: PoseSource::Estimated,
        ..Default::default()
    };
    run_in_process(&opts).await.expect("mission runs")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_walker_localizes_with_no_prior_and_bundle_adjustment_shrinks_drone_drift() {
    let report = estimated().await;
    let summary = serde_json::to_string_pretty(&report).unwrap_or_default();
    let loc = report.localization.as_ref().expect("localization ran");
    assert!(loc.queries > 50, "{summary}");
    assert!(
        loc.successes as f64 >= 0.8 * loc.queries as f64,
        "localized {} of {} frames: {summary}",
        loc.successes,
        loc.queries
    );
    let rmse = loc.position_rmse_m.expect("some frames localized");
    assert!(rmse < 0.15, "localization RMSE {rmse} m: {summary}");
    let mapping = report.mapping.as_ref().expect("the harness grades the map");
    let before = mapping.drone_ate_before_ba_m.expect("keyframes");
    let after = mapping.drone_ate_after_ba_m.expect("adjusted keyframes");
    assert!(
        after < 0.5 * before,
        "bundle adjustment left ATE {after} m of {before} m"
    );
    assert!(mapping.landmarks_served < mapping.landmarks_before_prune);
    let estimation = report.estimation.as_ref().expect("the EKF ran");
    let est = estimation.position_rmse_m.expect("map-frame estimates");
    assert!(est < 0.3, "EKF map-frame RMSE {est} m: {summary}");
}
