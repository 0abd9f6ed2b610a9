//! Straightforward implementations of the hot paths: the ground truth for the optimized
//! versions' tests and the baseline their benchmarks report a ratio against. Slow on
//! purpose (f64, nalgebra per point, allocation per cell); do not use them in a loop.

use nalgebra::{DMatrix, DVector, Point3, Vector3};

use crate::elevation::{ElevationMap, FuseOutcome, FuseStats, HeightMeasurement, RangeScan};
use crate::grid::{CellIndex, Grid};
use crate::traversability::TraversabilityParams;

/// [`ElevationMap::fuse_scan`] done plainly: each point through the f64 `Isometry3`, its
/// full 3×3 covariance rotated into the map frame, then [`ElevationMap::fuse`].
/// `changed` is left empty.
pub fn fuse_scan_reference(map: &mut ElevationMap, scan: &RangeScan) -> FuseStats {
    let rotation = scan.map_from_sensor.rotation.to_rotation_matrix();
    let mut stats = FuseStats::default();
    for p in scan.points_in_sensor {
        let p_s = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        if !(p_s.norm() >= 1e-3 && p_s.norm().is_finite()) {
            stats.invalid += 1;
            continue;
        }
        let p_m = scan.map_from_sensor * Point3::from(p_s);
        if scan.max_height_m.is_some_and(|max| p_m.z as f32 > max) {
            stats.above_max_height += 1;
            continue;
        }
        let covariance = scan.noise.covariance_in_map(&rotation, &p_s);
        let outcome = map.fuse(&HeightMeasurement {
            x_m: p_m.x,
            y_m: p_m.y,
            z_m: p_m.z as f32,
            variance_m2: covariance[(2, 2)] as f32,
        });
        match outcome {
            FuseOutcome::Outside => stats.outside += 1,
            FuseOutcome::Initialized => stats.initialized += 1,
            FuseOutcome::Fused => stats.fused += 1,
            FuseOutcome::Replaced => stats.replaced += 1,
            FuseOutcome::Rejected => stats.rejected += 1,
        }
    }
    stats
}

/// Slope, roughness, step and traversability of every cell, each computed on its own:
/// gather the known heights of the square windows, solve the plane by SVD least squares.
pub struct ReferenceTraversability {
    pub slope: Grid<f32>,
    pub roughness: Grid<f32>,
    pub step: Grid<f32>,
    pub traversability: Grid<f32>,
}

/// Per-cell loop reference of [`crate::TraversabilityMap::compute`].
pub fn traversability_reference(
    elevation: &ElevationMap,
    params: &TraversabilityParams,
) -> ReferenceTraversability {
    let geometry = *elevation.geometry();
    let res = geometry.resolution_m;
    let kp = i64::from(params.plane_half_width_cells(res));
    let ks = i64::from(params.step_half_width_cells(res));
    let mut out = ReferenceTraversability {
        slope: Grid::filled(geometry, f32::NAN),
        roughness: Grid::filled(geometry, f32::NAN),
        step: Grid::filled(geometry, f32::NAN),
        traversability: Grid::filled(geometry, f32::NAN),
    };
    for c in geometry.bounds().iter() {
        if elevation.height(c).is_none() {
            continue;
        }
        let plane = known_in_window(elevation, c, kp, res);
        let (slope, roughness) = fit_plane(&plane);
        let step_window = known_in_window(elevation, c, ks, res);
        let max = step_window
            .iter()
            .map(|p| p.z)
            .fold(f64::NEG_INFINITY, f64::max);
        let min = step_window
            .iter()
            .map(|p| p.z)
            .fold(f64::INFINITY, f64::min);
        let step = (max - min) as f32;
        out.slope[c] = slope;
        out.roughness[c] = roughness;
        out.step[c] = step;
        out.traversability[c] = params.combine(slope, roughness, step);
    }
    out
}

fn known_in_window(elevation: &ElevationMap, c: CellIndex, k: i64, res: f64) -> Vec<Vector3<f64>> {
    let mut points = Vec::new();
    for dy in -k..=k {
        for dx in -k..=k {
            let (col, row) = (i64::from(c.col) + dx, i64::from(c.row) + dy);
            if col < 0 || row < 0 {
                continue;
            }
            if let Some(h) = elevation.height(CellIndex::new(col as u32, row as u32)) {
                points.push(Vector3::new(dx as f64 * res, dy as f64 * res, f64::from(h)));
            }
        }
    }
    points
}

/// `(slope_rad, roughness_m)` of the least-squares plane; NaN when under-determined.
fn fit_plane(points: &[Vector3<f64>]) -> (f32, f32) {
    let n = points.len();
    if n < 3 {
        return (f32::NAN, f32::NAN);
    }
    let a = DMatrix::from_fn(n, 3, |i, j| if j == 0 { 1.0 } else { points[i][j - 1] });
    let z = DVector::from_fn(n, |i, _| points[i].z);
    let svd = a.clone().svd(true, true);
    let smallest = svd.singular_values.min();
    let largest = svd.singular_values.max();
    if smallest <= largest * 1e-9 {
        return (f32::NAN, f32::NAN);
    }
    let Ok(coeffs) = svd.solve(&z, 1e-12) else {
        return (f32::NAN, f32::NAN);
    };
    let residual = &z - &a * &coeffs;
    let slope = coeffs[1].hypot(coeffs[2]).atan();
    (
        slope as f32,
        (residual.norm_squared() / n as f64).sqrt() as f32,
    )
}
