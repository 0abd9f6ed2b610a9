//! The path follower drives an omnidirectional base model along an L-shaped path.

use nalgebra::{Point2, Rotation2, Vector2};
use navigation::{FollowStatus, FollowerConfig, PathFollower, Pose2, VelocityCommand};

/// An omnidirectional base with acceleration limits, integrated at a fixed step.
struct OmniBase {
    pose: Pose2,
    velocity_body: VelocityCommand,
}

impl OmniBase {
    const LINEAR_ACCEL_MPS2: f64 = 1.0;
    const YAW_ACCEL_RADPS2: f64 = 3.0;

    fn step(&mut self, command: VelocityCommand, dt: f64) {
        let towards =
            |v: f64, target: f64, max_delta: f64| v + (target - v).clamp(-max_delta, max_delta);
        let v = &mut self.velocity_body;
        v.vx_mps = towards(v.vx_mps, command.vx_mps, Self::LINEAR_ACCEL_MPS2 * dt);
        v.vy_mps = towards(v.vy_mps, command.vy_mps, Self::LINEAR_ACCEL_MPS2 * dt);
        v.yaw_rate_radps = towards(
            v.yaw_rate_radps,
            command.yaw_rate_radps,
            Self::YAW_ACCEL_RADPS2 * dt,
        );
        let world = Rotation2::new(self.pose.yaw_rad) * Vector2::new(v.vx_mps, v.vy_mps);
        self.pose.x_m += world.x * dt;
        self.pose.y_m += world.y * dt;
        self.pose.yaw_rad += v.yaw_rate_radps * dt;
    }
}

fn run(path: Vec<Point2<f64>>, start: Pose2) -> (Vec<Pose2>, FollowStatus) {
    let dt = 0.02;
    let mut base = OmniBase {
        pose: start,
        velocity_body: VelocityCommand::default(),
    };
    let mut follower = PathFollower::new(FollowerConfig::default());
    follower.set_path(path, start);
    let mut trace = Vec::new();
    for _ in 0..(120.0 / dt) as usize {
        let update = follower.update(base.pose, dt);
        if update.status != FollowStatus::Following {
            return (trace, update.status);
        }
        base.step(update.command, dt);
        trace.push(base.pose);
    }
    (trace, FollowStatus::Following)
}

fn check_l_path(path: Vec<Point2<f64>>) {
    let start = Pose2 {
        x_m: 0.0,
        y_m: 0.06,
        yaw_rad: 0.3,
    };
    let (trace, status) = run(path, start);
    assert_eq!(status, FollowStatus::GoalReached);
    // 7 m at 0.4 m/s is 17.5 s; turning and braking may add some, crawling may not.
    let duration_secs = trace.len() as f64 * 0.02;
    eprintln!("reached the goal after {duration_secs:.1} s");
    assert!(duration_secs < 30.0, "took {duration_secs} s");
    let end = trace.last().expect("the base moved");
    assert!(
        (end.position() - Point2::new(4.0, 3.0)).norm() < 0.05,
        "ended at {end:?}"
    );
    // Straight parts: the first leg after the initial offset has been taken out, and the
    // second leg away from the corner.
    let first_leg: Vec<f64> = trace
        .iter()
        .filter(|p| (1.0..3.5).contains(&p.x_m) && p.y_m < 0.5)
        .map(|p| p.y_m.abs())
        .collect();
    let second_leg: Vec<f64> = trace
        .iter()
        .filter(|p| (0.5..3.0).contains(&p.y_m) && p.x_m > 3.5)
        .map(|p| (p.x_m - 4.0).abs())
        .collect();
    assert!(first_leg.len() > 100 && second_leg.len() > 100);
    let worst = first_leg
        .iter()
        .chain(&second_leg)
        .copied()
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "cross-track error {worst} m");
    eprintln!("worst straight-part cross-track error {worst:.4} m");
    // Around the corner too the robot stays close to the path: it neither cuts the corner
    // nor overshoots it by more than a few centimetres.
    let to_path = |p: Point2<f64>| {
        let first = terrain::grid::segment_distance_squared(
            p,
            Point2::new(0.0, 0.0),
            Point2::new(4.0, 0.0),
        );
        let second = terrain::grid::segment_distance_squared(
            p,
            Point2::new(4.0, 0.0),
            Point2::new(4.0, 3.0),
        );
        first.min(second).sqrt()
    };
    let corner = trace
        .iter()
        .filter(|p| p.x_m > 3.0)
        .map(|p| to_path(p.position()))
        .fold(0.0, f64::max);
    eprintln!("worst deviation around the corner {corner:.4} m");
    assert!(corner < 0.05, "deviation around the corner {corner} m");
}

#[test]
fn follows_a_three_node_l_path() {
    check_l_path(vec![
        Point2::new(0.0, 0.0),
        Point2::new(4.0, 0.0),
        Point2::new(4.0, 3.0),
    ]);
}

#[test]
fn follows_a_densely_sampled_l_path() {
    let mut path: Vec<_> = (0..=8).map(|i| Point2::new(0.5 * i as f64, 0.0)).collect();
    path.extend((1..=6).map(|i| Point2::new(4.0, 0.5 * i as f64)));
    check_l_path(path);
}
