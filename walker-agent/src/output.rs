//! Writes what a run leaves behind: `report.json` and the pictures (like the paper's
//! Fig. 6–8): elevation, traversability with planned and walked paths, drone trajectory.

use std::path::Path;

use anyhow::Context;
use nalgebra::Point2;
use pictures::{Colormap, Figure, Marker, MarkerKind, Polyline, Raster};
use terrain::Grid;

use crate::recorder::Recorder;
use crate::report::MissionReport;

/// Everything the pictures need besides the report.
pub struct RunArtifacts<'a> {
    pub elevation: &'a Grid<f32>,
    pub elevation_at_start: Option<&'a Grid<f32>>,
    pub traversability: &'a Grid<f32>,
    pub ground_truth_elevation: &'a Grid<f32>,
    pub recorder: &'a Recorder,
    pub start: Point2<f64>,
    pub drone_trajectory: Vec<[f64; 2]>,
    /// Per camera frame: keypoints, matches, inliers (the paper's Fig. 9).
    pub localization_log: &'a [crate::estimator::LocalizationRecord],
    /// Each localization's error against the truth.
    pub localization_errors: &'a [crate::pose_score::LocalizationError],
    /// (t, true xy, estimated map-frame xy) of the walker every 0.1 s.
    pub pose_track: &'a [crate::pose_score::TrackPoint],
}

const WALKED: [u8; 3] = [220, 30, 30];
const FIRST_PLAN: [u8; 3] = [30, 90, 230];
const LAST_PLAN: [u8; 3] = [250, 140, 0];
const DRONE: [u8; 3] = [240, 240, 240];
const ESTIMATED: [u8; 3] = [250, 250, 250];

pub fn write(out: &Path, report: &MissionReport, artifacts: &RunArtifacts) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json = serde_json::to_string_pretty(report)?;
    std::fs::write(out.join("report.json"), json + "\n").context("writing report.json")?;
    save(
        out,
        "elevation.png",
        elevation_figure(
            "Elevation map after the mission (walker)",
            artifacts.elevation,
            artifacts,
        ),
    )?;
    if let Some(initial) = artifacts.elevation_at_start {
        save(
            out,
            "elevation_at_start.png",
            elevation_figure("Elevation map when the walker started", initial, artifacts),
        )?;
    }
    let error = height_error(artifacts.elevation, artifacts.ground_truth_elevation);
    save(out, "elevation_error.png", error_figure(&error, artifacts))?;
    save(out, "traversability.png", traversability_figure(artifacts))?;
    save(out, "drone_trajectory.png", drone_figure(artifacts))?;
    save(
        out,
        "walker_trajectory.png",
        walker_trajectory_figure(artifacts),
    )?;
    let log = serde_json::to_string_pretty(artifacts.localization_log)?;
    std::fs::write(out.join("localization_log.json"), log + "\n")
        .context("writing localization_log.json")?;
    let errors = serde_json::to_string(artifacts.localization_errors)?;
    std::fs::write(out.join("localization_errors.json"), errors + "\n")
        .context("writing localization_errors.json")?;
    let track = serde_json::to_string(artifacts.pose_track)?;
    std::fs::write(out.join("walker_track.json"), track + "\n")
        .context("writing walker_track.json")?;
    Ok(())
}

fn walker_trajectory_figure<'a>(a: &RunArtifacts<'a>) -> Figure<'a> {
    let truth = a.pose_track.iter().map(|p| p.truth).collect();
    let estimated = a.pose_track.iter().filter_map(|p| p.estimated).collect();
    Figure {
        title: "Walker: estimated (map frame) against true trajectory".into(),
        raster: Some(raster(a.ground_truth_elevation)),
        colormap: Colormap::Viridis,
        value_range: None,
        scale_label: "elevation [m]".into(),
        polylines: vec![
            Polyline {
                points_m: truth,
                colour: WALKED,
                width_px: 2,
                label: "true".into(),
            },
            Polyline {
                points_m: estimated,
                colour: ESTIMATED,
                width_px: 1,
                label: "estimated".into(),
            },
        ],
        markers: markers(a),
    }
}

fn save(out: &Path, name: &str, figure: Figure) -> anyhow::Result<()> {
    let path = out.join(name);
    let scale = px_per_m(figure.raster.as_ref());
    pictures::save_png_with_scale(&figure, scale, &path)
        .with_context(|| format!("writing {}", path.display()))
}

/// 100 px/m for small maps, less for large ones so a picture stays near 1500 px.
fn px_per_m(raster: Option<&Raster>) -> f64 {
    raster.map_or(pictures::DEFAULT_PX_PER_M, |r| {
        let side_m = f64::from(r.cols.max(r.rows)) * r.resolution_m;
        (1500.0 / side_m).min(pictures::DEFAULT_PX_PER_M)
    })
}

fn raster(grid: &Grid<f32>) -> Raster<'_> {
    let g = grid.geometry();
    Raster {
        cols: g.cols,
        rows: g.rows,
        resolution_m: g.resolution_m,
        origin_m: g.origin_m,
        values: grid.as_slice(),
    }
}

fn points(path: &[Point2<f64>]) -> Vec<[f64; 2]> {
    path.iter().map(|p| [p.x, p.y]).collect()
}

fn walked_line(a: &RunArtifacts) -> Polyline {
    Polyline {
        points_m: points(a.recorder.walked()),
        colour: WALKED,
        width_px: 3,
        label: "walked path".into(),
    }
}

fn markers(a: &RunArtifacts) -> Vec<Marker> {
    let mut markers = vec![
        Marker {
            at_m: [a.start.x, a.start.y],
            kind: MarkerKind::Start,
            colour: [255, 255, 255],
            label: "start".into(),
        },
        Marker {
            at_m: [a.recorder.goal().x, a.recorder.goal().y],
            kind: MarkerKind::Goal,
            colour: [255, 215, 0],
            label: "goal".into(),
        },
    ];
    for (k, (min, max)) in a.recorder.obstacle_boxes().into_iter().enumerate() {
        let label = format!("{}: obstacle put down", (b'A' + k as u8) as char);
        markers.push(Marker {
            at_m: [(min.x + max.x) / 2.0, (min.y + max.y) / 2.0],
            kind: MarkerKind::Event,
            colour: [255, 0, 255],
            label,
        });
    }
    markers
}

fn elevation_figure<'a>(title: &str, grid: &'a Grid<f32>, a: &RunArtifacts) -> Figure<'a> {
    Figure {
        title: title.into(),
        raster: Some(raster(grid)),
        colormap: Colormap::Viridis,
        value_range: None,
        scale_label: "elevation [m]".into(),
        polylines: vec![walked_line(a)],
        markers: markers(a),
    }
}

/// Measured minus true height per cell (NaN where either is unknown): strips of a flight
/// that disagree, or a map that sits tilted, show here before they show as roughness.
fn height_error(measured: &Grid<f32>, truth: &Grid<f32>) -> Grid<f32> {
    let mut error = Grid::filled(*measured.geometry(), f32::NAN);
    for ((e, &m), &t) in error
        .as_mut_slice()
        .iter_mut()
        .zip(measured.as_slice())
        .zip(truth.as_slice())
    {
        *e = m - t;
    }
    error
}

fn error_figure<'a>(error: &'a Grid<f32>, a: &RunArtifacts) -> Figure<'a> {
    Figure {
        title: "Elevation error: measured minus true height".into(),
        raster: Some(raster(error)),
        colormap: Colormap::Viridis,
        value_range: Some((-0.1, 0.1)),
        scale_label: "error [m]".into(),
        polylines: vec![walked_line(a)],
        markers: markers(a),
    }
}

fn traversability_figure<'a>(a: &RunArtifacts<'a>) -> Figure<'a> {
    let plans = a.recorder.plans();
    let mut polylines = Vec::new();
    if let Some(first) = plans.first() {
        polylines.push(Polyline {
            points_m: points(&first.path),
            colour: FIRST_PLAN,
            width_px: 2,
            label: format!("first plan ({:.0} s)", first.t_s),
        });
    }
    if let Some(last) = plans.last().filter(|_| plans.len() > 1) {
        polylines.push(Polyline {
            points_m: points(&last.path),
            colour: LAST_PLAN,
            width_px: 2,
            label: format!("last plan ({:.0} s)", last.t_s),
        });
    }
    polylines.push(walked_line(a));
    Figure {
        title: "Traversability with planned and walked paths".into(),
        raster: Some(raster(a.traversability)),
        colormap: Colormap::RedYellowGreen,
        value_range: Some((0.0, 1.0)),
        scale_label: "traversability".into(),
        polylines,
        markers: markers(a),
    }
}

fn drone_figure<'a>(a: &RunArtifacts<'a>) -> Figure<'a> {
    Figure {
        title: "Drone trajectory over ground-truth elevation".into(),
        raster: Some(raster(a.ground_truth_elevation)),
        colormap: Colormap::Viridis,
        value_range: None,
        scale_label: "elevation [m]".into(),
        polylines: vec![Polyline {
            points_m: a.drone_trajectory.clone(),
            colour: DRONE,
            width_px: 2,
            label: "drone trajectory".into(),
        }],
        markers: markers(a),
    }
}
