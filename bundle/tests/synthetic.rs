//! Synthetic problems with known truth: Tandem's camera, noise-free pixels.

use bundle::{PointId, PoseId, Problem, RobustLoss, SolverOptions};
use nalgebra::{
    Isometry3, Matrix6, Point2, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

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
    scene_with_depth(seed, n_poses, observed, fixed, None)
}

/// How a stereo camera measures inverse depth: Gaussian noise, and a share of wrong
/// matches uniform over the search range, which is mostly nearer than the scene.
#[derive(Clone, Copy)]
struct DepthNoise {
    sigma_per_m: f64,
    mismatch_fraction: f64,
}

impl DepthNoise {
    fn measure(&self, inverse_depth: f64, rng: &mut ChaCha8Rng) -> f64 {
        if rng.random_bool(self.mismatch_fraction) {
            rng.random_range(0.5..2.0)
        } else {
            inverse_depth + self.sigma_per_m * rng.sample::<f64, _>(StandardNormal)
        }
    }
}

/// [`scene`] whose observations carry measured inverse depths when `depth` is given
/// (a stereo camera).
fn scene_with_depth(
    seed: u64,
    n_poses: usize,
    observed: impl Fn(usize) -> bool,
    fixed: impl Fn(usize) -> bool,
    depth: Option<DepthNoise>,
) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut depth_rng = ChaCha8Rng::seed_from_u64(seed ^ 0xde97);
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
            let in_camera = pose * x;
            let Some(px) = camera.project(&in_camera) else {
                continue;
            };
            let added = match depth {
                Some(noise) => problem.add_stereo_observation(
                    poses[i],
                    points[j],
                    px,
                    1.0,
                    noise.measure(1.0 / in_camera.z, &mut depth_rng).max(1e-3),
                    noise.sigma_per_m,
                ),
                None => problem.add_observation(poses[i], points[j], px, 1.0),
            };
            added.expect("valid observation");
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

/// Odometry priors that read every motion 3 % long, as a drifting visual-inertial
/// odometry's scale can, on a monocular problem whose only held pose leaves its scale
/// free; with `depth`, every observation also carries a measured inverse depth.
fn scaled_odometry_scene(depth: Option<DepthNoise>) -> Scene {
    let n = 8;
    let mut s = scene_with_depth(4, n, |_| true, |i| i == 0, depth);
    let info = Matrix6::from_diagonal(&Vector6::new(1e4, 1e4, 1e4, 1e2, 1e2, 1e2));
    for i in 1..n {
        let mut a_from_b = s.true_poses[i - 1] * s.true_poses[i].inverse();
        a_from_b.translation.vector *= 1.03;
        s.problem
            .add_relative_pose_prior(s.poses[i - 1], s.poses[i], a_from_b, info)
            .expect("valid prior");
    }
    s
}

/// Mean distance of the poses from the held first one, over the truth's.
fn scale_of(s: &Scene) -> f64 {
    let centre = |p: &Isometry3<f64>| p.inverse().translation.vector;
    let (first, first_true) = (
        centre(&s.problem.pose(s.poses[0]).expect("pose")),
        centre(&s.true_poses[0]),
    );
    let (mut est, mut truth) = (0.0, 0.0);
    for (id, t) in s.poses.iter().zip(&s.true_poses).skip(1) {
        est += (centre(&s.problem.pose(*id).expect("pose")) - first).norm();
        truth += (centre(t) - first_true).norm();
    }
    est / truth
}

#[test]
fn stereo_depth_holds_the_scale_that_odometry_lets_drift() {
    let mut mono = scaled_odometry_scene(None);
    let summary = mono.problem.solve(&SolverOptions::default());
    assert!(summary.converged, "{summary:?}");
    let mono_scale = scale_of(&mono);
    assert!(
        (mono_scale - 1.03).abs() < 0.002,
        "without depth the priors set the scale: {mono_scale}"
    );
    // Tandem's stereo: half a pixel of disparity over an 11 cm baseline. At 4–8 m that is
    // 8–16 % per depth, and about 1000 of them give the scale to some 0.35 % (1σ).
    let gaussian = DepthNoise {
        sigma_per_m: 0.02,
        mismatch_fraction: 0.0,
    };
    let mut stereo = scaled_odometry_scene(Some(gaussian));
    let summary = stereo.problem.solve(&SolverOptions::default());
    assert!(summary.converged, "{summary:?}");
    let stereo_scale = scale_of(&stereo);
    assert!(
        (stereo_scale - 1.0).abs() < 0.01,
        "with depth the scale is metric: {stereo_scale}"
    );
}

/// Wrong stereo matches fall mostly on the near side; under the default depth loss
/// (Cauchy) a tenth of them leave the scale metric (seed 4: 0.2 %), where Huber, whose influence
/// never falls, lets them shrink the map (0.8 %).
#[test]
fn near_side_stereo_mismatches_do_not_shrink_the_map() {
    let noise = DepthNoise {
        sigma_per_m: 0.01,
        mismatch_fraction: 0.1,
    };
    let solved_scale = |options: &SolverOptions| {
        let mut s = scaled_odometry_scene(Some(noise));
        let summary = s.problem.solve(options);
        assert!(summary.converged, "{summary:?}");
        scale_of(&s)
    };
    let cauchy = solved_scale(&SolverOptions::default());
    let huber = solved_scale(&SolverOptions {
        depth_loss: RobustLoss::Huber { scale: 2.0 },
        ..SolverOptions::default()
    });
    eprintln!("scale: Cauchy {cauchy:.5}, Huber {huber:.5}");
    assert!((cauchy - 1.0).abs() < 0.003, "Cauchy {cauchy}");
    assert!(1.0 - huber > 2.0 * (1.0 - cauchy).abs(), "Huber {huber}");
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
    for (inverse_depth, sigma) in [(0.0, 0.01), (-0.5, 0.01), (f64::NAN, 0.01), (0.5, 0.0)] {
        assert!(
            problem
                .add_stereo_observation(a, x, px, 1.0, inverse_depth, sigma)
                .is_err()
        );
    }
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
