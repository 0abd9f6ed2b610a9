//! The map-server's landmark back end on the drone's own flight, in process and without
//! the network: every keyframe the drone agent would send goes through the same rounds
//! of triangulation and bundle adjustment, and the optimized keyframes are graded
//! against the drone's true poses. This isolates map quality from the mission.

use drone_agent::drone::{Drone, DroneConfig};
use link::cli::PoseSource;
use map_server::landmarks::{BackendConfig, TeamLandmarks};
use protocol::RobotId;
use walker_agent::report::MappingReport;

/// Flies the scaffold plan on drifting odometry and runs the back end over its keyframes.
pub fn map_the_flight(scenario: &str, seed: u64) -> MappingReport {
    let scenario = sim::Scenario::builtin(scenario, seed).expect("builtin scenario");
    let config = DroneConfig {
        seed,
        poses: PoseSource::Estimated,
        ..DroneConfig::default()
    };
    let mut drone = Drone::new(
        RobotId::new("drone1".to_owned()).expect("robot id"),
        &scenario,
        config,
    )
    .expect("drone");
    let mut backend = TeamLandmarks::new(BackendConfig::default());
    let period = drone.frame_period_s();
    let mut now = 0.0;
    while !drone.flight_done() {
        while let Some(frame) = drone.next_frame(now) {
            if let Some(keyframe) = frame.keyframe {
                backend.ingest(&keyframe);
                backend.run_round();
            }
        }
        now += period;
    }
    backend.ingest(&drone.final_keyframe());
    backend.run_round();
    tandem::grade_mapping(backend.summary(), drone.keyframe_truth())
}

/// Bundle adjustment must make the drifting odometry's keyframes more accurate on every
/// seed, not on average: the walker localizes in whatever map it is served. (With the
/// plain difference of keyframe covariances as the relative prior, seeds 2 and 3 ended at
/// 0.36 and 0.26 m, worse than the odometry; now 0.010 and 0.051 m.)
#[test]
fn bundle_adjustment_corrects_the_drones_drift_on_every_seed() {
    let graded: Vec<(u64, f64, f64)> = (1..=3)
        .map(|seed| {
            let report = map_the_flight("scaffold", seed);
            let before = report.drone_ate_before_ba_m.expect("keyframes");
            let after = report.drone_ate_after_ba_m.expect("adjusted keyframes");
            eprintln!("seed {seed}: ATE {before:.3} -> {after:.3} m, {report:?}");
            (seed, before, after)
        })
        .collect();
    for (seed, before, after) in graded {
        assert!(
            after < 0.3 * before && after < 0.075,
            "seed {seed}: bundle adjustment left ATE {after:.3} m of {before:.3} m"
        );
    }
}
