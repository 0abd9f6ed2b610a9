//! Loose coupling of map poses: the odometry→map transform `b = (t, ψ)` (both frames are
//! gravity aligned) as its own small filter next to the EKF.
//!
//! A map pose updates `b` only — a Schmidt "consider" update that treats the odometry
//! states as known parameters — so it can never move the control-frame pose. `b` maps
//! the *estimated* odometry pose onto the map, so it absorbs the odometry's drift: its
//! random walk is a base walk plus the growth, since the previous map pose, of the
//! odometry's own x, y, z, yaw covariance. The observable tilt error of the odometry pose
//! is added to the measurement noise. Adding the whole odometry covariance there instead
//! would count the drift twice and make the gain fade as the drift grows.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Matrix6, SMatrix, Translation3, UnitQuaternion, Vector3, Vector4,
    Vector6,
};
use serde::{Deserialize, Serialize};

use crate::ekf::OdomPose;

/// Random walk of the alignment and the outlier handling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapAlignmentParams {
    /// m/√s.
    pub translation_walk: f64,
    /// rad/√s.
    pub yaw_walk: f64,
    /// Chi-square gate (6 dof) on a map pose's innovation; 99.9 % is 22.46.
    pub gate_chi2: f64,
    /// Chi-square gate (4 dof) for rejected poses to agree with each other; 99.9 %: 18.47.
    pub hypothesis_gate_chi2: f64,
    /// This many consecutive rejected poses that agree with each other replace the
    /// transform: the map itself moved (a merge, a bundle adjustment), not an outlier.
    pub relocalize_after: usize,
}

impl Default for MapAlignmentParams {
    fn default() -> Self {
        Self {
            translation_walk: 0.005,
            yaw_walk: 0.0005,
            gate_chi2: 22.46,
            hypothesis_gate_chi2: 18.47,
            relocalize_after: 5,
        }
    }
}

/// One external pose of the body in the map frame. `covariance` is over (position,
/// rotation vector), both in the map frame, the rotation error applied on the left.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapPose {
    pub time_s: f64,
    pub map_from_body: Isometry3<f64>,
    pub covariance: Matrix6<f64>,
}

/// What became of one map pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum MapUpdateOutcome {
    /// The first pose sets the transform (no prior on where the walker is).
    Initialized,
    Accepted {
        mahalanobis2: f64,
    },
    /// Outside the gate: left out, kept as evidence that the map moved.
    Rejected {
        mahalanobis2: f64,
    },
    /// Enough consistent rejected poses replaced the transform.
    Relocalized {
        mahalanobis2: f64,
    },
}

/// Counts of outcomes, for the mission report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MapAlignmentStats {
    pub accepted: usize,
    pub rejected: usize,
    pub relocalizations: usize,
    pub last_mahalanobis2: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MapAlignmentError {
    #[error("non-finite map pose at t = {0} s")]
    NonFinite(f64),
    #[error("map pose covariance at t = {0} s is not positive definite")]
    BadCovariance(f64),
}

#[derive(Debug, Clone, Copy)]
struct Gaussian4 {
    mean: Vector4<f64>,
    cov: Matrix4<f64>,
}

/// The odometry→map transform filter.
#[derive(Debug, Clone)]
pub struct MapAlignment {
    params: MapAlignmentParams,
    estimate: Option<Gaussian4>,
    hypothesis: Option<(Gaussian4, usize)>,
    last_time_s: f64,
    last_drift: Matrix4<f64>,
    stats: MapAlignmentStats,
}

fn rot_z(yaw: f64) -> Matrix3<f64> {
    *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix()
}

fn wrap(angle: f64) -> f64 {
    (angle + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// (x, y, z, yaw) covariance of the odometry pose as the transform sees it: a yaw error
/// rotates about the odometry origin, so it moves the body by `e_z × p`.
fn drift_covariance(odom: &OdomPose) -> Matrix4<f64> {
    let m = drift_jacobian(&odom.odom_from_body.translation.vector);
    m * odom.covariance * m.transpose()
}

fn drift_jacobian(p: &Vector3<f64>) -> SMatrix<f64, 4, 6> {
    let mut m = SMatrix::<f64, 4, 6>::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).fill_diagonal(1.0);
    let lever = Vector3::z().cross(p);
    m.fixed_view_mut::<3, 1>(0, 5).copy_from(&-lever);
    m[(3, 5)] = 1.0;
    m
}

/// The positive part of a symmetric matrix (negative eigenvalues set to zero).
fn positive_part(m: &Matrix4<f64>) -> Matrix4<f64> {
    let eig = ((m + m.transpose()) * 0.5).symmetric_eigen();
    let d = eig.eigenvalues.map(|x| x.max(0.0));
    eig.eigenvectors * Matrix4::from_diagonal(&d) * eig.eigenvectors.transpose()
}

impl MapAlignment {
    pub fn new(params: MapAlignmentParams) -> Self {
        Self {
            params,
            estimate: None,
            hypothesis: None,
            last_time_s: f64::NEG_INFINITY,
            last_drift: Matrix4::zeros(),
            stats: MapAlignmentStats::default(),
        }
    }

    pub fn stats(&self) -> MapAlignmentStats {
        self.stats
    }

    /// (x, y, z, yaw) of `map_from_odom` and its covariance, once a map pose arrived.
    pub fn transform(&self) -> Option<(Vector4<f64>, Matrix4<f64>)> {
        self.estimate.map(|g| (g.mean, g.cov))
    }

    pub fn map_from_odom(&self) -> Option<Isometry3<f64>> {
        self.estimate.map(|g| to_isometry(&g.mean))
    }

    /// The planning-frame body pose and its covariance over (position, rotation vector) in
    /// the map frame: the transform's uncertainty plus the odometry's tilt (its drift is
    /// already inside the transform's uncertainty).
    pub fn map_from_body(&self, odom: &OdomPose) -> Option<(Isometry3<f64>, Matrix6<f64>)> {
        let g = self.estimate?;
        let pose = to_isometry(&g.mean) * odom.odom_from_body;
        let h = self.jacobian(&g.mean, &odom.odom_from_body.translation.vector);
        let cov = h * g.cov * h.transpose() + tilt_noise(&g.mean, odom);
        Some((pose, cov))
    }

    /// Fuses one map pose taken at `odom.time_s` (the caller pairs it with the odometry pose
    /// of the same instant). Never touches the odometry.
    pub fn update(
        &mut self,
        meas: &MapPose,
        odom: &OdomPose,
    ) -> Result<MapUpdateOutcome, MapAlignmentError> {
        let finite = meas.time_s.is_finite()
            && meas
                .map_from_body
                .translation
                .vector
                .iter()
                .all(|x| x.is_finite())
            && meas
                .map_from_body
                .rotation
                .coords
                .iter()
                .all(|x| x.is_finite())
            && meas.covariance.iter().all(|x| x.is_finite());
        if !finite {
            return Err(MapAlignmentError::NonFinite(meas.time_s));
        }
        let drift = drift_covariance(odom);
        self.predict(meas.time_s, &drift);
        let Some(est) = self.estimate else {
            let implied = self.implied(meas, odom)?;
            self.estimate = Some(implied);
            self.stats.accepted += 1;
            return Ok(MapUpdateOutcome::Initialized);
        };
        let noise = meas.covariance + tilt_noise(&est.mean, odom);
        let p_body = odom.odom_from_body.translation.vector;
        let residual = residual(&est.mean, meas, odom);
        let h = self.jacobian(&est.mean, &p_body);
        let s = h * est.cov * h.transpose() + noise;
        let ch = s
            .cholesky()
            .ok_or(MapAlignmentError::BadCovariance(meas.time_s))?;
        let d2 = residual.dot(&ch.solve(&residual));
        self.stats.last_mahalanobis2 = d2;
        if d2 <= self.params.gate_chi2 {
            let k = est.cov * h.transpose() * ch.inverse();
            let ikh = Matrix4::identity() - k * h;
            let mut mean = est.mean + k * residual;
            mean[3] = wrap(mean[3]);
            let cov = ikh * est.cov * ikh.transpose() + k * noise * k.transpose();
            self.estimate = Some(Gaussian4 {
                mean,
                cov: (cov + cov.transpose()) * 0.5,
            });
            self.hypothesis = None;
            self.stats.accepted += 1;
            return Ok(MapUpdateOutcome::Accepted { mahalanobis2: d2 });
        }
        self.stats.rejected += 1;
        tracing::debug!(d2, t = meas.time_s, "map pose outside the gate");
        if self.grow_hypothesis(meas, odom)? {
            self.stats.relocalizations += 1;
            tracing::info!(
                t = meas.time_s,
                "map moved: odometry→map transform replaced"
            );
            return Ok(MapUpdateOutcome::Relocalized { mahalanobis2: d2 });
        }
        Ok(MapUpdateOutcome::Rejected { mahalanobis2: d2 })
    }

    fn predict(&mut self, time_s: f64, drift: &Matrix4<f64>) {
        let dt = (time_s - self.last_time_s).max(0.0);
        let mut q = Matrix4::zeros();
        if dt.is_finite() {
            let yaw = self.estimate.map_or(0.0, |g| g.mean[3]);
            let mut d = Matrix4::identity();
            d.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot_z(yaw));
            q = d * positive_part(&(drift - self.last_drift)) * d.transpose();
            let (wt, wy) = (self.params.translation_walk, self.params.yaw_walk);
            q += Matrix4::from_diagonal(&Vector4::new(wt * wt, wt * wt, wt * wt, wy * wy)) * dt;
        }
        if let Some(g) = self.estimate.as_mut() {
            g.cov += q;
        }
        if let Some((h, _)) = self.hypothesis.as_mut() {
            h.cov += q;
        }
        self.last_time_s = time_s;
        self.last_drift = *drift;
    }

    /// Rejected poses that agree accumulate; returns true when they replaced the estimate.
    fn grow_hypothesis(
        &mut self,
        meas: &MapPose,
        odom: &OdomPose,
    ) -> Result<bool, MapAlignmentError> {
        let implied = self.implied(meas, odom)?;
        let next = match self.hypothesis {
            Some((h, count)) => {
                match fuse_if_consistent(&h, &implied, self.params.hypothesis_gate_chi2) {
                    Some(fused) => (fused, count + 1),
                    None => (implied, 1),
                }
            }
            None => (implied, 1),
        };
        if next.1 >= self.params.relocalize_after {
            self.estimate = Some(next.0);
            self.hypothesis = None;
            return Ok(true);
        }
        self.hypothesis = Some(next);
        Ok(false)
    }

    /// The transform one map pose implies on its own, with its covariance.
    fn implied(&self, meas: &MapPose, odom: &OdomPose) -> Result<Gaussian4, MapAlignmentError> {
        let rel = meas.map_from_body.rotation * odom.odom_from_body.rotation.inverse();
        let m = rel.to_rotation_matrix();
        let yaw = m[(1, 0)].atan2(m[(0, 0)]);
        let p_o = odom.odom_from_body.translation.vector;
        let t = meas.map_from_body.translation.vector - rot_z(yaw) * p_o;
        let mean = Vector4::new(t.x, t.y, t.z, yaw);
        let noise = meas.covariance + tilt_noise(&mean, odom);
        let mut j = SMatrix::<f64, 4, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).fill_diagonal(1.0);
        let lever = Vector3::z().cross(&(rot_z(yaw) * p_o));
        j.fixed_view_mut::<3, 1>(0, 5).copy_from(&-lever);
        j[(3, 5)] = 1.0;
        let cov = j * noise * j.transpose();
        if cov.cholesky().is_none() {
            return Err(MapAlignmentError::BadCovariance(meas.time_s));
        }
        Ok(Gaussian4 { mean, cov })
    }

    /// Jacobian of the predicted map pose (position, rotation) with respect to (t, ψ).
    fn jacobian(&self, b: &Vector4<f64>, p_body: &Vector3<f64>) -> SMatrix<f64, 6, 4> {
        let mut h = SMatrix::<f64, 6, 4>::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).fill_diagonal(1.0);
        let lever = Vector3::z().cross(&(rot_z(b[3]) * p_body));
        h.fixed_view_mut::<3, 1>(0, 3).copy_from(&lever);
        h[(5, 3)] = 1.0;
        h
    }
}

fn to_isometry(b: &Vector4<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(b[0], b[1], b[2]),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), b[3]),
    )
}

/// Map pose minus prediction: position difference and left rotation vector.
fn residual(b: &Vector4<f64>, meas: &MapPose, odom: &OdomPose) -> Vector6<f64> {
    let pred = to_isometry(b) * odom.odom_from_body;
    let dp = meas.map_from_body.translation.vector - pred.translation.vector;
    let dr = (meas.map_from_body.rotation * pred.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// The odometry's roll/pitch uncertainty seen in the map frame (rotation block only).
fn tilt_noise(b: &Vector4<f64>, odom: &OdomPose) -> Matrix6<f64> {
    let mut tilt = odom.covariance.fixed_view::<3, 3>(3, 3).into_owned();
    tilt.row_mut(2).fill(0.0);
    tilt.column_mut(2).fill(0.0);
    let r = rot_z(b[3]);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(r * tilt * r.transpose()));
    out
}

fn fuse_if_consistent(a: &Gaussian4, b: &Gaussian4, gate: f64) -> Option<Gaussian4> {
    let mut d = b.mean - a.mean;
    d[3] = wrap(d[3]);
    let s = (a.cov + b.cov).cholesky()?;
    if d.dot(&s.solve(&d)) > gate {
        return None;
    }
    let k = a.cov * s.inverse();
    let mut mean = a.mean + k * d;
    mean[3] = wrap(mean[3]);
    let cov = (Matrix4::identity() - k) * a.cov;
    Some(Gaussian4 {
        mean,
        cov: (cov + cov.transpose()) * 0.5,
    })
}
