//! Multi-view triangulation of one feature track: a linear midpoint start, Gauss-Newton
//! (Levenberg-damped) refinement on the reprojection error through the distorted camera,
//! rejection of outlier views, and checks on depth, parallax and residual that decide
//! whether the point is well enough constrained to become a landmark.

use nalgebra::{Isometry3, Matrix2x3, Matrix3, Point2, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use vision::{Camera, Descriptor};

/// Thresholds of [`triangulate`]; the defaults suit the VI-sensor camera with
/// sub-pixel keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TriangulateConfig {
    /// Views a track needs before a landmark is attempted (two is possible but lets
    /// single mismatches through unchecked).
    pub min_views: usize,
    /// Smallest angle between two inlier rays at the point: below it depth is
    /// unobservable.
    pub min_parallax_deg: f64,
    /// Largest reprojection error of an inlier view.
    pub max_reprojection_px: f64,
    /// Keypoint noise the covariance is scaled with.
    pub pixel_sigma_px: f64,
    /// Nearest the point may be to any inlier camera along its axis.
    pub min_depth_m: f64,
    pub max_iterations: usize,
}

impl Default for TriangulateConfig {
    fn default() -> Self {
        Self {
            min_views: 3,
            min_parallax_deg: 3.0,
            max_reprojection_px: 3.0,
            pixel_sigma_px: 1.0,
            min_depth_m: 0.2,
            max_iterations: 15,
        }
    }
}

/// One observation of the point: the camera pose in the frame the point is wanted in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub frame_from_camera: Isometry3<f64>,
    pub pixel: Point2<f64>,
}

/// A triangulated point with what was learnt about it.
#[derive(Debug, Clone, PartialEq)]
pub struct Triangulated {
    pub position: Point3<f64>,
    /// Position covariance, σ² (JᵀJ)⁻¹ of the refinement (m²).
    pub covariance: Matrix3<f64>,
    /// Indices into the views that agree with the point.
    pub inliers: Vec<usize>,
    pub rms_px: f64,
    pub parallax_deg: f64,
}

/// Why a track did not become a landmark.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TriangulationFailure {
    #[error("fewer than the required views agree")]
    TooFewViews,
    #[error("rays too close to parallel ({0:.2}°)")]
    LowParallax(f64),
    #[error("point behind or too near a camera")]
    BadDepth,
    #[error("rays do not intersect (singular system)")]
    Degenerate,
}

/// Triangulates from scratch: midpoint of all rays, then refinement with outlier
/// removal. Views whose pixel cannot be undistorted count as outliers.
pub fn triangulate(
    camera: &Camera,
    views: &[View],
    config: &TriangulateConfig,
) -> Result<Triangulated, TriangulationFailure> {
    let rays: Vec<(usize, Point3<f64>, Vector3<f64>)> = views
        .iter()
        .enumerate()
        .filter_map(|(i, v)| {
            let b = camera.bearing(&v.pixel)?;
            Some((
                i,
                Point3::from(v.frame_from_camera.translation.vector),
                v.frame_from_camera.rotation * b.into_inner(),
            ))
        })
        .collect();
    if rays.len() < config.min_views.max(2) {
        return Err(TriangulationFailure::TooFewViews);
    }
    let start = midpoint(rays.iter().map(|(_, o, d)| (o, d)))?;
    let candidates: Vec<usize> = rays.iter().map(|(i, _, _)| *i).collect();
    refine_subset(camera, views, candidates, start, config)
}

/// Refines a known position (a landmark that gained views, or one moved by a merge)
/// over all views, with the same outlier removal and checks as [`triangulate`].
pub fn refine(
    camera: &Camera,
    views: &[View],
    initial: Point3<f64>,
    config: &TriangulateConfig,
) -> Result<Triangulated, TriangulationFailure> {
    refine_subset(camera, views, (0..views.len()).collect(), initial, config)
}

fn refine_subset(
    camera: &Camera,
    views: &[View],
    mut inliers: Vec<usize>,
    start: Point3<f64>,
    config: &TriangulateConfig,
) -> Result<Triangulated, TriangulationFailure> {
    let min_views = config.min_views.max(2);
    let mut position = start;
    loop {
        if inliers.len() < min_views {
            return Err(TriangulationFailure::TooFewViews);
        }
        let subset: Vec<View> = inliers.iter().map(|&i| views[i]).collect();
        position = gauss_newton(camera, &subset, position, config.max_iterations)
            .ok_or(TriangulationFailure::Degenerate)?;
        let errors: Vec<f64> = subset
            .iter()
            .map(|v| reprojection_error(camera, v, &position).unwrap_or(f64::INFINITY))
            .collect();
        let (worst, worst_err) = errors
            .iter()
            .copied()
            .enumerate()
            .fold((0, 0.0), |acc, (i, e)| if e > acc.1 { (i, e) } else { acc });
        if worst_err <= config.max_reprojection_px {
            return finish(camera, &subset, inliers, position, &errors, config);
        }
        inliers.remove(worst);
    }
}

fn finish(
    camera: &Camera,
    subset: &[View],
    inliers: Vec<usize>,
    position: Point3<f64>,
    errors: &[f64],
    config: &TriangulateConfig,
) -> Result<Triangulated, TriangulationFailure> {
    let depth_ok = subset
        .iter()
        .all(|v| (v.frame_from_camera.inverse_transform_point(&position)).z >= config.min_depth_m);
    if !depth_ok {
        return Err(TriangulationFailure::BadDepth);
    }
    let parallax_deg = max_parallax(subset, &position).to_degrees();
    if parallax_deg < config.min_parallax_deg {
        return Err(TriangulationFailure::LowParallax(parallax_deg));
    }
    let (h, _) = normal_equations(camera, subset, &position);
    let covariance =
        h.try_inverse().ok_or(TriangulationFailure::Degenerate)? * config.pixel_sigma_px.powi(2);
    let rms_px = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    Ok(Triangulated {
        position,
        covariance,
        inliers,
        rms_px,
        parallax_deg,
    })
}

/// Position covariance σ² (JᵀJ)⁻¹ of a point seen in `views` with the poses held.
pub fn covariance(
    camera: &Camera,
    views: &[View],
    point: &Point3<f64>,
    pixel_sigma_px: f64,
) -> Option<Matrix3<f64>> {
    let (h, _) = normal_equations(camera, views, point);
    Some(h.try_inverse()? * pixel_sigma_px.powi(2))
}

/// Least-squares point nearest to all rays (origin, direction).
fn midpoint<'a>(
    rays: impl Iterator<Item = (&'a Point3<f64>, &'a Vector3<f64>)>,
) -> Result<Point3<f64>, TriangulationFailure> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (o, d) in rays {
        let d = d.normalize();
        let p = Matrix3::identity() - d * d.transpose();
        a += p;
        b += p * o.coords;
    }
    let x = a.lu().solve(&b).ok_or(TriangulationFailure::Degenerate)?;
    Ok(Point3::from(x))
}

/// Pixel error of the point in one view; `None` behind the camera.
pub fn reprojection_error(camera: &Camera, view: &View, point: &Point3<f64>) -> Option<f64> {
    residual(camera, view, point).map(|(r, _)| r.norm())
}

/// Residual (projection − pixel) and its Jacobian with respect to the point.
fn residual(
    camera: &Camera,
    view: &View,
    point: &Point3<f64>,
) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
    let p = view.frame_from_camera.inverse_transform_point(point);
    if p.z <= 1e-6 {
        return None;
    }
    let x = Vector2::new(p.x / p.z, p.y / p.z);
    let r = camera.project_normalized(x) - view.pixel;
    let k = &camera.intrinsics;
    let jd = camera.distortion.jacobian(x);
    let jk = nalgebra::Matrix2::new(k.fx_px, 0.0, 0.0, k.fy_px) * jd;
    let iz = 1.0 / p.z;
    let jp = Matrix2x3::new(iz, 0.0, -x.x * iz, 0.0, iz, -x.y * iz);
    let rot = view.frame_from_camera.rotation.to_rotation_matrix();
    Some((r, jk * jp * rot.matrix().transpose()))
}

/// JᵀJ and the cost ½Σ|r|² at a point.
fn normal_equations(camera: &Camera, views: &[View], point: &Point3<f64>) -> (Matrix3<f64>, f64) {
    let (h, _, cost) = cost_and_step(camera, views, point);
    (h, cost)
}

/// JᵀJ, Jᵀr and cost; views behind the camera add a large cost so a step that crosses
/// a camera plane is refused.
fn cost_and_step(
    camera: &Camera,
    views: &[View],
    point: &Point3<f64>,
) -> (Matrix3<f64>, Vector3<f64>, f64) {
    let mut h = Matrix3::zeros();
    let mut g = Vector3::zeros();
    let mut cost = 0.0;
    for v in views {
        match residual(camera, v, point) {
            Some((r, j)) => {
                h += j.transpose() * j;
                g += j.transpose() * r;
                cost += 0.5 * r.norm_squared();
            }
            None => cost += 1e12,
        }
    }
    (h, g, cost)
}

/// Levenberg-Marquardt on the point alone.
fn gauss_newton(
    camera: &Camera,
    views: &[View],
    start: Point3<f64>,
    iterations: usize,
) -> Option<Point3<f64>> {
    let mut x = start;
    let mut lambda = 1e-4;
    let (mut h, mut g, mut cost) = cost_and_step(camera, views, &x);
    for _ in 0..iterations {
        let damped = h + Matrix3::from_diagonal(&h.diagonal()) * lambda;
        let step = damped.cholesky()?.solve(&(-g));
        let candidate = x + step;
        let (_, new_cost) = normal_equations(camera, views, &candidate);
        if new_cost < cost {
            x = candidate;
            (h, g, cost) = cost_and_step(camera, views, &x);
            lambda = (lambda * 0.3).max(1e-9);
            if step.norm() < 1e-9 * (1.0 + x.coords.norm()) {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e6 {
                break;
            }
        }
    }
    x.coords.iter().all(|c| c.is_finite()).then_some(x)
}

/// Largest angle between two views' rays at the point (radians).
fn max_parallax(views: &[View], point: &Point3<f64>) -> f64 {
    let dirs: Vec<Vector3<f64>> = views
        .iter()
        .map(|v| (v.frame_from_camera.translation.vector - point.coords).normalize())
        .collect();
    // The extreme pair always involves a ray far from the mean direction, so comparing
    // everything with the few most extreme rays is exact enough and linear.
    let mean = dirs.iter().sum::<Vector3<f64>>().normalize();
    let mut order: Vec<usize> = (0..dirs.len()).collect();
    order.sort_by(|&a, &b| dirs[a].dot(&mean).total_cmp(&dirs[b].dot(&mean)));
    let mut best: f64 = 0.0;
    for &i in order.iter().take(4) {
        for d in &dirs {
            best = best.max(dirs[i].dot(d).clamp(-1.0, 1.0).acos());
        }
    }
    best
}

/// The descriptor with the smallest summed Hamming distance to the others: a real
/// observation that represents the set, robust to a few outlying appearances. Large sets
/// are compared against an even subsample to stay cheap.
pub fn medoid<'a>(descriptors: impl IntoIterator<Item = &'a Descriptor>) -> Option<Descriptor> {
    let all: Vec<&Descriptor> = descriptors.into_iter().collect();
    let stride = all.len().div_ceil(32).max(1);
    let sample: Vec<&Descriptor> = all.iter().step_by(stride).copied().collect();
    sample
        .iter()
        .min_by_key(|d| sample.iter().map(|o| d.hamming(o)).sum::<u32>())
        .map(|d| **d)
}
