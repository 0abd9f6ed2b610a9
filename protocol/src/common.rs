//! Types shared by several directions: poses and acknowledgements.

use crate::envelope::{MessageKind, WireMessage};
use crate::ids::{RobotId, Seq, StreamKind};
use crate::validate::{Validate, ValidationError, finite, non_negative};
use serde::{Deserialize, Serialize};

/// Largest accepted deviation of a rotation quaternion's norm from 1.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-6;
/// Relative tolerance of the covariance symmetry check.
pub const COVARIANCE_SYMMETRY_TOLERANCE: f64 = 1e-6;

/// A 6-DoF pose with its uncertainty, `target_from_source` named by the field that holds
/// it (for example `map_from_sensor`).
///
/// `rotation` is a unit quaternion `(w, x, y, z)`. `covariance` is 6×6 row-major over
/// the tangent `(x, y, z, roll, pitch, yaw)` in metres and radians; symmetric with a
/// non-negative diagonal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub translation_m: [f64; 3],
    pub rotation: [f64; 4],
    #[serde(with = "fixed_36")]
    pub covariance: [f64; 36],
}

/// serde derives stop at 32-element arrays; this writes the 36 values as a fixed tuple
/// (no length prefix on the wire).
mod fixed_36 {
    use serde::de::{Error, SeqAccess, Visitor};
    use serde::ser::SerializeTuple;
    use serde::{Deserializer, Serializer};
    use std::fmt;

    pub fn serialize<S: Serializer>(values: &[f64; 36], serializer: S) -> Result<S::Ok, S::Error> {
        let mut tuple = serializer.serialize_tuple(36)?;
        for value in values {
            tuple.serialize_element(value)?;
        }
        tuple.end()
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<[f64; 36], D::Error> {
        struct Fixed;
        impl<'de> Visitor<'de> for Fixed {
            type Value = [f64; 36];
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("36 f64 values")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 36], A::Error> {
                let mut out = [0.0; 36];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = seq
                        .next_element()?
                        .ok_or_else(|| A::Error::invalid_length(i, &self))?;
                }
                Ok(out)
            }
        }
        deserializer.deserialize_tuple(36, Fixed)
    }
}

impl PoseWithCovariance {
    /// Identity pose with the given diagonal covariance.
    pub fn identity_with_diagonal(diagonal: [f64; 6]) -> Self {
        let mut covariance = [0.0; 36];
        for (i, d) in diagonal.into_iter().enumerate() {
            covariance[i * 7] = d;
        }
        Self {
            translation_m: [0.0; 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
            covariance,
        }
    }
}

impl Validate for PoseWithCovariance {
    fn validate(&self) -> Result<(), ValidationError> {
        check_rigid("pose", self.translation_m, self.rotation)?;
        finite("pose covariance", self.covariance)?;
        non_negative(
            "pose covariance diagonal",
            (0..6).map(|i| self.covariance[i * 7]),
        )?;
        let scale = self.covariance.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
        for row in 0..6 {
            for col in row + 1..6 {
                let (a, b) = (
                    self.covariance[row * 6 + col],
                    self.covariance[col * 6 + row],
                );
                if (a - b).abs() > COVARIANCE_SYMMETRY_TOLERANCE * scale {
                    return Err(ValidationError::AsymmetricCovariance { row, col });
                }
            }
        }
        Ok(())
    }
}

/// Acknowledgement of exactly one message of a reliable stream (selective ack).
///
/// The receiver publishes one `Ack` per message it has accepted, on
/// `tandem/<team>/<robot>/<stream>/ack`, and again for every duplicate it sees, so a
/// lost ack is repaired by the sender's next resend. Acks are idempotent; there is no
/// cumulative meaning, so acks may arrive in any order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ack {
    pub robot: RobotId,
    pub stream: StreamKind,
    pub seq: Seq,
}

/// A rigid transform must be finite with a unit quaternion.
pub(crate) fn check_rigid(
    field: &'static str,
    translation_m: [f64; 3],
    rotation: [f64; 4],
) -> Result<(), ValidationError> {
    finite(field, translation_m.into_iter().chain(rotation))?;
    let norm = rotation.iter().map(|q| q * q).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(ValidationError::NotUnitQuaternion { norm });
    }
    Ok(())
}

impl Validate for Ack {
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(self.robot.check()?)
    }
}

impl WireMessage for Ack {
    const KIND: MessageKind = MessageKind::Ack;
    const MAX_PAYLOAD_BYTES: usize = 64;
}

/// Messages carried on a reliable per-robot stream: the sender stamps the sequence
/// number, the receiver checks that robot and sequence match the stream they came on.
pub trait Sequenced {
    fn robot(&self) -> &RobotId;
    fn seq(&self) -> Seq;
    fn set_seq(&mut self, seq: Seq);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_checks() {
        let good = PoseWithCovariance::identity_with_diagonal([0.01; 6]);
        assert_eq!(good.validate(), Ok(()));

        let mut bad = good.clone();
        bad.rotation = [1.0, 0.01, 0.0, 0.0];
        assert!(matches!(
            bad.validate(),
            Err(ValidationError::NotUnitQuaternion { .. })
        ));

        let mut bad = good.clone();
        bad.translation_m[1] = f64::NAN;
        assert!(matches!(
            bad.validate(),
            Err(ValidationError::NonFinite { .. })
        ));

        let mut bad = good.clone();
        bad.covariance[7] = -1.0;
        assert!(matches!(
            bad.validate(),
            Err(ValidationError::Negative { .. })
        ));

        let mut bad = good.clone();
        bad.covariance[1] = 0.005;
        assert_eq!(
            bad.validate(),
            Err(ValidationError::AsymmetricCovariance { row: 0, col: 1 })
        );

        let mut bad = good;
        bad.covariance[35] = f64::INFINITY;
        assert!(matches!(
            bad.validate(),
            Err(ValidationError::NonFinite { .. })
        ));
    }
}
