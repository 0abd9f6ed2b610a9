//! Robust absolute pose: P3P hypotheses inside RANSAC (MSAC scoring of every P3P solution
//! on all correspondences, adaptive iteration count), then Levenberg-Marquardt on the
//! pixel reprojection error through the distorted camera with analytic Jacobians, and the
//! pose covariance from the Gauss-Newton information.
//!
//! **Covariance convention.** 6×6, ordered `[rotation (3), translation (3)]`, as a left
//! perturbation of `world_from_camera` expressed in the world frame:
//! `T = (Exp(ω), ρ) · T̂`, i.e. `R = Exp(ω) R̂`, `t = Exp(ω) t̂ + ρ` (to first order the
//! same as `T = exp(δ) T̂` on SE(3) with `δ = [ω, ρ]`). The error of an estimate is
//! `ω = Log(R R̂ᵀ)`, `ρ = t − R R̂ᵀ t̂`; [`position_covariance`] gives the covariance of the
//! camera position alone.

use nalgebra::{
    Isometry3, Matrix2x3, Matrix3, Matrix6, Point2, Point3, SMatrix, Translation3, UnitQuaternion,
    Vector2, Vector3, Vector6,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::{Camera, p3p};

/// One 2D-3D match: the observed pixel, its unit bearing in the camera frame and the
/// matched world point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    pub pixel: Point2<f64>,
    pub bearing: Vector3<f64>,
    pub point: Point3<f64>,
    /// Standard deviation of the point's position per axis, metres (0: exact). A map
    /// point's error, seen from close by, outweighs the pixel noise: refinement weighs
    /// the residual by both and the covariance carries both.
    pub point_sigma_m: f64,
}

impl Correspondence {
    /// Builds the bearing from the pixel; `None` where the camera cannot undistort it.
    pub fn new(camera: &Camera, pixel: Point2<f64>, point: Point3<f64>) -> Option<Self> {
        let bearing = camera.bearing(&pixel)?.into_inner();
        Some(Self {
            pixel,
            bearing,
            point,
            point_sigma_m: 0.0,
        })
    }

    /// The same correspondence with an uncertain point.
    pub fn with_point_sigma(self, point_sigma_m: f64) -> Self {
        Self {
            point_sigma_m: if point_sigma_m.is_finite() {
                point_sigma_m.max(0.0)
            } else {
                0.0
            },
            ..self
        }
    }
}

/// RANSAC and refinement settings (missing fields take their defaults when read).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PnpParams {
    /// Inlier threshold on the reprojection error, pixels.
    pub threshold_px: f64,
    /// Probability of drawing at least one all-inlier sample, for the adaptive stop.
    pub confidence: f64,
    /// Upper bound on RANSAC samples.
    pub max_iterations: usize,
    /// Fewest inliers for an accepted pose.
    pub min_inliers: usize,
    /// Standard deviation of the pixel noise, scaling the covariance.
    pub pixel_sigma_px: f64,
    /// Levenberg-Marquardt iterations per refinement round.
    pub refine_iterations: usize,
    /// Seed of the sampler, so a query is reproducible.
    pub seed: u64,
}

impl Default for PnpParams {
    fn default() -> Self {
        Self {
            threshold_px: 2.5,
            confidence: 0.999,
            max_iterations: 500,
            min_inliers: 4,
            pixel_sigma_px: 0.5,
            refine_iterations: 15,
            seed: 0x7a3d,
        }
    }
}

/// A refined pose with its uncertainty and support.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpSolution {
    pub world_from_camera: Isometry3<f64>,
    /// See the module doc for the tangent convention.
    pub covariance: Matrix6<f64>,
    /// Indices of the inlier correspondences of the refined pose.
    pub inliers: Vec<usize>,
    /// RMS reprojection error over the inliers, pixels.
    pub rms_px: f64,
    /// RANSAC samples drawn.
    pub iterations: usize,
}

/// Why no pose was produced.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PnpError {
    #[error("{found} correspondences, at least {required} needed")]
    TooFewCorrespondences { found: usize, required: usize },
    #[error("best hypothesis has {found} inliers, at least {required} needed")]
    NoConsensus { found: usize, required: usize },
    #[error("the inliers do not constrain all six pose parameters")]
    Degenerate,
}

/// Pose of the camera from matches containing outliers.
///
/// Errors when there are fewer correspondences than `max(3, min_inliers)`, when no
/// hypothesis gathers `min_inliers`, or when the inliers leave the pose unobservable.
/// Cost: about `iterations × solutions × n` projections plus a few LM steps.
pub fn ransac(
    camera: &Camera,
    corrs: &[Correspondence],
    params: &PnpParams,
) -> Result<PnpSolution, PnpError> {
    let required = params.min_inliers.max(3);
    if corrs.len() < required {
        return Err(PnpError::TooFewCorrespondences {
            found: corrs.len(),
            required,
        });
    }
    let (camera_from_world, iterations) = best_hypothesis(camera, corrs, params)?;
    let mut world_from_camera = camera_from_world.inverse();
    let mut inliers = inlier_set(camera, corrs, &world_from_camera.inverse(), params);
    let mut result = None;
    for _ in 0..3 {
        if inliers.len() < required {
            return Err(PnpError::NoConsensus {
                found: inliers.len(),
                required,
            });
        }
        let subset: Vec<Correspondence> = inliers.iter().map(|&i| corrs[i]).collect();
        let refined = refine(camera, &subset, &world_from_camera, params)?;
        world_from_camera = refined.0;
        let next = inlier_set(camera, corrs, &world_from_camera.inverse(), params);
        let stable = next == inliers;
        result = Some(refined);
        inliers = next;
        if stable {
            break;
        }
    }
    let (world_from_camera, covariance, rms_px) = result.ok_or(PnpError::Degenerate)?;
    if inliers.len() < required {
        return Err(PnpError::NoConsensus {
            found: inliers.len(),
            required,
        });
    }
    Ok(PnpSolution {
        world_from_camera,
        covariance,
        inliers,
        rms_px,
        iterations,
    })
}

/// The MSAC-best camera_from_world over adaptively many P3P samples.
fn best_hypothesis(
    camera: &Camera,
    corrs: &[Correspondence],
    params: &PnpParams,
) -> Result<(Isometry3<f64>, usize), PnpError> {
    let n = corrs.len();
    let th2 = params.threshold_px * params.threshold_px;
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let mut best: Option<(f64, Isometry3<f64>)> = None;
    let mut best_count = 0;
    let mut needed = params.max_iterations.max(1);
    let mut it = 0;
    while it < needed {
        it += 1;
        let [a, b, c] = sample3(&mut rng, n);
        let bearings = [corrs[a].bearing, corrs[b].bearing, corrs[c].bearing];
        let points = [corrs[a].point, corrs[b].point, corrs[c].point];
        for pose in p3p::solve(&bearings, &points) {
            let bound = best.as_ref().map_or(f64::INFINITY, |(cost, _)| *cost);
            let Some((cost, count)) = msac_cost(camera, corrs, &pose, th2, bound) else {
                continue;
            };
            best = Some((cost, pose));
            best_count = count;
            let w = count as f64 / n as f64;
            needed = needed.min(adaptive_iterations(w, params.confidence));
        }
    }
    let required = params.min_inliers.max(3);
    match best {
        Some((_, pose)) if best_count >= required => Ok((pose, it)),
        _ => Err(PnpError::NoConsensus {
            found: best_count,
            required,
        }),
    }
}

/// Samples needed to draw an all-inlier triple with probability `confidence`.
fn adaptive_iterations(inlier_ratio: f64, confidence: f64) -> usize {
    let p_good = inlier_ratio.powi(3);
    if p_good >= 1.0 - 1e-12 {
        return 1;
    }
    if p_good <= 0.0 {
        return usize::MAX;
    }
    let n = (1.0 - confidence).ln() / (1.0 - p_good).ln();
    if n.is_finite() {
        n.ceil().max(1.0) as usize
    } else {
        usize::MAX
    }
}

/// Three distinct indices below `n` (n ≥ 3).
fn sample3(rng: &mut ChaCha8Rng, n: usize) -> [usize; 3] {
    let a = rng.random_range(0..n);
    let mut b = rng.random_range(0..n - 1);
    if b >= a {
        b += 1;
    }
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    let mut c = rng.random_range(0..n - 2);
    if c >= lo {
        c += 1;
    }
    if c >= hi {
        c += 1;
    }
    [a, b, c]
}

/// Squared pixel error of one correspondence under camera_from_world; `None` when the
/// point is behind the camera or outside the lens range.
#[inline]
fn squared_error(
    camera: &Camera,
    c: &Correspondence,
    cam_from_world: &Isometry3<f64>,
) -> Option<f64> {
    let p = cam_from_world * c.point;
    if p.z <= 1e-9 {
        return None;
    }
    let x = Vector2::new(p.x / p.z, p.y / p.z);
    if x.norm_squared() > camera.max_radius * camera.max_radius {
        return None;
    }
    Some((camera.project_normalized(x) - c.pixel).norm_squared())
}

/// MSAC cost (sum of errors truncated at the threshold) and inlier count; `None` as soon
/// as the cost exceeds `bound`.
fn msac_cost(
    camera: &Camera,
    corrs: &[Correspondence],
    cam_from_world: &Isometry3<f64>,
    th2: f64,
    bound: f64,
) -> Option<(f64, usize)> {
    let mut cost = 0.0;
    let mut count = 0;
    for c in corrs {
        let e2 = squared_error(camera, c, cam_from_world).unwrap_or(th2);
        if e2 < th2 {
            cost += e2;
            count += 1;
        } else {
            cost += th2;
        }
        if cost >= bound {
            return None;
        }
    }
    Some((cost, count))
}

fn inlier_set(
    camera: &Camera,
    corrs: &[Correspondence],
    cam_from_world: &Isometry3<f64>,
    params: &PnpParams,
) -> Vec<usize> {
    let th2 = params.threshold_px * params.threshold_px;
    (0..corrs.len())
        .filter(|&i| squared_error(camera, &corrs[i], cam_from_world).is_some_and(|e| e < th2))
        .collect()
}

/// Levenberg-Marquardt on the pixel reprojection errors of `corrs` (all taken as inliers)
/// from `world_from_camera`; returns the refined pose, its covariance
/// (`σ² (JᵀJ)⁻¹`, module-doc convention) and the RMS error in pixels.
///
/// Errors with [`PnpError::Degenerate`] when JᵀJ is singular (fewer than three
/// well-spread points) or a point lies behind the camera at the start.
pub fn refine(
    camera: &Camera,
    corrs: &[Correspondence],
    world_from_camera: &Isometry3<f64>,
    params: &PnpParams,
) -> Result<(Isometry3<f64>, Matrix6<f64>, f64), PnpError> {
    let mut pose = *world_from_camera;
    let sigma2 = params.pixel_sigma_px * params.pixel_sigma_px;
    let (mut h, mut g, mut cost) =
        normal_equations(camera, corrs, &pose, sigma2).ok_or(PnpError::Degenerate)?;
    let mut lambda = 1e-4;
    for _ in 0..params.refine_iterations {
        let mut damped = h;
        for i in 0..6 {
            damped[(i, i)] += lambda * h[(i, i)].max(1e-9);
        }
        let Some(step) = damped.cholesky().map(|c| c.solve(&(-g))) else {
            lambda *= 10.0;
            continue;
        };
        let candidate = apply_left(&step, &pose);
        match normal_equations(camera, corrs, &candidate, sigma2) {
            Some((h2, g2, c2)) if c2 <= cost => {
                let converged = step.norm() < 1e-12 || cost - c2 < 1e-14 * cost.max(1e-30);
                (pose, h, g, cost) = (candidate, h2, g2, c2);
                lambda = (lambda * 0.1).max(1e-12);
                if converged {
                    break;
                }
            }
            _ => lambda *= 10.0,
        }
    }
    let info = h.cholesky().ok_or(PnpError::Degenerate)?;
    let covariance = info.inverse() * sigma2;
    let rms = rms_px(camera, corrs, &pose);
    Ok((pose, covariance, rms))
}

/// Unweighted RMS reprojection error, pixels.
fn rms_px(camera: &Camera, corrs: &[Correspondence], pose: &Isometry3<f64>) -> f64 {
    let cam_from_world = pose.inverse();
    let sum: f64 = corrs
        .iter()
        .filter_map(|c| squared_error(camera, c, &cam_from_world))
        .sum();
    (sum / corrs.len().max(1) as f64).sqrt()
}

/// `(Exp(ω), ρ) · T` for `δ = [ω, ρ]`.
fn apply_left(delta: &Vector6<f64>, pose: &Isometry3<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]));
    let rho = Vector3::new(delta[3], delta[4], delta[5]);
    Isometry3::from_parts(
        Translation3::from(rot * pose.translation.vector + rho),
        rot * pose.rotation,
    )
}

/// JᵀWJ, JᵀWr and Σ rᵀWr of the pixel residuals at world_from_camera `pose`, with
/// `W = σ²_px (σ²_px I + σ²_point J_p J_pᵀ)⁻¹`: a point's error moves its pixel through
/// the projection's Jacobian `J_p` (which is minus the translation block of the pose
/// Jacobian). With exact points `W = I` and `σ²_px (JᵀWJ)⁻¹` is the plain pixel-noise
/// covariance.
fn normal_equations(
    camera: &Camera,
    corrs: &[Correspondence],
    pose: &Isometry3<f64>,
    pixel_variance: f64,
) -> Option<(Matrix6<f64>, Vector6<f64>, f64)> {
    let cam_from_world = pose.inverse();
    let r_cw = cam_from_world.rotation.to_rotation_matrix().into_inner();
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    let mut cost = 0.0;
    for c in corrs {
        let p = cam_from_world * c.point;
        if p.z <= 1e-9 {
            return None;
        }
        let (r, j) = residual_and_jacobian(camera, c, &p, &r_cw);
        if c.point_sigma_m > 0.0 {
            let j_point = j.fixed_view::<2, 3>(0, 3);
            let spread = j_point * j_point.transpose() * c.point_sigma_m.powi(2);
            let w = (nalgebra::Matrix2::identity() * pixel_variance + spread).try_inverse()?
                * pixel_variance;
            h += j.transpose() * w * j;
            g += j.transpose() * w * r;
            cost += (r.transpose() * w * r)[(0, 0)];
        } else {
            h += j.transpose() * j;
            g += j.transpose() * r;
            cost += r.norm_squared();
        }
    }
    Some((h, g, cost))
}

/// Pixel residual and its 2×6 Jacobian with respect to the left perturbation.
#[inline]
fn residual_and_jacobian(
    camera: &Camera,
    c: &Correspondence,
    p_cam: &Point3<f64>,
    r_cw: &Matrix3<f64>,
) -> (Vector2<f64>, SMatrix<f64, 2, 6>) {
    let iz = 1.0 / p_cam.z;
    let x = Vector2::new(p_cam.x * iz, p_cam.y * iz);
    let r = camera.project_normalized(x) - c.pixel;
    let k = &camera.intrinsics;
    let dist = camera.distortion.jacobian(x);
    let d_pix_d_x = Matrix2x3::new(iz, 0.0, -x.x * iz, 0.0, iz, -x.y * iz);
    let scale = nalgebra::Matrix2::new(k.fx_px, 0.0, 0.0, k.fy_px);
    let d_pix_d_pcam = scale * dist * d_pix_d_x;
    let d_rot = d_pix_d_pcam * r_cw * c.point.coords.cross_matrix();
    let d_trans = -(d_pix_d_pcam * r_cw);
    let mut j = SMatrix::<f64, 2, 6>::zeros();
    j.fixed_view_mut::<2, 3>(0, 0).copy_from(&d_rot);
    j.fixed_view_mut::<2, 3>(0, 3).copy_from(&d_trans);
    (r, j)
}

/// Error `[ω, ρ]` of an estimate against the truth in the module-doc convention.
pub fn pose_error(truth: &Isometry3<f64>, estimate: &Isometry3<f64>) -> Vector6<f64> {
    let dr = truth.rotation * estimate.rotation.inverse();
    let omega = dr.scaled_axis();
    let rho = truth.translation.vector - dr * estimate.translation.vector;
    Vector6::new(omega.x, omega.y, omega.z, rho.x, rho.y, rho.z)
}

/// Covariance of the camera position (world frame) from the pose covariance: the
/// position moves by `ρ + ω × t̂`.
pub fn position_covariance(
    world_from_camera: &Isometry3<f64>,
    covariance: &Matrix6<f64>,
) -> Matrix3<f64> {
    let t = world_from_camera.translation.vector;
    let mut j = SMatrix::<f64, 3, 6>::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-t.cross_matrix()));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    j * covariance * j.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    /// A camera 2–6 m from a cloud of points, `n` correspondences of which `outliers`
    /// have a random pixel; returns the true world_from_camera.
    fn scene(
        rng: &mut ChaCha8Rng,
        camera: &Camera,
        n: usize,
        outliers: usize,
        sigma: f64,
    ) -> (Isometry3<f64>, Vec<Correspondence>) {
        let axis = Vector3::new(rng.random(), rng.random(), rng.random::<f64>()) * 2.0
            - Vector3::repeat(1.0);
        let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * rng.random_range(0.0..3.0));
        let pos = Vector3::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            3.0,
        );
        let world_from_camera = Isometry3::from_parts(Translation3::from(pos), rot);
        let noise = Normal::new(0.0, sigma).unwrap();
        let mut corrs = Vec::with_capacity(n);
        while corrs.len() < n {
            let px = Point2::new(
                rng.random_range(0.0..f64::from(camera.intrinsics.width_px)),
                rng.random_range(0.0..f64::from(camera.intrinsics.height_px)),
            );
            let Some(ray) = camera.bearing(&px) else {
                continue;
            };
            let depth = rng.random_range(2.0..6.0) / ray.z;
            let point = world_from_camera * Point3::from(ray.into_inner() * depth);
            let observed = if corrs.len() < outliers {
                Point2::new(
                    rng.random_range(0.0..f64::from(camera.intrinsics.width_px)),
                    rng.random_range(0.0..f64::from(camera.intrinsics.height_px)),
                )
            } else {
                px + nalgebra::Vector2::new(noise.sample(rng), noise.sample(rng))
            };
            if let Some(c) = Correspondence::new(camera, observed, point) {
                corrs.push(c);
            }
        }
        (world_from_camera, corrs)
    }

    #[test]
    fn recovers_the_pose_with_half_outliers() {
        let camera = Camera::vi_sensor();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut worst = (0.0f64, 0.0f64);
        for seed in 0..50 {
            let (truth, corrs) = scene(&mut rng, &camera, 40, 20, 0.5);
            let params = PnpParams {
                seed,
                ..PnpParams::default()
            };
            let sol = ransac(&camera, &corrs, &params).expect("pose");
            let e = pose_error(&truth, &sol.world_from_camera);
            let pos_err =
                (truth.translation.vector - sol.world_from_camera.translation.vector).norm();
            let rot_err = e.fixed_rows::<3>(0).norm().to_degrees();
            assert!(pos_err < 0.02, "seed {seed}: position error {pos_err}");
            assert!(rot_err < 0.2, "seed {seed}: rotation error {rot_err}");
            assert!(sol.inliers.iter().all(|&i| i >= 20), "an outlier kept");
            assert!(sol.inliers.len() >= 18);
            worst = (worst.0.max(pos_err), worst.1.max(rot_err));
        }
        println!(
            "50% outliers, 50 seeds: worst {:.4} m, {:.4} deg",
            worst.0, worst.1
        );
    }

    /// Points known to 1 cm (0.4–1.3 px at these depths, as much as the pixel noise): with
    /// their error declared the covariance stays consistent; without it the pose is
    /// claimed several times as certain as it is.
    #[test]
    fn uncertain_points_widen_the_covariance_consistently() {
        let camera = Camera::vi_sensor();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let point_noise = Normal::new(0.0, 0.01).unwrap();
        let runs = 300;
        let (mut declared, mut ignored) = (0.0, 0.0);
        for _ in 0..runs {
            let (truth, exact) = scene(&mut rng, &camera, 12, 0, 0.5);
            let corrs: Vec<Correspondence> = exact
                .iter()
                .map(|c| {
                    let shift = Vector3::from_fn(|_, _| point_noise.sample(&mut rng));
                    Correspondence {
                        point: c.point + shift,
                        ..*c
                    }
                })
                .collect();
            let nees = |corrs: &[Correspondence]| {
                let (pose, cov, _) =
                    refine(&camera, corrs, &truth, &PnpParams::default()).expect("pose");
                let e = pose_error(&truth, &pose);
                (e.transpose() * cov.try_inverse().expect("invertible") * e)[(0, 0)]
            };
            let with_sigma: Vec<Correspondence> =
                corrs.iter().map(|c| c.with_point_sigma(0.01)).collect();
            declared += nees(&with_sigma);
            ignored += nees(&corrs);
        }
        let (declared, ignored) = (declared / runs as f64, ignored / runs as f64);
        println!("mean NEES (dof 6): points' error declared {declared:.2}, ignored {ignored:.2}");
        // 300 runs: the mean of χ²(6) has a standard deviation of 0.2.
        assert!((5.0..7.0).contains(&declared), "declared {declared}");
        assert!(
            ignored > 2.0 * declared,
            "ignored {ignored}, declared {declared}"
        );
    }

    #[test]
    fn covariance_is_consistent() {
        let camera = Camera::vi_sensor();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let runs = 400;
        let mut nees_sum = 0.0;
        for seed in 0..runs {
            let (truth, corrs) = scene(&mut rng, &camera, 25, 5, 0.5);
            let params = PnpParams {
                seed,
                ..PnpParams::default()
            };
            let sol = ransac(&camera, &corrs, &params).expect("pose");
            let e = pose_error(&truth, &sol.world_from_camera);
            let info = sol.covariance.try_inverse().expect("invertible");
            nees_sum += (e.transpose() * info * e)[(0, 0)];
        }
        let mean = nees_sum / runs as f64;
        println!("mean NEES over {runs} runs: {mean:.3} (dof 6)");
        // 400 runs: the mean of χ²(6) has a standard deviation of 0.17.
        assert!((5.0..7.0).contains(&mean), "mean NEES {mean}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let camera = Camera::vi_sensor();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (truth, corrs) = scene(&mut rng, &camera, 5, 0, 0.0);
        let cam_from_world = truth.inverse();
        let r_cw = cam_from_world.rotation.to_rotation_matrix().into_inner();
        for c in &corrs {
            let (_, j) = residual_and_jacobian(&camera, c, &(cam_from_world * c.point), &r_cw);
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = 1e-6;
                let plus = apply_left(&d, &truth).inverse() * c.point;
                let minus = apply_left(&(-d), &truth).inverse() * c.point;
                let proj =
                    |p: Point3<f64>| camera.project_normalized(Vector2::new(p.x / p.z, p.y / p.z));
                let fd = (proj(plus) - proj(minus)) / 2e-6;
                assert!(
                    (fd - j.column(k)).norm() < 1e-4 * (1.0 + fd.norm()),
                    "column {k}"
                );
            }
        }
    }

    #[test]
    fn too_few_or_inconsistent_matches_are_errors() {
        let camera = Camera::vi_sensor();
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let (_, corrs) = scene(&mut rng, &camera, 3, 0, 0.0);
        assert!(matches!(
            ransac(&camera, &corrs, &PnpParams::default()),
            Err(PnpError::TooFewCorrespondences { .. })
        ));
        let (_, junk) = scene(&mut rng, &camera, 30, 30, 0.0);
        assert!(matches!(
            ransac(
                &camera,
                &junk,
                &PnpParams {
                    min_inliers: 10,
                    ..PnpParams::default()
                }
            ),
            Err(PnpError::NoConsensus { .. })
        ));
    }
}
