//! Ground-truth traversability for scoring and for checking generated worlds.
//!
//! A cell is a hazard when the exact terrain has a step to a 4-neighbour above
//! `max_step_m` or a slope (central differences) above `max_slope_rad`. A robot centre is
//! admissible where no hazard cell centre lies within `footprint_radius_m`. Distances to
//! the nearest hazard come from an exact Euclidean distance transform, so clearance and
//! admissibility cost O(cells) once and O(1) per query. At fine resolutions a small step
//! also reads as a steep slope: the criterion is conservative there.

use std::collections::VecDeque;

use nalgebra::Point2;
use terrain::grid::{CellIndex, Grid, GridGeometry};

use crate::world::World;

/// Thresholds of the ground-truth traversability criterion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthCriteria {
    pub footprint_radius_m: f64,
    pub max_step_m: f64,
    pub max_slope_rad: f64,
}

impl Default for TruthCriteria {
    /// The walker's footprint (0.35 m) with a 0.1 m step and the judge's 35° slope.
    fn default() -> Self {
        Self {
            footprint_radius_m: 0.35,
            max_step_m: 0.1,
            max_slope_rad: 35f64.to_radians(),
        }
    }
}

/// Exact heights, hazard cells and clearance over one grid geometry.
#[derive(Debug, Clone)]
pub struct TruthMap {
    criteria: TruthCriteria,
    heights: Grid<f32>,
    hazard: Grid<bool>,
    /// Distance from each cell centre to the nearest hazard cell centre, metres
    /// (infinite when there is none).
    clearance_m: Grid<f32>,
}

impl TruthMap {
    /// Samples `world` at every cell centre of `geometry`. Cost: one ray per cell plus
    /// O(cells) for the distance transform.
    pub fn new(world: &World, geometry: &GridGeometry, criteria: TruthCriteria) -> TruthMap {
        let heights = world.ground_truth_heights(geometry);
        let hazard = hazards(&heights, &criteria);
        let clearance_m = distance_transform(&hazard);
        TruthMap {
            criteria,
            heights,
            hazard,
            clearance_m,
        }
    }

    pub fn geometry(&self) -> &GridGeometry {
        self.heights.geometry()
    }

    pub fn heights(&self) -> &Grid<f32> {
        &self.heights
    }

    pub fn is_hazard(&self, c: CellIndex) -> bool {
        self.hazard.get(c).copied().unwrap_or(true)
    }

    /// Distance in metres from `p` (its cell centre) to the nearest hazard cell centre;
    /// 0 outside the grid, infinite when the grid has no hazard.
    pub fn clearance_m(&self, p: Point2<f64>) -> f64 {
        self.geometry()
            .cell_at(p)
            .map_or(0.0, |c| f64::from(self.clearance_m[c]))
    }

    /// Whether the walker's footprint centred on cell `c` touches no hazard.
    pub fn is_admissible(&self, c: CellIndex) -> bool {
        self.clearance_m
            .get(c)
            .is_some_and(|d| f64::from(*d) > self.criteria.footprint_radius_m)
    }

    /// Whether admissible cells connect `a` to `b` (4-neighbour flood fill).
    /// Cost: O(cells).
    pub fn is_connected(&self, a: Point2<f64>, b: Point2<f64>) -> bool {
        let geo = *self.geometry();
        let (Some(start), Some(goal)) = (geo.cell_at(a), geo.cell_at(b)) else {
            return false;
        };
        if !self.is_admissible(start) || !self.is_admissible(goal) {
            return false;
        }
        let mut seen = Grid::filled(geo, false);
        let mut queue = VecDeque::from([start]);
        seen[start] = true;
        while let Some(c) = queue.pop_front() {
            if c == goal {
                return true;
            }
            for n in neighbours4(&geo, c) {
                if !seen[n] && self.is_admissible(n) {
                    seen[n] = true;
                    queue.push_back(n);
                }
            }
        }
        false
    }
}

fn neighbours4(geo: &GridGeometry, c: CellIndex) -> impl Iterator<Item = CellIndex> + use<> {
    let (cols, rows) = (geo.cols, geo.rows);
    [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)]
        .into_iter()
        .filter_map(move |(dc, dr)| {
            let col = c.col as i64 + dc;
            let row = c.row as i64 + dr;
            (col >= 0 && row >= 0 && col < cols as i64 && row < rows as i64)
                .then(|| CellIndex::new(col as u32, row as u32))
        })
}

fn hazards(heights: &Grid<f32>, criteria: &TruthCriteria) -> Grid<bool> {
    let geo = *heights.geometry();
    let max_grad = criteria.max_slope_rad.tan();
    let h = |c: CellIndex| f64::from(heights[c]);
    let mut hazard = Grid::filled(geo, false);
    for c in geo.bounds().iter() {
        let here = h(c);
        let step = neighbours4(&geo, c)
            .map(|n| (h(n) - here).abs())
            .fold(0.0, f64::max);
        let grad = |dc: i64, dr: i64| {
            let at = |s: i64| {
                let col = (c.col as i64 + s * dc).clamp(0, geo.cols as i64 - 1) as u32;
                let row = (c.row as i64 + s * dr).clamp(0, geo.rows as i64 - 1) as u32;
                h(CellIndex::new(col, row))
            };
            (at(1) - at(-1)) / (2.0 * geo.resolution_m)
        };
        let slope = grad(1, 0).hypot(grad(0, 1));
        hazard[c] = step > criteria.max_step_m || slope > max_grad;
    }
    hazard
}

/// Exact Euclidean distance (metres, between cell centres) from every cell to the
/// nearest `true` cell: Felzenszwalb & Huttenlocher's separable squared-distance
/// transform, O(cells).
fn distance_transform(mask: &Grid<bool>) -> Grid<f32> {
    let geo = *mask.geometry();
    let (cols, rows) = (geo.cols as usize, geo.rows as usize);
    let mut d2: Vec<f64> = mask
        .as_slice()
        .iter()
        .map(|&m| if m { 0.0 } else { f64::INFINITY })
        .collect();
    let mut line = Vec::new();
    for row in 0..rows {
        line.clear();
        line.extend_from_slice(&d2[row * cols..(row + 1) * cols]);
        let out = lower_envelope(&line);
        d2[row * cols..(row + 1) * cols].copy_from_slice(&out);
    }
    for col in 0..cols {
        line.clear();
        line.extend((0..rows).map(|row| d2[row * cols + col]));
        for (row, v) in lower_envelope(&line).into_iter().enumerate() {
            d2[row * cols + col] = v;
        }
    }
    let mut out = Grid::filled(geo, f32::INFINITY);
    for (o, v) in out.as_mut_slice().iter_mut().zip(&d2) {
        *o = (v.sqrt() * geo.resolution_m) as f32;
    }
    out
}

/// 1-D squared distance transform `out[q] = min_p (q − p)² + f[p]` (in cells²).
fn lower_envelope(f: &[f64]) -> Vec<f64> {
    let n = f.len();
    let mut out = vec![f64::INFINITY; n];
    let sites: Vec<usize> = (0..n).filter(|&p| f[p].is_finite()).collect();
    if sites.is_empty() {
        return out;
    }
    let intersect = |p: usize, q: usize| {
        let (pf, qf) = (p as f64, q as f64);
        ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * (qf - pf))
    };
    let mut v: Vec<usize> = Vec::with_capacity(sites.len());
    let mut z: Vec<f64> = Vec::with_capacity(sites.len() + 1);
    for &q in &sites {
        while let Some(&p) = v.last() {
            if intersect(p, q) <= *z.last().unwrap_or(&f64::NEG_INFINITY) {
                v.pop();
                z.pop();
            } else {
                break;
            }
        }
        let boundary = v.last().map_or(f64::NEG_INFINITY, |&p| intersect(p, q));
        v.push(q);
        z.push(boundary);
    }
    let mut k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        while k + 1 < v.len() && z[k + 1] < q as f64 {
            k += 1;
        }
        let d = q as f64 - v[k] as f64;
        *o = d * d + f[v[k]];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn distance_transform_matches_brute_force() {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(1.6, 1.2), 0.04);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut mask = Grid::filled(geo, false);
        for c in geo.bounds().iter() {
            mask[c] = rng.random_bool(0.01);
        }
        let fast = distance_transform(&mask);
        let sites: Vec<_> = geo.bounds().iter().filter(|c| mask[*c]).collect();
        assert!(!sites.is_empty());
        for c in geo.bounds().iter() {
            let brute = sites
                .iter()
                .map(|s| (geo.center_of(*s) - geo.center_of(c)).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                (f64::from(fast[c]) - brute).abs() < 1e-5,
                "{c:?}: {} vs {brute}",
                fast[c]
            );
        }
    }

    #[test]
    fn empty_mask_gives_infinite_distance() {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(0.4, 0.4), 0.1);
        let d = distance_transform(&Grid::filled(geo, false));
        assert!(d.as_slice().iter().all(|v| v.is_infinite()));
    }
}
