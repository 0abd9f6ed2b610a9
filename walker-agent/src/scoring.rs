//! Grades a run against the simulator's ground truth. Nothing here feeds back into the
//! walker's decisions.

use nalgebra::Point2;
use terrain::{ElevationMap, Grid, GridGeometry, TraversabilityMap, TraversabilityParams};

use crate::report::MapSummary;

/// Ground-truth layers of the world as it is at the end of a run.
pub struct GroundTruth {
    /// Highest true surface per cell: what a measured 2.5D cell is graded against.
    pub elevation: ElevationMap,
    /// Traversability of the true surface at cell centres, for the optimal path.
    pub traversability: TraversabilityMap,
}

impl GroundTruth {
    pub fn of(world: &sim::World, geometry: GridGeometry, params: &TraversabilityParams) -> Self {
        let layer = |heights| {
            ElevationMap::from_heights(geometry, heights, 0.0)
                .unwrap_or_else(|_| ElevationMap::new(geometry))
        };
        let elevation = layer(cell_top_heights(world, &geometry));
        let traversability =
            TraversabilityMap::compute(&layer(world.ground_truth_heights(&geometry)), params);
        Self {
            elevation,
            traversability,
        }
    }

    /// Shortest feasible path length for the footprint circle on ground truth.
    pub fn optimal_length_m(
        &self,
        radius_m: f64,
        start: Point2<f64>,
        goal: Point2<f64>,
    ) -> Option<f64> {
        navigation::shortest_feasible_length(
            &self.traversability.traversability,
            radius_m,
            start,
            goal,
        )
    }

    /// Coverage of the traversable ground truth and height error of the measured cells.
    pub fn grade_map(&self, map: &ElevationMap) -> MapSummary {
        let truth = self.elevation.heights().as_slice();
        let trav = self.traversability.traversability.as_slice();
        let measured = map.heights().as_slice();
        let (mut traversable, mut covered, mut n, mut sq) = (0u64, 0u64, 0u64, 0.0f64);
        for ((&t, &h), &tr) in truth.iter().zip(measured).zip(trav) {
            if tr > 0.0 {
                traversable += 1;
                covered += u64::from(h.is_finite());
            }
            if h.is_finite() && t.is_finite() {
                n += 1;
                sq += f64::from(h - t).powi(2);
            }
        }
        MapSummary {
            coverage: if traversable > 0 {
                covered as f64 / traversable as f64
            } else {
                0.0
            },
            elevation_rmse_m: if n > 0 { (sq / n as f64).sqrt() } else { 0.0 },
            measured_cells: n,
        }
    }
}

/// The highest true surface within each cell (sampled on a 3 × 3 pattern), which is what
/// a 2.5D cell holds: a cell that a wall crosses reads as the wall's top.
fn cell_top_heights(world: &sim::World, geometry: &GridGeometry) -> Grid<f32> {
    let mut heights = Grid::filled(*geometry, f32::NAN);
    let offset = 0.4 * geometry.resolution_m;
    for (i, h) in heights.as_mut_slice().iter_mut().enumerate() {
        let c = geometry.center_of(geometry.from_linear(i));
        let mut top = f64::NEG_INFINITY;
        for dx in [-offset, 0.0, offset] {
            for dy in [-offset, 0.0, offset] {
                top = top.max(world.height_at(c.x + dx, c.y + dy));
            }
        }
        *h = top as f32;
    }
    heights
}
