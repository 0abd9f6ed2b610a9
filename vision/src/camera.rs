//! Pinhole camera with radial-tangential (plumb-bob) distortion, the model of the VI
//! sensor the paper flies and walks with.
//!
//! Frame: x right, y down, z forward (optical axis). Pixels: origin at the top-left
//! corner of the top-left pixel, u right, v down.

use nalgebra::{Point2, Point3, Unit, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Linear intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

/// Radial-tangential distortion coefficients (OpenCV's k1, k2, p1, p2).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
}

impl Distortion {
    /// Distorted normalized coordinates of undistorted normalized coordinates `x`.
    #[inline]
    pub fn distort(&self, x: Vector2<f64>) -> Vector2<f64> {
        let (u, v) = (x.x, x.y);
        let r2 = u * u + v * v;
        let radial = 1.0 + r2 * (self.k1 + r2 * self.k2);
        Vector2::new(
            u * radial + 2.0 * self.p1 * u * v + self.p2 * (r2 + 2.0 * u * u),
            v * radial + self.p1 * (r2 + 2.0 * v * v) + 2.0 * self.p2 * u * v,
        )
    }

    /// Jacobian of [`Self::distort`] at `x`.
    #[inline]
    pub fn jacobian(&self, x: Vector2<f64>) -> nalgebra::Matrix2<f64> {
        let (u, v) = (x.x, x.y);
        let r2 = u * u + v * v;
        let radial = 1.0 + r2 * (self.k1 + r2 * self.k2);
        let dradial = self.k1 + 2.0 * self.k2 * r2; // d radial / d r2
        let duu = radial + 2.0 * u * u * dradial + 2.0 * self.p1 * v + 6.0 * self.p2 * u;
        let duv = 2.0 * u * v * dradial + 2.0 * self.p1 * u + 2.0 * self.p2 * v;
        let dvu = 2.0 * u * v * dradial + 2.0 * self.p1 * u + 2.0 * self.p2 * v;
        let dvv = radial + 2.0 * v * v * dradial + 6.0 * self.p1 * v + 2.0 * self.p2 * u;
        nalgebra::Matrix2::new(duu, duv, dvu, dvv)
    }

    /// Inverse of [`Self::distort`] by Gauss-Newton from the distorted point; `None` when
    /// it does not converge (outside the lens' monotonic range).
    pub fn undistort(&self, xd: Vector2<f64>) -> Option<Vector2<f64>> {
        let mut x = xd;
        for _ in 0..20 {
            let err = self.distort(x) - xd;
            if err.norm_squared() < 1e-24 {
                return Some(x);
            }
            let step = self.jacobian(x).try_inverse()? * err;
            x -= step;
        }
        ((self.distort(x) - xd).norm() < 1e-9).then_some(x)
    }
}

/// A calibrated camera: intrinsics, distortion and the largest undistorted radius at which
/// the distortion is still monotonic (projections beyond it are rejected, as a real lens
/// never images them there).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
    pub max_radius: f64,
}

impl Camera {
    /// A camera with square pixels, a centred principal point and `diagonal_fov_rad` of
    /// pinhole field across the image diagonal.
    pub fn from_diagonal_fov(
        width_px: u32,
        height_px: u32,
        diagonal_fov_rad: f64,
        distortion: Distortion,
    ) -> Self {
        let half_diag = 0.5 * f64::from(width_px).hypot(f64::from(height_px));
        let f = half_diag / (0.5 * diagonal_fov_rad).tan();
        let intrinsics = Intrinsics {
            width_px,
            height_px,
            fx_px: f,
            fy_px: f,
            cx_px: 0.5 * f64::from(width_px),
            cy_px: 0.5 * f64::from(height_px),
        };
        Self {
            intrinsics,
            distortion,
            max_radius: monotonic_radius(&distortion, 2.0 * half_diag / f),
        }
    }

    /// The VI-Sensor camera of the paper: 752 × 480, 120° diagonal, mild barrel distortion.
    pub fn vi_sensor() -> Self {
        let distortion = Distortion {
            k1: -0.05,
            k2: 0.002,
            p1: 1e-4,
            p2: -1e-4,
        };
        Self::from_diagonal_fov(752, 480, 120f64.to_radians(), distortion)
    }

    /// Pixel of a point in the camera frame; `None` behind the camera, beyond the lens'
    /// range or outside the image.
    #[inline]
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 1e-6 {
            return None;
        }
        let x = Vector2::new(p.x / p.z, p.y / p.z);
        if x.norm_squared() > self.max_radius * self.max_radius {
            return None;
        }
        let px = self.to_pixel(self.distortion.distort(x));
        self.contains(&px).then_some(px)
    }

    /// Pixel of undistorted normalized coordinates, with no image-bounds check (for
    /// residuals that must stay differentiable).
    #[inline]
    pub fn project_normalized(&self, x: Vector2<f64>) -> Point2<f64> {
        self.to_pixel(self.distortion.distort(x))
    }

    /// Undistorted normalized coordinates (x/z, y/z) of a pixel.
    pub fn normalized(&self, px: &Point2<f64>) -> Option<Vector2<f64>> {
        let k = &self.intrinsics;
        let xd = Vector2::new((px.x - k.cx_px) / k.fx_px, (px.y - k.cy_px) / k.fy_px);
        self.distortion.undistort(xd)
    }

    /// Unit viewing ray of a pixel in the camera frame.
    pub fn bearing(&self, px: &Point2<f64>) -> Option<Unit<Vector3<f64>>> {
        let x = self.normalized(px)?;
        Some(Unit::new_normalize(Vector3::new(x.x, x.y, 1.0)))
    }

    /// True when the pixel lies on the image.
    #[inline]
    pub fn contains(&self, px: &Point2<f64>) -> bool {
        let k = &self.intrinsics;
        px.x >= 0.0 && px.y >= 0.0 && px.x < f64::from(k.width_px) && px.y < f64::from(k.height_px)
    }

    #[inline]
    #[allow(clippy::wrong_self_convention)]
    fn to_pixel(&self, xd: Vector2<f64>) -> Point2<f64> {
        let k = &self.intrinsics;
        Point2::new(k.fx_px * xd.x + k.cx_px, k.fy_px * xd.y + k.cy_px)
    }
}

/// Largest radius up to `limit` over which the radial distortion stays increasing.
fn monotonic_radius(d: &Distortion, limit: f64) -> f64 {
    let steps = 1000;
    (1..=steps)
        .map(|i| limit * f64::from(i) / f64::from(steps))
        .take_while(|&r| 1.0 + 3.0 * d.k1 * r * r + 5.0 * d.k2 * r.powi(4) > 0.05)
        .last()
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        let cam = Camera::vi_sensor();
        for u in (0..752).step_by(47) {
            for v in (0..480).step_by(31) {
                let px = Point2::new(f64::from(u) + 0.5, f64::from(v) + 0.5);
                let ray = cam.bearing(&px).expect("inside the lens range");
                let back = cam
                    .project(&Point3::from(ray.into_inner() * 3.0))
                    .expect("on image");
                assert!((back - px).norm() < 1e-6, "{px} -> {back}");
            }
        }
    }

    #[test]
    fn distortion_jacobian_matches_finite_differences() {
        let d = Camera::vi_sensor().distortion;
        let x = Vector2::new(0.7, -0.4);
        let j = d.jacobian(x);
        let h = 1e-7;
        for c in 0..2 {
            let mut dx = Vector2::zeros();
            dx[c] = h;
            let fd = (d.distort(x + dx) - d.distort(x - dx)) / (2.0 * h);
            assert!((fd - j.column(c)).norm() < 1e-6);
        }
    }

    #[test]
    fn points_behind_or_off_image_do_not_project() {
        let cam = Camera::vi_sensor();
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        assert!(cam.project(&Point3::new(10.0, 0.0, 1.0)).is_none());
        assert!(cam.project(&Point3::new(0.0, 0.0, 1.0)).is_some());
    }
}
