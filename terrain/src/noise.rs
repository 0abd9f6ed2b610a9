//! Range-sensor noise models and their propagation to a height variance.
//!
//! A range measurement is noisy along its ray (depth) and perpendicular to it (beam width,
//! pixel quantisation). Both standard deviations grow quadratically with range, as the
//! paper models them (II-C, after [19] for the laser and [20] for depth from camera
//! motion). In the sensor frame the covariance of a point is
//! `Σ_s = σ_lat²·I + (σ_along² − σ_lat²)·u·uᵀ` with `u` the unit ray direction; rotating it
//! into the map frame gives `Σ_m = R Σ_s Rᵀ = σ_lat²·I + (σ_along² − σ_lat²)·d·dᵀ` with
//! `d = R u`. The elevation map needs only the height variance, the zz entry:
//! `σ_z² = σ_lat² + (σ_along² − σ_lat²)·d_z²`. The robot pose uncertainty is not
//! propagated (the robots are localized drift-free, paper II-C).

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// A standard deviation quadratic in range: `σ(r) = c0 + c1·r + c2·r²` (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QuadraticSigma {
    pub c0_m: f32,
    pub c1: f32,
    pub c2_per_m: f32,
}

impl QuadraticSigma {
    /// The standard deviation at `range_m` (metres); no clamping, so negative
    /// coefficients can produce a negative value that the caller squares.
    #[inline]
    pub fn sigma_m(&self, range_m: f32) -> f32 {
        self.c0_m + range_m * (self.c1 + range_m * self.c2_per_m)
    }
}

/// Along-ray and lateral noise of a range sensor, each quadratic in range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RangeNoiseModel {
    pub along_ray: QuadraticSigma,
    pub lateral: QuadraticSigma,
}

impl RangeNoiseModel {
    /// A Hokuyo UTM-30LX-like rotating laser: about 1 cm along the ray growing slowly
    /// with range (Pomerleau et al. [19]), and a lateral error from the beam's footprint
    /// (1.5 mm plus 0.6 mrad divergence, the constants of the elevation_mapping laser
    /// model of [18]).
    pub fn laser() -> Self {
        Self {
            along_ray: QuadraticSigma {
                c0_m: 0.010,
                c1: 0.0015,
                c2_per_m: 0.0002,
            },
            lateral: QuadraticSigma {
                c0_m: 0.0015,
                c1: 0.0006,
                c2_per_m: 0.0,
            },
        }
    }

    /// Depth from camera motion (semi-dense stereo): along-ray
    /// `σ = 0.0012 + 0.0019·(r − 0.4)²` (the Nguyen et al. / Khoshelham–Elberink quadratic
    /// depth model used with [20]-style stereo), expanded into the `c0 + c1·r + c2·r²`
    /// form; lateral 1.4 mm per metre of range (0.8 px at a 585 px focal length).
    pub fn stereo_depth() -> Self {
        Self {
            along_ray: QuadraticSigma {
                c0_m: 0.0012 + 0.0019 * 0.16,
                c1: -2.0 * 0.0019 * 0.4,
                c2_per_m: 0.0019,
            },
            lateral: QuadraticSigma {
                c0_m: 0.0,
                c1: 0.0014,
                c2_per_m: 0.0,
            },
        }
    }

    /// `(σ_along, σ_lateral)` in metres at `range_m`.
    #[inline]
    pub fn sigmas_m(&self, range_m: f32) -> (f32, f32) {
        (
            self.along_ray.sigma_m(range_m),
            self.lateral.sigma_m(range_m),
        )
    }

    /// Height variance (m²) of a point at `range_m` whose unit ray direction in the map
    /// frame has vertical component `ray_dir_z_in_map` (closed form of the zz entry of
    /// the rotated covariance; a few flops, no allocation).
    #[inline]
    pub fn height_variance_m2(&self, range_m: f32, ray_dir_z_in_map: f32) -> f32 {
        let (along, lateral) = self.sigmas_m(range_m);
        let lateral2 = lateral * lateral;
        lateral2 + (along * along - lateral2) * ray_dir_z_in_map * ray_dir_z_in_map
    }

    /// Full 3×3 map-frame covariance (m²) of `point_in_sensor`: `R Σ_s Rᵀ` with
    /// `Σ_s = diag(σ_along², σ_lat², σ_lat²)` expressed in a basis whose first axis is the
    /// ray. The reference the closed form is checked against; a zero point gives the
    /// isotropic lateral covariance at range 0.
    pub fn covariance_in_map(
        &self,
        map_from_sensor: &Rotation3<f64>,
        point_in_sensor: &Vector3<f64>,
    ) -> Matrix3<f64> {
        let range_m = point_in_sensor.norm();
        let (along, lateral) = self.sigmas_m(range_m as f32);
        let (along, lateral) = (f64::from(along), f64::from(lateral));
        let ray_from_sensor = if range_m > 0.0 {
            Rotation3::rotation_between(&Vector3::x(), &(point_in_sensor / range_m)).unwrap_or_else(
                || Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
            )
        } else {
            Rotation3::identity()
        };
        let in_ray = Matrix3::from_diagonal(&Vector3::new(
            along * along,
            lateral * lateral,
            lateral * lateral,
        ));
        let sensor_cov = ray_from_sensor.matrix() * in_ray * ray_from_sensor.matrix().transpose();
        map_from_sensor.matrix() * sensor_cov * map_from_sensor.matrix().transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn closed_form_matches_full_matrix_propagation() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for model in [RangeNoiseModel::laser(), RangeNoiseModel::stereo_depth()] {
            for _ in 0..500 {
                let rot = Rotation3::from_euler_angles(
                    rng.random_range(-3.1..3.1),
                    rng.random_range(-1.5..1.5),
                    rng.random_range(-3.1..3.1),
                );
                let p = Vector3::new(
                    rng.random_range(-8.0..8.0),
                    rng.random_range(-8.0..8.0),
                    rng.random_range(-8.0..8.0),
                );
                let full = model.covariance_in_map(&rot, &p);
                let d = rot * p.normalize();
                let fast = model.height_variance_m2(p.norm() as f32, d.z as f32);
                let rel = (f64::from(fast) - full[(2, 2)]).abs() / full[(2, 2)];
                assert!(rel < 1e-4, "fast {fast} full {} rel {rel}", full[(2, 2)]);
            }
        }
    }

    #[test]
    fn vertical_ray_sees_along_noise_horizontal_ray_lateral() {
        let m = RangeNoiseModel::laser();
        let (along, lateral) = m.sigmas_m(2.0);
        assert!((m.height_variance_m2(2.0, -1.0) - along * along).abs() < 1e-9);
        assert!((m.height_variance_m2(2.0, 0.0) - lateral * lateral).abs() < 1e-9);
    }

    #[test]
    fn stereo_preset_is_the_shifted_quadratic() {
        let m = RangeNoiseModel::stereo_depth();
        for r in [0.4_f32, 1.0, 2.5, 5.0] {
            let expected = 0.0012 + 0.0019 * (r - 0.4) * (r - 0.4);
            assert!((m.along_ray.sigma_m(r) - expected).abs() < 1e-6, "r {r}");
        }
        let laser = RangeNoiseModel::laser();
        assert!((0.01..0.02).contains(&laser.along_ray.sigma_m(1.0)));
    }
}
