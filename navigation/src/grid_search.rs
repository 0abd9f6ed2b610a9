//! Reference solutions on the grid: the optimum of the planner's own objective over a
//! 16-connected lattice (A*), and the any-angle shortest feasible length (Theta*).
//!
//! Lattice nodes are cell centres, except that the start's and the goal's cells use the exact
//! start and goal positions, so costs compare directly with a planner's path.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::Point2;
use terrain::grid::{CellIndex, Grid, GridGeometry};
use thiserror::Error;

use crate::cost::{
    Cost, OptimizationObjective, StateValidityChecker, TraversabilityCost, TraversabilityParams,
};

#[derive(Debug, Error, PartialEq, Eq)]
pub enum GridSearchError {
    #[error("start is not a valid state")]
    InvalidStart,
    #[error("goal is not a valid state")]
    InvalidGoal,
    #[error("no path between start and goal")]
    NoPath,
}

/// A lattice path from start to goal and its cost under the objective.
#[derive(Debug, Clone, PartialEq)]
pub struct GridPath {
    pub path: Vec<Point2<f64>>,
    pub cost: Cost,
    pub length_m: f64,
}

/// Moves of the 16-connected neighbourhood (8 neighbours plus the 8 knight moves).
const MOVES_16: [(i32, i32); 16] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
    (1, 2),
    (2, 1),
    (-1, 2),
    (-2, 1),
    (1, -2),
    (2, -1),
    (-1, -2),
    (-2, -1),
];

/// A* over the 16-connected lattice; each move costs `objective.edge_cost` between the node
/// positions (invalid moves are skipped) and the heuristic is the objective's lower bound,
/// so the result is the lattice optimum. Cost: O(cells · log cells) edge evaluations.
pub fn grid_optimal_path<V, O>(
    validity: &V,
    objective: &O,
    geometry: &GridGeometry,
    start: Point2<f64>,
    goal: Point2<f64>,
) -> Result<GridPath, GridSearchError>
where
    V: StateValidityChecker + ?Sized,
    O: OptimizationObjective + ?Sized,
{
    let lattice = Lattice::new(geometry, validity, start, goal)?;
    let came_from = lattice.search(
        |cell| {
            objective
                .edge_cost_lower_bound(lattice.position(cell), goal)
                .0
        },
        |cell, _parent, out| {
            let here = lattice.position(cell);
            for &m in &MOVES_16 {
                if let Some(next) = lattice.offset(cell, m)
                    && let Some(cost) = objective.edge_cost(here, lattice.position(next))
                {
                    out.push((next, cell, cost.0));
                }
            }
        },
    )?;
    let path = lattice.trace(&came_from);
    let cost = crate::rrt_star::path_cost(objective, &path).ok_or(GridSearchError::NoPath)?;
    Ok(GridPath {
        length_m: polyline_length(&path),
        path,
        cost,
    })
}

/// Length of the shortest path of the footprint circle (radius `footprint_radius_m`) from
/// `start` to `goal` through cells where the whole circle is traversable, with default
/// [`TraversabilityParams`] otherwise. Any-angle (Theta*, line of sight = capsule check), so
/// it is close to the true Euclidean shortest path. `None` when there is no path, an end is
/// invalid or the radius is unusable.
pub fn shortest_feasible_length(
    traversability: &Grid<f32>,
    footprint_radius_m: f64,
    start: Point2<f64>,
    goal: Point2<f64>,
) -> Option<f64> {
    let params = TraversabilityParams {
        footprint_radius_m,
        ..Default::default()
    };
    let cost = TraversabilityCost::new(traversability, params).ok()?;
    shortest_feasible_path(&cost, start, goal)
        .ok()
        .map(|p| p.length_m)
}

/// Theta* over the 8-connected lattice of `footprint`'s grid, minimising Euclidean length
/// subject to `footprint.is_motion_valid`. `cost` in the result is the objective's cost of the
/// returned path.
pub fn shortest_feasible_path(
    footprint: &TraversabilityCost,
    start: Point2<f64>,
    goal: Point2<f64>,
) -> Result<GridPath, GridSearchError> {
    let lattice = Lattice::new(footprint.geometry(), footprint, start, goal)?;
    let came_from = lattice.search(
        |cell| (lattice.position(cell) - goal).norm(),
        |cell, parent, out| {
            let (here, p_parent) = (lattice.position(cell), lattice.position(parent));
            for &m in &MOVES_16[..8] {
                let Some(next) = lattice.offset(cell, m) else {
                    continue;
                };
                let there = lattice.position(next);
                // Theta*: connect to the parent directly when it sees the neighbour.
                if parent != cell && footprint.is_motion_valid(p_parent, there) {
                    out.push((next, parent, (there - p_parent).norm()));
                } else if footprint.is_motion_valid(here, there) {
                    out.push((next, cell, (there - here).norm()));
                }
            }
        },
    )?;
    let path = lattice.trace(&came_from);
    Ok(GridPath {
        cost: crate::rrt_star::path_cost(footprint, &path).unwrap_or(Cost::INFINITY),
        length_m: polyline_length(&path),
        path,
    })
}

fn polyline_length(path: &[Point2<f64>]) -> f64 {
    path.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// The lattice of one search: geometry plus the cells that stand for start and goal.
struct Lattice<'g> {
    geometry: &'g GridGeometry,
    start: Point2<f64>,
    goal: Point2<f64>,
    start_cell: usize,
    goal_cell: usize,
}

#[derive(Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    g: f64,
    cell: usize,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on f, ties broken towards larger g (deeper nodes).
        other.f.total_cmp(&self.f).then(self.g.total_cmp(&other.g))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

const UNREACHED: u32 = u32::MAX;

impl<'g> Lattice<'g> {
    fn new<V: StateValidityChecker + ?Sized>(
        geometry: &'g GridGeometry,
        validity: &V,
        start: Point2<f64>,
        goal: Point2<f64>,
    ) -> Result<Self, GridSearchError> {
        let start_cell = geometry
            .cell_at(start)
            .filter(|_| validity.is_valid(start))
            .ok_or(GridSearchError::InvalidStart)?;
        let goal_cell = geometry
            .cell_at(goal)
            .filter(|_| validity.is_valid(goal))
            .ok_or(GridSearchError::InvalidGoal)?;
        Ok(Self {
            geometry,
            start,
            goal,
            start_cell: geometry.linear(start_cell),
            goal_cell: geometry.linear(goal_cell),
        })
    }

    fn position(&self, cell: usize) -> Point2<f64> {
        if cell == self.start_cell {
            self.start
        } else if cell == self.goal_cell {
            self.goal
        } else {
            self.geometry.center_of(self.geometry.from_linear(cell))
        }
    }

    fn offset(&self, cell: usize, (dc, dr): (i32, i32)) -> Option<usize> {
        let c = self.geometry.from_linear(cell);
        let col = c
            .col
            .checked_add_signed(dc)
            .filter(|&v| v < self.geometry.cols)?;
        let row = c
            .row
            .checked_add_signed(dr)
            .filter(|&v| v < self.geometry.rows)?;
        Some(self.geometry.linear(CellIndex::new(col, row)))
    }

    /// Best-first search. `expand(cell, parent_of_cell, out)` pushes `(next, via, edge_cost)`:
    /// `next` reached from `via` (the cell itself, or its parent for any-angle moves).
    /// Returns each cell's parent (`UNREACHED` if never reached; the start is its own parent).
    fn search<H, E>(&self, heuristic: H, mut expand: E) -> Result<Vec<u32>, GridSearchError>
    where
        H: Fn(usize) -> f64,
        E: FnMut(usize, usize, &mut Vec<(usize, usize, f64)>),
    {
        let n = self.geometry.cell_count();
        let mut g = vec![f64::INFINITY; n];
        let mut parent = vec![UNREACHED; n];
        let mut closed = vec![false; n];
        let mut open = BinaryHeap::new();
        let mut successors = Vec::with_capacity(16);
        g[self.start_cell] = 0.0;
        parent[self.start_cell] = self.start_cell as u32;
        open.push(Open {
            f: heuristic(self.start_cell),
            g: 0.0,
            cell: self.start_cell,
        });
        while let Some(Open { cell, .. }) = open.pop() {
            if closed[cell] {
                continue;
            }
            if cell == self.goal_cell {
                return Ok(parent);
            }
            closed[cell] = true;
            successors.clear();
            expand(cell, parent[cell] as usize, &mut successors);
            for &(next, via, edge) in &successors {
                let candidate = g[via] + edge;
                if !closed[next] && candidate < g[next] {
                    g[next] = candidate;
                    parent[next] = via as u32;
                    open.push(Open {
                        f: candidate + heuristic(next),
                        g: candidate,
                        cell: next,
                    });
                }
            }
        }
        Err(GridSearchError::NoPath)
    }

    fn trace(&self, parent: &[u32]) -> Vec<Point2<f64>> {
        if self.start_cell == self.goal_cell {
            return vec![self.start, self.goal];
        }
        let mut path = vec![self.position(self.goal_cell)];
        let mut cell = self.goal_cell;
        while cell != self.start_cell {
            cell = parent[cell] as usize;
            path.push(self.position(cell));
        }
        path.reverse();
        path
    }
}
