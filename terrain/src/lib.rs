//! The 2.5D terrain grid shared by the map-server and the walker: geometry, elevation
//! fusion and traversability.

pub mod grid;

pub use grid::{CellIndex, CellRect, Grid, GridGeometry};
