//! The map-server's landmark back end on the drone's own flight, in process and without
//! the network: every keyframe the drone agent would send goes through the same rounds
//! of triangulation and bundle adjustment, and the optimized keyframes are graded
//! against the drone's true poses. This isolates map quality from the mission; the
//! walker's estimator then localizes in the served map from several start poses.

use std::collections::BTreeMap;

use drone_agent::drone::{Drone, DroneConfig, KeyframeTruth};
use link::cli::PoseSource;
use map_server::landmarks::{BackendConfig, TeamLandmarks};
use nalgebra::Vector3;
use protocol::{LandmarkWire, RobotId};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use walker_agent::WalkerConfig;
use walker_agent::body::SimulatedWalker;
use walker_agent::estimator::{EstimatorConfig, OnboardEstimator};
use walker_agent::report::MappingReport;

/// The back end's work on one flight.
pub struct MappedFlight {
    pub report: MappingReport,
    /// The served map as a walker holds it after every batch's delta.
    pub served: BTreeMap<u64, LandmarkWire>,
    /// The drone's true keyframe camera positions (world frame = map frame).
    pub keyframes: Vec<Vector3<f64>>,
    pub truth: Vec<KeyframeTruth>,
    /// The back end, to take more robots' keyframes.
    pub backend: TeamLandmarks,
}

/// Flies the scenario's plan on drifting odometry and runs the back end over its
/// keyframes.
pub fn map_the_flight(scenario: &str, seed: u64) -> MappedFlight {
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
    let mut served = BTreeMap::new();
    let mut apply = |delta: Option<map_server::landmarks::LandmarkDelta>| {
        if let Some(delta) = delta {
            for id in &delta.removed {
                served.remove(id);
            }
            served.extend(delta.landmarks.into_iter().map(|l| (l.id, l)));
        }
    };
    let period = drone.frame_period_s();
    let mut now = 0.0;
    while !drone.flight_done() {
        while let Some(frame) = drone.next_frame(now) {
            if let Some(keyframe) = frame.keyframe {
                backend.ingest(&keyframe);
                apply(backend.run_round());
            }
        }
        now += period;
    }
    backend.ingest(&drone.final_keyframe());
    apply(backend.run_round());
    MappedFlight {
        report: tandem::grade_mapping(backend.summary(), drone.keyframe_truth()),
        served,
        keyframes: drone
            .keyframe_truth()
            .iter()
            .map(|k| k.world_from_camera_xyz_m.into())
            .collect(),
        truth: drone.keyframe_truth().to_vec(),
        backend,
    }
}

/// Bundle adjustment must make the drifting odometry's keyframes more accurate on every
/// seed, not on average: the walker localizes in whatever map it is served. (With the
/// plain difference of keyframe covariances as the relative prior, seeds 2 and 3 ended at
/// 0.36 and 0.26 m, worse than the odometry. Without stereo depth the odometry's scale
/// drift left seeds 3 and 4 at 5.1 and 5.4 cm; with it 1.0–2.7 cm on seeds 1–5.)
#[test]
fn bundle_adjustment_corrects_the_drones_drift_on_every_seed() {
    let graded: Vec<(u64, f64, f64)> = (1..=5)
        .map(|seed| {
            let report = map_the_flight("scaffold", seed).report;
            let before = report.drone_ate_before_ba_m.expect("keyframes");
            let after = report.drone_ate_after_ba_m.expect("adjusted keyframes");
            eprintln!("seed {seed}: ATE {before:.3} -> {after:.3} m, {report:?}");
            (seed, before, after)
        })
        .collect();
    for (seed, before, after) in graded {
        assert!(
            after < 0.3 * before && after < 0.035,
            "seed {seed}: bundle adjustment left ATE {after:.3} m of {before:.3} m"
        );
    }
}

/// Where the walker is put down with no prior, world frame (= map frame).
struct Start {
    name: &'static str,
    xy_m: [f64; 2],
    yaw_rad: f64,
}

/// How one start went: frames taken, localizations accepted, wrong ones among them
/// (over 0.5 m off), their errors, and how close the drone's camera ever came.
#[derive(Debug)]
struct StartOutcome {
    frames: usize,
    accepted: usize,
    wrong: usize,
    position_rmse_m: f64,
    yaw_rmse_deg: f64,
    nearest_drone_m: f64,
}

/// Stands the walker at `start` for a second (the EKF settles its tilt), then sways its
/// heading by ±0.4 rad for eight seconds while every 0.2 s camera frame is localized in
/// the served map by the walker's own estimator, with no pose prior.
fn localize_at(flight: &MappedFlight, start: &Start) -> StartOutcome {
    let mut scenario = sim::Scenario::builtin("scaffold", 1).expect("scenario");
    scenario.walker.start_xy_m = start.xy_m;
    scenario.walker.start_yaw_rad = start.yaw_rad;
    let mut body = SimulatedWalker::new(&scenario, &WalkerConfig::default()).expect("walker");
    let mut estimator = OnboardEstimator::new(
        EstimatorConfig::default(),
        *body.camera(),
        body.camera_mount(),
        0.0,
    );
    let served: Vec<LandmarkWire> = flight.served.values().cloned().collect();
    estimator.on_landmarks(&served, &[]);
    let camera = (body.map_from_body() * body.camera_mount())
        .translation
        .vector;
    let nearest_drone_m = flight
        .keyframes
        .iter()
        .map(|k| (k - camera).norm())
        .fold(f64::INFINITY, f64::min);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (h, steps_per_frame) = (0.0025, 80);
    let (mut frames, mut accepted, mut wrong) = (0, 0, 0);
    let (mut position_sq, mut yaw_sq) = (0.0, 0.0);
    for k in 1..=(9.0 / h) as usize {
        let t = k as f64 * h;
        let command = navigation::VelocityCommand {
            vx_mps: 0.0,
            vy_mps: 0.0,
            yaw_rate_radps: if t > 1.0 { 0.4 * (t - 1.0).cos() } else { 0.0 },
        };
        let outcome = body.step(command, h);
        assert!(!outcome.fell, "{}: the test's own sway falls", start.name);
        let (imu, legs) = body.proprioception(t);
        estimator.propagate(imu.as_ref(), &legs);
        if t <= 1.0 || k % steps_per_frame != 0 {
            continue;
        }
        frames += 1;
        let keypoints: Vec<vision::Keypoint> = body
            .camera_frame(&mut rng)
            .iter()
            .map(vision::TrackedKeypoint::keypoint)
            .collect();
        let record = estimator.on_camera_frame(t, &keypoints);
        let Some([x, y, z, yaw]) = record.map_from_body else {
            continue;
        };
        let truth = body.map_from_body();
        let position_error = (Vector3::new(x, y, z) - truth.translation.vector).norm();
        let yaw_error = (yaw - truth.rotation.euler_angles().2 + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        accepted += 1;
        wrong += usize::from(position_error > 0.5);
        position_sq += position_error.powi(2);
        yaw_sq += yaw_error.to_degrees().powi(2);
    }
    let n = accepted.max(1) as f64;
    StartOutcome {
        frames,
        accepted,
        wrong,
        position_rmse_m: (position_sq / n).sqrt(),
        yaw_rmse_deg: (yaw_sq / n).sqrt(),
        nearest_drone_m,
    }
}

/// No-prior localization in the served (pruned) scaffold map from five places the walker
/// could be put down, among them a floor corner the drone only overflew at 3.5 m: there
/// the walker's camera, half a metre above the floor and looking ahead, sees the ground
/// at grazing angles it was never mapped from.
#[test]
fn the_walker_localizes_with_no_prior_from_several_starts() {
    let flight = map_the_flight("scaffold", 1);
    let starts = [
        ("deck, the mission's start", [1.0, 4.0], 0.0),
        ("walkway, facing the ramp", [4.5, 4.35], 0.0),
        ("floor west of the obstacle", [1.0, 1.2], 0.0),
        ("ramp foot, facing the goal", [6.95, 1.5], -1.57),
        ("far floor corner", [8.9, 4.6], std::f64::consts::PI),
    ]
    .map(|(name, xy_m, yaw_rad)| Start {
        name,
        xy_m,
        yaw_rad,
    });
    let outcomes: Vec<StartOutcome> = starts.iter().map(|s| localize_at(&flight, s)).collect();
    for (start, o) in starts.iter().zip(&outcomes) {
        println!("{}: {o:?}", start.name);
    }
    for (start, o) in starts.iter().zip(&outcomes) {
        let name = start.name;
        assert_eq!(o.wrong, 0, "{name}: wrong poses accepted: {o:?}");
        assert!(
            2 * o.accepted >= o.frames,
            "{name}: too few localizations: {o:?}"
        );
        assert!(o.position_rmse_m <= 0.05, "{name}: position error {o:?}");
        assert!(o.yaw_rmse_deg <= 1.0, "{name}: yaw error {o:?}");
    }
    let corner = outcomes.last().expect("starts");
    assert!(
        corner.nearest_drone_m > 2.9,
        "the corner start was seen from close by: {corner:?}"
    );
}

/// The walker's own keyframes, taken on its legged odometry while a test driver walks it
/// from the deck along the walkway and down the ramp, join the drone's map: the back end
/// merges the walker's trajectory (descriptor matching and 4-DoF verification) and
/// adjusts both jointly, and the drone's keyframes stay as accurate as they were.
#[test]
fn the_walkers_keyframes_merge_into_the_drones_map() {
    let mut flight = map_the_flight("scaffold", 1);
    let drone_only = flight
        .report
        .drone_ate_after_ba_m
        .expect("adjusted keyframes");
    let scenario = sim::Scenario::builtin("scaffold", 1).expect("scenario");
    let mut body = SimulatedWalker::new(&scenario, &WalkerConfig::default()).expect("walker");
    let config = EstimatorConfig {
        keyframes: Some(vision::KeyframePolicy::ground()),
        ..EstimatorConfig::default()
    };
    let mut estimator = OnboardEstimator::new(config, *body.camera(), body.camera_mount(), 0.0);
    let robot = RobotId::new("walker1".to_owned()).expect("robot id");
    let waypoints = [[6.95, 4.3], [6.95, 1.2], [7.5, 0.8]];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (h, steps_per_frame) = (0.0025, 80);
    let (mut next, mut k, mut walker_truth) = (0, 0usize, BTreeMap::new());
    while next < waypoints.len() {
        k += 1;
        let t = k as f64 * h;
        assert!(t < 120.0, "the driver did not arrive");
        let p = body.position();
        if (waypoints[next][0] - p.x).hypot(waypoints[next][1] - p.y) < 0.1 {
            next += 1;
            continue;
        }
        let outcome = body.step(body.command_towards(waypoints[next], 0.35), h);
        assert!(
            !outcome.fell && !outcome.collided,
            "the driver's path is unsafe at {t}"
        );
        let (imu, legs) = body.proprioception(t);
        estimator.propagate(imu.as_ref(), &legs);
        if k % steps_per_frame == 0 {
            let world_from_camera = body.map_from_body() * body.camera_mount();
            let tracked = body.camera_frame(&mut rng);
            if let Some(capture) = estimator.keyframe(t, tracked) {
                walker_truth.insert(capture.index, world_from_camera.translation.vector);
                let keyframe =
                    protocol::Keyframe::from_capture(robot.clone(), body.camera(), &capture);
                flight.backend.ingest(&keyframe);
                flight.backend.run_round();
            }
        }
    }
    let (taken, last) = estimator.keyframes_taken();
    let marker = protocol::Keyframe::final_marker(
        robot,
        body.camera(),
        taken,
        0.0,
        &last.expect("keyframes"),
    );
    flight.backend.ingest(&marker);
    flight.backend.run_round();
    let summary = flight.backend.summary();
    let joint = tandem::grade_mapping(summary, &flight.truth);
    let walker_errors: Vec<f64> = summary
        .keyframe_positions
        .iter()
        .filter(|(r, _, _)| r == "walker1")
        .filter_map(|(_, i, p)| Some((Vector3::from(*p) - walker_truth.get(i)?).norm()))
        .collect();
    let walker_rms = (walker_errors.iter().map(|e| e * e).sum::<f64>()
        / walker_errors.len().max(1) as f64)
        .sqrt();
    let after = joint.drone_ate_after_ba_m.expect("adjusted keyframes");
    println!(
        "walker keyframes {taken}, merged with {:?} inliers, {} adjusted, RMS error {walker_rms:.3} m; \
         drone ATE {drone_only:.4} m alone, {after:.4} m with the walker",
        joint.merge_inliers,
        walker_errors.len()
    );
    assert!(
        !joint.merge_inliers.is_empty(),
        "the walker's trajectory was not merged"
    );
    assert!(
        walker_errors.len() as u64 * 10 >= taken * 9,
        "walker keyframes missing from the map"
    );
    assert!(walker_rms < 0.05, "walker keyframes {walker_rms:.3} m off");
    assert!(
        after < drone_only + 0.005,
        "the walker bent the drone's map: {drone_only:.4} -> {after:.4} m"
    );
}

/// A map-server killed halfway through the drone's flight comes back on its database with
/// the landmark map rebuilt from the stored keyframes. A walker that kept its copy of the
/// served map across the restart, applying every batch, ends with exactly the landmarks
/// the server serves (the rebuild removes the ids served before it), and the map is as
/// good as one that never restarted.
#[test]
fn a_restarted_server_rebuilds_its_landmark_map_from_the_database() {
    use map_server::fusion::TeamTerrain;
    use map_server::store::BatchStore;
    use protocol::StreamKind;

    let scenario = sim::Scenario::builtin("scaffold", 1).expect("builtin scenario");
    let config = DroneConfig {
        seed: 1,
        poses: PoseSource::Estimated,
        ..DroneConfig::default()
    };
    let robot = RobotId::new("drone1".to_owned()).expect("robot id");
    let mut drone = Drone::new(robot, &scenario, config).expect("drone");
    let mut keyframes = Vec::new();
    let mut now = 0.0;
    while !drone.flight_done() {
        while let Some(frame) = drone.next_frame(now) {
            keyframes.extend(frame.keyframe);
        }
        now += drone.frame_period_s();
    }
    keyframes.push(drone.final_keyframe());
    // The uplink numbers the stream; here the test is the uplink.
    for (i, keyframe) in keyframes.iter_mut().enumerate() {
        keyframe.seq = protocol::Seq(i as u64);
    }

    let dir = tempfile::tempdir().expect("temporary directory");
    let path = dir.path().join("map.redb");
    let mut served: BTreeMap<u64, LandmarkWire> = BTreeMap::new();
    let mut apply = |batch: &protocol::MapBatch| {
        for id in &batch.removed_landmarks {
            served.remove(id);
        }
        served.extend(batch.landmarks.iter().map(|l| (l.id, *l)));
    };
    let halfway = keyframes.len() / 2;
    let mut restored = 0;
    let mut server = None;
    for (i, keyframe) in keyframes.iter().enumerate() {
        if i == halfway {
            server = None; // killed: everything in memory is gone
        }
        let (store, terrain, backend) = server.get_or_insert_with(|| {
            let store = BatchStore::open(&path).expect("database");
            let mut terrain = TeamTerrain::new(scenario.map_geometry());
            terrain.restore(&store.all());
            let mut backend = TeamLandmarks::new(BackendConfig::default());
            let inputs = store.inputs().expect("stored inputs");
            restored = map_server::server::restore_landmarks(&inputs, &store.all(), &mut backend)
                .expect("landmarks restored");
            (store, terrain, backend)
        });
        let input = map_server::store::Input {
            stream: StreamKind::Keyframes,
            robot: keyframe.robot.clone(),
            seq: keyframe.seq,
            bytes: protocol::encode(keyframe).expect("encodes"),
        };
        assert_eq!(store.accept_inputs(&[input]).expect("stored"), vec![true]);
        backend.ingest(keyframe);
        let id = store.next_id();
        if let Some(batch) = backend
            .run_round()
            .and_then(|delta| terrain.cut_batch(id, i as f64, delta))
        {
            store
                .append(batch.clone(), i as u64 + 1)
                .expect("batch stored");
            apply(&batch);
        }
    }
    let (_, _, backend) = server.expect("a server ran");
    let summary = backend.summary();
    assert_eq!(restored as usize, halfway, "keyframes restored");
    assert_eq!(
        served.len() as u64,
        summary.landmarks_served,
        "the walker's copy of the map is not the server's"
    );
    let report = tandem::grade_mapping(summary, drone.keyframe_truth());
    let uninterrupted = map_the_flight("scaffold", 1).report;
    let (after, reference) = (
        report.drone_ate_after_ba_m.expect("adjusted keyframes"),
        uninterrupted
            .drone_ate_after_ba_m
            .expect("adjusted keyframes"),
    );
    eprintln!(
        "restarted: ATE {after:.4} m, {} landmarks served; uninterrupted: ATE {reference:.4} m, {} served",
        summary.landmarks_served, uninterrupted.landmarks_served
    );
    assert!(
        after < reference + 0.01,
        "ATE {after:.3} m after the restart against {reference:.3} m"
    );
    let ratio = summary.landmarks_served as f64 / uninterrupted.landmarks_served as f64;
    assert!(
        (0.8..1.25).contains(&ratio),
        "served {ratio:.2}× the uninterrupted map"
    );
}
