//! Map-server → walker messages.

use crate::envelope::{MessageKind, WireMessage};
use crate::ids::BatchId;
use crate::validate::{Validate, ValidationError, finite};
use crate::walker_to_server::{CellWire, GridGeometryWire, MAX_CELLS_PER_MESSAGE, validate_cells};
use serde::{Deserialize, Serialize};

/// The terrain cells that changed since batch `base` (`None`: since the empty map), in
/// the global map frame. Applying batches in chain order (`base` first) reproduces the
/// server's map; cells are sorted by index, without duplicates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TerrainBatch {
    pub batch: BatchId,
    pub base: Option<BatchId>,
    pub stamp_secs: f64,
    pub geometry: GridGeometryWire,
    pub cells: Vec<CellWire>,
    /// Every expected drone had finished its flight when this batch was cut: a walker in
    /// sequential mode starts on the first such batch.
    pub complete: bool,
}

impl Validate for TerrainBatch {
    fn validate(&self) -> Result<(), ValidationError> {
        if self.base.is_some_and(|base| base >= self.batch) {
            return Err(ValidationError::Inconsistent(
                "base batch must precede the batch",
            ));
        }
        finite("stamp_secs", [self.stamp_secs])?;
        validate_cells(&self.geometry, &self.cells)
    }
}

impl WireMessage for TerrainBatch {
    const KIND: MessageKind = MessageKind::TerrainBatch;
    const MAX_PAYLOAD_BYTES: usize = MAX_CELLS_PER_MESSAGE * 13 + 4096;
}

/// The newest batch the server has published; repeated so a walker that missed batches
/// (late start, partition) notices and fetches them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BatchAnnounce {
    pub latest: BatchId,
}

impl Validate for BatchAnnounce {
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

impl WireMessage for BatchAnnounce {
    const KIND: MessageKind = MessageKind::BatchAnnounce;
    const MAX_PAYLOAD_BYTES: usize = 16;
}
