//! Robust losses on the squared whitened reprojection error `s = |r|^2 / sigma^2`.

use serde::{Deserialize, Serialize};

/// Robust loss applied to reprojection residuals (never to pose priors, which come from
/// odometry and have no outliers). The scale is in sigmas of the observation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum RobustLoss {
    /// Plain least squares.
    #[default]
    None,
    /// Quadratic up to `scale` sigmas, linear beyond: bounded influence, still convex.
    Huber { scale: f64 },
    /// Logarithmic: far outliers lose almost all influence.
    Cauchy { scale: f64 },
}

impl RobustLoss {
    /// `rho(s)` and its derivative `rho'(s)` (the IRLS weight).
    #[inline]
    pub fn evaluate(&self, s: f64) -> (f64, f64) {
        match *self {
            RobustLoss::None => (s, 1.0),
            RobustLoss::Huber { scale } => {
                let b = scale * scale;
                if s <= b {
                    (s, 1.0)
                } else {
                    let r = s.sqrt();
                    (2.0 * scale * r - b, scale / r)
                }
            }
            RobustLoss::Cauchy { scale } => {
                let b = scale * scale;
                let q = 1.0 + s / b;
                (b * q.ln(), 1.0 / q)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_derivatives_of_the_losses() {
        for loss in [
            RobustLoss::None,
            RobustLoss::Huber { scale: 1.5 },
            RobustLoss::Cauchy { scale: 2.0 },
        ] {
            for s in [0.1, 1.0, 3.0, 40.0] {
                let h = 1e-6;
                let fd = (loss.evaluate(s + h).0 - loss.evaluate(s - h).0) / (2.0 * h);
                assert!((fd - loss.evaluate(s).1).abs() < 1e-6, "{loss:?} at {s}");
            }
        }
    }
}
