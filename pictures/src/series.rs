//! Line charts of values over time, like the paper's Fig. 9 (matched features over time).

use std::path::Path;

use image::{ImageFormat, RgbImage};

use crate::canvas::{Canvas, PxRect};
use crate::error::PictureError;
use crate::font;
use crate::legend::{self, Entry, INK, Swatch, TEXT_SCALE};
use crate::ticks;

/// Smallest and largest accepted chart side in pixels; [`render_series_plot`] clamps to them.
pub const MIN_PLOT_SIDE_PX: u32 = 240;
pub const MAX_PLOT_SIDE_PX: u32 = 8192;

const BACKGROUND: [u8; 3] = [255, 255, 255];
const GRID: [u8; 3] = [228, 228, 228];
const TITLE_SCALE: u32 = 3;
const MARGIN: i64 = 20;
const TICK_LEN: i64 = 5;
const LINE_WIDTH_PX: f64 = 2.5;

/// One curve: `points` are `[time_s, value]`; a non-finite point breaks the line.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub label: String,
    pub colour: [u8; 3],
    pub points: Vec<[f64; 2]>,
}

/// A chart of one or more series against time.
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesPlot {
    pub title: String,
    /// Axis captions, e.g. "time [s]" and "matched features".
    pub x_label: String,
    pub y_label: String,
    /// Axis limits; `None` (or a range that is not finite and increasing) spans the
    /// data, widened to the enclosing ticks.
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
    pub series: Vec<Series>,
}

/// Draws `plot` into an image of `size_px` = `[width, height]`, each side clamped to
/// `MIN_PLOT_SIDE_PX..=MAX_PLOT_SIDE_PX`. Ticks fall on 1-2-5 steps; the legend (series
/// with non-empty labels) sits under the axes. Never panics; cost is linear in the
/// number of points plus the image size.
///
/// ```
/// use pictures::{Series, SeriesPlot, render_series_plot};
///
/// let plot = SeriesPlot {
///     title: "matched features".into(),
///     x_label: "time [s]".into(),
///     y_label: "features".into(),
///     x_range: None,
///     y_range: Some((0.0, 25.0)),
///     series: vec![Series { label: "walker".into(), colour: [200, 0, 0], points: vec![[0.0, 4.0], [60.0, 20.0]] }],
/// };
/// let image = render_series_plot(&plot, [800, 400]);
/// assert_eq!((image.width(), image.height()), (800, 400));
/// assert!(image.pixels().any(|p| p.0 == [200, 0, 0]));
/// ```
pub fn render_series_plot(plot: &SeriesPlot, size_px: [u32; 2]) -> RgbImage {
    let layout = PlotLayout::new(plot, size_px);
    let mut canvas = Canvas::new(layout.width, layout.height, BACKGROUND);
    canvas.text(MARGIN, MARGIN, &plot.title, TITLE_SCALE, INK);
    draw_axes(&mut canvas, plot, &layout);
    canvas.set_clip(Some(layout.plot));
    for series in &plot.series {
        draw_series(&mut canvas, series, &layout);
    }
    canvas.set_clip(None);
    legend::draw(
        &mut canvas,
        &legend_entries(plot),
        layout.legend_at,
        layout.legend_width,
    );
    canvas.into_image()
}

/// Renders `plot` (see [`render_series_plot`]) and writes it to `path` as PNG; a side
/// outside `MIN_PLOT_SIDE_PX..=MAX_PLOT_SIDE_PX` is an error here instead of clamped.
pub fn save_series_png(
    plot: &SeriesPlot,
    size_px: [u32; 2],
    path: impl AsRef<Path>,
) -> Result<(), PictureError> {
    if let Some(&side) = size_px
        .iter()
        .find(|s| !(MIN_PLOT_SIDE_PX..=MAX_PLOT_SIDE_PX).contains(s))
    {
        return Err(PictureError::Size {
            side_px: f64::from(side),
            max_px: MAX_PLOT_SIDE_PX,
        });
    }
    let path = path.as_ref();
    render_series_plot(plot, size_px)
        .save_with_format(path, ImageFormat::Png)
        .map_err(|source| PictureError::Write {
            path: path.to_path_buf(),
            source,
        })
}

fn legend_entries(plot: &SeriesPlot) -> Vec<Entry<'_>> {
    plot.series
        .iter()
        .filter(|s| !s.label.is_empty())
        .map(|s| Entry {
            label: &s.label,
            swatch: Swatch::Line {
                colour: s.colour,
                width_px: 4.0,
            },
        })
        .collect()
}

/// One axis: its limits, tick positions and tick labels.
#[derive(Debug, Clone, PartialEq)]
struct Axis {
    lo: f64,
    hi: f64,
    ticks: Vec<(f64, String)>,
}

impl Axis {
    /// Limits from `given` if finite and increasing, else from the data widened to the
    /// enclosing nice ticks; about `target` ticks.
    fn new(given: Option<(f64, f64)>, data: impl Iterator<Item = f64>, target: u32) -> Self {
        let usable = given.filter(|(lo, hi)| lo.is_finite() && hi.is_finite() && lo < hi);
        let (lo, hi) = usable.unwrap_or_else(|| data_range(data));
        let values = ticks::nice_ticks(lo, hi, target);
        let step = values
            .get(1)
            .zip(values.first())
            .map_or(hi - lo, |(b, a)| b - a);
        let (lo, hi) = match (usable, values.first(), values.last()) {
            (None, Some(&first), Some(&last)) => (first, last),
            _ => (lo, hi),
        };
        let inside = values
            .into_iter()
            .filter(|v| *v >= lo - step * 1e-9 && *v <= hi + step * 1e-9);
        Axis {
            lo,
            hi,
            ticks: inside.map(|v| (v, ticks::tick_label(v, step))).collect(),
        }
    }

    /// Fraction of the way from `lo` to `hi`.
    fn fraction(&self, v: f64) -> f64 {
        (v - self.lo) / (self.hi - self.lo)
    }
}

/// Finite data bounds, widened by 0.5 each side when a single value, (0, 1) for none.
fn data_range(data: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = data
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    match (lo.is_finite(), lo < hi) {
        (true, true) => (lo, hi),
        (true, false) => (lo - 0.5, hi + 0.5),
        (false, _) => (0.0, 1.0),
    }
}

#[derive(Debug, Clone, PartialEq)]
struct PlotLayout {
    width: u32,
    height: u32,
    plot: PxRect,
    x: Axis,
    y: Axis,
    legend_at: [i64; 2],
    legend_width: i64,
}

impl PlotLayout {
    fn new(plot: &SeriesPlot, size_px: [u32; 2]) -> Self {
        let [width, height] = size_px.map(|s| s.clamp(MIN_PLOT_SIDE_PX, MAX_PLOT_SIDE_PX));
        let (w, h) = (i64::from(width), i64::from(height));
        let text_h = i64::from(font::text_height(TEXT_SCALE));
        let legend_width = w - 2 * MARGIN;
        let (_, legend_h) = legend::flow(&legend_entries(plot), legend_width);
        let top = MARGIN + i64::from(font::text_height(TITLE_SCALE)) + 18;
        let bottom =
            (h - MARGIN - legend_h - 12 - text_h - 10 - text_h - TICK_LEN - 6).max(top + 20);
        let points = || plot.series.iter().flat_map(|s| s.points.iter());
        let y = Axis::new(
            plot.y_range,
            points().map(|p| p[1]),
            tick_target(bottom - top, 70),
        );
        let y_label_w = y
            .ticks
            .iter()
            .map(|(_, l)| font::text_width(l, TEXT_SCALE))
            .max()
            .unwrap_or(0);
        let left = MARGIN + text_h + 12 + i64::from(y_label_w) + TICK_LEN + 6;
        let right = (w - MARGIN - 16).max(left + 20);
        let x = Axis::new(
            plot.x_range,
            points().map(|p| p[0]),
            tick_target(right - left, 120),
        );
        let legend_at = [MARGIN, bottom + TICK_LEN + 6 + text_h + 10 + text_h + 12];
        PlotLayout {
            width,
            height,
            plot: PxRect {
                x0: left,
                y0: top,
                x1: right,
                y1: bottom,
            },
            x,
            y,
            legend_at,
            legend_width,
        }
    }

    /// The image position of data point `p` = `[time_s, value]`.
    fn to_px(&self, p: [f64; 2]) -> [f64; 2] {
        let r = &self.plot;
        [
            r.x0 as f64 + self.x.fraction(p[0]) * r.width() as f64,
            r.y1 as f64 - self.y.fraction(p[1]) * r.height() as f64,
        ]
    }
}

/// About one tick per `spacing_px`, at least 2 and at most 10.
fn tick_target(length_px: i64, spacing_px: i64) -> u32 {
    (length_px / spacing_px).clamp(2, 10) as u32
}

fn draw_axes(canvas: &mut Canvas, plot: &SeriesPlot, layout: &PlotLayout) {
    let r = layout.plot;
    let text_h = i64::from(font::text_height(TEXT_SCALE));
    for (v, label) in &layout.x.ticks {
        let x = layout.to_px([*v, layout.y.lo])[0].round() as i64;
        canvas.fill_rect(
            PxRect {
                x0: x,
                y0: r.y0,
                x1: x + 1,
                y1: r.y1,
            },
            GRID,
        );
        canvas.fill_rect(PxRect::new(x, r.y1, 1, TICK_LEN), INK);
        let label_w = i64::from(font::text_width(label, TEXT_SCALE));
        canvas.text(x - label_w / 2, r.y1 + TICK_LEN + 6, label, TEXT_SCALE, INK);
    }
    for (v, label) in &layout.y.ticks {
        let y = layout.to_px([layout.x.lo, *v])[1].round() as i64;
        canvas.fill_rect(
            PxRect {
                x0: r.x0,
                y0: y,
                x1: r.x1,
                y1: y + 1,
            },
            GRID,
        );
        canvas.fill_rect(PxRect::new(r.x0 - TICK_LEN, y, TICK_LEN, 1), INK);
        let label_w = i64::from(font::text_width(label, TEXT_SCALE));
        canvas.text(
            r.x0 - TICK_LEN - 6 - label_w,
            y - text_h / 2,
            label,
            TEXT_SCALE,
            INK,
        );
    }
    canvas.stroke_rect(
        PxRect {
            x0: r.x0 - 1,
            y0: r.y0 - 1,
            x1: r.x1 + 1,
            y1: r.y1 + 1,
        },
        1,
        INK,
    );
    let x_label_w = i64::from(font::text_width(&plot.x_label, TEXT_SCALE));
    let x_label_y = r.y1 + TICK_LEN + 6 + text_h + 10;
    canvas.text(
        (r.x0 + r.x1 - x_label_w) / 2,
        x_label_y,
        &plot.x_label,
        TEXT_SCALE,
        INK,
    );
    let y_label_w = i64::from(font::text_width(&plot.y_label, TEXT_SCALE));
    canvas.text_upwards(
        MARGIN,
        (r.y0 + r.y1 + y_label_w) / 2,
        &plot.y_label,
        TEXT_SCALE,
        INK,
    );
}

/// Lines between consecutive finite points; an isolated finite point becomes a dot.
fn draw_series(canvas: &mut Canvas, series: &Series, layout: &PlotLayout) {
    let finite = |p: &[f64; 2]| p.iter().all(|v| v.is_finite());
    for run in series.points.split(|p| !finite(p)) {
        let px: Vec<[f64; 2]> = run.iter().map(|&p| layout.to_px(p)).collect();
        match px.as_slice() {
            [] => {}
            [only] => canvas.disc(*only, LINE_WIDTH_PX, series.colour),
            _ => px
                .windows(2)
                .for_each(|pair| canvas.line(pair[0], pair[1], LINE_WIDTH_PX, series.colour)),
        }
    }
}

#[cfg(test)]
mod tests;
