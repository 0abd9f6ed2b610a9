//! Small Lie-group helpers shared by the residuals and the update rule.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};

/// Skew-symmetric matrix `[v]x`, so that `[v]x w = v x w`.
#[inline]
pub(crate) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Left perturbation of a `camera_from_world` pose by `delta = (omega, v)`:
/// `T <- [Exp(omega) | v] T`, whose derivative of `T X` at zero is `[-[TX]x, I]`.
pub(crate) fn retract(pose: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    let omega = Vector3::new(delta[0], delta[1], delta[2]);
    let v = Vector3::new(delta[3], delta[4], delta[5]);
    let dq = UnitQuaternion::from_scaled_axis(omega);
    let rotation = dq * pose.rotation;
    let translation = dq * pose.translation.vector + v;
    Isometry3::from_parts(
        Translation3::from(translation),
        rotation.renormalize_fast_copy(),
    )
}

trait Renormalize {
    fn renormalize_fast_copy(self) -> Self;
}

impl Renormalize for UnitQuaternion<f64> {
    fn renormalize_fast_copy(mut self) -> Self {
        self.renormalize_fast();
        self
    }
}

/// Inverse of the SO(3) left Jacobian at `phi`: the derivative of `Log(Exp(d) R)` in `d`
/// at zero when `Log(R) = phi`.
pub(crate) fn so3_left_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = phi.norm_squared();
    let k = skew(phi);
    let c = if theta2 < 1e-8 {
        1.0 / 12.0 + theta2 / 720.0
    } else {
        let theta = theta2.sqrt();
        (1.0 - theta * theta.sin() / (2.0 * (1.0 - theta.cos()))) / theta2
    };
    Matrix3::identity() - 0.5 * k + c * k * k
}

/// Adjoint of a pose in the (rotation, translation) tangent ordering.
pub(crate) fn adjoint(pose: &Isometry3<f64>) -> Matrix6<f64> {
    let r = pose.rotation.to_rotation_matrix().into_inner();
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(skew(&pose.translation.vector) * r));
    ad
}

/// Rotation matrix of a pose, for the inner loops.
#[inline]
pub(crate) fn rotation_matrix(pose: &Isometry3<f64>) -> Matrix3<f64> {
    Rotation3::from(pose.rotation).into_inner()
}
