//! Grades a run against the simulator's ground truth. Nothing here feeds back into the
//! walker's decisions.

use nalgebra::Point2;
use terrain::{ElevationMap, GridGeometry, TraversabilityMap, TraversabilityParams};

use crate::report::MapSummary;

/// Ground-truth layers of the world as it is at the end of a run.
pub struct GroundTruth {
    pub elevation: ElevationMap,
    pub traversability: TraversabilityMap,
}

impl GroundTruth {
    pub fn of(world: &sim::World, geometry: GridGeometry, params: &TraversabilityParams) -> Self {
        let heights = world.ground_truth_heights(&geometry);
        let elevation = ElevationMap::from_heights(geometry, heights, 0.0)
            .unwrap_or_else(|_| ElevationMap::new(geometry));
        let traversability = TraversabilityMap::compute(&elevation, params);
        Self { elevation, traversability }
    }

    /// Shortest feasible path length for the footprint circle on ground truth.
    pub fn optimal_length_m(&self, radius_m: f64, start: Point2<f64>, goal: Point2<f64>) -> Option<f64> {
        navigation::shortest_feasible_length(&self.traversability.traversability, radius_m, start, goal)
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
            coverage: if traversable > 0 { covered as f64 / traversable as f64 } else { 0.0 },
            elevation_rmse_m: if n > 0 { (sq / n as f64).sqrt() } else { 0.0 },
            measured_cells: n,
        }
    }
}

