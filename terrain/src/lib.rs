//! The 2.5D terrain grid shared by the map-server and the walker: geometry, range-noise
//! models, probabilistic elevation fusion and traversability.
//!
//! Data path: range points + sensor pose → [`noise`] gives each point a height variance →
//! [`elevation::ElevationMap::fuse_scan`] fuses them per cell → the changed rectangle
//! drives [`traversability::TraversabilityMap::update`] → the planner reads traversability.

pub mod elevation;
pub mod grid;
pub mod noise;
pub mod reference;
pub mod traversability;

pub use elevation::{
    CellUpdate, ElevationMap, FuseOutcome, FuseStats, FusionParams, HeightMeasurement, RangeScan,
};
pub use grid::{CellIndex, CellRect, Grid, GridGeometry};
pub use noise::{QuadraticSigma, RangeNoiseModel};
pub use traversability::{TraversabilityMap, TraversabilityParams};

/// Errors from building terrain layers out of untrusted input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TerrainError {
    #[error("grid geometry does not match the map's geometry")]
    GeometryMismatch,
    #[error("variance must be finite and non-negative, got {0}")]
    InvalidVariance(f32),
    #[error("invalid traversability parameters: {0}")]
    InvalidParams(&'static str),
}
