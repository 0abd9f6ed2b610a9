//! Planner contracts (OMPL style) and the traversability objective of paper II-E.
//!
//! The footprint is a circle of radius `footprint_radius_m` that circumscribes the robot, so
//! validity does not depend on yaw. A state is valid when the circle lies inside the map and
//! every cell whose centre is inside it is traversable; an edge is valid when the same holds
//! for its capsule (the convex hull of the two end circles).
//!
//! Edge cost (metres):
//!
//! ```text
//! cost(a, b) = w_length · L + w_traversability · L · N / S
//! ```
//!
//! with `L = |b − a|`, `N` the number of cells in the capsule and `S` the sum of their
//! traversability values. The paper's "inverse of the summed traversability normalised with
//! the path length" is `L / S`, which shrinks as the footprint grows and has units of metres
//! per cell. Multiplying by `N` makes it `L / mean_traversability`: metres again, equal to `L`
//! on perfect terrain, `2 L` where the mean traversability is 0.5 and `10 L` on unknown
//! terrain (0.1). Both terms are then comparable and additive along a path, and
//! `(w_length + w_traversability) · L` is an admissible lower bound for heuristics.

use std::ops::Add;

use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use terrain::grid::{CellRect, Grid, GridGeometry};
use thiserror::Error;

use crate::footprint::FootprintIndex;

/// Cost of a motion or path, in metres of weighted length (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct Cost(pub f64);

impl Cost {
    pub const ZERO: Cost = Cost(0.0);
    pub const INFINITY: Cost = Cost(f64::INFINITY);

    pub fn value(self) -> f64 {
        self.0
    }
}

impl Add for Cost {
    type Output = Cost;
    fn add(self, rhs: Cost) -> Cost {
        Cost(self.0 + rhs.0)
    }
}

/// Whether the robot may stand at a position (map frame, metres).
pub trait StateValidityChecker {
    fn is_valid(&self, p: Point2<f64>) -> bool;
}

/// The cost of a straight motion; `None` when the motion is invalid.
pub trait OptimizationObjective {
    fn edge_cost(&self, a: Point2<f64>, b: Point2<f64>) -> Option<Cost>;

    /// A lower bound on `edge_cost(a, b)` for pruning and heuristics; must never exceed it.
    fn edge_cost_lower_bound(&self, _a: Point2<f64>, _b: Point2<f64>) -> Cost {
        Cost::ZERO
    }

    /// `Some(k)` when `edge_cost_lower_bound(a, b)` is `k · |b − a|` with `k > 0`: then the
    /// states that can improve a solution of cost `c` lie in an ellipse around the start
    /// and the goal, and a planner can sample that ellipse directly (informed sampling).
    fn lower_bound_per_m(&self) -> Option<f64> {
        None
    }

    /// Whether `edge_cost(a, b)` equals `edge_cost(b, a)` (validity included), so a planner
    /// may evaluate a motion once for both directions.
    fn is_symmetric(&self) -> bool {
        false
    }
}

/// Parameters of [`TraversabilityCost`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TraversabilityParams {
    /// Radius of the circle circumscribing the footprint, metres.
    pub footprint_radius_m: f64,
    /// Traversability assumed for unknown (NaN) cells, as in paper Sec. III.
    pub unknown_traversability: f32,
    /// A cell is traversable when its traversability is strictly greater than this.
    pub min_traversability: f32,
    pub length_weight: f64,
    pub traversability_weight: f64,
}

impl Default for TraversabilityParams {
    fn default() -> Self {
        Self {
            footprint_radius_m: 0.3,
            unknown_traversability: 0.1,
            min_traversability: 0.05,
            length_weight: 1.0,
            traversability_weight: 1.0,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum ParamsError {
    #[error(
        "footprint radius {radius_m} m must be finite and at least resolution/sqrt(2) = {min_m} m"
    )]
    FootprintRadius { radius_m: f64, min_m: f64 },
    #[error(
        "weights must be finite and non-negative with a positive sum (length {length}, traversability {traversability})"
    )]
    Weights { length: f64, traversability: f64 },
    #[error("min_traversability {0} must lie in [0, 1)")]
    MinTraversability(f32),
    #[error("unknown_traversability {0} must lie in [0, 1]")]
    UnknownTraversability(f32),
}

/// Validity checker and objective over a traversability grid (values in [0, 1], NaN unknown).
///
/// Owns row prefix sums of the grid (built in O(cells)), so it does not borrow the grid and
/// each query costs O(rows spanned by the capsule) with no allocation.
#[derive(Debug, Clone)]
pub struct TraversabilityCost {
    params: TraversabilityParams,
    index: FootprintIndex,
}

impl TraversabilityCost {
    pub fn new(
        traversability: &Grid<f32>,
        params: TraversabilityParams,
    ) -> Result<Self, ParamsError> {
        validate(&params, traversability.geometry())?;
        Ok(Self {
            index: FootprintIndex::new(
                traversability,
                params.unknown_traversability,
                params.min_traversability,
            ),
            params,
        })
    }

    /// Follows a change of the grid inside `changed` (see [`FootprintIndex::refresh`]):
    /// a planner that keeps its cost across control steps pays only for what changed.
    pub fn refresh(&mut self, traversability: &Grid<f32>, changed: CellRect) {
        self.index.refresh(
            traversability,
            changed,
            self.params.unknown_traversability,
            self.params.min_traversability,
        );
    }

    pub fn params(&self) -> &TraversabilityParams {
        &self.params
    }

    pub fn geometry(&self) -> &GridGeometry {
        self.index.geometry()
    }

    /// The box of footprint centres whose circle lies inside the map: where to sample.
    /// Empty (min > max) when the map is narrower than the footprint.
    pub fn sampling_bounds(&self) -> (Point2<f64>, Point2<f64>) {
        let g = self.geometry();
        let r = self.params.footprint_radius_m;
        let min = Point2::new(g.origin_m[0] + r, g.origin_m[1] + r);
        let max = Point2::new(
            g.origin_m[0] + f64::from(g.cols) * g.resolution_m - r,
            g.origin_m[1] + f64::from(g.rows) * g.resolution_m - r,
        );
        (min, max)
    }

    /// Edge validity without the cost: stops at the first blocked row.
    pub fn is_motion_valid(&self, a: Point2<f64>, b: Point2<f64>) -> bool {
        self.circle_inside_map(a)
            && self.circle_inside_map(b)
            && self
                .index
                .capsule_is_free(a, b, self.params.footprint_radius_m)
    }

    fn circle_inside_map(&self, p: Point2<f64>) -> bool {
        let (min, max) = self.sampling_bounds();
        p.x >= min.x && p.y >= min.y && p.x <= max.x && p.y <= max.y
    }
}

fn validate(p: &TraversabilityParams, geometry: &GridGeometry) -> Result<(), ParamsError> {
    let min_m = geometry.resolution_m * std::f64::consts::FRAC_1_SQRT_2;
    // A circle of radius ≥ res/√2 always holds a cell centre, so N > 0 for valid edges.
    if !(p.footprint_radius_m.is_finite() && p.footprint_radius_m >= min_m) {
        return Err(ParamsError::FootprintRadius {
            radius_m: p.footprint_radius_m,
            min_m,
        });
    }
    let ok = |w: f64| w.is_finite() && w >= 0.0;
    if !(ok(p.length_weight)
        && ok(p.traversability_weight)
        && p.length_weight + p.traversability_weight > 0.0)
    {
        return Err(ParamsError::Weights {
            length: p.length_weight,
            traversability: p.traversability_weight,
        });
    }
    if !(0.0..1.0).contains(&p.min_traversability) {
        return Err(ParamsError::MinTraversability(p.min_traversability));
    }
    if !(0.0..=1.0).contains(&p.unknown_traversability) {
        return Err(ParamsError::UnknownTraversability(p.unknown_traversability));
    }
    Ok(())
}

impl StateValidityChecker for TraversabilityCost {
    fn is_valid(&self, p: Point2<f64>) -> bool {
        self.is_motion_valid(p, p)
    }
}

impl OptimizationObjective for TraversabilityCost {
    fn edge_cost(&self, a: Point2<f64>, b: Point2<f64>) -> Option<Cost> {
        if !(self.circle_inside_map(a) && self.circle_inside_map(b)) {
            return None;
        }
        let stats = self
            .index
            .capsule_stats(a, b, self.params.footprint_radius_m)?;
        let length = (b - a).norm();
        // Valid capsules hold ≥ 1 cell, each with traversability > min ≥ 0, so S > 0.
        let inverse_mean = f64::from(stats.cell_count) / stats.traversability_sum;
        Some(Cost(
            self.params.length_weight * length
                + self.params.traversability_weight * length * inverse_mean,
        ))
    }

    fn edge_cost_lower_bound(&self, a: Point2<f64>, b: Point2<f64>) -> Cost {
        // Effective traversability ≤ 1, so the mean's inverse is ≥ 1.
        Cost((self.params.length_weight + self.params.traversability_weight) * (b - a).norm())
    }

    fn lower_bound_per_m(&self) -> Option<f64> {
        let k = self.params.length_weight + self.params.traversability_weight;
        (k > 0.0).then_some(k)
    }

    /// The capsule and the length do not depend on the direction (the cell set is the same
    /// up to rounding at exact ties of a cell centre with the capsule's boundary).
    fn is_symmetric(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use terrain::CellIndex;

    fn grid() -> Grid<f32> {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(4.0, 3.0), 0.04);
        let mut g = Grid::filled(geo, 0.8f32);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for v in g.as_mut_slice() {
            let u: f64 = rng.random();
            *v = if u < 0.0005 {
                0.0
            } else if u < 0.05 {
                f32::NAN
            } else {
                rng.random_range(0.06..1.0)
            };
        }
        g
    }

    /// Brute-force reference using the shared `cells_in_capsule` iterator.
    fn brute_edge_cost(
        g: &Grid<f32>,
        p: &TraversabilityParams,
        a: Point2<f64>,
        b: Point2<f64>,
    ) -> Option<f64> {
        let geo = g.geometry();
        let r = p.footprint_radius_m;
        let (w, h) = (
            f64::from(geo.cols) * geo.resolution_m,
            f64::from(geo.rows) * geo.resolution_m,
        );
        let inside =
            |q: Point2<f64>| q.x - r >= 0.0 && q.y - r >= 0.0 && q.x + r <= w && q.y + r <= h;
        if !inside(a) || !inside(b) {
            return None;
        }
        let (mut n, mut s) = (0.0, 0.0);
        for c in geo.cells_in_capsule(a, b, r) {
            let v = g[c];
            let v = if v.is_nan() {
                p.unknown_traversability
            } else {
                v
            };
            if v <= p.min_traversability {
                return None;
            }
            n += 1.0;
            s += f64::from(v);
        }
        let l = (b - a).norm();
        Some(p.length_weight * l + p.traversability_weight * l * n / s)
    }

    #[test]
    fn edge_cost_and_validity_equal_brute_force() {
        let g = grid();
        let params = TraversabilityParams {
            length_weight: 0.7,
            traversability_weight: 1.3,
            ..Default::default()
        };
        let cost = TraversabilityCost::new(&g, params).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (mut valid, mut invalid) = (0, 0);
        for _ in 0..3000 {
            let a = Point2::new(rng.random_range(-0.2..4.2), rng.random_range(-0.2..3.2));
            let b = a + nalgebra::Vector2::new(
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
            );
            let expected = brute_edge_cost(&g, &params, a, b);
            let got = cost.edge_cost(a, b).map(Cost::value);
            assert_eq!(cost.is_motion_valid(a, b), expected.is_some());
            assert_eq!(
                cost.is_valid(a),
                brute_edge_cost(&g, &params, a, a).is_some()
            );
            match (expected, got) {
                (Some(e), Some(f)) => {
                    assert!((e - f).abs() < 1e-9 * (1.0 + e), "{e} vs {f}");
                    assert!(cost.edge_cost_lower_bound(a, b).value() <= f + 1e-12);
                    valid += 1;
                }
                (None, None) => invalid += 1,
                _ => panic!("validity mismatch for {a:?} {b:?}: {expected:?} {got:?}"),
            }
        }
        assert!(
            valid > 300 && invalid > 300,
            "valid {valid} invalid {invalid}"
        );
    }

    #[test]
    fn uniform_terrain_cost_is_length_over_traversability() {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(3.0, 3.0), 0.05);
        let cost =
            TraversabilityCost::new(&Grid::filled(geo, 0.5f32), TraversabilityParams::default())
                .unwrap();
        let c = cost
            .edge_cost(Point2::new(0.5, 0.5), Point2::new(2.5, 1.5))
            .unwrap();
        let l = 5.0f64.sqrt();
        assert!((c.value() - (l + 2.0 * l)).abs() < 1e-9);
    }

    #[test]
    fn unknown_cells_pass_and_blocked_cells_fail() {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(2.0, 2.0), 0.05);
        let mut g = Grid::filled(geo, f32::NAN);
        let cost = TraversabilityCost::new(&g, TraversabilityParams::default()).unwrap();
        let (a, b) = (Point2::new(0.5, 1.0), Point2::new(1.5, 1.0));
        let unknown = cost.edge_cost(a, b).unwrap().value();
        assert!((unknown - (1.0 + 10.0)).abs() < 1e-5, "{unknown}");
        g[CellIndex::new(20, 25)] = 0.02;
        let cost = TraversabilityCost::new(&g, TraversabilityParams::default()).unwrap();
        assert_eq!(cost.edge_cost(a, b), None);
        assert!(!cost.is_valid(Point2::new(1.0, 1.25)));
        assert!(
            !cost.is_valid(Point2::new(0.1, 1.0)),
            "circle leaves the map"
        );
    }

    #[test]
    fn bad_params_are_rejected() {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(1.0, 1.0), 0.1);
        let g = Grid::filled(geo, 1.0f32);
        let with = |p: TraversabilityParams| TraversabilityCost::new(&g, p).err();
        let d = TraversabilityParams::default();
        assert!(matches!(
            with(TraversabilityParams {
                footprint_radius_m: 0.05,
                ..d
            }),
            Some(ParamsError::FootprintRadius { .. })
        ));
        assert!(
            with(TraversabilityParams {
                length_weight: -1.0,
                ..d
            })
            .is_some()
        );
        assert!(
            with(TraversabilityParams {
                min_traversability: f32::NAN,
                ..d
            })
            .is_some()
        );
    }
}
