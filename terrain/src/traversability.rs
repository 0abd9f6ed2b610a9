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
//! full recompute. Cost per cell is `O(window width)`; the row kernels (in `kernel`) are
//! written as register blocks and branch-free loops so they vectorize on baseline x86-64,
//! which keeps a full recompute of a 225 × 125 map under 1 ms on one core.

use serde::{Deserialize, Serialize};

use crate::TerrainError;
use crate::elevation::ElevationMap;
use crate::grid::{CellIndex, CellRect, Grid, GridGeometry};

mod kernel;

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
    /// Column sums of the current output row, reused across rows and calls.
    scratch: kernel::Scratch,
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
            scratch: kernel::Scratch::default(),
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
        let k = kernel::HalfWidths {
            plane: kp as usize,
            step: ks as usize,
            pad: kp.max(ks) as usize,
        };
        let cols = geometry.cols as usize;
        let out_cols = out.cols() as usize;
        let first_col = out.min.col as usize;
        // Grid columns read, and where the first one sits in the scratch.
        let in0 = first_col.saturating_sub(k.pad);
        let in1 = (first_col + out_cols + k.pad).min(cols);
        let offset = in0 + k.pad - first_col;
        let heights = elevation.heights().as_slice();
        let row_slice = |rr: u32| &heights[rr as usize * cols + in0..rr as usize * cols + in1];
        let combiner = Combiner::new(&self.params);
        let kernel::Scratch { columns, windows } = &mut self.scratch;
        let mut plane_rows = Vec::with_capacity(2 * k.plane + 1);
        let mut step_rows = Vec::with_capacity(2 * k.step + 1);
        columns.reset(out_cols + 2 * k.pad);
        for row in out.min.row..out.max.row {
            plane_rows.clear();
            plane_rows.extend(
                window(row, kp, geometry.rows).map(|(rr, dy)| (row_slice(rr), f64::from(dy))),
            );
            columns.add_plane_rows(&plane_rows, offset);
            step_rows.clear();
            step_rows.extend(window(row, ks, geometry.rows).map(|(rr, _)| row_slice(rr)));
            columns.add_step_rows(&step_rows, offset);
            let row_start = row as usize * cols + first_col;
            let range = row_start..row_start + out_cols;
            let slope = &mut self.slope.as_mut_slice()[range.clone()];
            let roughness = &mut self.roughness.as_mut_slice()[range.clone()];
            let step = &mut self.step.as_mut_slice()[range.clone()];
            let traversability = &mut self.traversability.as_mut_slice()[range.clone()];
            for start in (0..out_cols).step_by(kernel::CHUNK) {
                let chunk = start..(start + kernel::CHUNK).min(out_cols);
                windows.sum(columns, k, start, chunk.len());
                windows.fit(
                    inv_res,
                    &mut slope[chunk.clone()],
                    &mut roughness[chunk.clone()],
                );
                columns.step_row(k, start, &mut step[chunk]);
            }
            combine_row(
                &combiner,
                &heights[range],
                slope,
                roughness,
                step,
                traversability,
            );
        }
    }
}

/// Traversability of one output row from its other layers; unknown cells (NaN height)
/// get NaN in every layer. Branch-free so it vectorizes.
fn combine_row(
    combiner: &Combiner,
    heights: &[f32],
    slope: &mut [f32],
    roughness: &mut [f32],
    step: &mut [f32],
    traversability: &mut [f32],
) {
    let layers = slope
        .iter_mut()
        .zip(roughness.iter_mut())
        .zip(step.iter_mut());
    for ((((s, r), t), tr), &h) in layers.zip(traversability.iter_mut()).zip(heights) {
        let known = !h.is_nan();
        *tr = if known {
            combiner.combine(*s, *r, *t)
        } else {
            f32::NAN
        };
        *s = if known { *s } else { f32::NAN };
        *r = if known { *r } else { f32::NAN };
        *t = if known { *t } else { f32::NAN };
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

    /// Uniform heights over `±amplitude_m` with a fraction of unknown cells.
    fn rough_terrain(g: GridGeometry, amplitude_m: f32, unknown: f64, seed: u64) -> ElevationMap {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut heights = Grid::filled(g, f32::NAN);
        for c in g.bounds().iter() {
            if !rng.random_bool(unknown) {
                heights[c] = rng.random_range(-amplitude_m..amplitude_m);
            }
        }
        ElevationMap::from_heights(g, heights, 1e-4).unwrap()
    }

    fn assert_matches_reference(elevation: &ElevationMap, p: &TraversabilityParams, case: &str) {
        let fast = TraversabilityMap::compute(elevation, p);
        let slow = traversability_reference(elevation, p);
        let close = |a: f32, b: f32, tol: f32| {
            (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol * b.abs().max(1.0)
        };
        for c in elevation.geometry().bounds().iter() {
            let (f, s) = (
                [
                    fast.slope[c],
                    fast.roughness[c],
                    fast.step[c],
                    fast.traversability[c],
                ],
                [
                    slow.slope[c],
                    slow.roughness[c],
                    slow.step[c],
                    slow.traversability[c],
                ],
            );
            for (layer, tol) in [(0, 1e-5), (1, 1e-6), (2, 0.0), (3, 1e-5)] {
                assert!(
                    close(f[layer], s[layer], tol),
                    "{case} {c:?} layer {layer}: {f:?} {s:?}"
                );
            }
        }
    }

    #[test]
    fn rough_random_grids_match_the_per_cell_reference() {
        let radii = [(0.08, 0.04), (0.12, 0.08), (0.04, 0.12), (0.2, 0.04)];
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        for seed in 0..12_u64 {
            let (plane_radius_m, step_radius_m) = radii[seed as usize % radii.len()];
            let p = TraversabilityParams {
                plane_radius_m,
                step_radius_m,
                slope_critical_rad: 1.5,
                roughness_critical_m: 2.0,
                step_critical_m: 5.0,
                ..TraversabilityParams::default()
            };
            let g = geo(rng.random_range(0.1..6.0), rng.random_range(0.1..1.6));
            let amplitude = [0.01, 0.3, 2.0][seed as usize % 3];
            let unknown = [0.0, 0.1, 0.5, 0.85][seed as usize % 4];
            let elevation = rough_terrain(g, amplitude, unknown, seed);
            assert_matches_reference(&elevation, &p, &format!("seed {seed}"));
            assert_matches_reference(&elevation, &TraversabilityParams::default(), "default");
        }
    }

    #[test]
    fn incremental_updates_of_random_rects_equal_full_recompute() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let p = TraversabilityParams {
            plane_radius_m: 0.12,
            step_radius_m: 0.08,
            ..TraversabilityParams::default()
        };
        let g = geo(5.5, 1.3);
        let mut elevation = rough_terrain(g, 0.1, 0.2, 4);
        let mut incremental = TraversabilityMap::compute(&elevation, &p);
        for round in 0..30 {
            let min = CellIndex::new(rng.random_range(0..g.cols), rng.random_range(0..g.rows));
            let size = (rng.random_range(1..90), rng.random_range(1..12));
            let rect = CellRect {
                min,
                max: CellIndex::new(
                    (min.col + size.0).min(g.cols),
                    (min.row + size.1).min(g.rows),
                ),
            };
            let updates: Vec<_> = rect
                .iter()
                .map(|cell| crate::CellUpdate {
                    cell,
                    height_m: rng.random_range(-0.2..0.2),
                    variance_m2: 1e-4,
                })
                .collect();
            let changed = elevation
                .fill_unknown(&updates)
                .union(&elevation.fuse_cells(&updates));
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
