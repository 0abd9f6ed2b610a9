//! The team's one elevation map: depth batches and walker laser patches go in, terrain
//! batches (changed cells only) come out.
//!
//! Depth is fused point by point with its sensor noise model propagated through the pose
//! the drone sent ([`terrain::ElevationMap::fuse_scan`]); a walker's laser patch arrives
//! already as cells (height, variance) and each cell is fused as one measurement with the
//! same Kalman/Mahalanobis rule, so a box seen by the walker replaces the drone's floor.

use protocol::{BatchId, DepthBatch, TerrainBatch, TerrainPatch};
use terrain::{ElevationMap, FuseStats, GridGeometry, RangeScan};
use thiserror::Error;

use protocol::convert as wire;

/// Why an input could not be fused.
#[derive(Debug, Error, PartialEq)]
pub enum FusionError {
    #[error("patch geometry {got:?} does not match the team map {expected:?}")]
    GeometryMismatch {
        expected: GridGeometry,
        got: GridGeometry,
    },
}

/// The server's map and the sequence of batches cut from it.
pub struct TeamTerrain {
    map: ElevationMap,
    last_batch: Option<BatchId>,
    points_fused: u64,
    /// Every expected drone has finished its flight.
    complete: bool,
    /// `complete` became true and no batch has said so yet.
    completion_unpublished: bool,
}

impl TeamTerrain {
    pub fn new(geometry: GridGeometry) -> Self {
        Self {
            map: ElevationMap::new(geometry),
            last_batch: None,
            points_fused: 0,
            complete: false,
            completion_unpublished: false,
        }
    }

    pub fn map(&self) -> &ElevationMap {
        &self.map
    }

    pub fn last_batch(&self) -> Option<BatchId> {
        self.last_batch
    }

    pub fn points_fused(&self) -> u64 {
        self.points_fused
    }

    /// Fuses one depth batch at the pose it carries.
    pub fn ingest_depth(&mut self, batch: &DepthBatch) -> FuseStats {
        let scan = RangeScan {
            map_from_sensor: wire::isometry(&batch.map_from_sensor),
            points_in_sensor: &batch.points_in_sensor,
            noise: wire::noise_model(&batch.noise),
            max_height_m: batch.max_height_m,
        };
        let stats = self.map.fuse_scan(&scan);
        self.points_fused += batch.points_in_sensor.len() as u64;
        stats
    }

    /// Fuses a walker's laser cells; the patch must be on the team map's grid.
    pub fn ingest_patch(&mut self, patch: &TerrainPatch) -> Result<usize, FusionError> {
        let got = wire::geometry(&patch.geometry);
        if got != *self.map.geometry() {
            return Err(FusionError::GeometryMismatch {
                expected: *self.map.geometry(),
                got,
            });
        }
        let cells = wire::cell_updates(self.map.geometry(), &patch.cells);
        self.map.fuse_cells(&cells);
        Ok(cells.len())
    }

    /// Records that every expected drone has finished: the next batch (and all after it)
    /// says the map is complete, which is what a sequential-mode walker waits for.
    pub fn mark_complete(&mut self) {
        if !self.complete {
            self.complete = true;
            self.completion_unpublished = true;
        }
    }

    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// Cuts the next batch from every cell changed since the previous one; `None` when
    /// there is nothing new to say.
    pub fn cut_batch(&mut self, stamp_secs: f64) -> Option<TerrainBatch> {
        let changed = self.map.take_changed();
        if changed.is_empty() && !self.completion_unpublished {
            return None;
        }
        self.completion_unpublished = false;
        let complete = self.complete;
        let id = BatchId(self.last_batch.map_or(0, |b| b.0 + 1));
        let batch = TerrainBatch {
            batch: id,
            base: self.last_batch,
            stamp_secs,
            geometry: wire::geometry_to_wire(self.map.geometry()),
            cells: wire::cells_to_wire(self.map.geometry(), &changed),
            complete,
        };
        self.last_batch = Some(id);
        Some(batch)
    }

    /// Rebuilds the map from stored batches after a restart (each batch holds the cells'
    /// fused state, so applying them in order restores the map exactly).
    pub fn restore(&mut self, batches: &[TerrainBatch]) {
        for batch in batches {
            let cells = wire::cell_updates(self.map.geometry(), &batch.cells);
            self.map.overwrite_cells(&cells);
            self.last_batch = Some(batch.batch);
            self.complete |= batch.complete;
        }
        self.map.take_changed();
    }
}
