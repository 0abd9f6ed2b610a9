//! Joint bundle adjustment of the merged map: every merged keyframe pose and map
//! landmark, reprojection residuals under a robust loss, and odometry priors between
//! consecutive keyframes of each trajectory (relative motion and its uncertainty from the
//! keyframes' covariances). The solver is the `bundle` crate; this module only builds its
//! problem from the map and writes the result back.

use std::collections::HashMap;

use bundle::{PoseId, Problem, RobustLoss, SolverOptions, Summary};
use nalgebra::{Matrix3, Matrix6, SymmetricEigen};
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
            let fixed = poses.is_empty();
            poses.insert(
                (t as u32, seq),
                problem.add_pose(map_from_camera.inverse(), fixed),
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

/// Information of the relative motion a → b in camera b's tangent space (rotation,
/// translation): the growth of the odometry covariance between the two keyframes,
/// rotated into camera b and floored.
pub fn relative_information(
    a: &crate::Keyframe,
    b: &crate::Keyframe,
    config: &OptimizeConfig,
) -> Matrix6<f64> {
    let growth = b.covariance - a.covariance;
    // Reorder (translation, rotation) to (rotation, translation).
    let mut reordered = Matrix6::zeros();
    let map = [3, 4, 5, 0, 1, 2];
    for i in 0..6 {
        for j in 0..6 {
            reordered[(i, j)] = growth[(map[i], map[j])];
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
    // A covariance that shrank (a filter reset) gives no negative variance.
    let Some(eig) = SymmetricEigen::try_new(0.5 * (local + local.transpose()), 1e-12, 200) else {
        return floor_information(config);
    };
    let psd = eig.eigenvectors
        * Matrix6::from_diagonal(&eig.eigenvalues.map(|l| l.max(0.0)))
        * eig.eigenvectors.transpose();
    let (fr, fm) = (config.prior_floor_rad.powi(2), config.prior_floor_m.powi(2));
    let floored = psd + Matrix6::from_diagonal(&nalgebra::Vector6::new(fr, fr, fr, fm, fm, fm));
    match floored.try_inverse() {
        Some(information) => 0.5 * (information + information.transpose()),
        None => floor_information(config),
    }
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
            let Some(pixel) = map.trajectories[o.trajectory as usize]
                .observation(o.seq, o.index)
                .map(|x| x.pixel)
            else {
                continue;
            };
            observations += usize::from(
                problem
                    .add_observation(pose, point, pixel, sigma_px)
                    .is_ok(),
            );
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
