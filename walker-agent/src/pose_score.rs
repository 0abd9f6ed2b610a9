//! Grades the walker's pose estimates against the simulator's ground truth. The map
//! frame is the drone's odometry frame, which starts at the drone's true take-off pose,
//! i.e. the world frame, so estimates compare with truth without an alignment.

use nalgebra::{Isometry3, Vector3};

use crate::estimator::LocalizationRecord;
use crate::pose::PoseEstimate;
use crate::report::{EstimationSummary, LocalizationSummary};

/// Localizations farther than this from the truth count as wrong poses.
pub const WRONG_POSE_M: f64 = 0.5;

/// The walker's true and estimated (map-frame) position at one instant, and its
/// control-frame (odometry) position.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrackPoint {
    pub t_s: f64,
    pub truth: [f64; 2],
    pub estimated: Option<[f64; 2]>,
    pub odometry: [f64; 2],
}

/// One accepted localization against the truth.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LocalizationError {
    pub t_s: f64,
    pub inliers: usize,
    /// Map-frame position error (x, y, z), m.
    pub error_m: [f64; 3],
    pub yaw_error_deg: f64,
}

#[derive(Debug, Clone, Default)]
pub struct PoseScore {
    estimation_sq_m2: f64,
    estimation_samples: u64,
    estimation_max_m: f64,
    last_control: Option<Vector3<f64>>,
    last_truth: Option<Vector3<f64>>,
    max_control_jump_m: f64,
    localization_sq_m2: f64,
    localization_yaw_sq_rad2: f64,
    localizations: u64,
    wrong_poses: u64,
    /// Every 0.1 s, for the trajectory picture.
    pub track: Vec<TrackPoint>,
    /// Every localization, written beside the report.
    pub localization_errors: Vec<LocalizationError>,
}

impl PoseScore {
    /// One 400 Hz step of the estimator.
    pub fn on_step(
        &mut self,
        t_s: f64,
        estimate: Option<&PoseEstimate>,
        odom_from_body: &Isometry3<f64>,
        truth: &Isometry3<f64>,
    ) {
        let control = odom_from_body.translation.vector;
        if let Some(last) = self.last_control {
            let jump = (control - last).norm();
            if jump > self.max_control_jump_m {
                let true_step = self
                    .last_truth
                    .map_or(0.0, |p| (truth.translation.vector - p).norm());
                tracing::debug!(
                    t_s,
                    jump_m = jump,
                    true_step_m = true_step,
                    "largest control-frame step so far"
                );
            }
            self.max_control_jump_m = self.max_control_jump_m.max(jump);
        }
        self.last_control = Some(control);
        self.last_truth = Some(truth.translation.vector);
        let true_p = truth.translation.vector;
        let estimated = estimate.map(|e| e.map_from_body.translation.vector);
        if let Some(p) = estimated {
            let e2 = (p - true_p).norm_squared();
            self.estimation_sq_m2 += e2;
            self.estimation_samples += 1;
            self.estimation_max_m = self.estimation_max_m.max(e2.sqrt());
        }
        let due = self
            .track
            .last()
            .is_none_or(|last| t_s - last.t_s >= 0.1 - 1e-9);
        if due {
            self.track.push(TrackPoint {
                t_s,
                truth: [true_p.x, true_p.y],
                estimated: estimated.map(|p| [p.x, p.y]),
                odometry: [control.x, control.y],
            });
        }
    }

    /// One localization, graded against the true body pose of the frame.
    pub fn on_localization(&mut self, record: &LocalizationRecord, truth: &Isometry3<f64>) {
        let Some([x, y, z, yaw]) = record.map_from_body else {
            return;
        };
        let error = Vector3::new(x, y, z) - truth.translation.vector;
        let e2 = error.norm_squared();
        let yaw_err = wrap(yaw - truth.rotation.euler_angles().2);
        self.localization_errors.push(LocalizationError {
            t_s: record.t_s,
            inliers: record.inliers,
            error_m: error.into(),
            yaw_error_deg: yaw_err.to_degrees(),
        });
        self.localization_sq_m2 += e2;
        self.localization_yaw_sq_rad2 += yaw_err * yaw_err;
        self.localizations += 1;
        if e2.sqrt() > WRONG_POSE_M {
            self.wrong_poses += 1;
        }
    }

    pub fn estimation(&self) -> EstimationSummary {
        EstimationSummary {
            position_rmse_m: rms(self.estimation_sq_m2, self.estimation_samples),
            max_position_error_m: self.estimation_max_m,
            max_control_jump_m: self.max_control_jump_m,
        }
    }

    pub fn localization(&self, log: &[LocalizationRecord]) -> LocalizationSummary {
        let mut ms: Vec<f64> = log.iter().map(|r| r.query_ms).collect();
        ms.sort_by(f64::total_cmp);
        let quantile =
            |q: f64| (!ms.is_empty()).then(|| ms[((ms.len() - 1) as f64 * q).round() as usize]);
        LocalizationSummary {
            queries: log.len() as u64,
            successes: log.iter().filter(|r| r.accepted).count() as u64,
            median_query_ms: quantile(0.5),
            p99_query_ms: quantile(0.99),
            position_rmse_m: rms(self.localization_sq_m2, self.localizations),
            yaw_rmse_deg: rms(self.localization_yaw_sq_rad2, self.localizations)
                .map(f64::to_degrees),
            wrong_poses: self.wrong_poses,
        }
    }
}

fn rms(sum_sq: f64, n: u64) -> Option<f64> {
    (n > 0).then(|| (sum_sq / n as f64).sqrt())
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}
