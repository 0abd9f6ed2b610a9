//! The onboard estimator on the simulated walker's own sensors: dead reckoning on IMU and
//! legs stays close to the truth over a short walk, and the control-frame pose moves
//! smoothly (no step between two 400 Hz updates much larger than the walk itself).

use nalgebra::Isometry3;
use walker_agent::WalkerConfig;
use walker_agent::body::SimulatedWalker;
use walker_agent::estimator::{EstimatorConfig, OnboardEstimator};

#[test]
fn dead_reckoning_on_the_simulated_walker_is_smooth_and_close() {
    let scenario = sim::Scenario::resolve("scaffold", 1).expect("scenario");
    let config = WalkerConfig::default();
    let mut body = SimulatedWalker::new(&scenario, &config).expect("walker");
    let mut estimator = OnboardEstimator::new(
        EstimatorConfig::default(),
        *body.camera(),
        body.camera_mount(),
        0.0,
    );
    let start: Isometry3<f64> = body.map_from_body();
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
