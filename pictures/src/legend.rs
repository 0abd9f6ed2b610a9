//! Marker symbols and the legend: a flow of (swatch, label) entries that wraps at a
//! given width. Shared by map figures and line charts.

use std::f64::consts::PI;

use crate::canvas::Canvas;
use crate::font;

/// Dark outline and text colour.
pub(crate) const INK: [u8; 3] = [25, 25, 25];
/// Legend and label text scale.
pub(crate) const TEXT_SCALE: u32 = 2;

/// A point symbol with a fixed size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Symbol {
    /// Filled circle.
    Dot,
    /// Five-pointed star.
    Star,
    /// Upward triangle.
    Triangle,
    /// Outline circle.
    Ring,
}

const DOT_RADIUS_PX: f64 = 8.0;
const STAR_RADIUS_PX: f64 = 13.0;
const TRIANGLE_RADIUS_PX: f64 = 12.0;
const RING_RADIUS_PX: f64 = 8.0;
const OUTLINE_PX: f64 = 2.0;

/// Draws `symbol` centred at `centre` in `colour` with a dark outline.
pub(crate) fn draw_symbol(canvas: &mut Canvas, symbol: Symbol, centre: [f64; 2], colour: [u8; 3]) {
    match symbol {
        Symbol::Dot => {
            canvas.disc(centre, DOT_RADIUS_PX + OUTLINE_PX, INK);
            canvas.disc(centre, DOT_RADIUS_PX, colour);
        }
        Symbol::Star => outlined_polygon(canvas, &star(centre, STAR_RADIUS_PX), centre, colour),
        Symbol::Triangle => outlined_polygon(
            canvas,
            &triangle(centre, TRIANGLE_RADIUS_PX),
            centre,
            colour,
        ),
        Symbol::Ring => draw_ring(canvas, centre, RING_RADIUS_PX, colour),
    }
}

/// A ring of `radius` pixels with a dark outline, like the other symbols.
pub(crate) fn draw_ring(canvas: &mut Canvas, centre: [f64; 2], radius: f64, colour: [u8; 3]) {
    canvas.ring(centre, radius, 5.0, INK);
    canvas.ring(centre, radius, 3.0, colour);
}

/// Half the extent of `symbol` in pixels, outline included.
pub(crate) fn symbol_radius(symbol: Symbol) -> f64 {
    let r = match symbol {
        Symbol::Dot => DOT_RADIUS_PX,
        Symbol::Star => STAR_RADIUS_PX,
        Symbol::Triangle => TRIANGLE_RADIUS_PX,
        Symbol::Ring => RING_RADIUS_PX,
    };
    r + 2.0 * OUTLINE_PX
}

/// The polygon drawn in `INK`, then shrunk about `centre` and drawn in `colour`.
fn outlined_polygon(canvas: &mut Canvas, outer: &[[f64; 2]], centre: [f64; 2], colour: [u8; 3]) {
    canvas.polygon(outer, INK);
    let radius = outer
        .iter()
        .map(|p| (p[0] - centre[0]).hypot(p[1] - centre[1]))
        .fold(0.0, f64::max);
    let shrink = (radius - 2.0 * OUTLINE_PX).max(0.0) / radius.max(1e-9);
    let inner: Vec<[f64; 2]> = outer
        .iter()
        .map(|p| {
            [
                centre[0] + (p[0] - centre[0]) * shrink,
                centre[1] + (p[1] - centre[1]) * shrink,
            ]
        })
        .collect();
    canvas.polygon(&inner, colour);
}

fn star(centre: [f64; 2], radius: f64) -> Vec<[f64; 2]> {
    (0..10)
        .map(|i| {
            let r = if i % 2 == 0 { radius } else { radius * 0.45 };
            let angle = -PI / 2.0 + f64::from(i) * PI / 5.0;
            [centre[0] + r * angle.cos(), centre[1] + r * angle.sin()]
        })
        .collect()
}

fn triangle(centre: [f64; 2], radius: f64) -> Vec<[f64; 2]> {
    (0..3)
        .map(|i| {
            let angle = -PI / 2.0 + f64::from(i) * 2.0 * PI / 3.0;
            [
                centre[0] + radius * angle.cos(),
                centre[1] + radius * angle.sin(),
            ]
        })
        .collect()
}

/// What a legend entry shows before its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Swatch {
    Line { colour: [u8; 3], width_px: f64 },
    Symbol { symbol: Symbol, colour: [u8; 3] },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Entry<'a> {
    pub label: &'a str,
    pub swatch: Swatch,
}

const SWATCH_W: i64 = 36;
const SWATCH_GAP: i64 = 8;
const ENTRY_GAP: i64 = 28;
const ROW_H: i64 = 30;

/// Width in pixels of one entry.
pub(crate) fn entry_width(entry: &Entry) -> i64 {
    SWATCH_W + SWATCH_GAP + i64::from(font::text_width(entry.label, TEXT_SCALE))
}

/// Top-left corners of each entry relative to the legend's corner, wrapping rows at
/// `width`, and the legend's total height (0 for no entries).
pub(crate) fn flow(entries: &[Entry], width: i64) -> (Vec<[i64; 2]>, i64) {
    let mut corners = Vec::with_capacity(entries.len());
    let (mut x, mut y) = (0, 0);
    for entry in entries {
        let w = entry_width(entry);
        if x > 0 && x + w > width {
            (x, y) = (0, y + ROW_H);
        }
        corners.push([x, y]);
        x += w + ENTRY_GAP;
    }
    let height = if entries.is_empty() { 0 } else { y + ROW_H };
    (corners, height)
}

/// The centre of an entry's swatch, relative to the entry's corner.
pub(crate) fn swatch_centre(corner: [i64; 2]) -> [f64; 2] {
    [
        (corner[0] + SWATCH_W / 2) as f64,
        (corner[1] + ROW_H / 2) as f64,
    ]
}

/// Draws the legend with its top-left corner at `at`, wrapping at `width` pixels.
pub(crate) fn draw(canvas: &mut Canvas, entries: &[Entry], at: [i64; 2], width: i64) {
    let (corners, _) = flow(entries, width);
    for (entry, corner) in entries.iter().zip(corners) {
        let corner = [at[0] + corner[0], at[1] + corner[1]];
        let c = swatch_centre(corner);
        match entry.swatch {
            Swatch::Line { colour, width_px } => {
                let half = (SWATCH_W / 2 - 2) as f64;
                canvas.line(
                    [c[0] - half, c[1]],
                    [c[0] + half, c[1]],
                    width_px.clamp(2.0, 10.0),
                    colour,
                );
            }
            Swatch::Symbol { symbol, colour } => draw_symbol(canvas, symbol, c, colour),
        }
        let text_y = c[1] as i64 - i64::from(font::text_height(TEXT_SCALE)) / 2;
        canvas.text(
            corner[0] + SWATCH_W + SWATCH_GAP,
            text_y,
            entry.label,
            TEXT_SCALE,
            INK,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canvas::{PxRect, is_blank};

    fn line_entry(label: &str) -> Entry<'_> {
        Entry {
            label,
            swatch: Swatch::Line {
                colour: [200, 0, 0],
                width_px: 4.0,
            },
        }
    }

    #[test]
    fn flow_wraps_when_the_next_entry_does_not_fit() {
        let entries = [
            line_entry("planned"),
            line_entry("walked"),
            line_entry("drone"),
        ];
        let w0 = entry_width(&entries[0]);
        let w1 = entry_width(&entries[1]);
        // Room for exactly the first two on one row.
        let (corners, height) = flow(&entries, w0 + ENTRY_GAP + w1);
        assert_eq!(corners, vec![[0, 0], [w0 + ENTRY_GAP, 0], [0, ROW_H]]);
        assert_eq!(height, 2 * ROW_H);
        // An entry wider than the legend still gets a row of its own.
        let (corners, height) = flow(&entries, 1);
        assert_eq!(corners, vec![[0, 0], [0, ROW_H], [0, 2 * ROW_H]]);
        assert_eq!(height, 3 * ROW_H);
        assert_eq!(flow(&[], 100), (vec![], 0));
    }

    #[test]
    fn legend_draws_swatch_colour_and_label_ink() {
        let entries = [
            line_entry("path"),
            Entry {
                label: "goal",
                swatch: Swatch::Symbol {
                    symbol: Symbol::Star,
                    colour: [0, 0, 220],
                },
            },
        ];
        let mut canvas = Canvas::new(400, 100, [255; 3]);
        draw(&mut canvas, &entries, [10, 10], 380);
        let image = canvas.into_image();
        let (corners, _) = flow(&entries, 380);
        for (entry, corner) in entries.iter().zip(&corners) {
            let c = swatch_centre([10 + corner[0], 10 + corner[1]]);
            let expected = match entry.swatch {
                Swatch::Line { colour, .. } | Swatch::Symbol { colour, .. } => colour,
            };
            assert_eq!(image.get_pixel(c[0] as u32, c[1] as u32).0, expected);
            let text = PxRect::new(
                10 + corner[0] + SWATCH_W + SWATCH_GAP,
                c[1] as i64 - 7,
                i64::from(font::text_width(entry.label, TEXT_SCALE)),
                14,
            );
            assert!(
                !is_blank(&image, text, [255; 3]),
                "label {:?} missing",
                entry.label
            );
        }
    }

    #[test]
    fn symbols_are_filled_at_the_centre_and_stay_within_their_radius() {
        for symbol in [Symbol::Dot, Symbol::Star, Symbol::Triangle] {
            let mut canvas = Canvas::new(64, 64, [255; 3]);
            draw_symbol(&mut canvas, symbol, [32.0, 32.0], [0, 150, 0]);
            let image = canvas.into_image();
            assert_eq!(image.get_pixel(32, 32).0, [0, 150, 0], "{symbol:?}");
            let r = symbol_radius(symbol);
            for (x, y, p) in image.enumerate_pixels() {
                if p.0 != [255; 3] {
                    let d = (f64::from(x) + 0.5 - 32.0).hypot(f64::from(y) + 0.5 - 32.0);
                    assert!(d <= r + 0.5, "{symbol:?} pixel at {d} px");
                }
            }
        }
    }
}
