//! Probabilistic 2.5D elevation map: per-cell height and height variance (NaN = unknown),
//! fused from range measurements as in the paper (II-C) after [18].
//!
//! Fusion rule for a measurement `(z, σ_m²)` falling into a cell `(h, σ_c²)`:
//! - unknown cell: initialise with the measurement;
//! - Mahalanobis distance `d = (z − h) / sqrt(σ_c² + σ_m²)` (the innovation's standard
//!   deviation; using `σ_c` alone would reject about half of all valid laser returns once a
//!   cell has converged);
//! - `d > threshold`: the measurement is clearly above, it replaces the cell (a box or
//!   table put down later);
//! - `d < −threshold`: clearly below, rejected; the cell's variance grows by a small
//!   amount so that a removed object is eventually forgotten, as [18]'s implementation does;
//! - otherwise a 1-D Kalman update `h' = (σ_m²·h + σ_c²·z)/(σ_m² + σ_c²)`,
//!   `σ'² = σ_m²·σ_c²/(σ_m² + σ_c²)`, floored at a minimum variance.
//!
//! Every changed cell is recorded once in a dirty bitmap + list, so a publisher can send
//! the deltas with [`ElevationMap::take_changed`].

use nalgebra::{Isometry3, Point2};
use serde::{Deserialize, Serialize};
use tracing::warn;

use crate::TerrainError;
use crate::grid::{CellIndex, CellRect, Grid, GridGeometry};
use crate::noise::RangeNoiseModel;

/// One height measurement in the map frame (metres, m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeightMeasurement {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f32,
    pub variance_m2: f32,
}

/// What fusing one measurement did to its cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FuseOutcome {
    /// The measurement lies outside the grid; nothing changed.
    Outside,
    /// The cell was unknown and now holds the measurement.
    Initialized,
    /// Kalman update of a consistent measurement.
    Fused,
    /// The measurement was clearly above the cell and replaced it.
    Replaced,
    /// The measurement was clearly below the cell (or not finite) and was not used.
    Rejected,
}

/// One cell's state, as published in map deltas and merged from other robots.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CellUpdate {
    pub cell: CellIndex,
    pub height_m: f32,
    pub variance_m2: f32,
}

/// Tunables of the per-cell fusion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FusionParams {
    /// Mahalanobis distance beyond which a measurement replaces (above) or is rejected
    /// (below) instead of being fused.
    pub mahalanobis_threshold: f32,
    /// Lower bound of a cell's variance (m²) so a converged cell can still react.
    pub min_variance_m2: f32,
    /// Added to a cell's variance (m²) for each rejected lower measurement.
    pub rejection_variance_growth_m2: f32,
}

impl Default for FusionParams {
    /// Threshold 3σ; variance floor (3 mm)²; growth (3 mm)² per rejection.
    fn default() -> Self {
        Self {
            mahalanobis_threshold: 3.0,
            min_variance_m2: 9e-6,
            rejection_variance_growth_m2: 9e-6,
        }
    }
}

/// A batch of range points from one sensor pose.
#[derive(Debug, Clone, Copy)]
pub struct RangeScan<'a> {
    pub map_from_sensor: Isometry3<f64>,
    pub points_in_sensor: &'a [[f32; 3]],
    pub noise: RangeNoiseModel,
    /// Points whose map-frame height exceeds this (the robot's base) are dropped.
    pub max_height_m: Option<f32>,
    /// Variance of the sensor's roll and pitch, rad²: a tilt error `δφ` moves a point's
    /// height by its horizontal distance times `δφ` (the rotation term of the
    /// elevation-mapping error model of [18]). Zero when the pose is known.
    pub sensor_tilt_variance_rad2: f32,
    /// Variance of the sensor's height in the map, m²: added to every point (the
    /// translation term of the same model). A robot that re-measures the same cells from a
    /// pose whose height jitters would otherwise see each upward jitter outside the gate
    /// as an obstacle and keep it (higher measurements replace). Zero when the pose is known.
    pub sensor_height_variance_m2: f32,
}

/// Per-outcome counts of one [`ElevationMap::fuse_scan`] call.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FuseStats {
    pub outside: usize,
    pub initialized: usize,
    pub fused: usize,
    pub replaced: usize,
    pub rejected: usize,
    /// Dropped because they lie above `max_height_m`.
    pub above_max_height: usize,
    /// Dropped because the point is not finite or at zero range.
    pub invalid: usize,
    /// Bounding rectangle of every cell whose height or variance changed.
    pub changed: CellRect,
}

/// Height and variance layers over one geometry, with change tracking.
#[derive(Debug, Clone)]
pub struct ElevationMap {
    geometry: GridGeometry,
    height: Grid<f32>,
    variance: Grid<f32>,
    params: FusionParams,
    dirty_bits: Vec<u64>,
    dirty_list: Vec<u32>,
    invalid_input_count: u64,
}

/// Smallest rectangle of cells accumulated incrementally.
#[derive(Debug, Clone, Copy)]
struct RectAccumulator {
    min_col: u32,
    min_row: u32,
    max_col: u32,
    max_row: u32,
}

impl RectAccumulator {
    const NONE: Self = Self {
        min_col: u32::MAX,
        min_row: u32::MAX,
        max_col: 0,
        max_row: 0,
    };

    #[inline]
    fn add(&mut self, col: u32, row: u32) {
        self.min_col = self.min_col.min(col);
        self.min_row = self.min_row.min(row);
        self.max_col = self.max_col.max(col + 1);
        self.max_row = self.max_row.max(row + 1);
    }

    fn rect(&self) -> CellRect {
        if self.min_col == u32::MAX {
            return CellRect::EMPTY;
        }
        CellRect {
            min: CellIndex::new(self.min_col, self.min_row),
            max: CellIndex::new(self.max_col, self.max_row),
        }
    }
}

/// The map-from-sensor pose in f32, with the translation relative to the grid origin.
struct ScanTransform {
    rotation: [[f32; 3]; 3],
    translation_from_origin_m: [f32; 3],
    inv_resolution: f32,
}

impl ScanTransform {
    fn new(map_from_sensor: &Isometry3<f64>, geometry: &GridGeometry) -> Self {
        let r = map_from_sensor.rotation.to_rotation_matrix();
        let m = r.matrix();
        let t = map_from_sensor.translation.vector;
        let row = |i: usize| [m[(i, 0)] as f32, m[(i, 1)] as f32, m[(i, 2)] as f32];
        Self {
            rotation: [row(0), row(1), row(2)],
            translation_from_origin_m: [
                (t.x - geometry.origin_m[0]) as f32,
                (t.y - geometry.origin_m[1]) as f32,
                t.z as f32,
            ],
            inv_resolution: (1.0 / geometry.resolution_m) as f32,
        }
    }
}

/// Shortest range (m) accepted from a sensor; closer points carry no direction.
const MIN_RANGE_M: f32 = 1e-3;

impl ElevationMap {
    /// An all-unknown map with default fusion parameters.
    pub fn new(geometry: GridGeometry) -> Self {
        Self::with_params(geometry, FusionParams::default())
    }

    pub fn with_params(geometry: GridGeometry, params: FusionParams) -> Self {
        let n = geometry.cell_count();
        Self {
            geometry,
            height: Grid::filled(geometry, f32::NAN),
            variance: Grid::filled(geometry, f32::NAN),
            params,
            dirty_bits: vec![0; n.div_ceil(64)],
            dirty_list: Vec::new(),
            invalid_input_count: 0,
        }
    }

    /// A map from known heights (ground truth, a loaded file), every known cell with
    /// `variance_m2`. Non-finite heights become unknown. Nothing is marked changed.
    ///
    /// Errors when `heights` lies on another geometry or `variance_m2` is not a finite,
    /// non-negative number.
    pub fn from_heights(
        geometry: GridGeometry,
        heights: Grid<f32>,
        variance_m2: f32,
    ) -> Result<Self, TerrainError> {
        if *heights.geometry() != geometry {
            return Err(TerrainError::GeometryMismatch);
        }
        if !(variance_m2.is_finite() && variance_m2 >= 0.0) {
            return Err(TerrainError::InvalidVariance(variance_m2));
        }
        let mut map = Self::new(geometry);
        let floor = map.params.min_variance_m2;
        for ((h_out, v_out), h) in map
            .height
            .as_mut_slice()
            .iter_mut()
            .zip(map.variance.as_mut_slice())
            .zip(heights.as_slice())
        {
            if h.is_finite() {
                *h_out = *h;
                *v_out = variance_m2.max(floor);
            }
        }
        Ok(map)
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    pub fn params(&self) -> &FusionParams {
        &self.params
    }

    /// The height layer (m, NaN = unknown).
    pub fn heights(&self) -> &Grid<f32> {
        &self.height
    }

    /// The variance layer (m², NaN = unknown).
    pub fn variances(&self) -> &Grid<f32> {
        &self.variance
    }

    /// Height of a cell; `None` outside the grid or when unknown.
    pub fn height(&self, c: CellIndex) -> Option<f32> {
        self.height.get(c).copied().filter(|h| !h.is_nan())
    }

    /// Variance of a cell; `None` outside the grid or when unknown.
    pub fn variance(&self, c: CellIndex) -> Option<f32> {
        self.variance.get(c).copied().filter(|v| !v.is_nan())
    }

    /// Height of the cell holding the map-frame point `p`; `None` outside or unknown.
    pub fn height_at(&self, p: Point2<f64>) -> Option<f32> {
        self.geometry.cell_at(p).and_then(|c| self.height(c))
    }

    /// How many measurements or cell updates were dropped so far because they were not
    /// finite, had a negative variance or named a cell outside the grid.
    pub fn invalid_input_count(&self) -> u64 {
        self.invalid_input_count
    }

    /// Fuses one measurement with the rule in the module doc. A non-finite height or a
    /// non-finite/negative variance is `Rejected` and counted as invalid input. O(1).
    ///
    /// ```
    /// use nalgebra::Point2;
    /// use terrain::{ElevationMap, FuseOutcome, GridGeometry, HeightMeasurement};
    /// let geometry = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(1.0, 1.0), 0.04);
    /// let mut map = ElevationMap::new(geometry);
    /// let m = |z_m| HeightMeasurement { x_m: 0.5, y_m: 0.5, z_m, variance_m2: 1e-4 };
    /// assert_eq!(map.fuse(&m(0.10)), FuseOutcome::Initialized);
    /// assert_eq!(map.fuse(&m(0.12)), FuseOutcome::Fused);
    /// assert_eq!(map.fuse(&m(0.50)), FuseOutcome::Replaced); // a box put down
    /// assert_eq!(map.fuse(&m(0.10)), FuseOutcome::Rejected); // floor next to it
    /// assert_eq!(map.height_at(Point2::new(0.5, 0.5)), Some(0.50));
    /// ```
    pub fn fuse(&mut self, m: &HeightMeasurement) -> FuseOutcome {
        if !(m.z_m.is_finite() && m.variance_m2.is_finite() && m.variance_m2 >= 0.0) {
            self.invalid_input_count += 1;
            return FuseOutcome::Rejected;
        }
        let Some(c) = self.geometry.cell_at(Point2::new(m.x_m, m.y_m)) else {
            return FuseOutcome::Outside;
        };
        let i = self.geometry.linear(c);
        let outcome = self.fuse_linear(i, m.z_m, m.variance_m2);
        self.mark_dirty(i);
        outcome
    }

    /// Fuses every point of a scan: transform in f32, height variance by the closed form
    /// of [`RangeNoiseModel::height_variance_m2`], the per-cell rule of [`fuse`](Self::fuse).
    /// Cost O(points), no allocation except when the dirty list grows.
    pub fn fuse_scan(&mut self, scan: &RangeScan) -> FuseStats {
        let xf = ScanTransform::new(&scan.map_from_sensor, &self.geometry);
        let max_height_m = scan.max_height_m.unwrap_or(f32::INFINITY);
        let (cols, rows) = (self.geometry.cols as f32, self.geometry.rows as f32);
        let cols_usize = self.geometry.cols as usize;
        let [r0, r1, r2] = xf.rotation;
        let [tx, ty, tz] = xf.translation_from_origin_m;
        let mut counts = [0_usize; 5];
        let (mut above, mut invalid) = (0_usize, 0_usize);
        let mut changed = RectAccumulator::NONE;
        for &[px, py, pz] in scan.points_in_sensor {
            let range2 = px * px + py * py + pz * pz;
            if !(range2 >= MIN_RANGE_M * MIN_RANGE_M && range2.is_finite()) {
                invalid += 1;
                continue;
            }
            let dz_m = r2[0] * px + r2[1] * py + r2[2] * pz;
            let z_m = dz_m + tz;
            if z_m > max_height_m {
                above += 1;
                continue;
            }
            let gx = (r0[0] * px + r0[1] * py + r0[2] * pz + tx) * xf.inv_resolution;
            let gy = (r1[0] * px + r1[1] * py + r1[2] * pz + ty) * xf.inv_resolution;
            if !(gx >= 0.0 && gy >= 0.0 && gx < cols && gy < rows) {
                counts[FuseOutcome::Outside as usize] += 1;
                continue;
            }
            let range_m = range2.sqrt();
            let variance_m2 = scan.noise.height_variance_m2(range_m, dz_m / range_m)
                + scan.sensor_tilt_variance_rad2 * (range2 - dz_m * dz_m).max(0.0)
                + scan.sensor_height_variance_m2;
            let (col, row) = (gx as u32, gy as u32);
            let i = row as usize * cols_usize + col as usize;
            counts[self.fuse_linear(i, z_m, variance_m2) as usize] += 1;
            self.mark_dirty(i);
            changed.add(col, row);
        }
        FuseStats {
            outside: counts[FuseOutcome::Outside as usize],
            initialized: counts[FuseOutcome::Initialized as usize],
            fused: counts[FuseOutcome::Fused as usize],
            replaced: counts[FuseOutcome::Replaced as usize],
            rejected: counts[FuseOutcome::Rejected as usize],
            above_max_height: above,
            invalid,
            changed: changed.rect(),
        }
    }

    /// Fuses cells from another map (the server merging a walker's laser patch) with the
    /// same rule as a measurement. Invalid updates (non-finite, negative variance, outside
    /// the grid) are skipped, counted and logged. Returns the rectangle of changed cells.
    pub fn fuse_cells(&mut self, updates: &[CellUpdate]) -> CellRect {
        self.merge_cells(updates, "fuse_cells", |map, i, u| {
            map.fuse_linear(i, u.height_m, u.variance_m2);
            true
        })
    }

    /// The walker's rule for server batches (paper IV-C): sets only unknown cells and
    /// keeps measured ones. Invalid updates are skipped, counted and logged. Returns the
    /// rectangle of changed cells.
    pub fn fill_unknown(&mut self, updates: &[CellUpdate]) -> CellRect {
        self.merge_cells(updates, "fill_unknown", |map, i, u| {
            let unknown = map.height.as_slice()[i].is_nan();
            if unknown {
                map.height.as_mut_slice()[i] = u.height_m;
                map.variance.as_mut_slice()[i] = u.variance_m2.max(map.params.min_variance_m2);
            }
            unknown
        })
    }

    /// Sets cells to the given state as they are, measured or not: restoring a map from
    /// its own published deltas (a server restart), where the values are already fused.
    pub fn overwrite_cells(&mut self, updates: &[CellUpdate]) -> CellRect {
        self.merge_cells(updates, "overwrite_cells", |map, i, u| {
            map.height.as_mut_slice()[i] = u.height_m;
            map.variance.as_mut_slice()[i] = u.variance_m2.max(map.params.min_variance_m2);
            true
        })
    }

    /// Every cell changed since the last call, each once, with its current values.
    pub fn take_changed(&mut self) -> Vec<CellUpdate> {
        let list = std::mem::take(&mut self.dirty_list);
        list.into_iter()
            .map(|i| {
                let i = i as usize;
                self.dirty_bits[i / 64] &= !(1 << (i % 64));
                CellUpdate {
                    cell: self.geometry.from_linear(i),
                    height_m: self.height.as_slice()[i],
                    variance_m2: self.variance.as_slice()[i],
                }
            })
            .collect()
    }

    /// Number of cells waiting in the change list.
    pub fn changed_count(&self) -> usize {
        self.dirty_list.len()
    }

    fn merge_cells(
        &mut self,
        updates: &[CellUpdate],
        what: &str,
        mut apply: impl FnMut(&mut Self, usize, &CellUpdate) -> bool,
    ) -> CellRect {
        let mut changed = RectAccumulator::NONE;
        let mut invalid = 0_u64;
        for u in updates {
            let valid = u.height_m.is_finite() && u.variance_m2.is_finite() && u.variance_m2 >= 0.0;
            if !valid || u.cell.col >= self.geometry.cols || u.cell.row >= self.geometry.rows {
                invalid += 1;
                continue;
            }
            let i = self.geometry.linear(u.cell);
            if apply(self, i, u) {
                self.mark_dirty(i);
                changed.add(u.cell.col, u.cell.row);
            }
        }
        if invalid > 0 {
            self.invalid_input_count += invalid;
            warn!(
                invalid,
                total = updates.len(),
                "{what}: skipped invalid cell updates"
            );
        }
        changed.rect()
    }

    /// The per-cell rule; `i` is in range, `z_m` finite, `variance_m2` finite and ≥ 0.
    #[inline]
    fn fuse_linear(&mut self, i: usize, z_m: f32, variance_m2: f32) -> FuseOutcome {
        let p = self.params;
        let var_m = variance_m2.max(p.min_variance_m2);
        let h = &mut self.height.as_mut_slice()[i];
        let var_c = &mut self.variance.as_mut_slice()[i];
        if h.is_nan() {
            *h = z_m;
            *var_c = var_m;
            return FuseOutcome::Initialized;
        }
        let innovation = z_m - *h;
        let gate = p.mahalanobis_threshold * p.mahalanobis_threshold * (*var_c + var_m);
        if innovation * innovation <= gate {
            let sum = var_m + *var_c;
            *h = (var_m * *h + *var_c * z_m) / sum;
            *var_c = (var_m * *var_c / sum).max(p.min_variance_m2);
            FuseOutcome::Fused
        } else if innovation > 0.0 {
            *h = z_m;
            *var_c = var_m;
            FuseOutcome::Replaced
        } else {
            *var_c += p.rejection_variance_growth_m2;
            FuseOutcome::Rejected
        }
    }

    #[inline]
    fn mark_dirty(&mut self, i: usize) {
        let (word, bit) = (i / 64, 1_u64 << (i % 64));
        if self.dirty_bits[word] & bit == 0 {
            self.dirty_bits[word] |= bit;
            self.dirty_list.push(i as u32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::fuse_scan_reference;
    use nalgebra::{Point3, Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn geo() -> GridGeometry {
        GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(2.0, 1.0), 0.04)
    }

    fn at(x_m: f64, y_m: f64, z_m: f32, variance_m2: f32) -> HeightMeasurement {
        HeightMeasurement {
            x_m,
            y_m,
            z_m,
            variance_m2,
        }
    }

    #[test]
    fn agreeing_measurements_shrink_variance_as_one_over_n() {
        let mut map = ElevationMap::new(geo());
        let var = 1e-2_f32;
        let zs = [0.10_f32, 0.12, 0.08, 0.11, 0.09, 0.10, 0.13, 0.07];
        for (n, z) in zs.iter().enumerate() {
            let outcome = map.fuse(&at(0.5, 0.5, *z, var));
            assert_eq!(
                outcome,
                if n == 0 {
                    FuseOutcome::Initialized
                } else {
                    FuseOutcome::Fused
                }
            );
            let c = geo().cell_at(Point2::new(0.5, 0.5)).unwrap();
            let mean = zs[..=n].iter().sum::<f32>() / (n + 1) as f32;
            assert!((map.height(c).unwrap() - mean).abs() < 1e-6);
            assert!((map.variance(c).unwrap() - var / (n + 1) as f32).abs() < 1e-8);
        }
    }

    #[test]
    fn unequal_variances_give_the_inverse_variance_weighted_mean() {
        let mut map = ElevationMap::new(geo());
        let (z1, v1, z2, v2) = (0.30_f32, 4e-4_f32, 0.33_f32, 1e-4_f32);
        map.fuse(&at(1.0, 0.5, z1, v1));
        assert_eq!(map.fuse(&at(1.0, 0.5, z2, v2)), FuseOutcome::Fused);
        let c = geo().cell_at(Point2::new(1.0, 0.5)).unwrap();
        let expected = (z1 / v1 + z2 / v2) / (1.0 / v1 + 1.0 / v2);
        assert!((map.height(c).unwrap() - expected).abs() < 1e-6);
        assert!((map.variance(c).unwrap() - 1.0 / (1.0 / v1 + 1.0 / v2)).abs() < 1e-9);
    }

    #[test]
    fn lower_outliers_are_rejected_and_a_box_replaces_the_floor() {
        let mut map = ElevationMap::new(geo());
        let c = geo().cell_at(Point2::new(0.3, 0.3)).unwrap();
        for _ in 0..5 {
            map.fuse(&at(0.3, 0.3, 0.0, 1e-4));
        }
        let var_before = map.variance(c).unwrap();
        assert_eq!(map.fuse(&at(0.3, 0.3, -0.2, 1e-4)), FuseOutcome::Rejected);
        assert_eq!(map.height(c), Some(0.0));
        assert!(map.variance(c).unwrap() > var_before);
        assert_eq!(map.fuse(&at(0.3, 0.3, 0.35, 1e-4)), FuseOutcome::Replaced);
        assert_eq!(map.height(c), Some(0.35));
        assert_eq!(map.variance(c), Some(1e-4));
        // The floor seen again next to the box is now below: rejected, the box stays.
        assert_eq!(map.fuse(&at(0.3, 0.3, 0.0, 1e-4)), FuseOutcome::Rejected);
        assert_eq!(map.height(c), Some(0.35));
    }

    #[test]
    fn converged_cell_keeps_fusing_noisy_laser_returns() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let sigma = 0.012_f32;
        let noise = Normal::new(0.0, sigma).unwrap();
        let mut map = ElevationMap::new(geo());
        let mut outcomes = [0_usize; 5];
        for _ in 0..2000 {
            let z = 0.2 + noise.sample(&mut rng);
            outcomes[map.fuse(&at(1.5, 0.2, z, sigma * sigma)) as usize] += 1;
        }
        let not_fused =
            outcomes[FuseOutcome::Replaced as usize] + outcomes[FuseOutcome::Rejected as usize];
        // A 3σ gate on the innovation lets through all but ~0.3 % of Gaussian samples.
        assert!(not_fused < 20, "{outcomes:?}");
        let h = map.height_at(Point2::new(1.5, 0.2)).unwrap();
        assert!((h - 0.2).abs() < 0.005, "{h}");
    }

    #[test]
    fn invalid_measurements_are_counted_not_fused() {
        let mut map = ElevationMap::new(geo());
        assert_eq!(
            map.fuse(&at(0.5, 0.5, f32::NAN, 1e-4)),
            FuseOutcome::Rejected
        );
        assert_eq!(map.fuse(&at(0.5, 0.5, 0.1, -1.0)), FuseOutcome::Rejected);
        assert_eq!(
            map.fuse(&at(0.5, 0.5, 0.1, f32::INFINITY)),
            FuseOutcome::Rejected
        );
        assert_eq!(map.fuse(&at(-0.5, 0.5, 0.1, 1e-4)), FuseOutcome::Outside);
        assert_eq!(
            map.fuse(&at(f64::NAN, 0.5, 0.1, 1e-4)),
            FuseOutcome::Outside
        );
        assert_eq!(map.invalid_input_count(), 3);
        assert!(map.take_changed().is_empty());
        assert!(map.heights().as_slice().iter().all(|h| h.is_nan()));
    }

    #[test]
    fn take_changed_reports_each_cell_once() {
        let mut map = ElevationMap::new(geo());
        for _ in 0..3 {
            map.fuse(&at(0.1, 0.1, 0.0, 1e-4));
            map.fuse(&at(0.5, 0.9, 0.2, 1e-4));
        }
        let mut changed = map.take_changed();
        changed.sort_by_key(|u| u.cell);
        let cells: Vec<_> = changed.iter().map(|u| u.cell).collect();
        let expected = [
            geo().cell_at(Point2::new(0.1, 0.1)).unwrap(),
            geo().cell_at(Point2::new(0.5, 0.9)).unwrap(),
        ];
        assert_eq!(cells, expected);
        assert!((changed[1].height_m - 0.2).abs() < 1e-6);
        assert!((changed[1].variance_m2 - 1e-4 / 3.0).abs() < 1e-9);
        assert!(map.take_changed().is_empty());
        map.fuse(&at(0.1, 0.1, 0.0, 1e-4));
        assert_eq!(map.take_changed().len(), 1);
    }

    fn update(col: u32, row: u32, height_m: f32, variance_m2: f32) -> CellUpdate {
        CellUpdate {
            cell: CellIndex::new(col, row),
            height_m,
            variance_m2,
        }
    }

    #[test]
    fn fill_unknown_keeps_measured_cells() {
        let mut map = ElevationMap::new(geo());
        map.fuse(&at(0.1, 0.1, 0.05, 1e-4)); // cell (2, 2)
        map.take_changed();
        let rect = map.fill_unknown(&[
            update(2, 2, 0.5, 1e-4),
            update(10, 3, 0.3, 2e-4),
            update(9999, 3, 0.3, 2e-4),
            update(11, 3, f32::NAN, 2e-4),
            update(12, 3, 0.1, f32::NEG_INFINITY),
        ]);
        assert_eq!(map.height(CellIndex::new(2, 2)), Some(0.05));
        assert_eq!(map.height(CellIndex::new(10, 3)), Some(0.3));
        assert_eq!(map.variance(CellIndex::new(10, 3)), Some(2e-4));
        assert_eq!(map.height(CellIndex::new(11, 3)), None);
        assert_eq!(
            rect,
            CellRect {
                min: CellIndex::new(10, 3),
                max: CellIndex::new(11, 4)
            }
        );
        assert_eq!(map.invalid_input_count(), 3);
        let changed = map.take_changed();
        assert_eq!(changed.len(), 1);
        assert_eq!(changed[0].cell, CellIndex::new(10, 3));
    }

    #[test]
    fn fuse_cells_applies_the_measurement_rule() {
        let mut map = ElevationMap::new(geo());
        map.fill_unknown(&[
            update(1, 1, 0.0, 1e-4),
            update(2, 1, 0.0, 1e-4),
            update(3, 1, 0.0, 1e-4),
        ]);
        let rect = map.fuse_cells(&[
            update(1, 1, 0.004, 1e-4),
            update(2, 1, 0.4, 1e-4),
            update(3, 1, -0.4, 1e-4),
            update(4, 1, 0.1, 1e-4),
            update(u32::MAX, u32::MAX, 0.1, 1e-4),
        ]);
        assert!((map.height(CellIndex::new(1, 1)).unwrap() - 0.002).abs() < 1e-6);
        assert_eq!(map.height(CellIndex::new(2, 1)), Some(0.4));
        assert_eq!(map.height(CellIndex::new(3, 1)), Some(0.0));
        assert_eq!(map.height(CellIndex::new(4, 1)), Some(0.1));
        assert_eq!(
            rect,
            CellRect {
                min: CellIndex::new(1, 1),
                max: CellIndex::new(5, 2)
            }
        );
        assert_eq!(map.invalid_input_count(), 1);
    }

    #[test]
    fn from_heights_checks_geometry_and_variance() {
        let mut heights = Grid::filled(geo(), 0.25_f32);
        heights[CellIndex::new(0, 0)] = f32::INFINITY;
        let map = ElevationMap::from_heights(geo(), heights.clone(), 1e-4).unwrap();
        assert_eq!(map.height(CellIndex::new(0, 0)), None);
        assert_eq!(map.height(CellIndex::new(3, 4)), Some(0.25));
        assert_eq!(map.variance(CellIndex::new(3, 4)), Some(1e-4));
        assert_eq!(map.changed_count(), 0);
        let other = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(1.0, 1.0), 0.04);
        assert_eq!(
            ElevationMap::from_heights(other, heights.clone(), 1e-4).err(),
            Some(TerrainError::GeometryMismatch)
        );
        assert!(ElevationMap::from_heights(geo(), heights, f32::NAN).is_err());
    }

    /// Points on a floor at z = 0 and a box top at 0.3 m, seen from a tilted sensor; the
    /// points sit near cell centres so the f32 and f64 paths pick the same cells.
    fn synthetic_scan(rng: &mut ChaCha8Rng, map_from_sensor: &Isometry3<f64>) -> Vec<[f32; 3]> {
        let g = geo();
        let mut points = Vec::new();
        for _ in 0..4000 {
            let c = CellIndex::new(rng.random_range(0..g.cols), rng.random_range(0..g.rows));
            let centre = g.center_of(c);
            let jitter = |rng: &mut ChaCha8Rng| rng.random_range(-0.3..0.3) * g.resolution_m;
            let on_box = centre.x > 1.2 && centre.y > 0.5;
            let z = if on_box { 0.3 } else { 0.0 } + rng.random_range(-0.005..0.005);
            let p_m = Point3::new(centre.x + jitter(rng), centre.y + jitter(rng), z);
            let p_s = map_from_sensor.inverse_transform_point(&p_m);
            points.push([p_s.x as f32, p_s.y as f32, p_s.z as f32]);
        }
        points.push([f32::NAN, 0.0, 1.0]);
        points.push([0.0, 0.0, 0.0]);
        points
    }

    #[test]
    fn fuse_scan_matches_the_reference_implementation() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let map_from_sensor = Isometry3::from_parts(
            Translation3::new(0.4, 0.3, 0.6),
            UnitQuaternion::from_euler_angles(0.3, -0.5, 1.1),
        );
        let points = synthetic_scan(&mut rng, &map_from_sensor);
        let scan = RangeScan {
            map_from_sensor,
            points_in_sensor: &points,
            noise: RangeNoiseModel::laser(),
            max_height_m: Some(0.5),
            sensor_tilt_variance_rad2: 0.0,
            sensor_height_variance_m2: 0.0,
        };
        let mut fast = ElevationMap::new(geo());
        let mut slow = ElevationMap::new(geo());
        let stats_fast = fast.fuse_scan(&scan);
        let stats_slow = fuse_scan_reference(&mut slow, &scan);
        assert_eq!(stats_fast.invalid, 2);
        assert_eq!(
            FuseStats {
                changed: CellRect::EMPTY,
                ..stats_fast
            },
            stats_slow
        );
        for (a, b) in fast
            .heights()
            .as_slice()
            .iter()
            .zip(slow.heights().as_slice())
        {
            assert!(
                a.is_nan() == b.is_nan() && (a.is_nan() || (a - b).abs() < 1e-5),
                "{a} {b}"
            );
        }
        for (a, b) in fast
            .variances()
            .as_slice()
            .iter()
            .zip(slow.variances().as_slice())
        {
            assert!(
                a.is_nan() == b.is_nan() && (a.is_nan() || (a - b).abs() <= 1e-4 * b),
                "{a} {b}"
            );
        }
        let changed = fast.take_changed();
        let mut brute = CellRect::EMPTY;
        for u in &changed {
            brute = brute.union(&CellRect {
                min: u.cell,
                max: CellIndex::new(u.cell.col + 1, u.cell.row + 1),
            });
        }
        assert_eq!(stats_fast.changed, brute);
        assert_eq!(
            changed.len(),
            fast.heights()
                .as_slice()
                .iter()
                .filter(|h| !h.is_nan())
                .count()
        );
    }

    #[test]
    fn points_above_the_base_are_dropped() {
        let points = [[0.0_f32, 0.0, -0.5], [0.0, 0.0, 0.5], [0.1, 0.0, 0.2]];
        let scan = RangeScan {
            map_from_sensor: Isometry3::translation(1.0, 0.5, 0.4),
            points_in_sensor: &points,
            noise: RangeNoiseModel::laser(),
            max_height_m: Some(0.45),
            sensor_tilt_variance_rad2: 0.0,
            sensor_height_variance_m2: 0.0,
        };
        let mut map = ElevationMap::new(geo());
        let stats = map.fuse_scan(&scan);
        assert_eq!((stats.initialized, stats.above_max_height), (1, 2));
        assert!((map.height_at(Point2::new(1.0, 0.5)).unwrap() + 0.1).abs() < 1e-6);
        let v = map.variance_at_test(Point2::new(1.0, 0.5));
        let along = RangeNoiseModel::laser().along_ray.sigma_m(0.5);
        assert!(
            (v - along * along).abs() < 1e-9,
            "straight down: variance is along-ray"
        );
    }

    impl ElevationMap {
        fn variance_at_test(&self, p: Point2<f64>) -> f32 {
            self.variance(self.geometry.cell_at(p).unwrap()).unwrap()
        }
    }
}
