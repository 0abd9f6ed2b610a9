//! Checks every decoded message must pass before anyone uses it.

use crate::ids::IdError;

/// Why a structurally well-formed message is still unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValidationError {
    #[error("{field} is not finite")]
    NonFinite { field: &'static str },
    #[error("{field} must be >= 0, got {value}")]
    Negative { field: &'static str, value: f64 },
    #[error("rotation quaternion is not unit: norm {norm}")]
    NotUnitQuaternion { norm: f64 },
    #[error("covariance is not symmetric at ({row}, {col})")]
    AsymmetricCovariance { row: usize, col: usize },
    #[error("grid geometry: {0}")]
    BadGeometry(&'static str),
    #[error("cell index {index} out of range for a grid of {cells} cells")]
    CellIndexOutOfRange { index: u32, cells: u64 },
    #[error("cell indices must be strictly increasing, {index} follows {previous}")]
    CellsNotSorted { previous: u32, index: u32 },
    #[error("{field} has {count} entries, more than the limit {max}")]
    TooMany {
        field: &'static str,
        count: usize,
        max: usize,
    },
    #[error("invalid id: {0}")]
    Id(#[from] IdError),
    #[error("{0}")]
    Inconsistent(&'static str),
}

/// Semantic checks of a message; implemented by every [`crate::WireMessage`] and run by
/// [`crate::decode`] and [`crate::encode`]. Cost is linear in the message size.
pub trait Validate {
    fn validate(&self) -> Result<(), ValidationError>;
}

pub(crate) fn finite(
    field: &'static str,
    values: impl IntoIterator<Item = f64>,
) -> Result<(), ValidationError> {
    if values.into_iter().all(f64::is_finite) {
        Ok(())
    } else {
        Err(ValidationError::NonFinite { field })
    }
}

pub(crate) fn non_negative(
    field: &'static str,
    values: impl IntoIterator<Item = f64>,
) -> Result<(), ValidationError> {
    for value in values {
        if !value.is_finite() {
            return Err(ValidationError::NonFinite { field });
        }
        if value < 0.0 {
            return Err(ValidationError::Negative { field, value });
        }
    }
    Ok(())
}

pub(crate) fn at_most(
    field: &'static str,
    count: usize,
    max: usize,
) -> Result<(), ValidationError> {
    if count > max {
        Err(ValidationError::TooMany { field, count, max })
    } else {
        Ok(())
    }
}
