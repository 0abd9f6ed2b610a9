//! Traversability from the elevation map (paper II-D).
//!
//! Per cell, over square windows (Chebyshev radius in cells, clipped at the map border,
//! unknown cells skipped):
//! - slope: angle of the least-squares plane `z = a + b·x + c·y` through the known
//!   heights within the plane radius, `atan(|∇z|)`;
//! - roughness: standard deviation of those heights from the plane;
//! - step: max − min of the known heights within the step radius.
//!
//! Each is divided by its critical value; if any exceeds 1 the cell gets 0, otherwise
//! `1 − weighted mean` of the three, in [0, 1]. An unknown cell, or a plane fit over fewer
//! than 3 known or collinear cells (with no characteristic over its limit), gives NaN.
//!
//! The windows are evaluated separably (column sums, then row sums) with a fixed
//! summation order per cell, so recomputing a sub-rectangle gives bit-identical values to a
//! full recompute. Cost per cell is `O(window width)`.

use serde::{Deserialize, Serialize};

use crate::TerrainError;
use crate::elevation::ElevationMap;
use crate::grid::{CellIndex, CellRect, Grid, GridGeometry};

/// Critical values, weights and window radii.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraversabilityParams {
    pub slope_critical_rad: f32,
    pub roughness_critical_m: f32,
    pub step_critical_m: f32,
    pub slope_weight: f32,
    pub roughness_weight: f32,
    pub step_weight: f32,
    /// Radius (m) of the plane fit; rounded to whole cells, at least one.
    pub plane_radius_m: f64,
    /// Radius (m) of the step window; rounded to whole cells, at least one.
    pub step_radius_m: f64,
}

impl Default for TraversabilityParams {
    /// For a ~0.5 m quadruped on a 4 cm grid: slope 30°, roughness 5 cm, step 13 cm;
    /// weights 0.4 / 0.2 / 0.4; plane and step radius 8 cm (5 × 5 cells), so a 14° ramp
    /// scores about 0.69 and a drop edge closes only the 2 cells on either side of it.
    fn default() -> Self {
        Self {
            slope_critical_rad: 30f32.to_radians(),
            roughness_critical_m: 0.05,
            step_critical_m: 0.13,
            slope_weight: 0.4,
            roughness_weight: 0.2,
            step_weight: 0.4,
            plane_radius_m: 0.08,
            step_radius_m: 0.04,
        }
    }
}

impl TraversabilityParams {
    /// Checks that critical values are positive and the weights non-negative with a
    /// positive sum; other values make every result meaningless (but never panic).
    pub fn validate(&self) -> Result<(), TerrainError> {
        let critical = [
            self.slope_critical_rad,
            self.roughness_critical_m,
            self.step_critical_m,
        ];
        if !critical.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(TerrainError::InvalidParams(
                "critical values must be positive",
            ));
        }
        let weights = [self.slope_weight, self.roughness_weight, self.step_weight];
        if !weights.iter().all(|w| w.is_finite() && *w >= 0.0) || weights.iter().sum::<f32>() <= 0.0
        {
            return Err(TerrainError::InvalidParams(
                "weights must be non-negative with a positive sum",
            ));
        }
        if !(self.plane_radius_m.is_finite() && self.step_radius_m.is_finite()) {
            return Err(TerrainError::InvalidParams("radii must be finite"));
        }
        Ok(())
    }

    /// Half-width in cells of the plane-fit window at `resolution_m`.
    pub fn plane_half_width_cells(&self, resolution_m: f64) -> u32 {
        half_width_cells(self.plane_radius_m, resolution_m)
    }

    /// Half-width in cells of the step window at `resolution_m`.
    pub fn step_half_width_cells(&self, resolution_m: f64) -> u32 {
        half_width_cells(self.step_radius_m, resolution_m)
    }

    /// Traversability in [0, 1] from slope (rad), roughness (m) and step (m): 0 when any
    /// exceeds its critical value, NaN when none does but one is NaN.
    #[inline]
    pub fn combine(&self, slope_rad: f32, roughness_m: f32, step_m: f32) -> f32 {
        Combiner::new(self).combine(slope_rad, roughness_m, step_m)
    }
}

/// [`TraversabilityParams::combine`] with the divisions done once.
#[derive(Debug, Clone, Copy)]
struct Combiner {
    inv_critical: [f32; 3],
    weight: [f32; 3],
}

impl Combiner {
    fn new(p: &TraversabilityParams) -> Self {
        let weight_sum = p.slope_weight + p.roughness_weight + p.step_weight;
        Self {
            inv_critical: [
                1.0 / p.slope_critical_rad,
                1.0 / p.roughness_critical_m,
                1.0 / p.step_critical_m,
            ],
            weight: [
                p.slope_weight / weight_sum,
                p.roughness_weight / weight_sum,
                p.step_weight / weight_sum,
            ],
        }
    }

    #[inline]
    fn combine(&self, slope_rad: f32, roughness_m: f32, step_m: f32) -> f32 {
        let ns = slope_rad * self.inv_critical[0];
        let nr = roughness_m * self.inv_critical[1];
        let nt = step_m * self.inv_critical[2];
        if ns > 1.0 || nr > 1.0 || nt > 1.0 {
            return 0.0;
        }
        let mean = self.weight[0] * ns + self.weight[1] * nr + self.weight[2] * nt;
        (1.0 - mean).clamp(0.0, 1.0)
    }
}

fn half_width_cells(radius_m: f64, resolution_m: f64) -> u32 {
    let k = (radius_m / resolution_m).round();
    if k.is_finite() {
        k.clamp(1.0, 64.0) as u32
    } else {
        1
    }
}

/// Slope (rad), roughness (m), step (m) and traversability layers; NaN = unknown.
#[derive(Debug, Clone)]
pub struct TraversabilityMap {
    pub slope: Grid<f32>,
    pub roughness: Grid<f32>,
    pub step: Grid<f32>,
    pub traversability: Grid<f32>,
    params: TraversabilityParams,
    scratch: RowScratch,
}

/// Sums over the plane window: known-cell count, coordinates in cells relative to the
/// window centre, heights (m), one value per column of a row.
#[derive(Debug, Clone, Default)]
struct PlaneSums {
    n: Vec<f64>,
    sx: Vec<f64>,
    sxx: Vec<f64>,
    sy: Vec<f64>,
    syy: Vec<f64>,
    sxy: Vec<f64>,
    sz: Vec<f64>,
    sxz: Vec<f64>,
    syz: Vec<f64>,
    szz: Vec<f64>,
}

impl PlaneSums {
    fn reset(&mut self, width: usize) {
        for v in [
            &mut self.n,
            &mut self.sx,
            &mut self.sxx,
            &mut self.sy,
            &mut self.syy,
            &mut self.sxy,
            &mut self.sz,
            &mut self.sxz,
            &mut self.syz,
            &mut self.szz,
        ] {
            v.clear();
            v.resize(width, 0.0);
        }
    }

    /// Adds one grid row of heights at vertical offset `dy` to columns `offset..`
    /// (vertical stage: only `n, sy, syy, sz, szz, syz` are used).
    fn add_row(&mut self, heights: &[f32], offset: usize, dy: f64) {
        let w = heights.len();
        let (n, sy, syy) = (
            &mut self.n[offset..offset + w],
            &mut self.sy[offset..offset + w],
            &mut self.syy[offset..offset + w],
        );
        let (sz, szz, syz) = (
            &mut self.sz[offset..offset + w],
            &mut self.szz[offset..offset + w],
            &mut self.syz[offset..offset + w],
        );
        for j in 0..w {
            let h = heights[j];
            let known = !h.is_nan();
            let m = if known { 1.0 } else { 0.0 };
            let z = if known { f64::from(h) } else { 0.0 };
            n[j] += m;
            sy[j] += m * dy;
            syy[j] += m * dy * dy;
            sz[j] += z;
            szz[j] += z * z;
            syz[j] += z * dy;
        }
    }

    /// Horizontal stage: adds the column sums `columns[shift..shift + width]` at
    /// horizontal offset `dx` to the window sums.
    fn add_columns(&mut self, columns: &PlaneSums, shift: usize, dx: f64) {
        let w = self.n.len();
        let r = shift..shift + w;
        let (cn, csy, csyy) = (
            &columns.n[r.clone()],
            &columns.sy[r.clone()],
            &columns.syy[r.clone()],
        );
        let (csz, cszz, csyz) = (
            &columns.sz[r.clone()],
            &columns.szz[r.clone()],
            &columns.syz[r],
        );
        let (n, sx, sxx, sy, syy) = (
            &mut self.n[..w],
            &mut self.sx[..w],
            &mut self.sxx[..w],
            &mut self.sy[..w],
            &mut self.syy[..w],
        );
        for j in 0..w {
            n[j] += cn[j];
            sx[j] += dx * cn[j];
            sxx[j] += dx * dx * cn[j];
            sy[j] += csy[j];
            syy[j] += csyy[j];
        }
        let (sxy, sz, sxz, syz, szz) = (
            &mut self.sxy[..w],
            &mut self.sz[..w],
            &mut self.sxz[..w],
            &mut self.syz[..w],
            &mut self.szz[..w],
        );
        for j in 0..w {
            sxy[j] += dx * csy[j];
            sz[j] += csz[j];
            sxz[j] += dx * csz[j];
            syz[j] += csyz[j];
            szz[j] += cszz[j];
        }
    }

    /// `(slope_rad, roughness_m)` of the least-squares plane at column `j`, NaN when
    /// fewer than 3 cells or collinear ones are known.
    #[inline]
    fn fit(&self, j: usize, inv_resolution: f64) -> (f32, f32) {
        let n = self.n[j];
        if n < 3.0 {
            return (f32::NAN, f32::NAN);
        }
        let inv_n = 1.0 / n;
        let (sx, sy, sz) = (self.sx[j], self.sy[j], self.sz[j]);
        let cxx = self.sxx[j] - sx * sx * inv_n;
        let cyy = self.syy[j] - sy * sy * inv_n;
        let cxy = self.sxy[j] - sx * sy * inv_n;
        let cxz = self.sxz[j] - sx * sz * inv_n;
        let cyz = self.syz[j] - sy * sz * inv_n;
        let czz = self.szz[j] - sz * sz * inv_n;
        let det = cxx * cyy - cxy * cxy;
        if det < 1e-6 {
            return (f32::NAN, f32::NAN);
        }
        let inv_det = 1.0 / det;
        let b = (cyy * cxz - cxy * cyz) * inv_det;
        let c = (cxx * cyz - cxy * cxz) * inv_det;
        let sse = (czz - b * cxz - c * cyz).max(0.0);
        let gradient = ((b * b + c * c).sqrt() * inv_resolution) as f32;
        (gradient.atan(), (sse * inv_n).sqrt() as f32)
    }
}

/// Column and window min/max of heights for the step window; NaN is ignored.
#[derive(Debug, Clone, Default)]
struct StepSums {
    lo: Vec<f32>,
    hi: Vec<f32>,
}

impl StepSums {
    fn reset(&mut self, width: usize) {
        self.lo.clear();
        self.lo.resize(width, f32::INFINITY);
        self.hi.clear();
        self.hi.resize(width, f32::NEG_INFINITY);
    }

    fn add(&mut self, heights: &[f32], offset: usize) {
        let lo = self.lo.iter_mut().skip(offset);
        let hi = self.hi.iter_mut().skip(offset);
        for ((lo, hi), &h) in lo.zip(hi).zip(heights) {
            *lo = lo.min(h);
            *hi = hi.max(h);
        }
    }

    fn add_shifted(&mut self, columns: &StepSums, shift: usize) {
        let src = columns.lo.iter().zip(&columns.hi).skip(shift);
        for ((lo, hi), (&clo, &chi)) in self.lo.iter_mut().zip(self.hi.iter_mut()).zip(src) {
            *lo = lo.min(clo);
            *hi = hi.max(chi);
        }
    }
}

/// Reused buffers of one output row: column (vertical) sums over the output columns
/// padded by the window half-width on both sides, then window sums per output column.
#[derive(Debug, Clone, Default)]
struct RowScratch {
    plane_columns: PlaneSums,
    plane_windows: PlaneSums,
    step_columns: StepSums,
    step_windows: StepSums,
}

impl TraversabilityMap {
    /// Computes every layer over the whole map. Cost O(cells × window width).
    pub fn compute(elevation: &ElevationMap, params: &TraversabilityParams) -> Self {
        let geometry = *elevation.geometry();
        let mut map = Self {
            slope: Grid::filled(geometry, f32::NAN),
            roughness: Grid::filled(geometry, f32::NAN),
            step: Grid::filled(geometry, f32::NAN),
            traversability: Grid::filled(geometry, f32::NAN),
            params: *params,
            scratch: RowScratch::default(),
        };
        map.compute_rect(elevation, geometry.bounds());
        map
    }

    pub fn params(&self) -> &TraversabilityParams {
        &self.params
    }

    pub fn geometry(&self) -> &GridGeometry {
        self.traversability.geometry()
    }

    /// Recomputes the cells that `changed` elevation cells can affect (`changed` grown by
    /// the window radii). Identical to a full [`compute`](Self::compute); cost proportional
    /// to the grown area. A map on another geometry is recomputed in full.
    pub fn update(&mut self, elevation: &ElevationMap, changed: CellRect) {
        let geometry = *elevation.geometry();
        if geometry != *self.geometry() {
            *self = Self::compute(elevation, &self.params);
            return;
        }
        let res = geometry.resolution_m;
        let margin = self
            .params
            .plane_half_width_cells(res)
            .max(self.params.step_half_width_cells(res));
        let bounds = geometry.bounds();
        let clipped = CellRect {
            min: changed.min,
            max: CellIndex::new(
                changed.max.col.min(bounds.max.col),
                changed.max.row.min(bounds.max.row),
            ),
        };
        let rect = clipped.grown(margin, &bounds);
        if !rect.is_empty() {
            self.compute_rect(elevation, rect);
        }
    }

    /// Traversability of a cell; `None` outside the grid or when unknown.
    pub fn traversability_of(&self, c: CellIndex) -> Option<f32> {
        self.traversability.get(c).copied().filter(|t| !t.is_nan())
    }

    /// Recomputes the cells of `out`, one row at a time. Scratch column `j` holds grid
    /// column `out.min.col − k + j`; columns outside the grid stay empty (padding), so each
    /// cell's sums are added in the same order whatever `out` is.
    fn compute_rect(&mut self, elevation: &ElevationMap, out: CellRect) {
        let geometry = *elevation.geometry();
        let inv_res = 1.0 / geometry.resolution_m;
        let kp = self.params.plane_half_width_cells(geometry.resolution_m);
        let ks = self.params.step_half_width_cells(geometry.resolution_m);
        let k = kp.max(ks) as usize;
        let cols = geometry.cols as usize;
        let out_cols = out.cols() as usize;
        let first_col = out.min.col as usize;
        // Grid columns read, and where the first one sits in the scratch.
        let in0 = first_col.saturating_sub(k);
        let in1 = (first_col + out_cols + k).min(cols);
        let offset = in0 + k - first_col;
        let heights = elevation.heights().as_slice();
        let combiner = Combiner::new(&self.params);
        let s = &mut self.scratch;
        for row in out.min.row..out.max.row {
            s.plane_columns.reset(out_cols + 2 * k);
            s.step_columns.reset(out_cols + 2 * k);
            for (rr, dy) in window(row, kp, geometry.rows) {
                let start = rr as usize * cols;
                s.plane_columns
                    .add_row(&heights[start + in0..start + in1], offset, f64::from(dy));
            }
            for (rr, _) in window(row, ks, geometry.rows) {
                let start = rr as usize * cols;
                s.step_columns
                    .add(&heights[start + in0..start + in1], offset);
            }
            s.plane_windows.reset(out_cols);
            for dx in -(kp as i64)..=kp as i64 {
                s.plane_windows
                    .add_columns(&s.plane_columns, (k as i64 + dx) as usize, dx as f64);
            }
            s.step_windows.reset(out_cols);
            for dx in -(ks as i64)..=ks as i64 {
                s.step_windows
                    .add_shifted(&s.step_columns, (k as i64 + dx) as usize);
            }
            let row_start = row as usize * cols + first_col;
            for j in 0..out_cols {
                let i = row_start + j;
                let (slope, roughness, step, traversability) = if heights[i].is_nan() {
                    (f32::NAN, f32::NAN, f32::NAN, f32::NAN)
                } else {
                    let (slope, roughness) = s.plane_windows.fit(j, inv_res);
                    let step = s.step_windows.hi[j] - s.step_windows.lo[j];
                    (
                        slope,
                        roughness,
                        step,
                        combiner.combine(slope, roughness, step),
                    )
                };
                self.slope.as_mut_slice()[i] = slope;
                self.roughness.as_mut_slice()[i] = roughness;
                self.step.as_mut_slice()[i] = step;
                self.traversability.as_mut_slice()[i] = traversability;
            }
        }
    }
}

/// Indices `center − k ..= center + k` clipped to `[0, len)`, with their signed offset.
#[inline]
fn window(center: u32, k: u32, len: u32) -> impl Iterator<Item = (u32, i32)> {
    let lo = center.saturating_sub(k);
    let hi = (center + k + 1).min(len);
    (lo..hi).map(move |i| (i, i as i32 - center as i32))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::traversability_reference;
    use nalgebra::Point2;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const RES: f64 = 0.04;

    fn geo(width_m: f64, height_m: f64) -> GridGeometry {
        GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(width_m, height_m), RES)
    }

    /// An elevation map sampled from `z(x, y)` at cell centres.
    fn map_from(geometry: GridGeometry, z: impl Fn(f64, f64) -> f64) -> ElevationMap {
        let mut heights = Grid::filled(geometry, f32::NAN);
        for c in geometry.bounds().iter() {
            let p = geometry.center_of(c);
            heights[c] = z(p.x, p.y) as f32;
        }
        ElevationMap::from_heights(geometry, heights, 1e-4).unwrap()
    }

    /// Cells at least the window margin away from the map border.
    fn interior(g: &GridGeometry, margin: u32) -> impl Iterator<Item = CellIndex> {
        CellRect {
            min: CellIndex::new(margin, margin),
            max: CellIndex::new(g.cols - margin, g.rows - margin),
        }
        .iter()
    }

    #[test]
    fn default_params_are_valid() {
        let p = TraversabilityParams::default();
        p.validate().unwrap();
        assert_eq!(p.plane_half_width_cells(RES), 2);
        assert_eq!(p.step_half_width_cells(RES), 1);
        let bad = TraversabilityParams {
            step_critical_m: 0.0,
            ..p
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn flat_plane_is_fully_traversable() {
        let g = geo(1.0, 1.0);
        let t =
            TraversabilityMap::compute(&map_from(g, |_, _| 0.3), &TraversabilityParams::default());
        for c in g.bounds().iter() {
            assert!(t.slope[c].abs() < 1e-6 && t.roughness[c].abs() < 1e-4 && t.step[c] == 0.0);
            assert!(
                (t.traversability[c] - 1.0).abs() < 1e-4,
                "{c:?} {}",
                t.traversability[c]
            );
        }
    }

    #[test]
    fn slope_below_critical_matches_the_analytic_value() {
        let p = TraversabilityParams::default();
        let g = geo(1.0, 1.0);
        for angle_deg in [5.0_f64, 14.0, 25.0] {
            let (ca, sa) = (0.4_f64.cos(), 0.4_f64.sin()); // gradient direction 0.4 rad off x
            let grad = angle_deg.to_radians().tan();
            let t = TraversabilityMap::compute(&map_from(g, |x, y| grad * (ca * x + sa * y)), &p);
            let k = p.step_half_width_cells(RES) as f64;
            // Max − min over the square window: the plane's extent along both axes.
            let step = grad * 2.0 * k * RES * (ca.abs() + sa.abs());
            let expected = 1.0
                - (p.slope_weight as f64 * angle_deg / 30.0
                    + p.step_weight as f64 * step / p.step_critical_m as f64)
                    / (p.slope_weight + p.roughness_weight + p.step_weight) as f64;
            for c in interior(&g, 2) {
                assert!((f64::from(t.slope[c]) - angle_deg.to_radians()).abs() < 1e-4);
                assert!(t.roughness[c] < 1e-4);
                assert!(
                    (f64::from(t.traversability[c]) - expected).abs() < 1e-3,
                    "{angle_deg}: {} vs {expected}",
                    t.traversability[c]
                );
            }
        }
    }

    #[test]
    fn ramp_of_14_degrees_stays_traversable() {
        let g = geo(1.0, 2.0);
        let grad = 14f64.to_radians().tan();
        let t = TraversabilityMap::compute(
            &map_from(g, |_, y| 0.5 - grad * y),
            &TraversabilityParams::default(),
        );
        assert!(interior(&g, 2).all(|c| t.traversability[c] > 0.6));
    }

    #[test]
    fn slope_over_critical_is_untraversable() {
        let p = TraversabilityParams {
            step_critical_m: 10.0,
            ..TraversabilityParams::default()
        };
        let g = geo(1.0, 1.0);
        let grad = 35f64.to_radians().tan();
        let t = TraversabilityMap::compute(&map_from(g, |x, _| grad * x), &p);
        assert!(g.bounds().iter().all(|c| t.traversability[c] == 0.0));
    }

    #[test]
    fn drop_edge_is_closed_near_the_edge_and_open_far_from_it() {
        let p = TraversabilityParams::default();
        let g = geo(2.0, 1.0);
        let edge_x = 1.0; // on a cell border: columns < 25 are high
        let t =
            TraversabilityMap::compute(&map_from(g, |x, _| if x < edge_x { 0.5 } else { 0.0 }), &p);
        // Closed wherever the step window or the plane-fit window reaches over the edge.
        let k = p
            .step_half_width_cells(RES)
            .max(p.plane_half_width_cells(RES));
        for c in g.bounds().iter() {
            let edge_col = 25_i64;
            let distance_cells = if i64::from(c.col) < edge_col {
                edge_col - 1 - i64::from(c.col)
            } else {
                i64::from(c.col) - edge_col
            };
            let tr = t.traversability[c];
            if distance_cells < i64::from(k) {
                assert_eq!(tr, 0.0, "{c:?}");
            } else {
                assert!((tr - 1.0).abs() < 1e-4, "{c:?} {tr}");
            }
        }
    }

    #[test]
    fn walkway_of_0_9_m_stays_open_in_the_middle() {
        let g = geo(1.0, 2.0);
        let (y0, y1) = (0.5, 1.4);
        let t = TraversabilityMap::compute(
            &map_from(g, |_, y| if (y0..y1).contains(&y) { 0.5 } else { 0.0 }),
            &TraversabilityParams::default(),
        );
        let col = g.cols / 2;
        let open: Vec<f64> = (0..g.rows)
            .filter(|r| t.traversability[CellIndex::new(col, *r)] > 0.99)
            .map(|r| g.center_of(CellIndex::new(col, r)).y)
            .filter(|y| (y0..y1).contains(y))
            .collect();
        let open_width = open.last().unwrap() - open.first().unwrap() + RES;
        // 0.9 m less two bands of at most 3 cells: a 0.6 m footprint fits with margin.
        assert!(open_width >= 0.9 - 2.0 * 3.0 * RES - 1e-9, "{open_width}");
        assert_eq!(
            open.len() as f64,
            (open_width / RES).round(),
            "open cells are contiguous"
        );
    }

    #[test]
    fn roughness_of_a_checkerboard_matches_the_analytic_std() {
        let g = geo(1.0, 1.0);
        let a = 0.01;
        let mut heights = Grid::filled(g, 0.0_f32);
        for c in g.bounds().iter() {
            heights[c] = if (c.col + c.row) % 2 == 0 { a } else { -a };
        }
        let elevation = ElevationMap::from_heights(g, heights, 1e-4).unwrap();
        let t = TraversabilityMap::compute(&elevation, &TraversabilityParams::default());
        // 5 × 5 window: 13 cells of one sign, 12 of the other; the plane is flat at ±a/25.
        let expected = f64::from(a) * (1.0 - 1.0 / 625.0_f64).sqrt();
        for c in interior(&g, 2) {
            assert!(
                (f64::from(t.roughness[c]) - expected).abs() < 1e-6,
                "{}",
                t.roughness[c]
            );
            assert!(t.slope[c].abs() < 1e-5);
            assert!((t.step[c] - 2.0 * a).abs() < 1e-7);
        }
    }

    fn random_terrain(g: GridGeometry, seed: u64) -> ElevationMap {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut heights = Grid::filled(g, 0.0_f32);
        for c in g.bounds().iter() {
            let p = g.center_of(c);
            let base = 0.1 * (p.x * 3.0).sin() + if p.y > 0.6 { 0.2 } else { 0.0 };
            heights[c] = if rng.random_bool(0.1) {
                f32::NAN
            } else {
                (base + rng.random_range(-0.01..0.01)) as f32
            };
        }
        ElevationMap::from_heights(g, heights, 1e-4).unwrap()
    }

    #[test]
    fn separable_windows_match_the_per_cell_reference() {
        let g = geo(1.2, 1.0);
        let elevation = random_terrain(g, 5);
        let p = TraversabilityParams::default();
        let fast = TraversabilityMap::compute(&elevation, &p);
        let slow = traversability_reference(&elevation, &p);
        let close = |a: f32, b: f32, tol: f32| (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol;
        for c in g.bounds().iter() {
            assert!(
                close(fast.slope[c], slow.slope[c], 1e-5),
                "{c:?} {} {}",
                fast.slope[c],
                slow.slope[c]
            );
            assert!(close(fast.roughness[c], slow.roughness[c], 1e-6));
            assert!(close(fast.step[c], slow.step[c], 0.0));
            assert!(close(fast.traversability[c], slow.traversability[c], 1e-5));
        }
        assert!(g.bounds().iter().any(|c| fast.traversability[c].is_nan()));
    }

    #[test]
    fn sparse_windows_give_nan_but_known_steps_over_critical_give_zero() {
        let g = geo(0.6, 0.6);
        let mut heights = Grid::filled(g, f32::NAN);
        heights[CellIndex::new(5, 5)] = 0.0;
        heights[CellIndex::new(6, 5)] = 0.01;
        heights[CellIndex::new(10, 10)] = 0.0;
        heights[CellIndex::new(11, 10)] = 0.4;
        let elevation = ElevationMap::from_heights(g, heights, 1e-4).unwrap();
        let t = TraversabilityMap::compute(&elevation, &TraversabilityParams::default());
        assert!(t.traversability[CellIndex::new(5, 5)].is_nan());
        assert_eq!(t.traversability[CellIndex::new(10, 10)], 0.0);
        assert!(t.traversability[CellIndex::new(0, 0)].is_nan());
    }

    #[test]
    fn incremental_update_equals_full_recompute() {
        let g = geo(3.0, 2.0);
        let p = TraversabilityParams::default();
        let mut elevation = random_terrain(g, 9);
        let mut incremental = TraversabilityMap::compute(&elevation, &p);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for round in 0..20 {
            let (x, y) = (rng.random_range(-0.2..3.2), rng.random_range(-0.2..2.2));
            let updates: Vec<_> = g
                .cells_in_circle(Point2::new(x, y), 0.25)
                .map(|cell| crate::CellUpdate {
                    cell,
                    height_m: 0.3 + 0.01 * round as f32,
                    variance_m2: 1e-4,
                })
                .collect();
            let changed = if round % 2 == 0 {
                elevation.fuse_cells(&updates)
            } else {
                elevation.fill_unknown(&updates)
            };
            incremental.update(&elevation, changed);
            let full = TraversabilityMap::compute(&elevation, &p);
            for (a, b) in [
                (&incremental.slope, &full.slope),
                (&incremental.roughness, &full.roughness),
                (&incremental.step, &full.step),
                (&incremental.traversability, &full.traversability),
            ] {
                let same = a
                    .as_slice()
                    .iter()
                    .zip(b.as_slice())
                    .all(|(u, v)| u.to_bits() == v.to_bits());
                assert!(same, "round {round}");
            }
        }
    }
}
