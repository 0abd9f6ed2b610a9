//! The onboard estimator on the simulated walker's own sensors: dead reckoning on IMU and
//! legs stays close to the truth over a short walk, and the control-frame pose moves
//! smoothly (no step between two 400 Hz updates much larger than the walk itself).

use nalgebra::Isometry3;
use walker_agent::WalkerConfig;
use walker_agent::body::SimulatedWalker;
use walker_agent::estimator::{EstimatorConfig, OnboardEstimator};

/// The simulated walker at the scaffold's start, its estimator, and its true start pose.
fn walker_at_scaffold_start() -> (SimulatedWalker, OnboardEstimator, Isometry3<f64>) {
    let scenario = sim::Scenario::resolve("scaffold", 1).expect("scenario");
    let body = SimulatedWalker::new(&scenario, &WalkerConfig::default()).expect("walker");
    let estimator = OnboardEstimator::new(
        EstimatorConfig::default(),
        *body.camera(),
        body.camera_mount(),
        0.0,
    );
    let start = body.map_from_body();
    (body, estimator, start)
}

#[test]
fn dead_reckoning_on_the_simulated_walker_is_smooth_and_close() {
    let (mut body, mut estimator, start) = walker_at_scaffold_start();
    let h = 0.0025;
    let mut last = estimator.odom_from_body().translation.vector;
    let mut max_step = 0.0_f64;
    let mut worst = 0.0_f64;
    // Stand, side-step to the walkway's centre line, walk along it at 0.5 m/s.
    for k in 1..=(12.0 / h) as usize {
        let t = k as f64 * h;
        let command = navigation::VelocityCommand {
            vx_mps: if t > 3.0 { 0.5 } else { 0.0 },
            vy_mps: if (1.0..2.75).contains(&t) { 0.2 } else { 0.0 },
            yaw_rate_radps: if t > 3.0 { 0.15 * (2.0 * t).sin() } else { 0.0 },
        };
        let outcome = body.step(command, h);
        assert!(
            !outcome.fell && !outcome.collided,
            "the test's own path is unsafe at {t}"
        );
        let (imu, legs) = body.proprioception(t);
        estimator.propagate(imu.as_ref(), &legs);
        let now = estimator.odom_from_body().translation.vector;
        max_step = max_step.max((now - last).norm());
        last = now;
        let truth = start.inverse() * body.map_from_body();
        worst = worst.max((truth.translation.vector - now).norm());
    }
    println!("max control step {max_step:.4} m, worst dead-reckoning error {worst:.4} m");
    assert!(max_step < 0.01, "control frame stepped {max_step} m");
    assert!(worst < 0.1, "dead reckoning off by {worst} m after 12 s");
}

/// Drives the body along `waypoints` on its true pose (the test's own driver, not the
/// walker's navigation) while the estimator runs on the body's sensors; returns the
/// largest control-frame step and the worst dead-reckoning error.
fn drive(stand_s: f64, waypoints: &[(f64, f64)]) -> (f64, f64) {
    let (mut body, mut estimator, start) = walker_at_scaffold_start();
    let h = 0.0025;
    let mut last = estimator.odom_from_body().translation.vector;
    let (mut max_step, mut worst) = (0.0_f64, 0.0_f64);
    let mut next = 0;
    let mut t = 0.0;
    while next < waypoints.len() {
        assert!(t < stand_s + 120.0, "the driver did not arrive");
        t += h;
        let position = body.position();
        let (wx, wy) = waypoints[next];
        if (wx - position.x).hypot(wy - position.y) < 0.1 {
            next += 1;
        }
        let command = if t > stand_s {
            body.command_towards([wx, wy], 0.35)
        } else {
            navigation::VelocityCommand::default()
        };
        let outcome = body.step(command, h);
        assert!(
            !outcome.fell && !outcome.collided,
            "the driver's path is unsafe at {t}"
        );
        let (imu, legs) = body.proprioception(t);
        estimator.propagate(imu.as_ref(), &legs);
        let now = estimator.odom_from_body().translation.vector;
        max_step = max_step.max((now - last).norm());
        last = now;
        let truth = start.inverse() * body.map_from_body();
        worst = worst.max((truth.translation.vector - now).norm());
    }
    (max_step, worst)
}

/// The scaffold's way down, 6 m from where the odometry started, after a long stand:
/// the heading has drifted (about 0.1 rad in 60 s of trotting in place: absolute yaw is
/// unobservable from IMU and legs, the map alignment takes it up) and the body pitches
/// 14° on the ramp, and still the control frame moves smoothly (the bound is
/// 1 cm per 400 Hz step). Before the error's rotation centre followed the body, heading
/// corrections rotated the estimate about the far-away origin: steps of 1–5 cm.
#[test]
fn control_frame_is_smooth_down_the_ramp_far_from_the_odometry_origin() {
    let (max_step, worst) = drive(60.0, &[(6.95, 4.3), (6.95, 1.2)]);
    println!("max control step {max_step:.4} m, worst dead-reckoning error {worst:.4} m");
    assert!(max_step < 0.01, "control frame stepped {max_step} m");
    assert!(worst < 1.5, "dead reckoning off by {worst} m");
}
