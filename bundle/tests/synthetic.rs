//! Synthetic problems with known truth: Tandem's camera, noise-free pixels.

use bundle::{PointId, PoseId, Problem, RobustLoss, SolverOptions};
use nalgebra::{
    Isometry3, Matrix6, Point2, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Keyframes along an arc looking at a wall of points, as a drone flies past terrain:
/// `camera_from_world` poses with the camera's z axis towards +y.
fn truth(
    n_poses: usize,
    n_points: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<Isometry3<f64>>, Vec<Point3<f64>>) {
    let poses = (0..n_poses)
        .map(|i| {
            let s = i as f64;
            let centre = Vector3::new(0.6 * s, 0.0, 0.1 * (0.7 * s).sin());
            // Camera z (forward) along world +y, camera y (down) along world -z.
            let look =
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2);
            let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.05 * (s - 2.0));
            let world_from_camera = Isometry3::from_parts(Translation3::from(centre), yaw * look);
            world_from_camera.inverse()
        })
        .collect();
    let points = (0..n_points)
        .map(|_| {
            Point3::new(
                rng.random_range(-2.0..5.0),
                rng.random_range(4.0..8.0),
                rng.random_range(-2.0..2.0),
            )
        })
        .collect();
    (poses, points)
}

fn perturb_pose(p: &Isometry3<f64>, rng: &mut ChaCha8Rng, rot: f64, trans: f64) -> Isometry3<f64> {
    let mut v = || rng.random_range(-1.0..1.0);
    let dr = UnitQuaternion::from_scaled_axis(Vector3::new(v(), v(), v()) * rot);
    let dt = Translation3::new(v() * trans, v() * trans, v() * trans);
    dt * dr * p
}

struct Scene {
    problem: Problem<vision::Camera>,
    poses: Vec<PoseId>,
    points: Vec<PointId>,
    true_poses: Vec<Isometry3<f64>>,
    true_points: Vec<Point3<f64>>,
}

/// Builds a perturbed problem; `observed(i)` says whether pose `i` sees the points,
/// `fixed(i)` whether it is held at the truth.
fn scene(
    seed: u64,
    n_poses: usize,
    observed: impl Fn(usize) -> bool,
    fixed: impl Fn(usize) -> bool,
) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let camera = vision::Camera::vi_sensor();
    let (true_poses, true_points) = truth(n_poses, 150, &mut rng);
    let mut problem = Problem::new(camera);
    let poses: Vec<PoseId> = true_poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let init = if fixed(i) {
                *p
            } else {
                perturb_pose(p, &mut rng, 0.03, 0.1)
            };
            problem.add_pose(init, fixed(i))
        })
        .collect();
    let points: Vec<PointId> = true_points
        .iter()
        .map(|x| {
            let d = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            problem.add_point(x + 0.1 * d)
        })
        .collect();
    for (i, pose) in true_poses.iter().enumerate().filter(|(i, _)| observed(*i)) {
        for (j, x) in true_points.iter().enumerate() {
            if let Some(px) = camera.project(&(pose * x)) {
                problem
                    .add_observation(poses[i], points[j], px, 1.0)
                    .expect("valid observation");
            }
        }
    }
    Scene {
        problem,
        poses,
        points,
        true_poses,
        true_points,
    }
}

fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a * b.inverse();
    (d.rotation.angle(), d.translation.vector.norm())
}

fn max_errors(s: &Scene) -> (f64, f64, f64) {
    let (mut rot, mut trans) = (0.0f64, 0.0f64);
    for (id, truth) in s.poses.iter().zip(&s.true_poses) {
        let (r, t) = pose_error(&s.problem.pose(*id).expect("pose"), truth);
        rot = rot.max(r);
        trans = trans.max(t);
    }
    let pts = s
        .points
        .iter()
        .zip(&s.true_points)
        .map(|(id, x)| (s.problem.point(*id).expect("point") - x).norm())
        .fold(0.0, f64::max);
    (rot, trans, pts)
}

#[test]
fn perturbed_problem_recovers_the_truth() {
    // Two held poses fix the gauge of monocular BA, scale included.
    let mut s = scene(1, 8, |_| true, |i| i < 2);
    let before = max_errors(&s);
    let summary = s.problem.solve(&SolverOptions::default());
    let (rot, trans, pts) = max_errors(&s);
    assert!(
        before.1 > 0.01 && summary.initial_rms_px > 5.0,
        "perturbation too weak"
    );
    assert!(summary.converged, "{summary:?}");
    assert!(summary.final_rms_px < 1e-6, "{summary:?}");
    assert!(
        rot < 1e-8 && trans < 1e-8 && pts < 1e-7,
        "{rot} {trans} {pts}"
    );
}

#[test]
fn relative_pose_priors_carry_poses_that_see_nothing() {
    // Poses 0..5 see the points (0, 1 held); 5..8 only have odometry priors.
    let n = 8;
    let mut s = scene(2, n, |i| i < 5, |i| i < 2);
    let info = Matrix6::from_diagonal(&Vector6::new(1e4, 1e4, 1e4, 1e3, 1e3, 1e3));
    for i in 1..n {
        let a_from_b = s.true_poses[i - 1] * s.true_poses[i].inverse();
        s.problem
            .add_relative_pose_prior(s.poses[i - 1], s.poses[i], a_from_b, info)
            .expect("valid prior");
    }
    let before: f64 = (5..n)
        .map(|i| pose_error(&s.problem.pose(s.poses[i]).expect("pose"), &s.true_poses[i]).1)
        .fold(0.0, f64::max);
    let summary = s.problem.solve(&SolverOptions::default());
    assert!(summary.converged, "{summary:?}");
    for i in 5..n {
        let (r, t) = pose_error(&s.problem.pose(s.poses[i]).expect("pose"), &s.true_poses[i]);
        assert!(
            r < 1e-7 && t < 1e-7,
            "pose {i}: {r} rad {t} m (from {before} m)"
        );
    }
}

#[test]
fn conflicting_priors_give_the_information_weighted_mean() {
    // Pose a held at the world origin; pose b's translation measured twice.
    let mut problem = Problem::new(vision::Camera::vi_sensor());
    let a = problem.add_pose(Isometry3::identity(), true);
    let b = problem.add_pose(Isometry3::translation(0.3, -0.2, 0.1), false);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // Block-diagonal (rotation, translation) information keeps the two apart.
    let mut info = || {
        let m = Matrix6::from_fn(|r, c| {
            if (r < 3) == (c < 3) {
                rng.random_range(-1.0..1.0)
            } else {
                0.0
            }
        });
        m * m.transpose() + Matrix6::identity()
    };
    let (i1, i2) = (info(), info());
    let (z1, z2) = (Vector3::new(1.0, 2.0, 3.0), Vector3::new(1.5, 1.0, 2.0));
    for (z, i) in [(z1, i1), (z2, i2)] {
        problem
            .add_relative_pose_prior(a, b, Isometry3::translation(z.x, z.y, z.z), i)
            .expect("valid prior");
    }
    let summary = problem.solve(&SolverOptions {
        function_tolerance: 1e-14,
        ..SolverOptions::default()
    });
    assert!(summary.converged, "{summary:?}");
    // a_from_b = T_b^-1 here: with R_b = I the residual is linear in t_b, so the optimum
    // is the weighted mean of the measured camera centres, rotation untouched.
    let (it1, it2) = (
        i1.fixed_view::<3, 3>(3, 3).into_owned(),
        i2.fixed_view::<3, 3>(3, 3).into_owned(),
    );
    let centre = (it1 + it2).try_inverse().expect("spd") * (it1 * z1 + it2 * z2);
    let world_from_b = problem.pose(b).expect("pose").inverse();
    assert!(world_from_b.rotation.angle() < 1e-9);
    let error = (world_from_b.translation.vector - centre).norm();
    assert!(error < 1e-6, "{error} m off the weighted mean, {summary:?}");
}

/// Replaces every 20th observation by a pixel 20 to 60 px off.
fn with_outliers(seed: u64) -> Scene {
    let mut s = scene(seed, 8, |_| true, |i| i < 2);
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    let camera = vision::Camera::vi_sensor();
    let mut problem = Problem::new(camera);
    for (id, _) in s.poses.iter().zip(&s.true_poses) {
        let p = s.problem.pose(*id).expect("pose");
        problem.add_pose(p, id.0 < 2);
    }
    for id in &s.points {
        problem.add_point(s.problem.point(*id).expect("point"));
    }
    let mut k = 0;
    for (i, pose) in s.true_poses.iter().enumerate() {
        for (j, x) in s.true_points.iter().enumerate() {
            let Some(px) = camera.project(&(pose * x)) else {
                continue;
            };
            k += 1;
            let px = if k % 20 == 0 {
                let angle = rng.random_range(0.0..std::f64::consts::TAU);
                px + rng.random_range(20.0..60.0) * nalgebra::Vector2::new(angle.cos(), angle.sin())
            } else {
                px
            };
            problem
                .add_observation(s.poses[i], s.points[j], Point2::from(px.coords), 1.0)
                .expect("valid");
        }
    }
    s.problem = problem;
    s
}

#[test]
fn robust_losses_down_weight_outliers() {
    let mut results = Vec::new();
    for loss in [
        RobustLoss::None,
        RobustLoss::Huber { scale: 2.0 },
        RobustLoss::Cauchy { scale: 2.0 },
    ] {
        let mut s = with_outliers(3);
        s.problem.solve(&SolverOptions {
            loss,
            ..SolverOptions::default()
        });
        results.push(max_errors(&s));
    }
    let (plain, huber, cauchy) = (results[0], results[1], results[2]);
    assert!(
        plain.1 > 5e-3,
        "outliers should hurt least squares: {plain:?}"
    );
    assert!(
        huber.1 < 0.3 * plain.1,
        "huber {huber:?} vs plain {plain:?}"
    );
    assert!(
        cauchy.1 < 0.02 * plain.1 && cauchy.1 < huber.1,
        "cauchy {cauchy:?} vs plain {plain:?}"
    );
}

#[test]
fn invalid_inputs_are_refused() {
    let mut problem = Problem::new(vision::Camera::vi_sensor());
    let a = problem.add_pose(Isometry3::identity(), false);
    let x = problem.add_point(Point3::new(0.0, 0.0, 2.0));
    let px = Point2::new(10.0, 10.0);
    assert!(problem.add_observation(a, x, px, 0.0).is_err());
    assert!(problem.add_observation(PoseId(3), x, px, 1.0).is_err());
    assert!(problem.add_observation(a, PointId(9), px, 1.0).is_err());
    assert!(
        problem
            .add_relative_pose_prior(a, a, Isometry3::identity(), Matrix6::identity())
            .is_err()
    );
    let b = problem.add_pose(Isometry3::identity(), false);
    assert!(
        problem
            .add_relative_pose_prior(a, b, Isometry3::identity(), -Matrix6::identity())
            .is_err()
    );
}
