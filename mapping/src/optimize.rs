//! Joint bundle adjustment of the merged map: every merged keyframe pose and map
//! landmark, reprojection residuals under a robust loss, odometry priors between
//! consecutive keyframes of each trajectory (relative motion and its uncertainty from the
//! keyframes' covariances), and a gravity prior on every keyframe. The solver is the
//! `bundle` crate; this module only builds its problem from the map and writes the result
//! back.
//!
//! Keyframes come from gravity-aligned odometry (visual-inertial on the drone, the legged
//! EKF on the walker): position and yaw drift, so their covariance grows and the growth
//! between two keyframes is the uncertainty of the relative motion; roll and pitch are
//! observed through gravity, so their variance stays bounded and does not say how well
//! the relative tilt is known. Tilt is therefore held by a per-keyframe gravity prior and
//! the relative prior gets the two keyframes' tilt variances summed (the bound for errors
//! of unknown correlation). Treating the bounded tilt variance like drift made the
//! relative tilt priors 10× too tight; with the plain covariance difference as the
//! relative prior (see [`relative_covariance`]) it bent and shrank the drone's map (seed
//! 2: ATE 0.20 m before adjustment, 0.36 m after; now 0.01 m).
//!
//! Keypoints with stereo depth add an inverse-depth residual to their reprojection: the
//! calibrated baseline makes them metric, so the map's scale no longer rests on the
//! odometry alone, whose scale error over a flight (about 0.5 % over the scaffold's
//! 45 m) put the far end of the map 5 cm off.
//!
//! Gauge: the map frame's position and heading are those of the first keyframe of the
//! first trajectory, held by a tight prior on its position and yaw only, so that its
//! tilt, measured like every other keyframe's, is not frozen into the map.

use std::collections::HashMap;

use bundle::{PoseId, Problem, RobustLoss, SolverOptions, Summary};
use nalgebra::{Isometry3, Matrix3, Matrix6, SymmetricEigen, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::map::{LandmarkMap, ObservationRef};
use crate::triangulate;

/// Tuning of [`optimize`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OptimizeConfig {
    pub solver: SolverOptions,
    /// Smallest standard deviations of an odometry prior (rotation in rad, translation
    /// in m), so that directions the odometry claims perfect stay finite.
    pub prior_floor_rad: f64,
    pub prior_floor_m: f64,
    /// Standard deviation of the gauge prior on the first keyframe's position (m) and
    /// yaw (rad): small enough to define the frame, large enough to keep the reduced
    /// system well conditioned.
    pub gauge_sigma: f64,
}

impl Default for OptimizeConfig {
    fn default() -> Self {
        Self {
            solver: SolverOptions {
                loss: RobustLoss::Huber { scale: 2.0 },
                max_iterations: 50,
                ..SolverOptions::default()
            },
            prior_floor_rad: 2e-4,
            prior_floor_m: 5e-4,
            gauge_sigma: 1e-6,
        }
    }
}

/// What [`optimize`] did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OptimizeReport {
    pub summary: Summary,
    pub keyframes: usize,
    pub landmarks: usize,
    pub observations: usize,
    pub priors: usize,
    pub gravity_priors: usize,
}

/// Optimizes all merged keyframes and map landmarks together and writes the result back
/// (keyframe poses, landmark positions and covariances, trajectory corrections). The
/// first keyframe of the map's first trajectory holds the gauge.
///
/// Drift can keep a revisited point apart from its first sighting until the poses are
/// corrected, so coinciding landmarks are fused after the solve and, when any were, the
/// problem is solved once more with those loop closures in it.
pub fn optimize(map: &mut LandmarkMap, config: &OptimizeConfig) -> Option<OptimizeReport> {
    let first = solve_once(map, config)?;
    let ids: Vec<u64> = map.landmarks().map(|l| l.id).collect();
    let fused = ids.into_iter().filter(|&id| map.try_fuse(id)).count();
    tracing::debug!(fused, "landmarks fused after bundle adjustment");
    if fused == 0 {
        return Some(first);
    }
    let mut second = solve_once(map, config)?;
    second.summary.initial_rms_px = first.summary.initial_rms_px;
    second.summary.initial_cost = first.summary.initial_cost;
    second.summary.iterations += first.summary.iterations;
    second.summary.seconds += first.summary.seconds;
    Some(second)
}

fn solve_once(map: &mut LandmarkMap, config: &OptimizeConfig) -> Option<OptimizeReport> {
    let mut problem = Problem::new(map.camera);
    let poses = add_poses(map, &mut problem);
    let priors = add_priors(map, &poses, &mut problem, config);
    let gravity_priors = add_gravity_priors(map, &poses, &mut problem, config);
    let sigma = map.config.triangulate.pixel_sigma_px;
    let (points, observations) = add_landmarks(map, &poses, &mut problem, sigma);
    if observations == 0 {
        return None;
    }
    let summary = problem.solve(&config.solver);
    tracing::info!(
        initial_rms_px = summary.initial_rms_px,
        final_rms_px = summary.final_rms_px,
        iterations = summary.iterations,
        "bundle adjustment"
    );
    write_back(map, &problem, &poses, &points);
    Some(OptimizeReport {
        summary,
        keyframes: poses.len(),
        landmarks: points.len(),
        observations,
        priors,
        gravity_priors,
    })
}

type PoseIndex = HashMap<(u32, u64), PoseId>;

fn add_poses(map: &LandmarkMap, problem: &mut Problem<vision::Camera>) -> PoseIndex {
    let mut poses = HashMap::new();
    for (t, trajectory) in map.trajectories.iter().enumerate() {
        if trajectory.map_from_odom.is_none() {
            continue;
        }
        for entry in trajectory.keyframes() {
            let seq = entry.keyframe.seq;
            let Some(map_from_camera) = trajectory.map_from_camera(seq) else {
                continue;
            };
            poses.insert(
                (t as u32, seq),
                problem.add_pose(map_from_camera.inverse(), false),
            );
        }
    }
    poses
}

fn add_priors(
    map: &LandmarkMap,
    poses: &PoseIndex,
    problem: &mut Problem<vision::Camera>,
    config: &OptimizeConfig,
) -> usize {
    let mut count = 0;
    for (t, trajectory) in map.trajectories.iter().enumerate() {
        let entries: Vec<_> = trajectory.keyframes().collect();
        for pair in entries.windows(2) {
            let (a, b) = (&pair[0].keyframe, &pair[1].keyframe);
            let (Some(&pa), Some(&pb)) =
                (poses.get(&(t as u32, a.seq)), poses.get(&(t as u32, b.seq)))
            else {
                continue;
            };
            let a_from_b = a.odom_from_camera.inverse() * b.odom_from_camera;
            let information = relative_information(a, b, config);
            count += usize::from(
                problem
                    .add_relative_pose_prior(pa, pb, a_from_b, information)
                    .is_ok(),
            );
        }
    }
    count
}

/// A gravity prior on every keyframe: its tilt as the odometry measured it, with the
/// odometry's tilt variance; on the gauge keyframe also its current position and yaw.
fn add_gravity_priors(
    map: &LandmarkMap,
    poses: &PoseIndex,
    problem: &mut Problem<vision::Camera>,
    config: &OptimizeConfig,
) -> usize {
    let gauge = map
        .trajectories
        .iter()
        .position(|t| t.map_from_odom.is_some())
        .and_then(|t| {
            let first = map.trajectories[t].keyframes().next()?;
            Some((t as u32, first.keyframe.seq))
        });
    let mut count = 0;
    for (t, trajectory) in map.trajectories.iter().enumerate() {
        for entry in trajectory.keyframes() {
            let key = (t as u32, entry.keyframe.seq);
            let (Some(&pose), Some(map_from_camera)) =
                (poses.get(&key), trajectory.map_from_camera(key.1))
            else {
                continue;
            };
            let target = with_measured_tilt(&map_from_camera, &entry.keyframe.odom_from_camera);
            let tilt_variance = tilt_variance(&entry.keyframe.covariance, config);
            let mut information = Vector6::zeros();
            information[0] = 1.0 / tilt_variance;
            information[1] = 1.0 / tilt_variance;
            if Some(key) == gauge {
                let held = config.gauge_sigma.powi(-2);
                for i in 2..6 {
                    information[i] = held;
                }
            }
            let information = Matrix6::from_diagonal(&information);
            count += usize::from(problem.add_pose_prior(pose, target, information).is_ok());
        }
    }
    count
}

/// `map_from_camera` tilted (about a horizontal axis, so its yaw and position stay) until
/// the camera's up direction is the one the gravity-aligned odometry measured.
fn with_measured_tilt(
    map_from_camera: &Isometry3<f64>,
    odom_from_camera: &Isometry3<f64>,
) -> Isometry3<f64> {
    let up_in_camera = odom_from_camera.rotation.inverse() * Vector3::z();
    let up_now = map_from_camera.rotation * up_in_camera;
    let level = UnitQuaternion::rotation_between(&up_now, &Vector3::z())
        .unwrap_or_else(UnitQuaternion::identity);
    Isometry3::from_parts(
        map_from_camera.translation,
        level * map_from_camera.rotation,
    )
}

/// The larger of the odometry's roll and pitch variances, floored.
fn tilt_variance(covariance: &Matrix6<f64>, config: &OptimizeConfig) -> f64 {
    let variance = covariance[(3, 3)].max(covariance[(4, 4)]);
    let floor = config.prior_floor_rad.powi(2);
    if variance.is_finite() {
        variance.max(floor)
    } else {
        floor
    }
}

/// Information of the relative motion a → b in camera b's tangent space (rotation,
/// translation): [`relative_covariance`] rotated into camera b and floored. Where that
/// difference is not a covariance (the filter's covariance shrank between the two, as the
/// walker's EKF does on the ramp where tilt and position trade places), it says nothing
/// about the relative motion, and clamping its negative directions to zero made them the
/// tightest priors of the map (0.5 mm against a centimetre of real error, which bent
/// the drone's map by half a centimetre); the two keyframes' covariances summed, the
/// bound for errors of unknown correlation, take its place.
pub fn relative_information(
    a: &crate::Keyframe,
    b: &crate::Keyframe,
    config: &OptimizeConfig,
) -> Matrix6<f64> {
    let difference = in_camera_b(&relative_covariance(a, b), b);
    let Some(eig) = SymmetricEigen::try_new(difference, 1e-12, 200) else {
        return floor_information(config);
    };
    let tolerance = 1e-9 * eig.eigenvalues.abs().max();
    let local = if eig.eigenvalues.min() >= -tolerance {
        eig.eigenvectors
            * Matrix6::from_diagonal(&eig.eigenvalues.map(|l| l.max(0.0)))
            * eig.eigenvectors.transpose()
    } else {
        in_camera_b(&(a.covariance + b.covariance), b)
    };
    let (fr, fm) = (config.prior_floor_rad.powi(2), config.prior_floor_m.powi(2));
    let floored = local + Matrix6::from_diagonal(&nalgebra::Vector6::new(fr, fr, fr, fm, fm, fm));
    match floored.try_inverse() {
        Some(information) => 0.5 * (information + information.transpose()),
        None => floor_information(config),
    }
}

/// An odometry-frame (translation, rotation) covariance as (rotation, translation) in
/// camera b's tangent space, symmetrised.
fn in_camera_b(covariance: &Matrix6<f64>, b: &crate::Keyframe) -> Matrix6<f64> {
    let mut reordered = Matrix6::zeros();
    let map = [3, 4, 5, 0, 1, 2];
    for i in 0..6 {
        for j in 0..6 {
            reordered[(i, j)] = covariance[(map[i], map[j])];
        }
    }
    let r = b
        .odom_from_camera
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let mut rot = Matrix6::zeros();
    rot.fixed_view_mut::<3, 3>(0, 0).copy_from(&r.transpose());
    rot.fixed_view_mut::<3, 3>(3, 3).copy_from(&r.transpose());
    let local = rot * reordered * rot.transpose();
    0.5 * (local + local.transpose())
}

/// Covariance of the odometry's motion from keyframe a to b, in the odometry frame
/// (translation, rotation): what the drift added between them, `Σ_b − F Σ_a Fᵀ`, where
/// `F` carries a's heading error over the lever `p_b − p_a` (`δp_b = δp_a + δθ_a × d`).
/// The plain difference `Σ_b − Σ_a` is not it: far from the odometry origin the heading
/// error's correlation with position dominates that difference and can make it claim a
/// direction known to the millimetre. The bounded tilt gets the two keyframes' variances
/// summed (module docs).
pub fn relative_covariance(a: &crate::Keyframe, b: &crate::Keyframe) -> Matrix6<f64> {
    let drifting = |c: &Matrix6<f64>| {
        let mut c = *c;
        for i in 3..5 {
            c.row_mut(i).fill(0.0);
            c.column_mut(i).fill(0.0);
        }
        c
    };
    let lever = b.odom_from_camera.translation.vector - a.odom_from_camera.translation.vector;
    let mut f = Matrix6::identity();
    f.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-lever.cross_matrix()));
    let mut q = drifting(&b.covariance) - f * drifting(&a.covariance) * f.transpose();
    for i in 3..5 {
        for j in 3..5 {
            q[(i, j)] = a.covariance[(i, j)] + b.covariance[(i, j)];
        }
    }
    q
}

/// The strongest prior the floors allow, for covariances that cannot be used.
fn floor_information(config: &OptimizeConfig) -> Matrix6<f64> {
    let (ir, im) = (
        config.prior_floor_rad.powi(-2),
        config.prior_floor_m.powi(-2),
    );
    Matrix6::from_diagonal(&nalgebra::Vector6::new(ir, ir, ir, im, im, im))
}

fn add_landmarks(
    map: &LandmarkMap,
    poses: &PoseIndex,
    problem: &mut Problem<vision::Camera>,
    sigma_px: f64,
) -> (Vec<(u64, bundle::PointId)>, usize) {
    let mut points = Vec::new();
    let mut observations = 0;
    for l in map.landmarks() {
        let usable: Vec<(&ObservationRef, PoseId)> = l
            .observations
            .iter()
            .filter_map(|o| Some((o, *poses.get(&(o.trajectory, o.seq))?)))
            .collect();
        if usable.len() < 2 {
            continue;
        }
        let point = problem.add_point(l.position);
        for (o, pose) in usable {
            let Some(seen) = map.trajectories[o.trajectory as usize].observation(o.seq, o.index)
            else {
                continue;
            };
            let added = match seen.inverse_depth {
                Some(d) => problem.add_stereo_observation(
                    pose,
                    point,
                    seen.pixel,
                    sigma_px,
                    d.per_m,
                    d.sigma_per_m,
                ),
                None => problem.add_observation(pose, point, seen.pixel, sigma_px),
            };
            observations += usize::from(added.is_ok());
        }
        points.push((l.id, point));
    }
    (points, observations)
}

fn write_back(
    map: &mut LandmarkMap,
    problem: &Problem<vision::Camera>,
    poses: &PoseIndex,
    points: &[(u64, bundle::PointId)],
) {
    for (&(t, seq), &pose) in poses {
        if let Some(camera_from_map) = problem.pose(pose) {
            map.trajectories[t as usize].set_map_from_camera(seq, camera_from_map.inverse());
        }
    }
    for (t, trajectory) in map.trajectories.iter_mut().enumerate() {
        if trajectory.map_from_odom.is_some() {
            trajectory.reanchor_to_newest();
            map.corrected.insert(t as u32);
        }
    }
    let sigma = map.config.triangulate.pixel_sigma_px;
    for &(id, point) in points {
        let Some(position) = problem.point(point) else {
            continue;
        };
        let covariance = landmark_covariance(map, id, position, sigma);
        if let Some(l) = map.landmarks.get_mut(&id) {
            l.position = position;
            if let Some(c) = covariance {
                l.covariance = c;
            }
        }
        map.dirty.insert(id);
    }
    map.rebuild_grid();
}

/// Position covariance with the optimized poses held (the point's own information).
fn landmark_covariance(
    map: &LandmarkMap,
    id: u64,
    position: nalgebra::Point3<f64>,
    sigma_px: f64,
) -> Option<Matrix3<f64>> {
    let l = map.landmarks.get(&id)?;
    let views = map.views(&l.observations);
    triangulate::covariance(&map.camera, &views, &position, sigma_px)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn keyframe(x_m: f64, position_sigma_m: [f64; 3]) -> crate::Keyframe {
        let [sx, sy, sz] = position_sigma_m;
        crate::Keyframe {
            robot: crate::RobotId("walker1".into()),
            seq: 0,
            time_s: 0.0,
            odom_from_camera: Isometry3::from_parts(
                Translation3::new(x_m, 0.0, 0.5),
                UnitQuaternion::identity(),
            ),
            covariance: Matrix6::from_diagonal(&Vector6::new(
                sx * sx,
                sy * sy,
                sz * sz,
                1e-6,
                1e-6,
                1e-4,
            )),
            observations: Vec::new(),
        }
    }

    /// Translation variances of the relative prior, camera b's axes.
    fn prior_variances(a: &crate::Keyframe, b: &crate::Keyframe) -> Vector3<f64> {
        let information = relative_information(a, b, &OptimizeConfig::default());
        let covariance = information.try_inverse().expect("invertible");
        Vector3::new(covariance[(3, 3)], covariance[(4, 4)], covariance[(5, 5)])
    }

    #[test]
    fn a_grown_covariance_gives_its_growth() {
        // No heading variance: the lever adds nothing, the growth is the difference.
        let mut a = keyframe(0.0, [0.02, 0.02, 0.01]);
        let mut b = keyframe(0.35, [0.03, 0.025, 0.012]);
        a.covariance[(5, 5)] = 0.0;
        b.covariance[(5, 5)] = 0.0;
        let v = prior_variances(&a, &b);
        let floor = OptimizeConfig::default().prior_floor_m.powi(2);
        let expected = [
            0.03f64.powi(2) - 0.02f64.powi(2),
            0.025f64.powi(2) - 0.02f64.powi(2),
        ];
        for (got, want) in v.iter().zip(expected) {
            assert!((got - want - floor).abs() < 1e-9, "{got} against {want}");
        }
    }

    /// A filter whose covariance shrank between two keyframes says nothing about the
    /// motion between them: the prior must be loose there, not the floor's 0.5 mm.
    #[test]
    fn a_shrunk_covariance_gives_a_loose_prior() {
        let a = keyframe(0.0, [0.02, 0.02, 0.01]);
        let b = keyframe(0.35, [0.01, 0.03, 0.012]);
        let v = prior_variances(&a, &b);
        assert!(
            v.min() > 0.01f64.powi(2),
            "relative prior as tight as {:.4} m",
            v.min().sqrt()
        );
    }
}
