//! Where the walker thinks it is, from its own sensors only: the legged EKF on IMU and
//! leg kinematics gives the continuous odometry-frame pose that control runs on; visual
//! localization of camera frames against the served landmark map gives map poses that
//! move only the odometry→map transform (loose coupling), which planning runs on.
//!
//! Before the first accepted localization the walker has no idea where it is in the map
//! (no prior, no initial guess): [`OnboardEstimator::estimate`] is `None` until then.

use std::collections::BTreeMap;
use std::time::Instant;

use estimation::{
    EkfParams, ImuSample, InitialSigmas, LegKinematics, LeggedEkf, MapAlignment,
    MapAlignmentParams, MapPose, MapUpdateOutcome,
};
use nalgebra::{Isometry3, Matrix3, Matrix6};
use protocol::{KeyframeCapture, LandmarkWire, MapBatch};
use vision::{
    Camera, KeyframePolicy, KeyframeSelector, Keypoint, LocalizationParams, Localizer, MapLandmark,
    TrackedKeypoint,
};

use crate::pose::PoseEstimate;

/// Tuning of the onboard estimation.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorConfig {
    pub ekf: EkfParams,
    pub alignment: MapAlignmentParams,
    pub localization: LocalizationParams,
    /// Map poses after the first one are fused (off: a control that leaves the EKF on
    /// IMU and legs alone once it knows where it started).
    pub localization_enabled: bool,
    /// Smallest time between two rebuilds of the descriptor index, seconds.
    pub index_rebuild_period_s: f64,
    /// Error the served map shares across its landmarks, added to every localization's
    /// covariance.
    pub map_position_sigma_m: f64,
    pub map_rotation_sigma_rad: f64,
    /// A map pose whose tilt disagrees with the EKF's by more than this is refused. Both
    /// frames are gravity aligned, and the EKF's roll and pitch are good to about 1°, so
    /// a PnP pose from few inliers that is tilted by more is a wrong one.
    pub max_tilt_disagreement_rad: f64,
    /// A localization whose own covariance allows more than these (position: root of
    /// the trace) is refused: from four or five close, uncertain landmarks the yaw is
    /// good to only a few degrees, and as the first pose it would seed the map alignment
    /// that far off.
    pub max_position_sigma_m: f64,
    pub max_yaw_sigma_rad: f64,
    /// When a camera frame becomes a keyframe for the map-server, which merges the
    /// walker's trajectory into the drone's map (`None`: none sent, the walker only
    /// consumes the map).
    pub keyframes: Option<KeyframePolicy>,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            ekf: EkfParams::default(),
            // The odometry's yaw drifts with the gyro bias (unobservable from IMU and
            // legs): the transform must be free to follow it between map poses.
            alignment: MapAlignmentParams {
                translation_walk: 0.02,
                yaw_walk: 0.005,
                ..MapAlignmentParams::default()
            },
            localization: LocalizationParams::default(),
            localization_enabled: true,
            index_rebuild_period_s: 1.0,
            map_position_sigma_m: 0.05,
            map_rotation_sigma_rad: 0.5f64.to_radians(),
            max_tilt_disagreement_rad: 3f64.to_radians(),
            max_position_sigma_m: 0.15,
            max_yaw_sigma_rad: 1.5f64.to_radians(),
            keyframes: Some(KeyframePolicy::ground()),
        }
    }
}

/// One camera frame's localization attempt, for the report and the Fig. 9 log.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LocalizationRecord {
    pub t_s: f64,
    pub keypoints: usize,
    pub map_landmarks: usize,
    pub correspondences: usize,
    pub inliers: usize,
    pub accepted: bool,
    /// How the alignment filter took the pose (`initialized`, `accepted`, `rejected`,
    /// `relocalized`), when localization succeeded.
    pub fused: Option<&'static str>,
    pub query_ms: f64,
    /// The localized body pose, map frame (x, y, z, yaw), when it succeeded.
    pub map_from_body: Option<[f64; 4]>,
    /// Its standard deviations from the localization's own covariance (pixel noise and
    /// the matched landmarks' errors): position (root of the trace, m) and yaw (degrees).
    pub position_sigma_m: Option<f64>,
    pub yaw_sigma_deg: Option<f64>,
}

impl LocalizationRecord {
    /// True when this frame's pose corrected the walker's map-frame estimate; a pose the
    /// alignment filter rejected as an outlier did not, however good it was.
    pub fn corrected_estimate(&self) -> bool {
        matches!(self.fused, Some("initialized" | "accepted" | "relocalized"))
    }
}

pub struct OnboardEstimator {
    config: EstimatorConfig,
    ekf: LeggedEkf,
    alignment: MapAlignment,
    camera: Camera,
    body_from_camera: Isometry3<f64>,
    landmarks: BTreeMap<u64, MapLandmark>,
    localizer: Option<Localizer>,
    index_stale: bool,
    index_built_s: f64,
    log: Vec<LocalizationRecord>,
    filter_errors: u64,
    keyframes: Option<KeyframeSelector>,
    keyframes_taken: u64,
    last_keyframe: Option<Isometry3<f64>>,
}

impl OnboardEstimator {
    /// Starts the odometry frame at the body's start: gravity aligned, origin and heading
    /// where the walker stands (it knows nothing else).
    pub fn new(
        config: EstimatorConfig,
        camera: Camera,
        body_from_camera: Isometry3<f64>,
        start_s: f64,
    ) -> Self {
        let ekf = LeggedEkf::from_body_pose(
            config.ekf.clone(),
            Isometry3::identity(),
            InitialSigmas::default(),
            start_s,
        );
        Self {
            alignment: MapAlignment::new(config.alignment),
            ekf,
            camera,
            body_from_camera,
            landmarks: BTreeMap::new(),
            localizer: None,
            index_stale: false,
            index_built_s: f64::NEG_INFINITY,
            log: Vec::new(),
            filter_errors: 0,
            keyframes: config.keyframes.map(KeyframeSelector::new),
            keyframes_taken: 0,
            last_keyframe: None,
            config,
        }
    }

    /// Landmarks of the served map held now.
    pub fn landmark_count(&self) -> usize {
        self.landmarks.len()
    }

    pub fn localization_log(&self) -> &[LocalizationRecord] {
        &self.log
    }

    pub fn served_landmarks(&self) -> usize {
        self.landmarks.len()
    }

    /// Inputs the filter refused (non-finite, gaps); each is logged.
    pub fn filter_errors(&self) -> u64 {
        self.filter_errors
    }

    /// Applies a map batch's landmark delta to the walker's copy of the served map.
    /// A batch without a base is the whole served map (a snapshot, or the first batch of
    /// a server that started over): it replaces the landmarks held.
    pub fn on_map_batch(&mut self, batch: &MapBatch) {
        if batch.base.is_none() && !self.landmarks.is_empty() {
            self.landmarks.clear();
            self.index_stale = true;
        }
        self.on_landmarks(&batch.landmarks, &batch.removed_landmarks);
    }

    /// Applies a landmark delta: `added` replace any earlier value, `removed` go.
    pub fn on_landmarks(&mut self, added: &[LandmarkWire], removed: &[u64]) {
        for id in removed {
            self.landmarks.remove(id);
        }
        for l in added {
            let landmark = MapLandmark {
                id: l.id,
                position: l.position_m.into(),
                descriptor: vision::Descriptor(l.descriptor),
                position_sigma_m: f64::from(l.sigma_m),
            };
            self.landmarks.insert(l.id, landmark);
        }
        self.index_stale |= !added.is_empty() || !removed.is_empty();
    }

    /// One 400 Hz step: the IMU sample (if one arrived) and the legs' stance feet.
    pub fn propagate(&mut self, imu: Option<&ImuSample>, legs: &LegKinematics) {
        let result = imu
            .map_or(Ok(()), |s| self.ekf.add_imu(s))
            .and_then(|()| self.ekf.propagate_to(legs.time_s))
            .and_then(|()| self.ekf.update_kinematics(legs).map(|_| ()));
        if let Err(e) = result {
            self.filter_errors += 1;
            tracing::warn!("estimator input refused: {e}");
        }
    }

    /// Localizes one camera frame against the served map with no prior, and fuses the
    /// pose into the odometry→map transform.
    pub fn on_camera_frame(&mut self, t_s: f64, keypoints: &[Keypoint]) -> LocalizationRecord {
        self.refresh_index(t_s);
        let started = Instant::now();
        let result = self
            .localizer
            .as_ref()
            .map(|l| l.localize(&self.camera, keypoints, &self.config.localization));
        let query_ms = started.elapsed().as_secs_f64() * 1e3;
        let mut record = LocalizationRecord {
            t_s,
            keypoints: keypoints.len(),
            map_landmarks: self.landmarks.len(),
            correspondences: 0,
            inliers: 0,
            accepted: false,
            fused: None,
            query_ms,
            map_from_body: None,
            position_sigma_m: None,
            yaw_sigma_deg: None,
        };
        if let Some(Ok(pose)) = result {
            record.correspondences = pose.correspondences;
            record.inliers = pose.inliers;
            let map_pose = self.body_pose(t_s, &pose);
            let (position_sigma, yaw_sigma) = pose_sigmas(&pose);
            record.position_sigma_m = Some(position_sigma);
            record.yaw_sigma_deg = Some(yaw_sigma.to_degrees());
            if let Some(reason) = self.refusal(&map_pose, position_sigma, yaw_sigma) {
                tracing::debug!(
                    t_s,
                    inliers = pose.inliers,
                    position_sigma_m = position_sigma,
                    yaw_sigma_deg = yaw_sigma.to_degrees(),
                    "localization refused: {reason}"
                );
                self.log.push(record);
                return record;
            }
            record.accepted = true;
            let t = map_pose.map_from_body.translation.vector;
            record.map_from_body = Some([
                t.x,
                t.y,
                t.z,
                map_pose.map_from_body.rotation.euler_angles().2,
            ]);
            record.fused = self.fuse(&map_pose);
        } else if let Some(Err(e)) = result {
            tracing::debug!(t_s, "localization failed: {e}");
        }
        self.log.push(record);
        record
    }

    /// The camera frame as a keyframe for the map-server, when the walker has moved or
    /// turned enough on its odometry since the last one, with the odometry's pose and
    /// covariance carried through the rigid mount: the server merges the walker's
    /// trajectory into the map as it does any other robot's.
    pub fn keyframe(&mut self, t_s: f64, tracked: Vec<TrackedKeypoint>) -> Option<KeyframeCapture> {
        let odom = self.ekf.odom_pose();
        let odom_from_camera = odom.odom_from_body * self.body_from_camera;
        if !self.keyframes.as_mut()?.offer(&odom_from_camera) {
            return None;
        }
        let index = self.keyframes_taken;
        self.keyframes_taken += 1;
        self.last_keyframe = Some(odom_from_camera);
        Some(KeyframeCapture {
            index,
            stamp_secs: t_s,
            odom_from_camera,
            covariance: protocol::convert::covariance_to_wire(&camera_covariance(
                &odom.covariance,
                &(odom.odom_from_body.rotation * self.body_from_camera.translation.vector),
            )),
            tracked,
        })
    }

    /// True once a localization has tied the odometry frame to the map.
    pub fn is_localized(&self) -> bool {
        self.alignment.map_from_odom().is_some()
    }

    /// Keyframes taken so far and the newest one's pose (for the stream's end marker).
    pub fn keyframes_taken(&self) -> (u64, Option<Isometry3<f64>>) {
        (self.keyframes_taken, self.last_keyframe)
    }

    /// The walker's pose: continuous in the odometry frame, and in the map frame once a
    /// localization has tied the two together.
    pub fn estimate(&self) -> Option<PoseEstimate> {
        let odom = self.ekf.odom_pose();
        let (map_from_body, covariance) = self.alignment.map_from_body(&odom)?;
        Some(PoseEstimate {
            map_from_body,
            odom_from_body: odom.odom_from_body,
            covariance: protocol::convert::covariance_to_wire(&covariance),
        })
    }

    /// The continuous control-frame pose (defined from the first step on).
    pub fn odom_from_body(&self) -> Isometry3<f64> {
        self.ekf.odom_from_body()
    }

    fn fuse(&mut self, map_pose: &MapPose) -> Option<&'static str> {
        let initialized = self.is_localized();
        if initialized && !self.config.localization_enabled {
            return None;
        }
        match self.alignment.update(map_pose, &self.ekf.odom_pose()) {
            Ok(outcome) => Some(match outcome {
                MapUpdateOutcome::Initialized => "initialized",
                MapUpdateOutcome::Accepted { .. } => "accepted",
                MapUpdateOutcome::Rejected { .. } => "rejected",
                MapUpdateOutcome::Relocalized { .. } => "relocalized",
            }),
            Err(e) => {
                self.filter_errors += 1;
                tracing::warn!("map pose refused: {e}");
                None
            }
        }
    }

    /// Why a localization is not taken, when it is not.
    fn refusal(&self, map_pose: &MapPose, position_sigma: f64, yaw_sigma: f64) -> Option<String> {
        if position_sigma > self.config.max_position_sigma_m
            || yaw_sigma > self.config.max_yaw_sigma_rad
        {
            return Some("too uncertain".into());
        }
        let tilt = tilt_between(&map_pose.map_from_body, &self.ekf.odom_from_body());
        (tilt > self.config.max_tilt_disagreement_rad).then(|| {
            format!(
                "its tilt disagrees with the EKF's by {:.1}°",
                tilt.to_degrees()
            )
        })
    }

    /// The camera's map pose turned into the body's, with the covariance carried through
    /// the rigid mount: PnP's `[rotation, translation]` left perturbation of the camera
    /// becomes `(position, rotation)` of the body (`δp = δt − [p]× δθ`).
    fn body_pose(&self, t_s: f64, pose: &vision::PoseEstimate) -> MapPose {
        let map_from_body = pose.world_from_camera * self.body_from_camera.inverse();
        let p = map_from_body.translation.vector;
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-p.cross_matrix()));
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&Matrix3::identity());
        // PnP's covariance holds the pixel noise and each landmark's own error; the error
        // the served map shares across its landmarks (its scale and offset, a few
        // centimetres after bundle adjustment) adds to every pose computed from them.
        let p = self.config.map_position_sigma_m.powi(2);
        let r = self.config.map_rotation_sigma_rad.powi(2);
        let map_error = Matrix6::from_diagonal(&nalgebra::Vector6::new(p, p, p, r, r, r));
        MapPose {
            time_s: t_s,
            map_from_body,
            covariance: j * pose.covariance * j.transpose() + map_error,
        }
    }

    fn refresh_index(&mut self, t_s: f64) {
        let due = t_s - self.index_built_s >= self.config.index_rebuild_period_s;
        if self.index_stale && (due || self.localizer.is_none()) {
            self.localizer = Some(Localizer::new(self.landmarks.values().copied().collect()));
            self.index_stale = false;
            self.index_built_s = t_s;
        }
    }
}

/// The angle between the up directions of two gravity-aligned body poses, each seen from
/// its body: zero when they agree on roll and pitch, whatever their yaw.
fn tilt_between(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let up = nalgebra::Vector3::z();
    (a.rotation.inverse() * up).angle(&(b.rotation.inverse() * up))
}

/// Position (root of the trace, m) and yaw (rad) standard deviations of a localization.
fn pose_sigmas(pose: &vision::PoseEstimate) -> (f64, f64) {
    let position = vision::pnp::position_covariance(&pose.world_from_camera, &pose.covariance);
    (
        position.trace().max(0.0).sqrt(),
        pose.covariance[(2, 2)].max(0.0).sqrt(),
    )
}

/// A body pose covariance over (position, rotation vector), both in the odometry frame,
/// moved to a point `lever` (odometry-frame offset) away on the same rigid body:
/// `δp' = δp − [lever]× δθ`.
fn camera_covariance(body: &Matrix6<f64>, lever: &nalgebra::Vector3<f64>) -> Matrix6<f64> {
    let mut j = Matrix6::identity();
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&-lever.cross_matrix());
    j * body * j.transpose()
}
