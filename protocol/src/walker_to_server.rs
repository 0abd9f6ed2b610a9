//! Walker → map-server messages, and the grid types shared with server → walker.

use crate::common::{PoseWithCovariance, Sequenced};
use crate::envelope::{MessageKind, WireMessage};
use crate::ids::{RobotId, Seq};
use crate::validate::{Validate, ValidationError, at_most, finite, non_negative};
use serde::{Deserialize, Serialize};

/// Largest grid (cols × rows) a message may describe: 8192 × 8192 cells.
pub const MAX_GRID_CELLS: u64 = 1 << 26;
/// Most cells in one patch or batch.
pub const MAX_CELLS_PER_MESSAGE: usize = 1 << 21;
/// Accepted grid resolutions, metres.
pub const RESOLUTION_RANGE_M: std::ops::RangeInclusive<f64> = 1e-3..=100.0;
/// Largest accepted |origin| coordinate, metres.
pub const MAX_ORIGIN_ABS_M: f64 = 1e7;

/// The wire form of `terrain::GridGeometry` (same fields): cell `(col, row)` covers
/// `origin_m + [col, row] * resolution_m` to one resolution further; linear index
/// `row * cols + col`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridGeometryWire {
    pub resolution_m: f64,
    pub origin_m: [f64; 2],
    pub cols: u32,
    pub rows: u32,
}

impl GridGeometryWire {
    pub fn cell_count(&self) -> u64 {
        u64::from(self.cols) * u64::from(self.rows)
    }
}

impl Validate for GridGeometryWire {
    fn validate(&self) -> Result<(), ValidationError> {
        if !RESOLUTION_RANGE_M.contains(&self.resolution_m) {
            return Err(ValidationError::BadGeometry(
                "resolution_m outside 1 mm ..= 100 m",
            ));
        }
        if !self
            .origin_m
            .iter()
            .all(|o| o.is_finite() && o.abs() <= MAX_ORIGIN_ABS_M)
        {
            return Err(ValidationError::BadGeometry(
                "origin_m not finite or too far",
            ));
        }
        if self.cols == 0 || self.rows == 0 {
            return Err(ValidationError::BadGeometry("empty grid"));
        }
        if self.cell_count() > MAX_GRID_CELLS {
            return Err(ValidationError::BadGeometry("grid has too many cells"));
        }
        Ok(())
    }
}

/// One elevation cell: row-major linear index into the message's geometry, height (m)
/// and height variance (m²).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CellWire {
    pub index: u32,
    pub height_m: f32,
    pub variance_m2: f32,
}

/// Sorts cells by index and keeps the last of duplicate indices, as messages require.
pub fn normalize_cells(cells: &mut Vec<CellWire>) {
    cells.reverse();
    cells.sort_by_key(|c| c.index); // stable: the last original duplicate comes first
    cells.dedup_by_key(|c| c.index);
}

/// Cells must lie in the grid, be strictly increasing by index and hold finite values.
pub(crate) fn validate_cells(
    geometry: &GridGeometryWire,
    cells: &[CellWire],
) -> Result<(), ValidationError> {
    geometry.validate()?;
    at_most("cells", cells.len(), MAX_CELLS_PER_MESSAGE)?;
    let count = geometry.cell_count();
    let mut previous: Option<u32> = None;
    for cell in cells {
        if u64::from(cell.index) >= count {
            return Err(ValidationError::CellIndexOutOfRange {
                index: cell.index,
                cells: count,
            });
        }
        if let Some(previous) = previous.filter(|&p| p >= cell.index) {
            return Err(ValidationError::CellsNotSorted {
                previous,
                index: cell.index,
            });
        }
        previous = Some(cell.index);
        finite("cell height_m", [f64::from(cell.height_m)])?;
        non_negative("cell variance_m2", [f64::from(cell.variance_m2)])?;
    }
    Ok(())
}

/// Elevation cells the walker measured with its laser since its last patch, in its own
/// map frame. Cells are sorted by index, without duplicates ([`normalize_cells`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TerrainPatch {
    pub robot: RobotId,
    pub seq: Seq,
    pub stamp_secs: f64,
    pub geometry: GridGeometryWire,
    pub cells: Vec<CellWire>,
}

impl Validate for TerrainPatch {
    fn validate(&self) -> Result<(), ValidationError> {
        self.robot.check()?;
        finite("stamp_secs", [self.stamp_secs])?;
        validate_cells(&self.geometry, &self.cells)
    }
}

impl WireMessage for TerrainPatch {
    const KIND: MessageKind = MessageKind::TerrainPatch;
    const MAX_PAYLOAD_BYTES: usize = MAX_CELLS_PER_MESSAGE * 13 + 4096;
}

impl Sequenced for TerrainPatch {
    fn robot(&self) -> &RobotId {
        &self.robot
    }
    fn seq(&self) -> Seq {
        self.seq
    }
    fn set_seq(&mut self, seq: Seq) {
        self.seq = seq;
    }
}

/// The walker's current pose (map frame) and mission state; small, frequent, droppable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WalkerTelemetry {
    pub robot: RobotId,
    pub stamp_secs: f64,
    pub pose: PoseWithCovariance,
    pub goal_reached: bool,
}

impl Validate for WalkerTelemetry {
    fn validate(&self) -> Result<(), ValidationError> {
        self.robot.check()?;
        finite("stamp_secs", [self.stamp_secs])?;
        self.pose.validate()
    }
}

impl WireMessage for WalkerTelemetry {
    const KIND: MessageKind = MessageKind::WalkerTelemetry;
    const MAX_PAYLOAD_BYTES: usize = 1024;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_sorts_and_keeps_last_duplicate() {
        let cell = |index, height_m| CellWire {
            index,
            height_m,
            variance_m2: 0.1,
        };
        let mut cells = vec![cell(5, 1.0), cell(2, 2.0), cell(5, 3.0), cell(0, 4.0)];
        normalize_cells(&mut cells);
        assert_eq!(cells, vec![cell(0, 4.0), cell(2, 2.0), cell(5, 3.0)]);
    }
}
