//! A real outdoor laser scan (OctoMap's `scan.dat`: a building front, trees and a hedge,
//! 88,206 points, sensor at the origin) fused into a 10 cm elevation map by
//! [`ElevationMap::fuse_scan`] and compared cell by cell with an independent brute-force
//! reference over the raw points.
//!
//! Which reference: the fusion keeps one height per cell, lets a measurement clearly
//! above the cell replace it and one clearly below be rejected, so it tracks the top
//! surface in the cell (a box reads as its top), and every fused value is a convex
//! combination of measurements. The brute-force reference is therefore the per-cell
//! maximum (and minimum) of the points' heights, binned here in f64 by plain division:
//! - every cell with a point must lie within [min, max] of its points;
//! - on every surface cell with at least [`MIN_POINTS`] points, `max − h` must stay within
//!   the fusion's noise: its Mahalanobis gate `3·sqrt(σ_cell² + σ_max²)` (σ_max the
//!   highest point's height noise from the laser model, σ_cell the cell's fused
//!   variance) plus `σ_max·sqrt(2 ln n)`, how far the largest of `n` noisy measurements of
//!   one height lies above their mean (the Gaussian extreme-value bound: the fusion
//!   estimates the top surface's mean, not its largest sample).
//!
//! A surface cell is one whose points span at most the traversability's critical
//! roughness (5 cm): ground the 2.5D model describes by one height. Cells spanning more
//! (walls, the hedge, trees, 10 cm cells straddling an edge) are counted and reported but
//! not asserted: there the rule's forgetting (each rejected lower point grows the cell's
//! variance, so a removed object is eventually forgotten) lets hundreds of lower points
//! of one dense vertical surface walk the height down within a single scan. Fewer than
//! [`MIN_POINTS`] points give no comparison: one point is its own maximum, and with two
//! the fused variance has hardly left the first measurement's.
//!
//! The data is read from `../shared/data/scans/` relative to the repository root and is
//! never copied into the repository. The picture goes to the temp directory (its path is
//! printed).

use std::path::PathBuf;

use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion};
use terrain::{CellIndex, ElevationMap, FusionParams, GridGeometry, RangeNoiseModel, RangeScan};

/// Cells with fewer points are not compared (see the module doc).
const MIN_POINTS: usize = 3;
const RESOLUTION_M: f64 = 0.1;

fn scan_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/scans/octomap_scan.dat")
}

/// One scan of the file: the sensor pose of its `NODE` line (identity before any) and
/// its points in the sensor frame.
struct Node {
    map_from_sensor: Isometry3<f64>,
    points: Vec<[f64; 3]>,
}

/// OctoMap's text format: `NODE x y z roll pitch yaw` starts a scan, then `x y z` per
/// line. Errors name the line.
fn parse_octomap_text(text: &str) -> Result<Vec<Node>, String> {
    let mut nodes = vec![Node {
        map_from_sensor: Isometry3::identity(),
        points: Vec::new(),
    }];
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (is_node, rest) = match line.strip_prefix("NODE") {
            Some(rest) => (true, rest),
            None => (false, line),
        };
        let v: Vec<f64> = rest
            .split_whitespace()
            .map(|f| {
                f.parse::<f64>()
                    .map_err(|e| format!("line {}: `{f}`: {e}", k + 1))
            })
            .collect::<Result<_, _>>()?;
        if is_node {
            let [x, y, z, roll, pitch, yaw] = v[..] else {
                return Err(format!("line {}: NODE needs 6 numbers", k + 1));
            };
            nodes.push(Node {
                map_from_sensor: Isometry3::from_parts(
                    Translation3::new(x, y, z),
                    UnitQuaternion::from_euler_angles(roll, pitch, yaw),
                ),
                points: Vec::new(),
            });
        } else {
            let [x, y, z] = v[..] else {
                return Err(format!("line {}: a point needs 3 numbers", k + 1));
            };
            nodes.last_mut().expect("a node").points.push([x, y, z]);
        }
    }
    nodes.retain(|n| !n.points.is_empty());
    Ok(nodes)
}

#[test]
fn real_scan_fuses_to_the_top_surface_of_every_cell() {
    let path = scan_path();
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (the shared data must be there)", path.display()));
    let nodes = parse_octomap_text(&text).expect("scan parses");
    let total: usize = nodes.iter().map(|n| n.points.len()).sum();
    assert_eq!(total, 88_206, "the README's point count");

    // Map-frame points in f64, independently of the fusion's f32 transform.
    let in_map: Vec<([f64; 3], f64)> = nodes
        .iter()
        .flat_map(|n| {
            n.points.iter().map(move |p| {
                let q = n.map_from_sensor * nalgebra::Point3::new(p[0], p[1], p[2]);
                let d = q - n.map_from_sensor.translation.vector;
                let range = d.coords.norm();
                ([q.x, q.y, q.z], d.z / range)
            })
        })
        .collect();
    let (lo, hi) = in_map.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), (p, _)| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1])],
                [hi[0].max(p[0]), hi[1].max(p[1])],
            )
        },
    );
    // A margin of half a cell so no point sits on the far border.
    let geometry = GridGeometry::covering(
        Point2::new(lo[0] - 0.05, lo[1] - 0.05),
        Point2::new(hi[0] + 0.05, hi[1] + 0.05),
        RESOLUTION_M,
    );
    let noise = RangeNoiseModel::laser();
    let params = FusionParams::default();
    let mut map = ElevationMap::with_params(geometry, params);
    for node in &nodes {
        let points: Vec<[f32; 3]> = node
            .points
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect();
        let stats = map.fuse_scan(&RangeScan {
            map_from_sensor: node.map_from_sensor,
            points_in_sensor: &points,
            noise,
            max_height_m: None,
            sensor_tilt_variance_rad2: 0.0,
            sensor_height_variance_m2: 0.0,
        });
        assert_eq!(stats.outside + stats.invalid, 0, "{stats:?}");
    }

    // Brute force: every point into its cell by plain division, keep count, max and the
    // max point's height variance.
    let cells = geometry.cols as usize * geometry.rows as usize;
    let mut count = vec![0_usize; cells];
    let mut max_z = vec![f64::NEG_INFINITY; cells];
    let mut max_var = vec![0.0_f64; cells];
    let mut min_z = vec![f64::INFINITY; cells];
    for (p, ray_z) in &in_map {
        let col = ((p[0] - geometry.origin_m[0]) / RESOLUTION_M).floor() as usize;
        let row = ((p[1] - geometry.origin_m[1]) / RESOLUTION_M).floor() as usize;
        let i = row * geometry.cols as usize + col;
        count[i] += 1;
        min_z[i] = min_z[i].min(p[2]);
        if p[2] > max_z[i] {
            max_z[i] = p[2];
            let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() as f32;
            max_var[i] = f64::from(
                noise
                    .height_variance_m2(range, *ray_z as f32)
                    .max(params.min_variance_m2),
            );
        }
    }

    // Compare. Every cell with a point: min ≤ h ≤ max (the rule only ever takes convex
    // combinations of measurements or a measurement). Surface cells with ≥ MIN_POINTS:
    // max − h within the tolerance of the module doc.
    let roughness_critical_m =
        f64::from(terrain::TraversabilityParams::default().roughness_critical_m);
    let mut surface = Summary::default();
    let mut structure = Summary::default();
    let mut bad_invariant = Vec::new();
    let mut failures = Vec::new();
    for row in 0..geometry.rows {
        for col in 0..geometry.cols {
            let c = CellIndex { col, row };
            let i = geometry.linear(c);
            let fused = map.height(c);
            // Every cell with a point holds a height, and only those do.
            assert_eq!(fused.is_some(), count[i] > 0, "cell {c:?}");
            let Some(h) = fused.map(f64::from) else {
                continue;
            };
            // f32 storage of the map: 1e-5 m.
            if h > max_z[i] + 1e-5 || h < min_z[i] - 1e-5 {
                bad_invariant.push((c, min_z[i], h, max_z[i]));
            }
            if count[i] < MIN_POINTS {
                continue;
            }
            let var_c = f64::from(map.variance(c).expect("known"));
            let sigma_max = max_var[i].sqrt();
            let tolerance = f64::from(params.mahalanobis_threshold) * (var_c + max_var[i]).sqrt()
                + sigma_max * (2.0 * (count[i] as f64).ln()).sqrt();
            let below_max_m = max_z[i] - h;
            let spread_m = max_z[i] - min_z[i];
            if spread_m <= roughness_critical_m {
                surface.add(below_max_m, tolerance, spread_m);
                if below_max_m > tolerance {
                    failures.push((c, count[i], max_z[i], h, tolerance, spread_m));
                }
            } else {
                structure.add(below_max_m, tolerance, spread_m);
            }
        }
    }
    let known = count.iter().filter(|&&n| n > 0).count();
    println!(
        "real scan: {total} points in {} scan(s); {known} cells of {RESOLUTION_M} m hold points, \
         all within [min, max] of their points: {}",
        nodes.len(),
        bad_invariant.is_empty()
    );
    surface.print("surface cells (≥ 3 points, spread ≤ 5 cm)");
    structure.print("vertical structure (≥ 3 points, spread > 5 cm), not asserted");
    write_picture(&map, &geometry, &count, &max_z);
    assert!(bad_invariant.is_empty(), "{bad_invariant:?}");
    assert!(surface.cells > 1000, "{}", surface.cells);
    assert!(
        failures.is_empty(),
        "{} cells: {failures:?}",
        failures.len()
    );
}

/// Distribution of `max − fused` over a class of cells.
#[derive(Default)]
struct Summary {
    cells: usize,
    below_max_m: Vec<f64>,
    worst_ratio: f64,
    outside: usize,
    tolerance_sum_m: f64,
}

impl Summary {
    fn add(&mut self, below_max_m: f64, tolerance_m: f64, _spread_m: f64) {
        self.cells += 1;
        self.below_max_m.push(below_max_m);
        self.worst_ratio = self.worst_ratio.max(below_max_m / tolerance_m);
        self.outside += usize::from(below_max_m > tolerance_m);
        self.tolerance_sum_m += tolerance_m;
    }

    fn print(&mut self, what: &str) {
        if self.cells == 0 {
            println!("{what}: none");
            return;
        }
        self.below_max_m.sort_by(f64::total_cmp);
        let q = |f: f64| self.below_max_m[((self.below_max_m.len() - 1) as f64 * f) as usize];
        println!(
            "{what}: {} cells; max − fused median {:.1} mm, 95 % {:.1} mm, max {:.1} mm; \
             mean tolerance {:.1} mm; worst (max − fused)/tolerance {:.3}; {} outside the tolerance",
            self.cells,
            1e3 * q(0.5),
            1e3 * q(0.95),
            1e3 * q(1.0),
            1e3 * self.tolerance_sum_m / self.cells as f64,
            self.worst_ratio,
            self.outside
        );
    }
}

/// The fused map and the brute-force maximum on the same colour range, and their
/// difference.
fn write_picture(map: &ElevationMap, geometry: &GridGeometry, count: &[usize], max_z: &[f64]) {
    let dir = std::env::temp_dir().join("tandem-real-scan");
    std::fs::create_dir_all(&dir).expect("temp dir");
    let reference: Vec<f32> = count
        .iter()
        .zip(max_z)
        .map(|(&n, &z)| if n > 0 { z as f32 } else { f32::NAN })
        .collect();
    let below_max: Vec<f32> = reference
        .iter()
        .zip(map.heights().as_slice())
        .map(|(m, h)| m - h)
        .collect();
    for (name, values, title, range, label) in [
        (
            "fused.png",
            map.heights().as_slice(),
            "real scan fused at 10 cm",
            (-1.0_f32, 10.5_f32),
            "height [m]",
        ),
        (
            "max.png",
            &reference[..],
            "real scan, per-cell max of the points",
            (-1.0, 10.5),
            "height [m]",
        ),
        (
            "max_minus_fused.png",
            &below_max[..],
            "per-cell max minus fused height",
            (0.0, 0.1),
            "max - fused [m]",
        ),
    ] {
        let figure = pictures::Figure {
            title: title.to_owned(),
            raster: Some(pictures::Raster {
                cols: geometry.cols,
                rows: geometry.rows,
                resolution_m: geometry.resolution_m,
                origin_m: geometry.origin_m,
                values,
            }),
            colormap: pictures::Colormap::Viridis,
            value_range: Some(range),
            scale_label: label.to_owned(),
            polylines: Vec::new(),
            markers: vec![pictures::Marker {
                at_m: [0.0, 0.0],
                kind: pictures::MarkerKind::Start,
                colour: [220, 30, 30],
                label: "sensor".to_owned(),
            }],
        };
        let path = dir.join(name);
        pictures::save_png_with_scale(&figure, 25.0, &path).expect("picture");
        println!("picture: {}", path.display());
    }
}
