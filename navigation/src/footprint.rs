//! Exact capsule queries on a traversability grid in O(rows) instead of O(cells).
//!
//! A capsule (the convex hull of the footprint circles at both ends of an edge) meets each
//! grid row in one contiguous run of cells, because the capsule is convex. Per row we
//! compute that run analytically, snap its ends with the exact predicate that
//! [`GridGeometry::cells_in_capsule`] uses (cell centre within `radius` of the segment), and
//! read the number of blocked cells and the traversability sum of the run from row prefix
//! sums. The result is cell-for-cell the same set as `cells_in_capsule`; a row with a blocked
//! cell ends the query early. A distance transform to the nearest blocked cell would make the
//! validity test similarly cheap, but it cannot give the traversability sum the cost needs and
//! is exact only at cell centres; row sums give both, exactly.

use std::ops::ControlFlow;

use nalgebra::Point2;
use terrain::grid::{CellRect, Grid, GridGeometry};

/// Number of cells and summed traversability inside a capsule that has no blocked cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CapsuleStats {
    pub cell_count: u32,
    pub traversability_sum: f64,
}

/// Row prefix sums of the blocked mask and of the effective traversability of a grid.
#[derive(Debug, Clone)]
pub struct FootprintIndex {
    geometry: GridGeometry,
    /// `rows × (cols + 1)`: number of blocked cells left of each column boundary.
    blocked_prefix: Vec<u32>,
    /// `rows × (cols + 1)`: summed effective traversability left of each column boundary.
    traversability_prefix: Vec<f64>,
}

impl FootprintIndex {
    /// Builds the sums in O(cells). NaN cells count as `unknown_traversability`; values are
    /// clamped to [0, 1]; a cell is blocked when its effective value is `<= min_traversability`.
    pub fn new(grid: &Grid<f32>, unknown_traversability: f32, min_traversability: f32) -> Self {
        let geometry = *grid.geometry();
        let len = geometry.rows as usize * (geometry.cols as usize + 1);
        let mut index = Self {
            geometry,
            blocked_prefix: vec![0; len],
            traversability_prefix: vec![0.0; len],
        };
        index.refresh(
            grid,
            geometry.bounds(),
            unknown_traversability,
            min_traversability,
        );
        index
    }

    /// Rebuilds the sums of the rows that `changed` spans, from its first column on, so
    /// a map that changes in a small area costs O(changed rows × cols), not O(cells).
    /// `grid` must have this index's geometry; otherwise the index is rebuilt whole.
    pub fn refresh(
        &mut self,
        grid: &Grid<f32>,
        changed: CellRect,
        unknown_traversability: f32,
        min_traversability: f32,
    ) {
        if *grid.geometry() != self.geometry {
            *self = Self::new(grid, unknown_traversability, min_traversability);
            return;
        }
        let cols = self.geometry.cols as usize;
        let stride = cols + 1;
        let first_col = (changed.min.col as usize).min(cols);
        let rows = changed.min.row.min(self.geometry.rows)..changed.max.row.min(self.geometry.rows);
        for row in rows {
            let offset = row as usize * stride;
            let values = &grid.as_slice()[row as usize * cols..][..cols];
            let (mut blocked, mut sum) = (
                self.blocked_prefix[offset + first_col],
                self.traversability_prefix[offset + first_col],
            );
            for (col, &value) in values.iter().enumerate().skip(first_col) {
                let effective = effective_traversability(value, unknown_traversability);
                blocked += u32::from(effective <= min_traversability);
                sum += f64::from(effective);
                self.blocked_prefix[offset + col + 1] = blocked;
                self.traversability_prefix[offset + col + 1] = sum;
            }
        }
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    /// `true` when no cell whose centre lies within `radius_m` of segment `a`–`b` is blocked.
    /// Does not check that the capsule lies inside the grid.
    ///
    /// Two box tests decide most queries from the row sums alone, two look-ups per row and
    /// no geometry: no blocked cell in the capsule's bounding box means free, and a blocked
    /// cell in the square inscribed in either end circle means blocked. Only what they leave
    /// open (a blocked cell near the capsule's boundary) takes the exact row runs.
    pub fn capsule_is_free(&self, a: Point2<f64>, b: Point2<f64>, radius_m: f64) -> bool {
        // The margin keeps every centre the exact predicate accepts inside the box.
        let outer = radius_m + 1e-9;
        let r = nalgebra::Vector2::new(outer, outer);
        let min = Point2::new(a.x.min(b.x), a.y.min(b.y));
        let max = Point2::new(a.x.max(b.x), a.y.max(b.y));
        if !self.any_blocked_in(self.geometry.rect_covering(min - r, max + r)) {
            return true;
        }
        // Centres within the inscribed square are within `radius_m`: the margin keeps that
        // true after rounding.
        let half = radius_m * std::f64::consts::FRAC_1_SQRT_2 * (1.0 - 1e-9);
        let inner = nalgebra::Vector2::new(half, half);
        if [a, b]
            .iter()
            .any(|&c| self.any_blocked_in(self.geometry.rect_covering(c - inner, c + inner)))
        {
            return false;
        }
        self.for_each_row_run(a, b, radius_m, |offset, lo, hi| {
            if self.blocked_prefix[offset + hi + 1] > self.blocked_prefix[offset + lo] {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .is_continue()
    }

    /// Whether any cell of `rect` is blocked.
    fn any_blocked_in(&self, rect: CellRect) -> bool {
        if rect.min.col >= rect.max.col {
            return false;
        }
        let stride = self.geometry.cols as usize + 1;
        (rect.min.row..rect.max.row).any(|row| {
            let offset = row as usize * stride;
            self.blocked_prefix[offset + rect.max.col as usize]
                > self.blocked_prefix[offset + rect.min.col as usize]
        })
    }

    /// Cell count and traversability sum of the capsule, or `None` if a cell in it is blocked.
    pub fn capsule_stats(
        &self,
        a: Point2<f64>,
        b: Point2<f64>,
        radius_m: f64,
    ) -> Option<CapsuleStats> {
        let mut stats = CapsuleStats {
            cell_count: 0,
            traversability_sum: 0.0,
        };
        let flow = self.for_each_row_run(a, b, radius_m, |offset, lo, hi| {
            if self.blocked_prefix[offset + hi + 1] > self.blocked_prefix[offset + lo] {
                return ControlFlow::Break(());
            }
            stats.cell_count += (hi + 1 - lo) as u32;
            stats.traversability_sum += self.traversability_prefix[offset + hi + 1]
                - self.traversability_prefix[offset + lo];
            ControlFlow::Continue(())
        });
        flow.is_continue().then_some(stats)
    }

    /// Calls `f(row_offset, first_col, last_col)` for every row's run of capsule cells.
    fn for_each_row_run(
        &self,
        a: Point2<f64>,
        b: Point2<f64>,
        radius_m: f64,
        mut f: impl FnMut(usize, usize, usize) -> ControlFlow<()>,
    ) -> ControlFlow<()> {
        let geo = &self.geometry;
        let r = nalgebra::Vector2::new(radius_m, radius_m);
        let min = Point2::new(a.x.min(b.x), a.y.min(b.y));
        let max = Point2::new(a.x.max(b.x), a.y.max(b.y));
        let rect = geo.rect_covering(min - r, max + r);
        let stride = geo.cols as usize + 1;
        let capsule = Capsule::new(a, b, radius_m);
        for row in rect.min.row..rect.max.row {
            let y = geo.origin_m[1] + (f64::from(row) + 0.5) * geo.resolution_m;
            if let Some((lo, hi)) = self.row_run(&capsule, y) {
                f(row as usize * stride, lo, hi)?;
            }
        }
        ControlFlow::Continue(())
    }

    /// First and last column of the row at height `y` whose centres lie within the capsule.
    fn row_run(&self, capsule: &Capsule, y: f64) -> Option<(usize, usize)> {
        let geo = &self.geometry;
        let (x_lo, x_hi) = capsule.row_interval(y)?;
        let inv_res = 1.0 / geo.resolution_m;
        let to_col = |x: f64| (x - geo.origin_m[0]) * inv_res - 0.5;
        let last = i64::from(geo.cols) - 1;
        let mut lo = ceil_i64(to_col(x_lo)).max(0);
        let mut hi = floor_i64(to_col(x_hi)).min(last);
        // `GridGeometry::center_of` of (col, row), with the row's y.
        let inside = |col: i64| {
            let centre = Point2::new(
                geo.origin_m[0] + ((col as u32) as f64 + 0.5) * geo.resolution_m,
                y,
            );
            capsule.distance_squared(centre) <= capsule.r2
        };
        // Snap both ends to the exact predicate (rounding at ties only moves them by a cell).
        while lo > 0 && lo <= last + 1 && inside(lo - 1) {
            lo -= 1;
        }
        while lo <= hi && !inside(lo) {
            lo += 1;
        }
        while hi >= -1 && hi < last && inside(hi + 1) {
            hi += 1;
        }
        while hi >= lo && !inside(hi) {
            hi -= 1;
        }
        (lo <= hi).then_some((lo as usize, hi as usize))
    }
}

/// `x.ceil() as i64` without a call: baseline x86-64 has no rounding instruction, so `ceil`
/// is a libm call, and the row runs make two per row. Exact for every `x`, NaN to 0 and
/// saturating like `as`.
#[inline]
fn ceil_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) < x {
        t.saturating_add(1)
    } else {
        t
    }
}

/// `x.floor() as i64`, as [`ceil_i64`].
#[inline]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// A capsule with the terms every row query of it reuses, computed once per query by the
/// same operations as before, so every result keeps its bits.
struct Capsule {
    a: Point2<f64>,
    b: Point2<f64>,
    radius_m: f64,
    r2: f64,
    ab: nalgebra::Vector2<f64>,
    len2: f64,
    length: f64,
    /// `ab / length`, zero for a point.
    u: nalgebra::Vector2<f64>,
    /// `1 / u` per component, for the row interval.
    inv_u: nalgebra::Vector2<f64>,
}

impl Capsule {
    fn new(a: Point2<f64>, b: Point2<f64>, radius_m: f64) -> Self {
        let ab = b - a;
        let length = ab.norm();
        let u = if length > 0.0 {
            ab / length
        } else {
            nalgebra::Vector2::zeros()
        };
        Self {
            a,
            b,
            radius_m,
            r2: radius_m * radius_m,
            ab,
            len2: ab.norm_squared(),
            length,
            u,
            inv_u: u.map(|c| 1.0 / c),
        }
    }

    /// `terrain::grid::segment_distance_squared(p, a, b)`, operation for operation.
    #[inline]
    fn distance_squared(&self, p: Point2<f64>) -> f64 {
        let t = if self.len2 > 0.0 {
            ((p - self.a).dot(&self.ab) / self.len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p - (self.a + self.ab * t)).norm_squared()
    }

    /// The x-interval where the horizontal line at `y` meets the capsule.
    ///
    /// The capsule is the union of the two end discs and the band of points that project
    /// onto the segment within `radius_m`; all three are convex and their union is convex,
    /// so the hull of the three line intersections is the exact intersection. Only a first
    /// guess: [`FootprintIndex::row_run`] snaps its ends to the exact predicate, so it may
    /// multiply by reciprocals where the predicate divides.
    fn row_interval(&self, y: f64) -> Option<(f64, f64)> {
        let (a, r) = (self.a, self.radius_m);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for c in [self.a, self.b] {
            let dy = y - c.y;
            let w2 = r * r - dy * dy;
            if w2 >= 0.0 {
                let w = w2.sqrt();
                lo = lo.min(c.x - w);
                hi = hi.max(c.x + w);
            }
        }
        if self.length > 0.0 {
            let u = self.u;
            let dy = y - a.y;
            // In local x' = x − a.x: |x'·u.y − dy·u.x| ≤ r (band width), 0 ≤ x'·u.x + dy·u.y ≤ L.
            let band = clip(
                (f64::NEG_INFINITY, f64::INFINITY),
                u.y,
                self.inv_u.y,
                -dy * u.x,
                -r,
                r,
            )
            .and_then(|iv| clip(iv, u.x, self.inv_u.x, dy * u.y, 0.0, self.length));
            if let Some((b_lo, b_hi)) = band {
                lo = lo.min(a.x + b_lo);
                hi = hi.max(a.x + b_hi);
            }
        }
        (lo <= hi).then_some((lo, hi))
    }
}

/// The traversability the planner uses for a stored value: unknown for NaN, else clamped.
#[inline]
pub fn effective_traversability(value: f32, unknown_traversability: f32) -> f32 {
    if value.is_nan() {
        unknown_traversability
    } else {
        value.clamp(0.0, 1.0)
    }
}

/// Intersects `interval` with `{x : lo ≤ coef·x + offset ≤ hi}`; `inv_coef` is `1 / coef`.
fn clip(
    interval: (f64, f64),
    coef: f64,
    inv_coef: f64,
    offset: f64,
    lo: f64,
    hi: f64,
) -> Option<(f64, f64)> {
    let (mut x_lo, mut x_hi) = interval;
    if coef.abs() < 1e-12 {
        if offset < lo || offset > hi {
            return None;
        }
    } else {
        let (p, q) = ((lo - offset) * inv_coef, (hi - offset) * inv_coef);
        x_lo = x_lo.max(p.min(q));
        x_hi = x_hi.min(p.max(q));
    }
    (x_lo <= x_hi).then_some((x_lo, x_hi))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use terrain::CellIndex;
    use terrain::grid::segment_distance_squared;

    fn random_grid(rng: &mut ChaCha8Rng) -> Grid<f32> {
        let res = rng.random_range(0.03..0.1);
        let geo = GridGeometry::covering(
            Point2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)),
            Point2::new(rng.random_range(3.0..6.0), rng.random_range(3.0..6.0)),
            res,
        );
        let blocked_fraction = rng.random_range(0.0..0.02);
        let mut grid = Grid::filled(geo, 1.0f32);
        for v in grid.as_mut_slice() {
            let u: f64 = rng.random();
            *v = if u < blocked_fraction {
                0.0
            } else if u < 0.05 {
                f32::NAN
            } else {
                rng.random_range(0.2..1.0)
            };
        }
        grid
    }

    /// Brute force: every cell of the grid tested against the segment distance.
    fn brute(grid: &Grid<f32>, a: Point2<f64>, b: Point2<f64>, r: f64) -> Option<CapsuleStats> {
        let geo = grid.geometry();
        let mut stats = CapsuleStats {
            cell_count: 0,
            traversability_sum: 0.0,
        };
        for c in geo.bounds().iter() {
            if segment_distance_squared(geo.center_of(c), a, b) <= r * r {
                let v = effective_traversability(grid[c], 0.1);
                if v <= 0.05 {
                    return None;
                }
                stats.cell_count += 1;
                stats.traversability_sum += f64::from(v);
            }
        }
        Some(stats)
    }

    #[test]
    fn capsule_queries_equal_brute_force_on_random_grids() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut free, mut blocked) = (0, 0);
        for _ in 0..40 {
            let grid = random_grid(&mut rng);
            let index = FootprintIndex::new(&grid, 0.1, 0.05);
            for _ in 0..60 {
                // Segments may start or end outside the grid and may be degenerate.
                let p = |rng: &mut ChaCha8Rng| {
                    Point2::new(rng.random_range(-3.0..7.0), rng.random_range(-3.0..7.0))
                };
                let a = p(&mut rng);
                let b = if rng.random_bool(0.1) { a } else { p(&mut rng) };
                let r = rng.random_range(0.05..0.6);
                let expected = brute(&grid, a, b, r);
                let got = index.capsule_stats(a, b, r);
                assert_eq!(index.capsule_is_free(a, b, r), expected.is_some());
                match (expected, got) {
                    (None, None) => blocked += 1,
                    (Some(e), Some(g)) => {
                        assert_eq!(e.cell_count, g.cell_count, "a {a:?} b {b:?} r {r}");
                        assert!((e.traversability_sum - g.traversability_sum).abs() < 1e-6);
                        free += 1;
                    }
                    (e, g) => panic!("mismatch a {a:?} b {b:?} r {r}: brute {e:?} fast {g:?}"),
                }
            }
        }
        // Both outcomes must be exercised for the comparison to mean anything.
        assert!(free > 300 && blocked > 300, "free {free} blocked {blocked}");
    }

    /// A refreshed index answers every query as one built from scratch on the new grid.
    #[test]
    fn refreshing_the_changed_rows_equals_a_rebuild() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let mut grid = random_grid(&mut rng);
            let mut index = FootprintIndex::new(&grid, 0.1, 0.05);
            let g = *grid.geometry();
            let min = CellIndex::new(rng.random_range(0..g.cols), rng.random_range(0..g.rows));
            let max = CellIndex::new(
                rng.random_range(min.col + 1..=g.cols),
                rng.random_range(min.row + 1..=g.rows),
            );
            let changed = CellRect { min, max };
            for cell in changed.iter() {
                grid[cell] = if rng.random_bool(0.1) {
                    0.0
                } else {
                    rng.random_range(0.2..1.0)
                };
            }
            index.refresh(&grid, changed, 0.1, 0.05);
            let rebuilt = FootprintIndex::new(&grid, 0.1, 0.05);
            assert_eq!(index.blocked_prefix, rebuilt.blocked_prefix);
            for (a, b) in index
                .traversability_prefix
                .iter()
                .zip(&rebuilt.traversability_prefix)
            {
                assert!((a - b).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn axis_aligned_segments_match_brute_force() {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(2.0, 2.0), 0.05);
        let mut grid = Grid::filled(geo, 0.5f32);
        grid[terrain::CellIndex::new(20, 20)] = 0.0;
        let index = FootprintIndex::new(&grid, 0.1, 0.05);
        for (a, b) in [
            (Point2::new(0.3, 1.0), Point2::new(1.7, 1.0)),
            (Point2::new(1.0, 0.3), Point2::new(1.0, 1.7)),
            (Point2::new(0.3, 0.5), Point2::new(1.7, 0.5)),
            (Point2::new(0.5, 0.3), Point2::new(0.5, 1.7)),
        ] {
            for r in [0.1, 0.3, 0.47, 0.5] {
                assert_eq!(
                    index.capsule_stats(a, b, r),
                    brute(&grid, a, b, r),
                    "{a:?} {b:?} {r}"
                );
            }
        }
    }
}
