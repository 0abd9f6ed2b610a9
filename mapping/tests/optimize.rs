//! Joint bundle adjustment of a drifting flight against ground truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use mapping::synthetic::{Flight, FlightConfig};
use mapping::{LandmarkMap, OptimizeConfig, RobotId, optimize};
use nalgebra::Isometry3;

/// RMS position error of the map's keyframes against truth (the map frame is the
/// first keyframe's odometry frame, which starts exact).
fn ate(map: &LandmarkMap, flight: &Flight, robot: &str, map_from_world: &Isometry3<f64>) -> f64 {
    let robot = RobotId::from(robot);
    let sq: f64 = flight
        .keyframes
        .iter()
        .zip(&flight.world_from_camera)
        .map(|(kf, truth)| {
            let est = map.keyframe_pose_in_map(&robot, kf.seq).unwrap();
            ((map_from_world * truth).translation.vector - est.translation.vector).norm_squared()
        })
        .sum();
    (sq / flight.keyframes.len() as f64).sqrt()
}

fn landmark_rmse(
    map: &LandmarkMap,
    flights: &[&Flight],
    scene: &mapping::synthetic::Scene,
    map_from_world: &Isometry3<f64>,
) -> f64 {
    let errors: Vec<f64> = map
        .landmarks()
        .filter_map(|l| {
            let (t, share) = common::truth_of(l, flights);
            let t = t.filter(|_| share > 0.99)?;
            Some((map_from_world * common::position(scene, t) - l.position).norm_squared())
        })
        .collect();
    (errors.iter().sum::<f64>() / errors.len() as f64).sqrt()
}

#[test]
fn bundle_adjustment_removes_most_of_the_drift() {
    let scene = common::scene(31);
    let config = FlightConfig {
        position_drift: 0.01,
        yaw_drift_deg: 0.1,
        ..FlightConfig::new("drone")
    };
    let flight = common::flight(&scene, &config, 32);
    let mut map = common::map();
    for chunk in flight.keyframes.chunks(10) {
        map.add_keyframes(chunk.iter().cloned());
    }
    let map_from_world = flight.world_from_odom.inverse();
    let before = ate(&map, &flight, "drone", &map_from_world);
    let lm_before = landmark_rmse(&map, &[&flight], &scene, &map_from_world);
    let report = optimize(&mut map, &OptimizeConfig::default()).unwrap();
    let after = ate(&map, &flight, "drone", &map_from_world);
    let lm_after = landmark_rmse(&map, &[&flight], &scene, &map_from_world);
    println!(
        "keyframes {} landmarks {} observations {} priors {}: ATE {:.2} -> {:.2} cm, landmark RMSE {:.2} -> {:.2} cm, \
         RMS {:.3} -> {:.3} px in {} iterations, {:.2} s",
        report.keyframes,
        report.landmarks,
        report.observations,
        report.priors,
        before * 100.0,
        after * 100.0,
        lm_before * 100.0,
        lm_after * 100.0,
        report.summary.initial_rms_px,
        report.summary.final_rms_px,
        report.summary.iterations,
        report.summary.seconds
    );
    assert!(after < 0.5 * before, "ATE {before} -> {after}");
    assert!(
        lm_after < 0.5 * lm_before,
        "landmarks {lm_before} -> {lm_after}"
    );
    // Pixel noise is 0.5 px a coordinate, √2 · 0.5 = 0.71 px per observation: the optimum
    // sits at about that RMS.
    assert!(
        report.summary.final_rms_px < 0.75,
        "final {}",
        report.summary.final_rms_px
    );
    let changes = map.take_changes(None);
    assert_eq!(changes.trajectory_corrections.len(), 1);
    // A keyframe added after the adjustment lands next to its predecessor.
    let last = flight.keyframes.last().unwrap();
    let robot = RobotId::from("drone");
    let pose = map.keyframe_pose_in_map(&robot, last.seq).unwrap();
    let anchored = map.map_from_odom(&robot).unwrap() * last.odom_from_camera;
    assert!((pose.translation.vector - anchored.translation.vector).norm() < 1e-9);
}

/// Two drifting flights merged into one map and adjusted together: both trajectories end
/// near the truth and the merge transform is corrected with them.
#[test]
fn merged_flights_are_adjusted_jointly() {
    let scene = common::scene(41);
    let drift = |c: FlightConfig| FlightConfig {
        position_drift: 0.005,
        yaw_drift_deg: 0.05,
        ..c
    };
    let a = common::flight(&scene, &drift(FlightConfig::new("drone-1")), 42);
    let start = Isometry3::from_parts(
        nalgebra::Translation3::new(4.0, -7.0, 0.5),
        nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), 2.0),
    );
    let b_config = FlightConfig {
        world_from_odom: start,
        altitude_m: 4.5,
        line_spacing_m: 2.5,
        ..drift(FlightConfig::new("drone-2"))
    };
    let b = common::flight(&scene, &b_config, 43);
    let mut map = common::map();
    for chunk in a.keyframes.chunks(10).chain(b.keyframes.chunks(10)) {
        map.add_keyframes(chunk.iter().cloned());
    }
    let map_from_world = a.world_from_odom.inverse();
    let before = (
        ate(&map, &a, "drone-1", &map_from_world),
        ate(&map, &b, "drone-2", &map_from_world),
    );
    let report = optimize(&mut map, &OptimizeConfig::default()).unwrap();
    let after = (
        ate(&map, &a, "drone-1", &map_from_world),
        ate(&map, &b, "drone-2", &map_from_world),
    );
    println!(
        "joint: ATE drone-1 {:.2} -> {:.2} cm, drone-2 {:.2} -> {:.2} cm, RMS {:.3} -> {:.3} px, {} keyframes {} landmarks",
        before.0 * 100.0,
        after.0 * 100.0,
        before.1 * 100.0,
        after.1 * 100.0,
        report.summary.initial_rms_px,
        report.summary.final_rms_px,
        report.keyframes,
        report.landmarks
    );
    assert_eq!(report.keyframes, a.keyframes.len() + b.keyframes.len());
    assert!(after.0 < before.0 && after.1 < before.1);
    assert!(after.0 < 0.04 && after.1 < 0.04, "{after:?}");
    assert!(report.summary.final_rms_px < 0.75);
}
