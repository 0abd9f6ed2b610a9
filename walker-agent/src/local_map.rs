//! The walker's own terrain: server batches fill what it has not measured, its laser
//! wins at once, and traversability follows every change in the changed area only.
//!
//! The laser fuses into a map of its own, and each cell it has measured is copied from
//! there. Fused on top of the server's value instead, a laser reading below it fell
//! outside the gate and was rejected (only higher readings replace), so a cell the server
//! had first published too high (an early drone pose, corrected later) stayed wrong on the
//! walker, which from then on also ignored the server's correction.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Point2, Vector2};
use terrain::{
    CellIndex, CellRect, CellUpdate, ElevationMap, Grid, GridGeometry, RangeScan,
    TraversabilityMap, TraversabilityParams,
};

/// Elevation and traversability on the walker, plus the laser cells not yet sent.
pub struct LocalTerrain {
    elevation: ElevationMap,
    traversability: TraversabilityMap,
    /// What the planner reads: traversability, with unknown cells that hide a step
    /// (known heights around them differ by more than the critical step) set to 0.
    planning: Grid<f32>,
    gap_radius_cells: u32,
    /// The laser's measurements alone; where it has a cell, that cell is the walker's
    /// own and server data never overwrites it.
    own: ElevationMap,
    /// Laser-measured cells since the last patch, latest state per cell.
    unsent_laser_cells: BTreeMap<CellIndex, CellUpdate>,
    /// Rectangle changed since the navigator last looked.
    changed_since_read: CellRect,
    /// Unknown cells the walker stood before and its laser could not see: blocked for
    /// planning until something measures them.
    blocked_unseen: BTreeSet<CellIndex>,
}

impl LocalTerrain {
    /// `gap_radius_m`: how far around an unknown cell to look for known heights that
    /// betray an edge hidden in it (the strip below a drop that no sensor sees).
    pub fn new(geometry: GridGeometry, params: TraversabilityParams, gap_radius_m: f64) -> Self {
        let elevation = ElevationMap::new(geometry);
        let traversability = TraversabilityMap::compute(&elevation, &params);
        Self {
            planning: traversability.traversability.clone(),
            own: ElevationMap::with_params(geometry, *elevation.params()),
            gap_radius_cells: (gap_radius_m / geometry.resolution_m).round().max(1.0) as u32,
            elevation,
            traversability,
            unsent_laser_cells: BTreeMap::new(),
            changed_since_read: CellRect::EMPTY,
            blocked_unseen: BTreeSet::new(),
        }
    }

    /// Whether the ground of `cell` has been seen (by the laser or the server's map). A
    /// lone unknown cell between measured ones counts as seen: the laser's rings leave
    /// such single holes, while a drop below an edge leaves a strip.
    pub fn is_seen(&self, cell: CellIndex) -> bool {
        if self.elevation.height(cell).is_some() {
            return true;
        }
        let bounds = self.elevation.geometry().bounds();
        neighbours(cell, &bounds)
            .filter(|&n| self.elevation.height(n).is_some())
            .count()
            >= 5
    }

    /// How far the footprint circle (`radius_m`) can move from `from` along the unit
    /// `direction` over seen ground, up to `reach_m`: the first position whose circle
    /// holds an unseen cell outside the circle the walker stands on ends it. Off the map
    /// counts as unseen; unseen cells already blocked do not: the planner keeps every
    /// path's footprint off them, and a walker a few centimetres beside its path must not
    /// stand before them for ever (it did, 120 times in a row, on a 256 kbit/s map).
    pub fn seen_ahead_m(
        &self,
        from: Point2<f64>,
        direction: Vector2<f64>,
        radius_m: f64,
        reach_m: f64,
    ) -> f64 {
        let g = *self.elevation.geometry();
        let step = g.resolution_m;
        let mut travelled = 0.0;
        while travelled < reach_m {
            let next = (travelled + step).min(reach_m);
            let center = from + direction * next;
            let unseen = circle_cells(&g, center, radius_m)
                .filter(|&c| (g.center_of(c) - from).norm() > radius_m)
                .any(|c| c == OFF_MAP || !(self.is_seen(c) || self.blocked_unseen.contains(&c)));
            if unseen {
                return travelled;
            }
            travelled = next;
        }
        reach_m
    }

    /// Blocks for planning the unseen cells of the circle at `center` (see
    /// `blocked_unseen`); returns how many were not blocked before.
    pub fn block_unseen_around(&mut self, center: Point2<f64>, radius_m: f64) -> usize {
        let g = *self.elevation.geometry();
        let cells: Vec<CellIndex> = circle_cells(&g, center, radius_m)
            .filter(|&c| c != OFF_MAP && !self.is_seen(c) && !self.blocked_unseen.contains(&c))
            .collect();
        for &c in &cells {
            self.blocked_unseen.insert(c);
            self.planning[c] = 0.0;
        }
        let rect = cells.iter().fold(CellRect::EMPTY, |r, &c| {
            r.union(&CellRect {
                min: c,
                max: CellIndex::new(c.col + 1, c.row + 1),
            })
        });
        self.changed_since_read = self.changed_since_read.union(&rect);
        cells.len()
    }

    pub fn elevation(&self) -> &ElevationMap {
        &self.elevation
    }

    pub fn traversability(&self) -> &TraversabilityMap {
        &self.traversability
    }

    /// The layer the planner reads (see [`LocalTerrain::new`]).
    pub fn planning_layer(&self) -> &Grid<f32> {
        &self.planning
    }

    /// Server cells fill every cell this walker has not measured itself (paper IV-C:
    /// empty cells are filled, the walker's own measurements are kept); a later batch
    /// refines the server's earlier values of the same cell.
    pub fn apply_server_cells(&mut self, cells: &[CellUpdate]) -> CellRect {
        let fresh: Vec<CellUpdate> = cells
            .iter()
            .copied()
            .filter(|u| self.own.heights().get(u.cell).is_some_and(|h| h.is_nan()))
            .collect();
        let changed = self.elevation.overwrite_cells(&fresh);
        // Filled cells came from the server; they are not the walker's news to report.
        self.elevation.take_changed();
        self.note_change(changed);
        changed
    }

    /// The walker's laser wins at once: Kalman/Mahalanobis fusion of the scan with the
    /// laser's earlier measurements only (module docs).
    pub fn fuse_laser(&mut self, scan: &RangeScan) -> CellRect {
        let changed = self.own.fuse_scan(scan).changed;
        let updates = self.own.take_changed();
        self.elevation.overwrite_cells(&updates);
        self.elevation.take_changed();
        for update in updates {
            self.unsent_laser_cells.insert(update.cell, update);
        }
        self.note_change(changed);
        changed
    }

    /// Laser cells measured since the last call, for the next patch to the server.
    pub fn take_unsent_laser_cells(&mut self) -> Vec<CellUpdate> {
        std::mem::take(&mut self.unsent_laser_cells)
            .into_values()
            .collect()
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
        let bounds = self.elevation.geometry().bounds();
        let region = changed.grown(self.gap_radius_cells + 1, &bounds);
        mark_hidden_steps(
            &self.elevation,
            &self.traversability.traversability,
            self.traversability.params().step_critical_m,
            self.gap_radius_cells,
            region,
            &mut self.planning,
        );
        let elevation = &self.elevation;
        self.blocked_unseen
            .retain(|&c| elevation.height(c).is_none());
        for &c in &self.blocked_unseen {
            if region.contains(c) {
                self.planning[c] = 0.0;
            }
        }
        self.changed_since_read = self.changed_since_read.union(&region);
    }
}

/// Stands for a circle cell outside the map in [`circle_cells`].
const OFF_MAP: CellIndex = CellIndex {
    col: u32::MAX,
    row: u32::MAX,
};

/// The cells whose centres lie within `radius_m` of `center`; [`OFF_MAP`] for each that
/// falls outside the grid.
fn circle_cells(
    g: &GridGeometry,
    center: Point2<f64>,
    radius_m: f64,
) -> impl Iterator<Item = CellIndex> + use<> {
    let g = *g;
    let r = (radius_m / g.resolution_m).ceil() as i64;
    (-r..=r).flat_map(move |dy| {
        (-r..=r).filter_map(move |dx| {
            let p = center + Vector2::new(dx as f64, dy as f64) * g.resolution_m;
            ((p - center).norm() <= radius_m).then(|| g.cell_at(p).unwrap_or(OFF_MAP))
        })
    })
}

/// Copies traversability into `planning` over `region`, and sets to 0 the unknown cells
/// that hide a step: each unknown cell within `radius` cells of known ones takes the
/// height of its nearest known cell (a breadth-first fill that keeps discontinuities),
/// and where two filled neighbours differ by more than `critical_step_m` the fronts from
/// two different heights met. The unmapped strip below a walkway's edge is a drop, while
/// a hole in the middle of the walkway fills flat and stays unknown (0.1 for planning).
fn mark_hidden_steps(
    elevation: &ElevationMap,
    traversability: &Grid<f32>,
    critical_step_m: f32,
    radius: u32,
    region: CellRect,
    planning: &mut Grid<f32>,
) {
    let g = *elevation.geometry();
    let outer = region.grown(radius, &g.bounds());
    let (w, h) = (outer.cols() as usize, outer.rows() as usize);
    let local =
        |c: CellIndex| (c.row - outer.min.row) as usize * w + (c.col - outer.min.col) as usize;
    let mut filled = vec![f32::NAN; w * h];
    let mut depth = vec![u32::MAX; w * h];
    let mut queue = std::collections::VecDeque::new();
    for c in outer.iter() {
        if let Some(height) = elevation.height(c) {
            filled[local(c)] = height;
            depth[local(c)] = 0;
            queue.push_back(c);
        }
    }
    while let Some(c) = queue.pop_front() {
        let (i, d) = (local(c), depth[local(c)]);
        if d >= radius {
            continue;
        }
        for n in neighbours(c, &outer) {
            let k = local(n);
            if depth[k] == u32::MAX {
                depth[k] = d + 1;
                filled[k] = filled[i];
                queue.push_back(n);
            }
        }
    }
    for c in region.iter() {
        planning[c] = traversability[c];
        let here = filled[local(c)];
        if depth[local(c)] == 0 || here.is_nan() {
            continue;
        }
        if neighbours(c, &outer).any(|n| (filled[local(n)] - here).abs() > critical_step_m) {
            planning[c] = 0.0;
        }
    }
}

/// The 8-neighbours of `c` inside `rect`.
fn neighbours(c: CellIndex, rect: &CellRect) -> impl Iterator<Item = CellIndex> + use<> {
    let rect = *rect;
    (-1i64..=1)
        .flat_map(|dy| (-1i64..=1).map(move |dx| (dx, dy)))
        .filter(|&d| d != (0, 0))
        .filter_map(move |(dx, dy)| {
            let n = CellIndex::new(
                u32::try_from(i64::from(c.col) + dx).ok()?,
                u32::try_from(i64::from(c.row) + dy).ok()?,
            );
            rect.contains(n).then_some(n)
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;

    /// A walkway 0.5 m above the floor with an unmapped strip between them: the strip
    /// must read as blocked, and unknown cells far from any step stay unknown.
    #[test]
    fn an_unmapped_strip_below_an_edge_is_blocked() {
        let g = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(2.0, 2.0), 0.04);
        let mut terrain = LocalTerrain::new(g, TraversabilityParams::default(), 0.36);
        let cells: Vec<CellUpdate> = g
            .bounds()
            .iter()
            .filter_map(|c| {
                let x = g.center_of(c).x;
                let height_m = if x < 0.8 {
                    0.5
                } else if x > 1.1 {
                    0.0
                } else {
                    return None;
                };
                Some(CellUpdate {
                    cell: c,
                    height_m,
                    variance_m2: 1e-4,
                })
            })
            .filter(|u| g.center_of(u.cell).y < 1.5)
            .collect();
        terrain.apply_server_cells(&cells);
        let layer = terrain.planning_layer();
        let strip = g.cell_at(Point2::new(0.95, 0.7)).unwrap();
        assert_eq!(layer[strip], 0.0);
        let far_unknown = g.cell_at(Point2::new(0.2, 1.9)).unwrap();
        assert!(layer[far_unknown].is_nan());
        let walkway = g.cell_at(Point2::new(0.3, 0.7)).unwrap();
        assert!(layer[walkway] > 0.9);
        // A one-cell hole in the walkway fills flat: unknown, not blocked.
        let hole = g.cell_at(Point2::new(0.5, 0.5)).unwrap();
        let mut holed = LocalTerrain::new(g, TraversabilityParams::default(), 0.36);
        holed.apply_server_cells(
            &cells
                .iter()
                .copied()
                .filter(|u| u.cell != hole)
                .collect::<Vec<_>>(),
        );
        assert!(holed.planning_layer()[hole].is_nan());
    }
}
