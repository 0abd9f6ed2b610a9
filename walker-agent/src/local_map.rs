//! The walker's own terrain: server batches fill what it has not measured, its laser
//! fuses at once, and traversability follows every change in the changed area only.

use std::collections::BTreeMap;

use terrain::{
    CellIndex, CellRect, CellUpdate, ElevationMap, GridGeometry, RangeScan, TraversabilityMap,
    TraversabilityParams,
};

/// Elevation and traversability on the walker, plus the laser cells not yet sent.
pub struct LocalTerrain {
    elevation: ElevationMap,
    traversability: TraversabilityMap,
    /// Laser-measured cells since the last patch, latest state per cell.
    unsent_laser_cells: BTreeMap<CellIndex, CellUpdate>,
    /// Rectangle changed since the navigator last looked.
    changed_since_read: CellRect,
}

impl LocalTerrain {
    pub fn new(geometry: GridGeometry, params: TraversabilityParams) -> Self {
        let elevation = ElevationMap::new(geometry);
        let traversability = TraversabilityMap::compute(&elevation, &params);
        Self {
            elevation,
            traversability,
            unsent_laser_cells: BTreeMap::new(),
            changed_since_read: CellRect::EMPTY,
        }
    }

    pub fn elevation(&self) -> &ElevationMap {
        &self.elevation
    }

    pub fn traversability(&self) -> &TraversabilityMap {
        &self.traversability
    }

    /// Server cells fill only cells this map has no data for (paper IV-C).
    pub fn apply_server_cells(&mut self, cells: &[CellUpdate]) -> CellRect {
        let changed = self.elevation.fill_unknown(cells);
        // Filled cells came from the server; they are not the walker's news to report.
        self.elevation.take_changed();
        self.note_change(changed);
        changed
    }

    /// The walker's laser wins at once: Kalman/Mahalanobis fusion of the scan.
    pub fn fuse_laser(&mut self, scan: &RangeScan) -> CellRect {
        let changed = self.elevation.fuse_scan(scan).changed;
        for update in self.elevation.take_changed() {
            self.unsent_laser_cells.insert(update.cell, update);
        }
        self.note_change(changed);
        changed
    }

    /// Laser cells measured since the last call, for the next patch to the server.
    pub fn take_unsent_laser_cells(&mut self) -> Vec<CellUpdate> {
        std::mem::take(&mut self.unsent_laser_cells).into_values().collect()
    }

    /// The rectangle changed since the previous call (empty when nothing did).
    pub fn take_changed_rect(&mut self) -> CellRect {
        std::mem::replace(&mut self.changed_since_read, CellRect::EMPTY)
    }

    fn note_change(&mut self, changed: CellRect) {
        if changed.is_empty() {
            return;
        }
        self.traversability.update(&self.elevation, changed);
        self.changed_since_read = self.changed_since_read.union(&changed);
    }
}
