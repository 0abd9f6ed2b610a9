//! The bundle adjustment problem: poses, points, observations and relative-pose priors.

use nalgebra::{Isometry3, Matrix6, Point2, Point3, Vector2};
use thiserror::Error;

use crate::projection::Projection;

/// Index of a pose in its [`Problem`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PoseId(pub usize);

/// Index of a point in its [`Problem`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PointId(pub usize);

/// Inputs the solver cannot use.
#[derive(Debug, Error, PartialEq)]
pub enum ProblemError {
    #[error("pose {0} is not in the problem")]
    UnknownPose(usize),
    #[error("point {0} is not in the problem")]
    UnknownPoint(usize),
    #[error("observation sigma must be finite and positive, got {0}")]
    BadSigma(f64),
    #[error("observed pixel is not finite")]
    NonFinitePixel,
    #[error("inverse depth must be finite and positive with a positive sigma, got {0} ± {1}")]
    BadInverseDepth(f64, f64),
    #[error("prior information matrix must be symmetric positive definite")]
    BadInformation,
    #[error("a relative-pose prior needs two different poses, got {0} twice")]
    SamePose(usize),
}

/// A pose with the camera that images from it (intrinsics refined per pose when the
/// model has any).
#[derive(Debug, Clone)]
pub(crate) struct PoseBlock<C> {
    pub camera_from_world: Isometry3<f64>,
    pub camera: C,
    pub fixed: bool,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct Observation {
    pub pose: usize,
    pub point: usize,
    pub pixel: Vector2<f64>,
    pub inv_sigma: f64,
    pub inverse_depth: Option<InverseDepthResidual>,
}

/// A measured inverse depth `1/z` of the point in the observing camera (stereo
/// disparity over `f·b`), whitened by its standard deviation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct InverseDepthResidual {
    pub per_m: f64,
    pub inv_sigma_m: f64,
}

impl InverseDepthResidual {
    /// `(1/z − measured)/σ` for a point at depth `z` in the observing camera.
    #[inline]
    pub fn whitened(&self, z: f64) -> f64 {
        (1.0 / z - self.per_m) * self.inv_sigma_m
    }
}

/// Odometry prior on `a_from_b = T_a T_b^-1` (both `camera_from_world`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RelativePrior {
    pub a: usize,
    pub b: usize,
    pub a_from_b: Isometry3<f64>,
    pub information: Matrix6<f64>,
}

/// Prior on a pose in the world frame: `world_from_camera` rotation error
/// `Log(R_wc R_prior⁻¹)` (world axes) and camera-centre error, with an information
/// matrix that may leave directions free (e.g. a gravity prior holds roll and pitch only).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PosePrior {
    pub pose: usize,
    pub world_from_camera: Isometry3<f64>,
    pub information: Matrix6<f64>,
}

/// A sparse bundle adjustment problem over camera model `C`.
///
/// Poses are `camera_from_world`. Relative-pose priors use the tangent ordering
/// (rotation, translation) for their information matrix.
#[derive(Debug, Clone)]
pub struct Problem<C: Projection> {
    pub(crate) default_camera: C,
    pub(crate) poses: Vec<PoseBlock<C>>,
    pub(crate) points: Vec<Point3<f64>>,
    pub(crate) observations: Vec<Observation>,
    pub(crate) priors: Vec<RelativePrior>,
    pub(crate) pose_priors: Vec<PosePrior>,
}

impl<C: Projection> Problem<C> {
    /// An empty problem whose poses image through `camera` unless given their own.
    pub fn new(camera: C) -> Self {
        Self {
            default_camera: camera,
            poses: Vec::new(),
            points: Vec::new(),
            observations: Vec::new(),
            priors: Vec::new(),
            pose_priors: Vec::new(),
        }
    }

    /// Adds a `camera_from_world` pose seen through the default camera; a fixed pose is
    /// held (e.g. the first keyframe, to fix the gauge).
    pub fn add_pose(&mut self, camera_from_world: Isometry3<f64>, fixed: bool) -> PoseId {
        let camera = self.default_camera.clone();
        self.add_pose_with_camera(camera_from_world, camera, fixed)
    }

    /// Adds a pose with its own camera (BAL: per-image focal length and distortion).
    pub fn add_pose_with_camera(
        &mut self,
        camera_from_world: Isometry3<f64>,
        camera: C,
        fixed: bool,
    ) -> PoseId {
        self.poses.push(PoseBlock {
            camera_from_world,
            camera,
            fixed,
        });
        PoseId(self.poses.len() - 1)
    }

    /// Adds a world point.
    pub fn add_point(&mut self, point: Point3<f64>) -> PointId {
        self.points.push(point);
        PointId(self.points.len() - 1)
    }

    /// Adds the observation of `point` at `pixel` from `pose`, with isotropic pixel noise
    /// `sigma_px`.
    pub fn add_observation(
        &mut self,
        pose: PoseId,
        point: PointId,
        pixel: Point2<f64>,
        sigma_px: f64,
    ) -> Result<(), ProblemError> {
        self.push_observation(pose, point, pixel, sigma_px, None)
    }

    /// Adds a stereo observation: the pixel as [`Problem::add_observation`] and the
    /// point's inverse depth in the camera (`1/z`, 1/m) with standard deviation
    /// `sigma_per_m`. A calibrated baseline makes depth metric, so these residuals hold
    /// the map's scale where the odometry priors alone let it drift.
    pub fn add_stereo_observation(
        &mut self,
        pose: PoseId,
        point: PointId,
        pixel: Point2<f64>,
        sigma_px: f64,
        inverse_depth_per_m: f64,
        sigma_per_m: f64,
    ) -> Result<(), ProblemError> {
        let usable = inverse_depth_per_m.is_finite()
            && inverse_depth_per_m > 0.0
            && sigma_per_m.is_finite()
            && sigma_per_m > 0.0;
        if !usable {
            return Err(ProblemError::BadInverseDepth(
                inverse_depth_per_m,
                sigma_per_m,
            ));
        }
        let depth = InverseDepthResidual {
            per_m: inverse_depth_per_m,
            inv_sigma_m: 1.0 / sigma_per_m,
        };
        self.push_observation(pose, point, pixel, sigma_px, Some(depth))
    }

    fn push_observation(
        &mut self,
        pose: PoseId,
        point: PointId,
        pixel: Point2<f64>,
        sigma_px: f64,
        inverse_depth: Option<InverseDepthResidual>,
    ) -> Result<(), ProblemError> {
        self.check_pose(pose)?;
        if point.0 >= self.points.len() {
            return Err(ProblemError::UnknownPoint(point.0));
        }
        if !(sigma_px.is_finite() && sigma_px > 0.0) {
            return Err(ProblemError::BadSigma(sigma_px));
        }
        if !(pixel.x.is_finite() && pixel.y.is_finite()) {
            return Err(ProblemError::NonFinitePixel);
        }
        self.observations.push(Observation {
            pose: pose.0,
            point: point.0,
            pixel: pixel.coords,
            inv_sigma: 1.0 / sigma_px,
            inverse_depth,
        });
        Ok(())
    }

    /// Adds a prior that `a_from_b` (maps frame-b coordinates to frame a) is measured
    /// with `information` (inverse covariance, rotation first then translation), as
    /// odometry gives between consecutive keyframes.
    pub fn add_relative_pose_prior(
        &mut self,
        a: PoseId,
        b: PoseId,
        a_from_b: Isometry3<f64>,
        information: Matrix6<f64>,
    ) -> Result<(), ProblemError> {
        self.check_pose(a)?;
        self.check_pose(b)?;
        if a == b {
            return Err(ProblemError::SamePose(a.0));
        }
        let symmetric =
            (information - information.transpose()).abs().max() <= 1e-9 * information.abs().max();
        if !symmetric || information.cholesky().is_none() {
            return Err(ProblemError::BadInformation);
        }
        self.priors.push(RelativePrior {
            a: a.0,
            b: b.0,
            a_from_b,
            information,
        });
        Ok(())
    }

    /// Adds a prior on where a pose is in the world: `information` (rotation about the
    /// world axes first, then the camera centre in world coordinates) must be symmetric
    /// positive semi-definite, so a gravity prior can hold roll and pitch and leave yaw and
    /// position free, and a gauge prior can hold position and yaw tightly.
    pub fn add_pose_prior(
        &mut self,
        pose: PoseId,
        world_from_camera: Isometry3<f64>,
        information: Matrix6<f64>,
    ) -> Result<(), ProblemError> {
        self.check_pose(pose)?;
        let scale = information.abs().max();
        let symmetric = (information - information.transpose()).abs().max() <= 1e-9 * scale;
        let semi_definite = information.iter().all(|x| x.is_finite())
            && scale > 0.0
            && (information + Matrix6::identity() * (1e-9 * scale))
                .cholesky()
                .is_some();
        if !symmetric || !semi_definite {
            return Err(ProblemError::BadInformation);
        }
        self.pose_priors.push(PosePrior {
            pose: pose.0,
            world_from_camera,
            information,
        });
        Ok(())
    }

    /// Holds or releases a pose.
    pub fn set_pose_fixed(&mut self, pose: PoseId, fixed: bool) -> Result<(), ProblemError> {
        self.check_pose(pose)?;
        self.poses[pose.0].fixed = fixed;
        Ok(())
    }

    /// Current (after [`Problem::solve`], optimized) `camera_from_world` of a pose.
    pub fn pose(&self, pose: PoseId) -> Option<Isometry3<f64>> {
        self.poses.get(pose.0).map(|p| p.camera_from_world)
    }

    /// Current camera (with refined intrinsics, if the model has any) of a pose.
    pub fn camera(&self, pose: PoseId) -> Option<&C> {
        self.poses.get(pose.0).map(|p| &p.camera)
    }

    /// Current position of a point.
    pub fn point(&self, point: PointId) -> Option<Point3<f64>> {
        self.points.get(point.0).copied()
    }

    pub fn num_poses(&self) -> usize {
        self.poses.len()
    }

    pub fn num_points(&self) -> usize {
        self.points.len()
    }

    pub fn num_observations(&self) -> usize {
        self.observations.len()
    }

    /// Reprojection error in pixels of every observation in insertion order (`None`
    /// where the point cannot be imaged), for outlier rejection after a solve.
    pub fn reprojection_errors_px(&self) -> Vec<Option<f64>> {
        self.observations
            .iter()
            .map(|o| {
                let pose = &self.poses[o.pose];
                let p = pose.camera_from_world * self.points[o.point];
                pose.camera
                    .project(&p.coords)
                    .map(|px| (px - o.pixel).norm())
            })
            .collect()
    }

    /// Plain (non-robust) RMS reprojection error in pixels over the observations that
    /// can be imaged.
    pub fn rms_px(&self) -> f64 {
        let (sum, n) = self
            .reprojection_errors_px()
            .into_iter()
            .flatten()
            .fold((0.0, 0usize), |(s, n), e| (s + e * e, n + 1));
        if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
    }

    fn check_pose(&self, pose: PoseId) -> Result<(), ProblemError> {
        if pose.0 < self.poses.len() {
            Ok(())
        } else {
            Err(ProblemError::UnknownPose(pose.0))
        }
    }
}
