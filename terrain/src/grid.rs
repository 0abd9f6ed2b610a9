//! Grid geometry shared by every layer: where a cell is, which cells a shape covers.
//!
//! Frame: the map frame, x east, y north, metres. Cell `(col, row)` covers
//! `[origin.x + col·res, origin.x + (col+1)·res) × [origin.y + row·res, …)`.
//! Storage is row-major (`row * cols + col`). Accessors follow parry's naming: `cell_at`
//! returns `None` outside the grid, `clamped_cell_at` never fails.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

/// A cell's integer position in a grid; `col` runs along x, `row` along y.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct CellIndex {
    pub col: u32,
    pub row: u32,
}

impl CellIndex {
    pub const fn new(col: u32, row: u32) -> Self {
        Self { col, row }
    }
}

/// A half-open rectangle of cells `[min, max)`; empty when any side has no extent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CellRect {
    pub min: CellIndex,
    pub max: CellIndex,
}

impl Default for CellRect {
    /// The empty rectangle.
    fn default() -> Self {
        Self::EMPTY
    }
}

impl CellRect {
    pub const EMPTY: CellRect = CellRect {
        min: CellIndex::new(0, 0),
        max: CellIndex::new(0, 0),
    };

    pub fn is_empty(&self) -> bool {
        self.max.col <= self.min.col || self.max.row <= self.min.row
    }

    pub fn cols(&self) -> u32 {
        self.max.col.saturating_sub(self.min.col)
    }

    pub fn rows(&self) -> u32 {
        self.max.row.saturating_sub(self.min.row)
    }

    pub fn cell_count(&self) -> usize {
        self.cols() as usize * self.rows() as usize
    }

    pub fn contains(&self, c: CellIndex) -> bool {
        c.col >= self.min.col
            && c.col < self.max.col
            && c.row >= self.min.row
            && c.row < self.max.row
    }

    /// Smallest rectangle holding both; the empty rectangle is the identity.
    pub fn union(&self, other: &CellRect) -> CellRect {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        CellRect {
            min: CellIndex::new(
                self.min.col.min(other.min.col),
                self.min.row.min(other.min.row),
            ),
            max: CellIndex::new(
                self.max.col.max(other.max.col),
                self.max.row.max(other.max.row),
            ),
        }
    }

    /// Grows the rectangle by `margin` cells on each side, clipped to `bounds`.
    pub fn grown(&self, margin: u32, bounds: &CellRect) -> CellRect {
        if self.is_empty() {
            return *self;
        }
        CellRect {
            min: CellIndex::new(
                self.min.col.saturating_sub(margin).max(bounds.min.col),
                self.min.row.saturating_sub(margin).max(bounds.min.row),
            ),
            max: CellIndex::new(
                (self.max.col + margin).min(bounds.max.col),
                (self.max.row + margin).min(bounds.max.row),
            ),
        }
    }

    /// Every cell, row by row.
    pub fn iter(&self) -> impl Iterator<Item = CellIndex> + use<> {
        let r = *self;
        (r.min.row..r.max.row.max(r.min.row)).flat_map(move |row| {
            (r.min.col..r.max.col.max(r.min.col)).map(move |col| CellIndex::new(col, row))
        })
    }
}

/// Where a grid lies: resolution, the map-frame position of cell (0, 0)'s lower-left
/// corner, and its size in cells.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridGeometry {
    pub resolution_m: f64,
    pub origin_m: [f64; 2],
    pub cols: u32,
    pub rows: u32,
}

impl GridGeometry {
    /// A grid covering at least `[min, max]` at `resolution_m`.
    pub fn covering(min: Point2<f64>, max: Point2<f64>, resolution_m: f64) -> Self {
        let cols = ((max.x - min.x) / resolution_m).ceil().max(1.0) as u32;
        let rows = ((max.y - min.y) / resolution_m).ceil().max(1.0) as u32;
        Self {
            resolution_m,
            origin_m: [min.x, min.y],
            cols,
            rows,
        }
    }

    pub fn cell_count(&self) -> usize {
        self.cols as usize * self.rows as usize
    }

    pub fn bounds(&self) -> CellRect {
        CellRect {
            min: CellIndex::new(0, 0),
            max: CellIndex::new(self.cols, self.rows),
        }
    }

    /// Row-major storage offset of a cell; the caller guarantees it is inside.
    #[inline]
    pub fn linear(&self, c: CellIndex) -> usize {
        c.row as usize * self.cols as usize + c.col as usize
    }

    /// Inverse of [`linear`](Self::linear).
    #[inline]
    pub fn from_linear(&self, i: usize) -> CellIndex {
        CellIndex::new(
            (i % self.cols as usize) as u32,
            (i / self.cols as usize) as u32,
        )
    }

    /// The cell holding `p`, or `None` outside the grid (NaN is outside).
    #[inline]
    pub fn cell_at(&self, p: Point2<f64>) -> Option<CellIndex> {
        let fx = (p.x - self.origin_m[0]) / self.resolution_m;
        let fy = (p.y - self.origin_m[1]) / self.resolution_m;
        if !(fx >= 0.0 && fy >= 0.0 && fx < self.cols as f64 && fy < self.rows as f64) {
            return None;
        }
        Some(CellIndex::new(fx as u32, fy as u32))
    }

    /// The cell holding `p`, or the nearest border cell when `p` is outside.
    pub fn clamped_cell_at(&self, p: Point2<f64>) -> CellIndex {
        let fx = ((p.x - self.origin_m[0]) / self.resolution_m).floor();
        let fy = ((p.y - self.origin_m[1]) / self.resolution_m).floor();
        let col = if fx.is_nan() {
            0.0
        } else {
            fx.clamp(0.0, (self.cols - 1) as f64)
        };
        let row = if fy.is_nan() {
            0.0
        } else {
            fy.clamp(0.0, (self.rows - 1) as f64)
        };
        CellIndex::new(col as u32, row as u32)
    }

    /// Map-frame centre of a cell.
    #[inline]
    pub fn center_of(&self, c: CellIndex) -> Point2<f64> {
        Point2::new(
            self.origin_m[0] + (c.col as f64 + 0.5) * self.resolution_m,
            self.origin_m[1] + (c.row as f64 + 0.5) * self.resolution_m,
        )
    }

    /// Cells whose centre lies in the axis-aligned box `[min, max]`, clipped to the grid.
    pub fn rect_covering(&self, min: Point2<f64>, max: Point2<f64>) -> CellRect {
        let to_idx = |v: f64, o: f64, n: u32| -> u32 {
            let f = ((v - o) / self.resolution_m - 0.5).ceil();
            if f.is_nan() {
                0
            } else {
                f.clamp(0.0, n as f64) as u32
            }
        };
        let lo = |v: f64, o: f64, n: u32| to_idx(v, o, n);
        let hi = |v: f64, o: f64, n: u32| {
            let f = ((v - o) / self.resolution_m - 0.5).floor() + 1.0;
            if f.is_nan() {
                0
            } else {
                f.clamp(0.0, n as f64) as u32
            }
        };
        CellRect {
            min: CellIndex::new(
                lo(min.x, self.origin_m[0], self.cols),
                lo(min.y, self.origin_m[1], self.rows),
            ),
            max: CellIndex::new(
                hi(max.x, self.origin_m[0], self.cols),
                hi(max.y, self.origin_m[1], self.rows),
            ),
        }
    }

    /// Cells whose centre lies within `radius_m` of `center`.
    pub fn cells_in_circle(
        &self,
        center: Point2<f64>,
        radius_m: f64,
    ) -> impl Iterator<Item = CellIndex> + use<> {
        let geo = *self;
        let r = Point2::new(radius_m, radius_m).coords;
        let rect = self.rect_covering(center - r, center + r);
        let r2 = radius_m * radius_m;
        rect.iter()
            .filter(move |c| (geo.center_of(*c) - center).norm_squared() <= r2)
    }

    /// Cells whose centre lies within `radius_m` of the segment `a`–`b`: the convex hull
    /// of the two end circles (a capsule), as the planner's edge check needs.
    pub fn cells_in_capsule(
        &self,
        a: Point2<f64>,
        b: Point2<f64>,
        radius_m: f64,
    ) -> impl Iterator<Item = CellIndex> + use<> {
        let geo = *self;
        let r = Point2::new(radius_m, radius_m).coords;
        let min = Point2::new(a.x.min(b.x), a.y.min(b.y));
        let max = Point2::new(a.x.max(b.x), a.y.max(b.y));
        let rect = self.rect_covering(min - r, max + r);
        let r2 = radius_m * radius_m;
        rect.iter()
            .filter(move |c| segment_distance_squared(geo.center_of(*c), a, b) <= r2)
    }
}

/// Squared distance from `p` to the segment `a`–`b`.
#[inline]
pub fn segment_distance_squared(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm_squared()
}

/// One value per cell over a geometry; `f32::NAN` conventionally means unknown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid<T> {
    geometry: GridGeometry,
    data: Vec<T>,
}

impl<T: Clone> Grid<T> {
    pub fn filled(geometry: GridGeometry, value: T) -> Self {
        Self {
            data: vec![value; geometry.cell_count()],
            geometry,
        }
    }
}

impl<T> Grid<T> {
    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    pub fn as_slice(&self) -> &[T] {
        &self.data
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }

    /// The value of a cell, or `None` outside the grid.
    #[inline]
    pub fn get(&self, c: CellIndex) -> Option<&T> {
        if c.col < self.geometry.cols && c.row < self.geometry.rows {
            self.data.get(self.geometry.linear(c))
        } else {
            None
        }
    }

    #[inline]
    pub fn get_mut(&mut self, c: CellIndex) -> Option<&mut T> {
        if c.col < self.geometry.cols && c.row < self.geometry.rows {
            let i = self.geometry.linear(c);
            self.data.get_mut(i)
        } else {
            None
        }
    }
}

impl<T> std::ops::Index<CellIndex> for Grid<T> {
    type Output = T;
    /// Panics outside the grid: use [`Grid::get`] for untrusted indices.
    #[inline]
    fn index(&self, c: CellIndex) -> &T {
        &self.data[self.geometry.linear(c)]
    }
}

impl<T> std::ops::IndexMut<CellIndex> for Grid<T> {
    #[inline]
    fn index_mut(&mut self, c: CellIndex) -> &mut T {
        let i = self.geometry.linear(c);
        &mut self.data[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geo() -> GridGeometry {
        GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(1.0, 0.5), 0.1)
    }

    #[test]
    fn cell_lookup_round_trips() {
        let g = geo();
        assert_eq!((g.cols, g.rows), (10, 5));
        let c = g.cell_at(Point2::new(0.35, 0.21)).unwrap();
        assert_eq!(c, CellIndex::new(3, 2));
        assert!((g.center_of(c) - Point2::new(0.35, 0.25)).norm() < 1e-12);
        assert_eq!(g.cell_at(Point2::new(-0.01, 0.2)), None);
        assert_eq!(g.cell_at(Point2::new(f64::NAN, 0.2)), None);
        assert_eq!(
            g.clamped_cell_at(Point2::new(5.0, -3.0)),
            CellIndex::new(9, 0)
        );
        assert_eq!(g.from_linear(g.linear(c)), c);
    }

    #[test]
    fn capsule_matches_brute_force() {
        let g = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(4.0, 3.0), 0.04);
        let (a, b, r) = (Point2::new(0.7, 0.4), Point2::new(3.1, 2.2), 0.3);
        let mut fast: Vec<_> = g.cells_in_capsule(a, b, r).collect();
        let mut brute: Vec<_> = g
            .bounds()
            .iter()
            .filter(|c| segment_distance_squared(g.center_of(*c), a, b) <= r * r)
            .collect();
        fast.sort();
        brute.sort();
        assert!(!brute.is_empty());
        assert_eq!(fast, brute);
    }

    #[test]
    fn circle_is_clipped_at_the_border() {
        let g = geo();
        let cells: Vec<_> = g.cells_in_circle(Point2::new(0.0, 0.0), 0.2).collect();
        assert!(cells.iter().all(|c| g.get_linear_ok(*c)));
        assert_eq!(cells.len(), 3); // centres (0.05,0.05), (0.15,0.05), (0.05,0.15)
    }

    impl GridGeometry {
        fn get_linear_ok(&self, c: CellIndex) -> bool {
            c.col < self.cols && c.row < self.rows
        }
    }
}
