//! Top-view map figures like the paper's Fig. 6-8: a raster layer (elevation or
//! traversability) drawn north up with a colour bar, polylines (drone trajectory,
//! planned and walked paths), markers (start, goal, events), a metre scale bar and a
//! legend.

use std::path::Path;

use image::{ImageFormat, RgbImage};

use crate::canvas::{Canvas, PxRect};
use crate::colormap::Colormap;
use crate::error::PictureError;
use crate::font;
use crate::legend::{self, Entry, INK, Swatch, Symbol, TEXT_SCALE};
use crate::ticks;

/// The scale [`save_png`] uses: a 9 m wide map becomes 900 px.
pub const DEFAULT_PX_PER_M: f64 = 100.0;
/// The largest map area side in pixels; [`render`] lowers the scale to stay within it.
pub const MAX_MAP_SIDE_PX: u32 = 8192;

const BACKGROUND: [u8; 3] = [255, 255, 255];
/// Unknown (NaN) raster cells.
const UNKNOWN: [u8; 3] = [205, 205, 205];
/// Map area without a raster, and its grid lines.
const PLAIN_MAP: [u8; 3] = [246, 246, 246];
const GRID: [u8; 3] = [222, 222, 222];
/// Drawn under lines and labels so they read on any colour.
const HALO: [u8; 3] = [255, 255, 255];
const TITLE_SCALE: u32 = 3;
const MARGIN: i64 = 20;
const BAR_GAP: i64 = 28;
const BAR_W: i64 = 26;
const TICK_LEN: i64 = 6;
const MIN_BAR_H: i64 = 161;
const SCALE_BAR_THICK: i64 = 6;

/// A grid layer to draw: row-major `values`, row 0 at the south (minimum y) edge, NaN
/// for unknown. `origin_m` is the map-frame position of the south-west corner of cell
/// (0, 0); cells are `resolution_m` square.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Raster<'a> {
    pub cols: u32,
    pub rows: u32,
    pub resolution_m: f64,
    pub origin_m: [f64; 2],
    pub values: &'a [f32],
}

impl Raster<'_> {
    /// The value of cell (`col`, `row`); `None` outside the grid or past the end of
    /// `values` (a short slice draws its missing cells as unknown).
    pub fn value(&self, col: u32, row: u32) -> Option<f32> {
        if col >= self.cols || row >= self.rows {
            return None;
        }
        let index = u64::from(row) * u64::from(self.cols) + u64::from(col);
        usize::try_from(index)
            .ok()
            .and_then(|i| self.values.get(i))
            .copied()
    }

    fn extent(&self) -> Extent {
        Extent {
            west_m: self.origin_m[0],
            south_m: self.origin_m[1],
            width_m: f64::from(self.cols) * self.resolution_m,
            height_m: f64::from(self.rows) * self.resolution_m,
        }
    }
}

/// A path in the map frame, drawn `width_px` thick over a white halo.
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline {
    pub points_m: Vec<[f64; 2]>,
    pub colour: [u8; 3],
    pub width_px: u32,
    /// Legend text; empty leaves the polyline out of the legend.
    pub label: String,
}

/// What a marker looks like.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MarkerKind {
    /// Filled circle.
    Start,
    /// Five-pointed star.
    Goal,
    /// Triangle with its label written beside it on the map (like "A" in Fig. 6).
    Event,
    /// Circle of a radius in metres, e.g. the walker's footprint or an event's area.
    Circle { radius_m: f64 },
}

/// A point of interest in the map frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub at_m: [f64; 2],
    pub kind: MarkerKind,
    pub colour: [u8; 3],
    /// Legend text (and the on-map text of an event); empty leaves it out of the legend.
    pub label: String,
}

/// One top-view picture.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure<'a> {
    pub title: String,
    /// The layer to colour; without one the map area spans the overlays plus 0.5 m and
    /// shows a grid at the scale bar's spacing.
    pub raster: Option<Raster<'a>>,
    pub colormap: Colormap,
    /// Values mapped to the colour map's ends (clamped beyond); `None` takes the finite
    /// values' minimum and maximum.
    pub value_range: Option<(f32, f32)>,
    /// Colour bar caption, e.g. "elevation [m]".
    pub scale_label: String,
    pub polylines: Vec<Polyline>,
    pub markers: Vec<Marker>,
}

impl Figure<'_> {
    /// Checks what [`render`] would otherwise quietly work around: a raster whose
    /// `values` length is not `cols * rows`, a non-positive or non-finite resolution or
    /// origin, a value range that is not finite and increasing, a scale that is not
    /// finite and positive, and a map side outside 1..=[`MAX_MAP_SIDE_PX`] pixels.
    pub fn validate(&self, px_per_m: f64) -> Result<(), PictureError> {
        if let Some(r) = &self.raster {
            if u64::from(r.cols) * u64::from(r.rows) != r.values.len() as u64 {
                return Err(PictureError::RasterSize {
                    cols: r.cols,
                    rows: r.rows,
                    len: r.values.len(),
                });
            }
            if !(r.resolution_m.is_finite()
                && r.resolution_m > 0.0
                && r.origin_m.iter().all(|v| v.is_finite()))
            {
                return Err(PictureError::RasterGeometry {
                    resolution_m: r.resolution_m,
                    origin_m: r.origin_m,
                });
            }
        }
        if let Some((lo, hi)) = self.value_range
            && !(lo.is_finite() && hi.is_finite() && lo < hi)
        {
            return Err(PictureError::ValueRange { lo, hi });
        }
        if !(px_per_m.is_finite() && px_per_m > 0.0) {
            return Err(PictureError::Scale { px_per_m });
        }
        let extent = map_extent(self);
        let side_px = extent.width_m.max(extent.height_m) * px_per_m;
        let min_side_px = extent.width_m.min(extent.height_m) * px_per_m;
        if min_side_px < 0.5 || side_px > f64::from(MAX_MAP_SIDE_PX) {
            let side_px = if side_px > f64::from(MAX_MAP_SIDE_PX) {
                side_px
            } else {
                min_side_px
            };
            return Err(PictureError::Size {
                side_px,
                max_px: MAX_MAP_SIDE_PX,
            });
        }
        Ok(())
    }

    fn legend_entries(&self) -> Vec<Entry<'_>> {
        let lines = self.polylines.iter().map(|p| Entry {
            label: &p.label,
            swatch: Swatch::Line {
                colour: p.colour,
                width_px: f64::from(p.width_px),
            },
        });
        let markers = self.markers.iter().map(|m| Entry {
            label: &m.label,
            swatch: Swatch::Symbol {
                symbol: symbol(m.kind),
                colour: m.colour,
            },
        });
        lines
            .chain(markers)
            .filter(|e| !e.label.is_empty())
            .collect()
    }
}

fn symbol(kind: MarkerKind) -> Symbol {
    match kind {
        MarkerKind::Start => Symbol::Dot,
        MarkerKind::Goal => Symbol::Star,
        MarkerKind::Event => Symbol::Triangle,
        MarkerKind::Circle { .. } => Symbol::Ring,
    }
}

/// Draws `figure` with the map at `px_per_m` image pixels per metre (raster cells are
/// sampled nearest-neighbour, so cells may be up- or down-scaled).
///
/// Never panics: a scale that is not finite and positive becomes [`DEFAULT_PX_PER_M`],
/// the scale is lowered so no map side exceeds [`MAX_MAP_SIDE_PX`], raster cells missing
/// from a short `values` slice draw as unknown, an unusable raster geometry or value
/// range falls back to a 1 m square map or the automatic range. Call
/// [`Figure::validate`] first to reject such input instead. Cost: one colour map lookup
/// per map pixel plus the overlays.
///
/// ```
/// use pictures::{Colormap, Figure, Raster, render};
///
/// let values = [0.0, f32::NAN, 1.0];
/// let figure = Figure {
///     title: "three cells".into(),
///     raster: Some(Raster { cols: 3, rows: 1, resolution_m: 1.0, origin_m: [0.0, 0.0], values: &values }),
///     colormap: Colormap::Viridis,
///     value_range: None,
///     scale_label: "elevation [m]".into(),
///     polylines: vec![],
///     markers: vec![],
/// };
/// let image = render(&figure, 100.0);
/// // Each 1 m cell is a 100 x 100 px block, the lowest value in the colour map's low end.
/// let low = image.pixels().filter(|p| p.0 == Colormap::Viridis.colour(0.0)).count();
/// assert!(low >= 100 * 100);
/// ```
pub fn render(figure: &Figure, px_per_m: f64) -> RgbImage {
    let layout = Layout::new(figure, px_per_m);
    let mut canvas = Canvas::new(layout.width, layout.height, BACKGROUND);
    canvas.text(MARGIN, MARGIN, &figure.title, TITLE_SCALE, INK);
    draw_map_area(&mut canvas, figure, &layout);
    canvas.set_clip(Some(layout.map));
    draw_polylines(&mut canvas, &figure.polylines, &layout);
    draw_markers(&mut canvas, &figure.markers, &layout);
    canvas.set_clip(None);
    if let Some(bar) = &layout.bar {
        draw_colour_bar(&mut canvas, figure, bar);
    }
    draw_scale_bar(&mut canvas, &layout);
    legend::draw(
        &mut canvas,
        &figure.legend_entries(),
        layout.legend_at,
        layout.legend_width,
    );
    canvas.into_image()
}

/// Renders `figure` at [`DEFAULT_PX_PER_M`] and writes it to `path` as PNG.
pub fn save_png(figure: &Figure, path: impl AsRef<Path>) -> Result<(), PictureError> {
    save_png_with_scale(figure, DEFAULT_PX_PER_M, path)
}

/// Validates `figure` (see [`Figure::validate`]), renders it at `px_per_m` and writes it
/// to `path` as PNG whatever the file's extension.
pub fn save_png_with_scale(
    figure: &Figure,
    px_per_m: f64,
    path: impl AsRef<Path>,
) -> Result<(), PictureError> {
    figure.validate(px_per_m)?;
    let path = path.as_ref();
    render(figure, px_per_m)
        .save_with_format(path, ImageFormat::Png)
        .map_err(|source| PictureError::Write {
            path: path.to_path_buf(),
            source,
        })
}

/// The map-frame rectangle the map area shows.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Extent {
    west_m: f64,
    south_m: f64,
    width_m: f64,
    height_m: f64,
}

impl Extent {
    const UNIT: Extent = Extent {
        west_m: 0.0,
        south_m: 0.0,
        width_m: 1.0,
        height_m: 1.0,
    };

    fn is_usable(&self) -> bool {
        [self.west_m, self.south_m, self.width_m, self.height_m]
            .iter()
            .all(|v| v.is_finite())
            && self.width_m > 0.0
            && self.height_m > 0.0
    }
}

/// The raster's extent, or the overlays' bounding box padded by 0.5 m; a unit square
/// when neither is usable.
fn map_extent(figure: &Figure) -> Extent {
    let extent = figure
        .raster
        .as_ref()
        .map_or_else(|| overlay_extent(figure), Raster::extent);
    if extent.is_usable() {
        extent
    } else {
        Extent::UNIT
    }
}

fn overlay_extent(figure: &Figure) -> Extent {
    const PAD_M: f64 = 0.5;
    let line_points = figure
        .polylines
        .iter()
        .flat_map(|p| p.points_m.iter().map(|&q| (q, 0.0)));
    let marker_points = figure.markers.iter().map(|m| match m.kind {
        MarkerKind::Circle { radius_m } if radius_m.is_finite() => (m.at_m, radius_m.abs()),
        _ => (m.at_m, 0.0),
    });
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for (p, r) in line_points
        .chain(marker_points)
        .filter(|(p, _)| p.iter().all(|v| v.is_finite()))
    {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k] - r);
            hi[k] = hi[k].max(p[k] + r);
        }
    }
    Extent {
        west_m: lo[0] - PAD_M,
        south_m: lo[1] - PAD_M,
        width_m: hi[0] - lo[0] + 2.0 * PAD_M,
        height_m: hi[1] - lo[1] + 2.0 * PAD_M,
    }
}

/// The colour bar's place and the value range it shows.
#[derive(Debug, Clone, PartialEq)]
struct ColourBar {
    rect: PxRect,
    lo: f32,
    hi: f32,
    /// Label of the maximum, middle and minimum value, top to bottom.
    labels: [String; 3],
}

impl ColourBar {
    /// Row of `t` (0 = bottom, 1 = top) inside the bar; the end rows show the ends.
    fn row_of(&self, t: f64) -> i64 {
        self.rect.y0 + ((1.0 - t) * (self.rect.height() - 1) as f64).round() as i64
    }
}

/// Where everything goes, in image pixels.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    width: u32,
    height: u32,
    map: PxRect,
    extent: Extent,
    /// Map pixels per metre along x and y (equal up to rounding of the map size).
    scale: [f64; 2],
    bar: Option<ColourBar>,
    scale_bar_at: [i64; 2],
    scale_bar_m: f64,
    legend_at: [i64; 2],
    legend_width: i64,
}

impl Layout {
    fn new(figure: &Figure, px_per_m: f64) -> Self {
        let extent = map_extent(figure);
        let requested = if px_per_m.is_finite() && px_per_m > 0.0 {
            px_per_m
        } else {
            DEFAULT_PX_PER_M
        };
        let s = requested.min(f64::from(MAX_MAP_SIDE_PX) / extent.width_m.max(extent.height_m));
        let side = |metres: f64| (metres * s).round().clamp(1.0, f64::from(MAX_MAP_SIDE_PX)) as i64;
        let title_h = i64::from(font::text_height(TITLE_SCALE)) + 18;
        let map = PxRect::new(
            MARGIN,
            MARGIN + title_h,
            side(extent.width_m),
            side(extent.height_m),
        );
        let scale = [
            map.width() as f64 / extent.width_m,
            map.height() as f64 / extent.height_m,
        ];
        let bar = figure.raster.as_ref().map(|r| colour_bar(figure, r, &map));
        let column_w = bar
            .as_ref()
            .map_or(0, |b| colour_bar_column_width(b, &figure.scale_label));
        let below_map = map.y1.max(bar.as_ref().map_or(0, |b| b.rect.y1));
        let scale_bar_at = [map.x0, below_map + 24];
        let scale_bar_m = scale_bar_length_m(scale[0], map.width());
        let legend_at = [
            MARGIN,
            scale_bar_at[1] + i64::from(font::text_height(TEXT_SCALE)) + 22,
        ];
        let entries = figure.legend_entries();
        let content_w = [
            map.width() + column_w,
            i64::from(font::text_width(&figure.title, TITLE_SCALE)),
            entries.iter().map(legend::entry_width).max().unwrap_or(0),
        ]
        .into_iter()
        .max()
        .unwrap_or(0);
        let (_, legend_h) = legend::flow(&entries, content_w);
        let height = legend_at[1] + legend_h + MARGIN;
        Layout {
            width: clamp_u32(content_w + 2 * MARGIN),
            height: clamp_u32(height),
            map,
            extent,
            scale,
            bar,
            scale_bar_at,
            scale_bar_m,
            legend_at,
            legend_width: content_w,
        }
    }

    /// The image position of map-frame point `p_m` (north up).
    fn to_px(&self, p_m: [f64; 2]) -> [f64; 2] {
        let e = &self.extent;
        [
            self.map.x0 as f64 + (p_m[0] - e.west_m) * self.scale[0],
            self.map.y0 as f64 + (e.south_m + e.height_m - p_m[1]) * self.scale[1],
        ]
    }
}

fn clamp_u32(v: i64) -> u32 {
    u32::try_from(v.max(1)).unwrap_or(u32::MAX)
}

fn colour_bar(figure: &Figure, raster: &Raster, map: &PxRect) -> ColourBar {
    let (lo, hi) = value_range(figure.value_range, raster.values);
    let mid = lo + (hi - lo) / 2.0;
    // An odd height puts the middle tick on a row that shows the middle colour exactly.
    let height = map.height().max(MIN_BAR_H) | 1;
    let rect = PxRect::new(map.x1 + BAR_GAP, map.y0, BAR_W, height);
    ColourBar {
        rect,
        lo,
        hi,
        labels: [hi, mid, lo].map(|v| format!("{v:.2}")),
    }
}

/// The given range if finite and increasing, else the finite values' range; widened
/// by 0.5 each side when empty or a single value.
fn value_range(given: Option<(f32, f32)>, values: &[f32]) -> (f32, f32) {
    if let Some((lo, hi)) = given
        && lo.is_finite()
        && hi.is_finite()
        && lo < hi
    {
        return (lo, hi);
    }
    let finite = values.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    match (lo.is_finite(), lo < hi) {
        (true, true) => (lo, hi),
        (true, false) => (lo - 0.5, hi + 0.5),
        (false, _) => (0.0, 1.0),
    }
}

fn colour_bar_column_width(bar: &ColourBar, scale_label: &str) -> i64 {
    let label_w = bar
        .labels
        .iter()
        .map(|l| font::text_width(l, TEXT_SCALE))
        .max()
        .unwrap_or(0);
    let caption_w = if scale_label.is_empty() {
        0
    } else {
        14 + i64::from(font::text_height(TEXT_SCALE))
    };
    BAR_GAP + BAR_W + TICK_LEN + 6 + i64::from(label_w) + caption_w
}

/// 1 m unless that is shorter than 30 px or longer than half the map; then the
/// 1-2-5 length whose bar is closest to 100 px.
fn scale_bar_length_m(px_per_m: f64, map_w_px: i64) -> f64 {
    let fits = |px: f64| px >= 30.0 && px <= (map_w_px as f64 / 2.0).max(30.0);
    if fits(px_per_m) {
        return 1.0;
    }
    let wanted_m = 100.0 / px_per_m;
    let power = 10f64.powf(wanted_m.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * power)
        .min_by(|a, b| {
            (a / wanted_m)
                .ln()
                .abs()
                .total_cmp(&(b / wanted_m).ln().abs())
        })
        .unwrap_or(1.0)
}

fn draw_map_area(canvas: &mut Canvas, figure: &Figure, layout: &Layout) {
    let map = layout.map;
    let frame = PxRect {
        x0: map.x0 - 1,
        y0: map.y0 - 1,
        x1: map.x1 + 1,
        y1: map.y1 + 1,
    };
    canvas.stroke_rect(frame, 1, INK);
    match (&figure.raster, &layout.bar) {
        (Some(raster), Some(bar)) => draw_raster(canvas, raster, figure.colormap, bar, map),
        _ => draw_grid(canvas, layout),
    }
}

fn draw_raster(
    canvas: &mut Canvas,
    raster: &Raster,
    colormap: Colormap,
    bar: &ColourBar,
    map: PxRect,
) {
    let (w, h) = (map.width(), map.height());
    let cell =
        |i: i64, n: i64, cells: u32| (((i as f64 + 0.5) / n as f64) * f64::from(cells)) as u32;
    let cols: Vec<u32> = (0..w).map(|i| cell(i, w, raster.cols)).collect();
    let span = bar.hi - bar.lo;
    for j in 0..h {
        // Image rows grow southwards; raster rows grow northwards.
        let row = raster
            .rows
            .saturating_sub(1)
            .saturating_sub(cell(j, h, raster.rows));
        for (i, &col) in cols.iter().enumerate() {
            let colour = match raster.value(col, row) {
                Some(v) if !v.is_nan() => colormap.colour((v - bar.lo) / span),
                _ => UNKNOWN,
            };
            canvas.put(map.x0 + i as i64, map.y0 + j, colour);
        }
    }
}

/// Light background with grid lines at the scale bar's spacing, for figures without a raster.
fn draw_grid(canvas: &mut Canvas, layout: &Layout) {
    let (map, e, step) = (layout.map, &layout.extent, layout.scale_bar_m);
    canvas.fill_rect(map, PLAIN_MAP);
    let lines_x = ((e.west_m / step).ceil() as i64..)
        .map(|k| k as f64 * step)
        .take_while(|x| *x <= e.west_m + e.width_m);
    for x in lines_x.take(10_000) {
        let px = layout.to_px([x, e.south_m])[0] as i64;
        canvas.fill_rect(
            PxRect {
                x0: px,
                y0: map.y0,
                x1: px + 1,
                y1: map.y1,
            },
            GRID,
        );
    }
    let north_m = e.south_m + e.height_m;
    let lines_y = ((e.south_m / step).ceil() as i64..)
        .map(|k| k as f64 * step)
        .take_while(|y| *y <= north_m);
    for y in lines_y.take(10_000) {
        let py = layout.to_px([e.west_m, y])[1] as i64;
        canvas.fill_rect(
            PxRect {
                x0: map.x0,
                y0: py,
                x1: map.x1,
                y1: py + 1,
            },
            GRID,
        );
    }
}

fn draw_polylines(canvas: &mut Canvas, polylines: &[Polyline], layout: &Layout) {
    for polyline in polylines {
        let points: Vec<[f64; 2]> = polyline.points_m.iter().map(|&p| layout.to_px(p)).collect();
        let width = f64::from(polyline.width_px.clamp(1, 64));
        for (w, colour) in [(width + 2.0, HALO), (width, polyline.colour)] {
            for pair in points.windows(2) {
                canvas.line(pair[0], pair[1], w, colour);
            }
            if let [only] = points[..] {
                canvas.disc(only, w / 2.0, colour);
            }
        }
    }
}

fn draw_markers(canvas: &mut Canvas, markers: &[Marker], layout: &Layout) {
    for marker in markers {
        let centre = layout.to_px(marker.at_m);
        match marker.kind {
            MarkerKind::Circle { radius_m } => {
                legend::draw_ring(
                    canvas,
                    centre,
                    radius_m.abs() * layout.scale[0],
                    marker.colour,
                );
            }
            MarkerKind::Event => {
                legend::draw_symbol(canvas, Symbol::Triangle, centre, marker.colour);
                draw_event_label(canvas, &marker.label, centre, layout.map);
            }
            kind => legend::draw_symbol(canvas, symbol(kind), centre, marker.colour),
        }
    }
}

/// The label on a white box to the upper right of the event, or upper left near the
/// east edge.
fn draw_event_label(canvas: &mut Canvas, label: &str, centre: [f64; 2], map: PxRect) {
    if label.is_empty() || !centre.iter().all(|v| v.is_finite()) {
        return;
    }
    let (w, h) = (
        i64::from(font::text_width(label, TEXT_SCALE)),
        i64::from(font::text_height(TEXT_SCALE)),
    );
    let offset = legend::symbol_radius(Symbol::Triangle) as i64;
    let (cx, cy) = (centre[0] as i64, centre[1] as i64);
    let x = if cx + offset + w + 4 <= map.x1 {
        cx + offset
    } else {
        cx - offset - w
    };
    let y = (cy - offset - h).max(map.y0 + 3);
    canvas.fill_rect(PxRect::new(x - 3, y - 3, w + 6, h + 6), HALO);
    canvas.text(x, y, label, TEXT_SCALE, INK);
}

fn draw_colour_bar(canvas: &mut Canvas, figure: &Figure, bar: &ColourBar) {
    let r = bar.rect;
    let last = (r.height() - 1).max(1) as f32;
    for k in 0..r.height() {
        let colour = figure.colormap.colour(1.0 - k as f32 / last);
        canvas.fill_rect(
            PxRect {
                x0: r.x0,
                y0: r.y0 + k,
                x1: r.x1,
                y1: r.y0 + k + 1,
            },
            colour,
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
    let text_h = i64::from(font::text_height(TEXT_SCALE));
    for (label, t) in bar.labels.iter().zip([1.0, 0.5, 0.0]) {
        let y = bar.row_of(t);
        canvas.fill_rect(
            PxRect {
                x0: r.x1,
                y0: y - 1,
                x1: r.x1 + TICK_LEN,
                y1: y + 1,
            },
            INK,
        );
        canvas.text(r.x1 + TICK_LEN + 6, y - text_h / 2, label, TEXT_SCALE, INK);
    }
    let label_w = bar
        .labels
        .iter()
        .map(|l| font::text_width(l, TEXT_SCALE))
        .max()
        .unwrap_or(0);
    let caption_w = i64::from(font::text_width(&figure.scale_label, TEXT_SCALE));
    let caption_x = r.x1 + TICK_LEN + 6 + i64::from(label_w) + 14;
    canvas.text_upwards(
        caption_x,
        (r.y0 + r.y1 + caption_w) / 2,
        &figure.scale_label,
        TEXT_SCALE,
        INK,
    );
}

fn draw_scale_bar(canvas: &mut Canvas, layout: &Layout) {
    let [x, y] = layout.scale_bar_at;
    let length = (layout.scale_bar_m * layout.scale[0]).round() as i64;
    canvas.fill_rect(PxRect::new(x, y, length, SCALE_BAR_THICK), INK);
    for end in [x, x + length - 2] {
        canvas.fill_rect(PxRect::new(end, y - 5, 2, SCALE_BAR_THICK + 10), INK);
    }
    let label = format!(
        "{} m",
        ticks::tick_label(layout.scale_bar_m, layout.scale_bar_m)
    );
    let text_y = y + SCALE_BAR_THICK / 2 - i64::from(font::text_height(TEXT_SCALE)) / 2;
    canvas.text(x + length + 10, text_y, &label, TEXT_SCALE, INK);
}

#[cfg(test)]
mod tests;
