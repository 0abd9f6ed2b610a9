//! Renders a synthetic scaffold mission (deck, walkway, ramp, big box, an obstacle put
//! down mid-mission) as an elevation figure, a traversability figure and a chart:
//!
//!     cargo run --example demo
//!
//! writes /tmp/pictures-demo.png, /tmp/pictures-demo-traversability.png,
//! /tmp/pictures-demo-trajectory.png (no raster) and /tmp/pictures-demo-series.png.

use pictures::{
    Colormap, Figure, Marker, MarkerKind, PictureError, Polyline, Raster, Series, SeriesPlot,
    save_png, save_series_png,
};

const RESOLUTION_M: f64 = 0.04;
const COLS: u32 = 225; // 9 m
const ROWS: u32 = 125; // 5 m

/// Ground-truth height of the synthetic scene at `(x, y)` in metres.
fn height_m(x: f64, y: f64) -> f32 {
    let inside =
        |x0: f64, x1: f64, y0: f64, y1: f64| (x0..x1).contains(&x) && (y0..y1).contains(&y);
    if inside(2.6, 6.0, 0.4, 3.6) {
        1.5 // big obstacle
    } else if inside(6.8, 7.2, 1.2, 1.6) {
        0.3 // box put down mid-mission
    } else if inside(0.3, 2.3, 3.2, 4.8) || inside(2.3, 7.4, 3.9, 4.8) {
        0.5 // deck and walkway
    } else if inside(6.5, 7.4, 1.9, 3.9) {
        (0.5 * (y - 1.9) / 2.0) as f32 // ramp
    } else {
        0.0
    }
}

/// The elevation layer, with an unobserved corner and a shadow behind the big box.
fn elevation() -> Vec<f32> {
    let mut values = Vec::with_capacity((COLS * ROWS) as usize);
    for row in 0..ROWS {
        for col in 0..COLS {
            let (x, y) = (
                (f64::from(col) + 0.5) * RESOLUTION_M,
                (f64::from(row) + 0.5) * RESOLUTION_M,
            );
            let unseen =
                (x > 8.2 && y > 3.8) || ((6.0..6.4).contains(&x) && (0.4..3.0).contains(&y));
            values.push(if unseen { f32::NAN } else { height_m(x, y) });
        }
    }
    values
}

/// A simple step-height traversability: 1 on flat ground, 0 where the height changes by
/// 0.2 m or more within two cells; unknown stays unknown.
fn traversability(elevation: &[f32]) -> Vec<f32> {
    let at = |c: i64, r: i64| {
        let inside = (0..i64::from(COLS)).contains(&c) && (0..i64::from(ROWS)).contains(&r);
        if inside {
            elevation[(r * i64::from(COLS) + c) as usize]
        } else {
            f32::NAN
        }
    };
    let mut out = Vec::with_capacity(elevation.len());
    for r in 0..i64::from(ROWS) {
        for c in 0..i64::from(COLS) {
            let centre = at(c, r);
            let step = (-2..=2)
                .flat_map(|dr| (-2..=2).map(move |dc| (dc, dr)))
                .map(|(dc, dr)| (at(c + dc, r + dr) - centre).abs())
                .filter(|d| !d.is_nan())
                .fold(0.0_f32, f32::max);
            out.push(if centre.is_nan() {
                f32::NAN
            } else {
                (1.0 - step / 0.2).clamp(0.0, 1.0)
            });
        }
    }
    out
}

/// The corners of `route` joined by samples 5 cm apart that sway up to 4 cm sideways,
/// like a walking robot tracking a path.
fn wiggle(route: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut walked_m = 0.0;
    let mut points = Vec::new();
    for leg in route.windows(2) {
        let (d, length) = (
            [leg[1][0] - leg[0][0], leg[1][1] - leg[0][1]],
            (leg[1][0] - leg[0][0]).hypot(leg[1][1] - leg[0][1]),
        );
        let steps = (length / 0.05).ceil().max(1.0) as u32;
        for k in 0..steps {
            let t = f64::from(k) / f64::from(steps);
            let sway = 0.04 * ((walked_m + t * length) * 9.0).sin();
            points.push([
                leg[0][0] + d[0] * t - d[1] / length * sway,
                leg[0][1] + d[1] * t + d[0] / length * sway,
            ]);
        }
        walked_m += length;
    }
    points.extend(route.last());
    points
}

fn overlays() -> (Vec<Polyline>, Vec<Marker>) {
    let drone: Vec<[f64; 2]> = (0..=400)
        .map(|i| {
            let t = f64::from(i) / 400.0 * 2.0 * std::f64::consts::PI;
            [4.5 + 3.6 * t.cos(), 2.5 + 1.7 * (2.0 * t).sin()]
        })
        .collect();
    let planned = vec![
        [1.0, 4.0],
        [2.3, 4.35],
        [6.95, 4.35],
        [6.95, 1.9],
        [7.1, 1.3],
        [7.5, 0.8],
    ];
    let replanned = vec![[6.95, 1.9], [7.5, 1.75], [7.6, 1.2], [7.5, 0.8]];
    let walked = wiggle(&[
        [1.0, 4.0],
        [2.3, 4.35],
        [6.95, 4.35],
        [6.95, 1.9],
        [7.5, 1.75],
        [7.6, 1.2],
        [7.5, 0.8],
    ]);
    let polylines = vec![
        Polyline {
            points_m: drone,
            colour: [120, 120, 120],
            width_px: 2,
            label: "drone".into(),
        },
        Polyline {
            points_m: planned,
            colour: [230, 80, 20],
            width_px: 5,
            label: "initial plan".into(),
        },
        Polyline {
            points_m: replanned,
            colour: [20, 120, 230],
            width_px: 5,
            label: "updated plan".into(),
        },
        Polyline {
            points_m: walked,
            colour: [0, 0, 0],
            width_px: 2,
            label: "walked".into(),
        },
    ];
    let markers = vec![
        Marker {
            at_m: [1.0, 4.0],
            kind: MarkerKind::Start,
            colour: [255, 255, 255],
            label: "start".into(),
        },
        Marker {
            at_m: [7.5, 0.8],
            kind: MarkerKind::Goal,
            colour: [255, 215, 0],
            label: "goal".into(),
        },
        Marker {
            at_m: [7.0, 1.4],
            kind: MarkerKind::Event,
            colour: [255, 60, 60],
            label: "A: obstacle".into(),
        },
        Marker {
            at_m: [1.0, 4.0],
            kind: MarkerKind::Circle { radius_m: 0.3 },
            colour: [255, 255, 255],
            label: "footprint".into(),
        },
    ];
    (polylines, markers)
}

fn main() -> Result<(), PictureError> {
    let elevation = elevation();
    let traversability = traversability(&elevation);
    let (polylines, markers) = overlays();
    let raster = |values| Raster {
        cols: COLS,
        rows: ROWS,
        resolution_m: RESOLUTION_M,
        origin_m: [0.0, 0.0],
        values,
    };
    let figure = Figure {
        title: "Elevation after the mission".into(),
        raster: Some(raster(&elevation)),
        colormap: Colormap::Viridis,
        value_range: None,
        scale_label: "elevation [m]".into(),
        polylines,
        markers,
    };
    save_png(&figure, "/tmp/pictures-demo.png")?;
    let figure = Figure {
        title: "Traversability and plans".into(),
        raster: Some(raster(&traversability)),
        colormap: Colormap::RedYellowGreen,
        value_range: Some((0.0, 1.0)),
        scale_label: "traversability".into(),
        ..figure
    };
    save_png(&figure, "/tmp/pictures-demo-traversability.png")?;
    let figure = Figure {
        title: "Drone and walker trajectories".into(),
        raster: None,
        polylines: figure
            .polylines
            .into_iter()
            .filter(|p| p.label == "drone" || p.label == "walked")
            .collect(),
        markers: figure
            .markers
            .into_iter()
            .filter(|m| m.kind != MarkerKind::Event)
            .collect(),
        ..figure
    };
    save_png(&figure, "/tmp/pictures-demo-trajectory.png")?;
    let features: Vec<[f64; 2]> = (0..=200)
        .map(|t| {
            let t = f64::from(t);
            [
                t,
                if t < 10.0 {
                    0.0
                } else {
                    (12.0 + 10.0 * (t / 17.0).sin() + t / 20.0)
                        .clamp(0.0, 25.0)
                        .round()
                },
            ]
        })
        .collect();
    let plot = SeriesPlot {
        title: "Matched features".into(),
        x_label: "time [s]".into(),
        y_label: "features".into(),
        x_range: None,
        y_range: Some((0.0, 26.0)),
        series: vec![
            Series {
                label: "matched".into(),
                colour: [20, 20, 20],
                points: features,
            },
            Series {
                label: "minimum".into(),
                colour: [220, 40, 40],
                points: vec![[0.0, 4.0], [200.0, 4.0]],
            },
        ],
    };
    save_series_png(&plot, [1000, 420], "/tmp/pictures-demo-series.png")?;
    println!("wrote /tmp/pictures-demo*.png");
    Ok(())
}
