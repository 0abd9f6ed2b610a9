//! No-prior localization of one camera frame against a landmark map (paper II-A): every
//! keypoint is looked up in the map's descriptor index with a ratio test, the best
//! matches (at most about 25, as the paper caps them) go through P3P-RANSAC, and the pose
//! is refined on the pixel reprojection error with its covariance.

use nalgebra::{Isometry3, Matrix3, Matrix6, Point2, Point3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::index::{DescriptorIndex, IndexParams, NearestTwo};
use crate::pnp::{self, Correspondence, PnpError, PnpParams};
use crate::{Camera, Descriptor};

/// A map point the localizer can match: world position and descriptor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapLandmark {
    pub id: u64,
    pub position: Point3<f64>,
    pub descriptor: Descriptor,
    /// Standard deviation of the position per axis, metres (0: exact).
    #[serde(default)]
    pub position_sigma_m: f64,
}

/// A detected feature of the current frame (pixel in the distorted image).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    pub pixel: Point2<f64>,
    pub descriptor: Descriptor,
}

/// Matching and acceptance settings (missing fields take their defaults when read).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalizationParams {
    /// Largest Hamming distance of a match (random 256-bit codes sit near 128).
    pub max_hamming: u32,
    /// Lowe's ratio: the best distance must be below `ratio ×` the second best.
    pub ratio: f64,
    /// Matches kept for RANSAC, the lowest distances first (the paper's 25).
    pub max_correspondences: usize,
    /// Fewest inliers for an accepted pose (the paper's 4).
    pub min_inliers: usize,
    /// RANSAC and refinement; its `min_inliers` is overridden by the field above.
    pub pnp: PnpParams,
}

impl Default for LocalizationParams {
    fn default() -> Self {
        Self {
            max_hamming: 80,
            ratio: 0.8,
            max_correspondences: 25,
            min_inliers: 4,
            pnp: PnpParams::default(),
        }
    }
}

/// An accepted map pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    pub world_from_camera: Isometry3<f64>,
    /// `[rotation, translation]`, left perturbation of `world_from_camera` in the world
    /// frame (see [`crate::pnp`]).
    pub covariance: Matrix6<f64>,
    pub inliers: usize,
    /// Correspondences handed to RANSAC.
    pub correspondences: usize,
    /// Inlier matches as (keypoint index, landmark id).
    pub matched: Vec<(usize, u64)>,
}

impl PoseEstimate {
    /// Covariance of the camera position alone, world frame.
    pub fn position_covariance(&self) -> Matrix3<f64> {
        pnp::position_covariance(&self.world_from_camera, &self.covariance)
    }
}

/// Why a frame was not localized.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LocalizationError {
    #[error("{found} descriptor matches passed the ratio test, at least {required} needed")]
    TooFewMatches { found: usize, required: usize },
    #[error("no pose gathers enough inliers: best {found}, at least {required} needed")]
    NoConsensus { found: usize, required: usize },
    #[error("the inliers do not constrain the pose")]
    Degenerate,
}

impl From<PnpError> for LocalizationError {
    fn from(e: PnpError) -> Self {
        match e {
            PnpError::TooFewCorrespondences { found, required } => {
                Self::TooFewMatches { found, required }
            }
            PnpError::NoConsensus { found, required } => Self::NoConsensus { found, required },
            PnpError::Degenerate => Self::Degenerate,
        }
    }
}

/// A descriptor match that passed the ratio test.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DescriptorMatch {
    pub keypoint: usize,
    /// Position in [`Localizer::landmarks`].
    pub landmark: usize,
    pub distance: u32,
}

/// A landmark map with its descriptor indices, ready for per-frame queries.
///
/// Two indices answer the look-up: a coarse one (long chunks, few candidates, exact only
/// for small distances) settles every keypoint whose match is provably the same as the
/// fine index would give; only when those do not fill the correspondence budget are the
/// remaining keypoints searched in the fine index. The result equals a fine-only search.
#[derive(Debug, Clone)]
pub struct Localizer {
    landmarks: Vec<MapLandmark>,
    fine: DescriptorIndex,
    coarse: Option<DescriptorIndex>,
}

/// Coarse index of [`Localizer::new`]: 16 chunks of 16 bits (about one landmark per
/// bucket at 50,000 landmarks), exact up to 15 bits; settles best matches up to 12 bits
/// at the default ratio 0.8.
pub const COARSE_INDEX: IndexParams = IndexParams {
    chunk_bits: 16,
    probe_radius: 0,
};

impl Localizer {
    /// Indexes the landmarks: the default fine index and [`COARSE_INDEX`].
    pub fn new(landmarks: Vec<MapLandmark>) -> Self {
        Self::with_index_params(landmarks, IndexParams::default(), Some(COARSE_INDEX))
    }

    /// Indexes the landmarks with explicit multi-index-hashing parameters; the coarse
    /// stage is dropped when absent or when it is not exact within the fine one's radius.
    pub fn with_index_params(
        landmarks: Vec<MapLandmark>,
        fine: IndexParams,
        coarse: Option<IndexParams>,
    ) -> Self {
        let descriptors: Vec<Descriptor> = landmarks.iter().map(|l| l.descriptor).collect();
        let fine = DescriptorIndex::new(descriptors.clone(), fine);
        let coarse = coarse
            .map(|p| DescriptorIndex::new(descriptors, p))
            .filter(|c| c.exact_radius() <= fine.exact_radius());
        Self {
            landmarks,
            fine,
            coarse,
        }
    }

    /// The map, in the order [`DescriptorMatch::landmark`] refers to.
    pub fn landmarks(&self) -> &[MapLandmark] {
        &self.landmarks
    }

    /// Ratio-tested matches of all keypoints, one per landmark (the closest), sorted by
    /// distance and cut to `params.max_correspondences`.
    pub fn matches(
        &self,
        keypoints: &[Keypoint],
        params: &LocalizationParams,
    ) -> Vec<DescriptorMatch> {
        let mut found = Vec::with_capacity(keypoints.len());
        let mut pending: Vec<usize> = Vec::new();
        match self.coarse.as_ref().zip(self.settled_distance(params)) {
            Some((coarse, (radius, settled))) => {
                for (k, kp) in keypoints.iter().enumerate() {
                    let n2 = coarse.nearest_two(&kp.descriptor, radius);
                    match n2.best {
                        Some(b) if b.distance <= settled => {
                            found.extend(ratio_test(k, &n2, params))
                        }
                        _ => pending.push(k),
                    }
                }
                let kept = select(found.clone(), params.max_correspondences);
                if kept.len() >= params.max_correspondences || pending.is_empty() {
                    return kept;
                }
            }
            None => pending.extend(0..keypoints.len()),
        }
        for k in pending {
            let n2 = self
                .fine
                .nearest_two(&keypoints[k].descriptor, params.max_hamming);
            found.extend(ratio_test(k, &n2, params));
        }
        select(found, params.max_correspondences)
    }

    /// Matches through the fine index only (the reference [`Self::matches`] equals).
    pub fn matches_fine_only(
        &self,
        keypoints: &[Keypoint],
        params: &LocalizationParams,
    ) -> Vec<DescriptorMatch> {
        let found = keypoints
            .iter()
            .enumerate()
            .filter_map(|(k, kp)| {
                ratio_test(
                    k,
                    &self.fine.nearest_two(&kp.descriptor, params.max_hamming),
                    params,
                )
            })
            .collect();
        select(found, params.max_correspondences)
    }

    /// The coarse search radius and the largest best distance whose ratio-test outcome
    /// the coarse index decides exactly: an unseen second neighbour lies beyond the radius
    /// `r`, so a best at `d` passes whenever `d < ratio·(r + 1)`.
    fn settled_distance(&self, params: &LocalizationParams) -> Option<(u32, u32)> {
        let coarse = self.coarse.as_ref()?;
        let radius = coarse.exact_radius().min(params.max_hamming);
        if radius == params.max_hamming {
            return Some((radius, radius));
        }
        let bound = (params.ratio * f64::from(radius + 1)).ceil() - 1.0;
        (bound >= 0.0).then(|| (radius, (bound as u32).min(radius)))
    }

    /// Pose of the camera in the map frame from one frame's keypoints, with no prior.
    ///
    /// Errors when fewer than `min_inliers` matches survive the ratio test, when RANSAC
    /// finds no pose with `min_inliers` inliers, or when the inliers are degenerate.
    ///
    /// ```
    /// use vision::synthetic::LocalizationProblem;
    /// use vision::{LocalizationParams, Localizer};
    /// let p = LocalizationProblem::generate(1, 3000, 300);
    /// let localizer = Localizer::new(p.scene.landmarks.clone());
    /// let est = localizer
    ///     .localize(&p.camera, &p.view.keypoints, &LocalizationParams::default())
    ///     .expect("localized");
    /// let truth = p.view.world_from_camera.translation.vector;
    /// assert!((est.world_from_camera.translation.vector - truth).norm() < 0.05);
    /// assert!(est.inliers >= 4 && est.correspondences <= 25);
    /// ```
    pub fn localize(
        &self,
        camera: &Camera,
        keypoints: &[Keypoint],
        params: &LocalizationParams,
    ) -> Result<PoseEstimate, LocalizationError> {
        let matches = self.matches(keypoints, params);
        let (used, corrs): (Vec<&DescriptorMatch>, Vec<Correspondence>) = matches
            .iter()
            .filter_map(|m| {
                let kp = &keypoints[m.keypoint];
                let landmark = &self.landmarks[m.landmark];
                Correspondence::new(camera, kp.pixel, landmark.position)
                    .map(|c| (m, c.with_point_sigma(landmark.position_sigma_m)))
            })
            .unzip();
        let required = params.min_inliers.max(3);
        if corrs.len() < required {
            return Err(LocalizationError::TooFewMatches {
                found: corrs.len(),
                required,
            });
        }
        let pnp_params = PnpParams {
            min_inliers: params.min_inliers,
            ..params.pnp
        };
        let sol = pnp::ransac(camera, &corrs, &pnp_params)?;
        tracing::trace!(
            inliers = sol.inliers.len(),
            correspondences = corrs.len(),
            rms_px = sol.rms_px,
            "frame localized"
        );
        let matched = sol
            .inliers
            .iter()
            .map(|&i| (used[i].keypoint, self.landmarks[used[i].landmark].id))
            .collect();
        Ok(PoseEstimate {
            world_from_camera: sol.world_from_camera,
            covariance: sol.covariance,
            inliers: sol.inliers.len(),
            correspondences: corrs.len(),
            matched,
        })
    }
}

/// The best neighbour of keypoint `k` when it passes Lowe's ratio test.
fn ratio_test(k: usize, n2: &NearestTwo, params: &LocalizationParams) -> Option<DescriptorMatch> {
    let best = n2.best?;
    let passes = n2
        .second
        .is_none_or(|s| f64::from(best.distance) < params.ratio * f64::from(s.distance));
    passes.then_some(DescriptorMatch {
        keypoint: k,
        landmark: best.index,
        distance: best.distance,
    })
}

/// The `max` lowest-distance matches, one per landmark (ties by keypoint index).
fn select(mut all: Vec<DescriptorMatch>, max: usize) -> Vec<DescriptorMatch> {
    all.sort_unstable_by_key(|m| (m.distance, m.keypoint));
    let mut kept: Vec<DescriptorMatch> = Vec::with_capacity(max);
    for m in all {
        if kept.len() >= max {
            break;
        }
        if !kept.iter().any(|k| k.landmark == m.landmark) {
            kept.push(m);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{LocalizationProblem, SceneParams};

    fn errors(truth: &Isometry3<f64>, est: &Isometry3<f64>) -> (f64, f64) {
        let d = truth.inverse() * est;
        (
            (truth.translation.vector - est.translation.vector).norm(),
            d.rotation.angle().to_degrees(),
        )
    }

    #[test]
    fn localizes_from_random_poses_with_no_prior() {
        let params = SceneParams {
            max_bit_flips: 40,
            outlier_fraction: 0.4,
            ..SceneParams::default()
        };
        let base = LocalizationProblem::generate_with(11, 10_000, 400, &params);
        let localizer = Localizer::new(base.scene.landmarks.clone());
        let mut worst = (0.0f64, 0.0f64);
        for seed in 0..40 {
            let view = base.scene.view(&base.camera, seed, 400);
            let est = localizer
                .localize(
                    &base.camera,
                    &view.keypoints,
                    &LocalizationParams::default(),
                )
                .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            let (pos, rot) = errors(&view.world_from_camera, &est.world_from_camera);
            worst = (worst.0.max(pos), worst.1.max(rot));
            assert!(pos < 0.05 && rot < 0.5, "seed {seed}: {pos} m, {rot} deg");
            assert!(est.inliers >= 4 && est.correspondences <= 25);
            for &(k, id) in &est.matched {
                assert_eq!(
                    view.truth[k],
                    Some(id),
                    "seed {seed}: a wrong match is an inlier"
                );
            }
        }
        println!(
            "worst error over 40 views: {:.4} m, {:.4} deg",
            worst.0, worst.1
        );
    }

    #[test]
    fn oblique_low_views_with_strong_descriptor_changes_localize() {
        // A walker-height camera looking obliquely at a map whose descriptors were
        // recorded from above: larger bit flips, few landmarks per view.
        let params = SceneParams {
            altitude_m: (0.4, 0.8),
            max_tilt_rad: 1.1,
            max_bit_flips: 50,
            outlier_fraction: 0.5,
            ..SceneParams::default()
        };
        let base = LocalizationProblem::generate_with(15, 10_000, 300, &params);
        let localizer = Localizer::new(base.scene.landmarks.clone());
        let (mut ok, mut worst) = (0, 0.0f64);
        let views = 30;
        for seed in 0..views {
            let view = base.scene.view(&base.camera, 100 + seed, 300);
            if let Ok(est) = localizer.localize(
                &base.camera,
                &view.keypoints,
                &LocalizationParams::default(),
            ) {
                ok += 1;
                let (pos, rot) = errors(&view.world_from_camera, &est.world_from_camera);
                worst = worst.max(pos);
                assert!(pos < 0.1 && rot < 1.0, "seed {seed}: {pos} m, {rot} deg");
            }
        }
        println!("oblique views: {ok}/{views} localized, worst position error {worst:.4} m");
        assert!(ok >= views * 9 / 10, "{ok}/{views} localized");
    }

    #[test]
    fn frames_without_map_matches_are_refused() {
        let problem = LocalizationProblem::generate(12, 2000, 300);
        let other = LocalizationProblem::generate(13, 2000, 300);
        let localizer = Localizer::new(problem.scene.landmarks.clone());
        let result = localizer.localize(
            &problem.camera,
            &other.view.keypoints,
            &LocalizationParams::default(),
        );
        assert!(
            matches!(
                result,
                Err(LocalizationError::TooFewMatches { .. } | LocalizationError::NoConsensus { .. })
            ),
            "{result:?}"
        );
    }

    #[test]
    fn two_stage_matching_equals_the_fine_index_alone() {
        let mut early = 0;
        for (seed, flips) in [(20, 20), (21, 40), (22, 60)] {
            let params = SceneParams {
                max_bit_flips: flips,
                ..SceneParams::default()
            };
            let base = LocalizationProblem::generate_with(seed, 10_000, 400, &params);
            // Duplicated landmarks give close second neighbours for the ratio test.
            let mut landmarks = base.scene.landmarks.clone();
            for i in 0..2000 {
                let mut d = landmarks[i].descriptor;
                d.flip(i % 256);
                d.flip((i * 7 + 3) % 256);
                landmarks.push(MapLandmark {
                    id: 100_000 + i as u64,
                    descriptor: d,
                    ..landmarks[i]
                });
            }
            let localizer = Localizer::new(landmarks);
            for view_seed in 0..30 {
                let view = base.scene.view(&base.camera, view_seed, 400);
                for lp in [
                    LocalizationParams::default(),
                    LocalizationParams {
                        max_hamming: 12,
                        ..LocalizationParams::default()
                    },
                ] {
                    let two = localizer.matches(&view.keypoints, &lp);
                    assert_eq!(two, localizer.matches_fine_only(&view.keypoints, &lp));
                    early += usize::from(two.iter().all(|m| m.distance <= 14));
                }
            }
        }
        assert!(early > 30, "the coarse stage decided {early} frames");
    }

    #[test]
    fn matching_keeps_the_closest_distinct_landmarks() {
        let problem = LocalizationProblem::generate(14, 5000, 400);
        let localizer = Localizer::new(problem.scene.landmarks.clone());
        let params = LocalizationParams::default();
        let m = localizer.matches(&problem.view.keypoints, &params);
        assert!(m.len() <= params.max_correspondences && m.len() >= 20);
        assert!(m.windows(2).all(|w| w[0].distance <= w[1].distance));
        let mut ids: Vec<usize> = m.iter().map(|x| x.landmark).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), m.len());
    }
}
