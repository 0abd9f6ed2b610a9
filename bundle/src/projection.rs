//! Camera models the solver can refine poses (and optionally intrinsics) through.

use nalgebra::{Matrix2, Matrix2x3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Largest number of intrinsic parameters a camera model may expose to the solver.
pub const MAX_INTRINSICS: usize = 3;

/// A projection from the camera frame (`P = R X + t` of a `camera_from_world` pose) to
/// pixels, with analytic Jacobians so the solver needs no automatic differentiation.
pub trait Projection: Clone {
    /// Intrinsic parameters the solver refines per pose (0 for a calibrated camera).
    const INTRINSICS: usize;

    /// Pixel of a camera-frame point; `None` where the model cannot image it.
    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>>;

    /// Pixel, its Jacobian in `p`, and its Jacobian in the intrinsics (columns at and
    /// past [`Self::INTRINSICS`] are zero).
    fn project_with_jacobians(
        &self,
        p: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>, Matrix2x3<f64>)>;

    /// Applies an additive step to the refined intrinsics.
    fn update_intrinsics(&mut self, _delta: &Vector3<f64>) {}
}

/// The BAL (Bundler) camera: `p = -P.xy / P.z`, pixel `= f (1 + k1|p|^2 + k2|p|^4) p`,
/// origin at the image centre, y up; the camera looks down its -z axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BalCamera {
    pub focal_px: f64,
    pub k1: f64,
    pub k2: f64,
}

impl Projection for BalCamera {
    const INTRINSICS: usize = 3;

    #[inline]
    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z.abs() < 1e-12 {
            return None;
        }
        let x = Vector2::new(-p.x / p.z, -p.y / p.z);
        let n = x.norm_squared();
        Some(self.focal_px * (1.0 + n * (self.k1 + n * self.k2)) * x)
    }

    #[inline]
    fn project_with_jacobians(
        &self,
        p: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>, Matrix2x3<f64>)> {
        if p.z.abs() < 1e-12 {
            return None;
        }
        let iz = 1.0 / p.z;
        let x = Vector2::new(-p.x * iz, -p.y * iz);
        let n = x.norm_squared();
        let r = 1.0 + n * (self.k1 + n * self.k2);
        let f = self.focal_px;
        // d pixel / d x = f (r I + x (dr/dx)^T), dr/dx = (2 k1 + 4 k2 n) x.
        let dr = 2.0 * self.k1 + 4.0 * self.k2 * n;
        let dpix_dx = f * (Matrix2::identity() * r + dr * x * x.transpose());
        // d x / d P with x = -P.xy / P.z.
        let dx_dp = Matrix2x3::new(-iz, 0.0, -x.x * iz, 0.0, -iz, -x.y * iz);
        let pixel = f * r * x;
        let d_intr = Matrix2x3::from_columns(&[r * x, f * n * x, f * n * n * x]);
        Some((pixel, dpix_dx * dx_dp, d_intr))
    }

    fn update_intrinsics(&mut self, delta: &Vector3<f64>) {
        self.focal_px += delta.x;
        self.k1 += delta.y;
        self.k2 += delta.z;
    }
}

/// Tandem's calibrated camera (x right, y down, z forward; pixels from the top-left
/// corner): poses only, intrinsics held fixed.
impl Projection for vision::Camera {
    const INTRINSICS: usize = 0;

    #[inline]
    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        let x = normalized(self, p)?;
        Some(self.project_normalized(x).coords)
    }

    #[inline]
    fn project_with_jacobians(
        &self,
        p: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>, Matrix2x3<f64>)> {
        let x = normalized(self, p)?;
        let iz = 1.0 / p.z;
        let dx_dp = Matrix2x3::new(iz, 0.0, -x.x * iz, 0.0, iz, -x.y * iz);
        let k = &self.intrinsics;
        let dd = self.distortion.jacobian(x);
        let dpix_dxd = Matrix2::new(k.fx_px, 0.0, 0.0, k.fy_px);
        let pixel = self.project_normalized(x).coords;
        Some((pixel, dpix_dxd * dd * dx_dp, Matrix2x3::zeros()))
    }
}

/// Normalized coordinates of a point in front of the camera and within the lens' range
/// (beyond it the distortion folds back and the residual would mislead the solver).
#[inline]
fn normalized(camera: &vision::Camera, p: &Vector3<f64>) -> Option<Vector2<f64>> {
    if p.z <= 1e-6 {
        return None;
    }
    let x = Vector2::new(p.x / p.z, p.y / p.z);
    (x.norm_squared() <= camera.max_radius * camera.max_radius).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn check_jacobians<C: Projection>(camera: &C, p: Vector3<f64>) {
        let (pix, jp, ji) = camera.project_with_jacobians(&p).expect("projects");
        assert!((pix - camera.project(&p).expect("projects")).norm() < 1e-12);
        let h = 1e-6;
        for c in 0..3 {
            let mut d = Vector3::zeros();
            d[c] = h;
            let fd = (camera.project(&(p + d)).expect("p") - camera.project(&(p - d)).expect("p"))
                / (2.0 * h);
            assert!(
                (fd - jp.column(c)).norm() < 1e-5 * (1.0 + fd.norm()),
                "point col {c}"
            );
        }
        for c in 0..3 {
            let mut d = Vector3::zeros();
            d[c] = h;
            let (mut plus, mut minus) = (camera.clone(), camera.clone());
            plus.update_intrinsics(&d);
            minus.update_intrinsics(&(-d));
            let fd = (plus.project(&p).expect("p") - minus.project(&p).expect("p")) / (2.0 * h);
            assert!(
                (fd - ji.column(c)).norm() < 1e-5 * (1.0 + fd.norm()),
                "intrinsic col {c}"
            );
        }
    }

    #[test]
    fn bal_jacobians_match_finite_differences() {
        let cam = BalCamera {
            focal_px: 500.0,
            k1: -0.2,
            k2: 0.05,
        };
        check_jacobians(&cam, Vector3::new(0.3, -0.2, -2.0));
    }

    #[test]
    fn vision_jacobians_match_finite_differences_and_projection() {
        let cam = vision::Camera::vi_sensor();
        let p = Vector3::new(0.4, -0.3, 1.5);
        check_jacobians(&cam, p);
        let expected = cam.project(&Point3::from(p)).expect("on image");
        let got = Projection::project(&cam, &p).expect("projects");
        assert!((expected.coords - got).norm() < 1e-12);
    }
}
