//! The VI-Sensor's second camera: a rectified stereo pair with an 11 cm baseline along
//! camera x. The front end matches a keyframe's keypoints along the epipolar line of the
//! right image; a match's disparity `d = f·b/z` gives the keypoint's metric depth, which
//! the drifting odometry cannot (its scale error grows with the distance flown).
//!
//! A keypoint gets a match when its landmark is in the right image, not occluded from the
//! right camera, within the disparity search range and the matcher finds it
//! (`match_probability`). Disparity noise is Gaussian in pixels, so inverse depth has a
//! constant standard deviation `σ_d/(f·b)`: about 6 % of depth at the scaffold flight's
//! 3.5 m. A few matches are wrong (`mismatch_fraction`, a uniform disparity over the
//! search range), and outlier keypoints match something at random.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use vision::{Camera, InverseDepth};

use crate::landmarks::LandmarkField;
use crate::vision_sensor::Observation;
use crate::world::World;

/// The pair's geometry and the matcher's behaviour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoParams {
    /// Right camera centre along the left camera's x axis, m.
    pub baseline_m: f64,
    /// Standard deviation of a correct match's disparity, px.
    pub disparity_sigma_px: f64,
    /// Probability that a keypoint visible in both images is matched.
    pub match_probability: f64,
    /// Disparity search range, px (about 0.45 to 28 m of depth on the VI-Sensor).
    pub min_disparity_px: f64,
    pub max_disparity_px: f64,
    /// Share of matches that are wrong.
    pub mismatch_fraction: f64,
    /// Visible from the right camera when its first ray hit is within this of the landmark.
    pub occlusion_tolerance_m: f64,
}

impl Default for StereoParams {
    /// The VI-Sensor: 11 cm baseline, half-pixel matching on global-shutter images.
    fn default() -> Self {
        Self {
            baseline_m: 0.11,
            disparity_sigma_px: 0.5,
            match_probability: 0.8,
            min_disparity_px: 1.0,
            max_disparity_px: 64.0,
            mismatch_fraction: 0.02,
            occlusion_tolerance_m: 0.005,
        }
    }
}

/// Matches left-image keypoints in the right image of the pair.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoMatcher {
    pub camera: Camera,
    pub params: StereoParams,
}

impl Default for StereoMatcher {
    fn default() -> Self {
        Self {
            camera: Camera::vi_sensor(),
            params: StereoParams::default(),
        }
    }
}

impl StereoMatcher {
    /// `f·b`, px·m: disparity times depth.
    fn focal_baseline(&self) -> f64 {
        self.camera.intrinsics.fx_px * self.params.baseline_m
    }

    /// The inverse depth of each observation of the left image taken from
    /// `world_from_camera`, in order, `None` where the matcher found nothing.
    pub fn match_keypoints(
        &self,
        world_from_camera: &Isometry3<f64>,
        observations: &[Observation],
        field: &LandmarkField,
        world: &World,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Option<InverseDepth>> {
        observations
            .iter()
            .map(|o| {
                let true_disparity = match o.truth_landmark {
                    Some(id) => {
                        let landmark = field.get(id)?;
                        self.visible_disparity(world_from_camera, &landmark.position, world)?
                    }
                    None => self.random_disparity(rng)?,
                };
                self.measure(true_disparity, rng)
            })
            .collect()
    }

    /// Disparity of a world point seen by both cameras within the search range.
    fn visible_disparity(
        &self,
        world_from_camera: &Isometry3<f64>,
        point: &Point3<f64>,
        world: &World,
    ) -> Option<f64> {
        let p = &self.params;
        let in_left = world_from_camera.inverse() * point;
        let in_right = in_left - Vector3::new(p.baseline_m, 0.0, 0.0);
        self.camera.project(&in_right)?;
        let disparity = self.focal_baseline() / in_left.z;
        if !(p.min_disparity_px..=p.max_disparity_px).contains(&disparity) {
            return None;
        }
        let right_centre = world_from_camera * Point3::new(p.baseline_m, 0.0, 0.0);
        let to_point = point - right_centre;
        let range_m = to_point.norm();
        let tol = p.occlusion_tolerance_m;
        world
            .cast_ray(&right_centre, &(to_point / range_m), range_m + tol)
            .is_some_and(|hit| hit.distance_m >= range_m - tol)
            .then_some(disparity)
    }

    fn random_disparity(&self, rng: &mut ChaCha8Rng) -> Option<f64> {
        let p = &self.params;
        Some(rng.random_range(p.min_disparity_px..p.max_disparity_px))
    }

    /// A match of a keypoint at `true_disparity`, or none.
    fn measure(&self, true_disparity: f64, rng: &mut ChaCha8Rng) -> Option<InverseDepth> {
        let p = &self.params;
        if !rng.random_bool(p.match_probability.clamp(0.0, 1.0)) {
            return None;
        }
        let disparity = if rng.random_bool(p.mismatch_fraction.clamp(0.0, 1.0)) {
            self.random_disparity(rng)?
        } else {
            true_disparity + p.disparity_sigma_px * rng.sample::<f64, _>(StandardNormal)
        };
        (disparity >= p.min_disparity_px).then(|| InverseDepth {
            per_m: disparity / self.focal_baseline(),
            sigma_per_m: p.disparity_sigma_px / self.focal_baseline(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision_sensor::VisionSensor;
    use crate::{Scenario, drone_camera_mount};
    use rand::SeedableRng;

    /// Over a scaffold keyframe from the flight's altitude, matched inverse depths are
    /// unbiased with the stated sigma, most keypoints match, and mismatches stay rare.
    #[test]
    fn matched_depths_are_unbiased_with_the_stated_sigma() {
        let scenario = Scenario::builtin("scaffold", 0).expect("builtin");
        let world = World::new(&scenario).expect("world");
        let field = LandmarkField::generate(&world, &scenario, 7);
        let sensor = VisionSensor::default();
        let matcher = StereoMatcher::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut matched, mut total, mut far_off) = (0usize, 0usize, 0usize);
        let mut normalized = Vec::new();
        for x in [2.0, 4.0, 6.0] {
            let body = Isometry3::translation(x, 2.5, 3.5);
            let world_from_camera = body * drone_camera_mount(0.0);
            let observations = sensor.observe(&world_from_camera, &field, &world, &mut rng);
            let depths = matcher.match_keypoints(
                &world_from_camera,
                &observations,
                &field,
                &world,
                &mut rng,
            );
            for (o, d) in observations.iter().zip(&depths) {
                let Some(id) = o.truth_landmark else { continue };
                total += 1;
                let Some(d) = d else { continue };
                matched += 1;
                let truth = world_from_camera.inverse() * field.get(id).expect("landmark").position;
                let z = (d.per_m - 1.0 / truth.z) / d.sigma_per_m;
                if z.abs() > 5.0 {
                    far_off += 1;
                } else {
                    normalized.push(z);
                }
            }
        }
        assert!(total > 500, "{total} keypoints");
        let share = matched as f64 / total as f64;
        assert!((0.7..=0.85).contains(&share), "matched {share}");
        assert!(
            far_off as f64 <= 0.05 * matched as f64,
            "{far_off} of {matched}"
        );
        let n = normalized.len() as f64;
        let mean = normalized.iter().sum::<f64>() / n;
        let var = normalized.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.1, "bias {mean} σ");
        assert!(
            (0.85..1.15).contains(&var.sqrt()),
            "spread {} σ",
            var.sqrt()
        );
    }
}
