//! Raster drawing primitives on an RGB image: rectangles, discs, thick lines, filled
//! polygons, rings and bitmap text. Every primitive clips to the image and to an
//! optional clip rectangle, so no input coordinate can index out of bounds.
//!
//! Coordinates are image pixels as `f64`, x right and y down; pixel (i, j) covers
//! `[i, i + 1) x [j, j + 1)` and a shape covers the pixels whose centres it contains.

use image::{Rgb, RgbImage};

use crate::font;

/// A half-open pixel rectangle `[x0, x1) x [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PxRect {
    pub x0: i64,
    pub y0: i64,
    pub x1: i64,
    pub y1: i64,
}

impl PxRect {
    pub fn new(x0: i64, y0: i64, width: i64, height: i64) -> Self {
        Self {
            x0,
            y0,
            x1: x0 + width,
            y1: y0 + height,
        }
    }

    pub fn width(&self) -> i64 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> i64 {
        self.y1 - self.y0
    }

    pub fn contains(&self, x: i64, y: i64) -> bool {
        (self.x0..self.x1).contains(&x) && (self.y0..self.y1).contains(&y)
    }

    fn intersect(&self, other: &PxRect) -> PxRect {
        PxRect {
            x0: self.x0.max(other.x0),
            y0: self.y0.max(other.y0),
            x1: self.x1.min(other.x1),
            y1: self.y1.min(other.y1),
        }
    }
}

/// An image with a clip rectangle.
pub(crate) struct Canvas {
    image: RgbImage,
    clip: PxRect,
}

impl Canvas {
    /// A `width` x `height` canvas filled with `background`.
    pub fn new(width: u32, height: u32, background: [u8; 3]) -> Self {
        Self {
            image: RgbImage::from_pixel(width, height, Rgb(background)),
            clip: Self::full(width, height),
        }
    }

    fn full(width: u32, height: u32) -> PxRect {
        PxRect::new(0, 0, i64::from(width), i64::from(height))
    }

    /// Restricts drawing to `clip` (within the image); `None` lifts the restriction.
    pub fn set_clip(&mut self, clip: Option<PxRect>) {
        let full = Self::full(self.image.width(), self.image.height());
        self.clip = clip.map_or(full, |c| c.intersect(&full));
    }

    pub fn into_image(self) -> RgbImage {
        self.image
    }

    /// Sets one pixel; outside the clip rectangle it does nothing.
    pub fn put(&mut self, x: i64, y: i64, colour: [u8; 3]) {
        if self.clip.contains(x, y) {
            // In range: the clip rectangle lies within the image.
            self.image.put_pixel(x as u32, y as u32, Rgb(colour));
        }
    }

    pub fn fill_rect(&mut self, rect: PxRect, colour: [u8; 3]) {
        let r = rect.intersect(&self.clip);
        for y in r.y0..r.y1 {
            for x in r.x0..r.x1 {
                self.put(x, y, colour);
            }
        }
    }

    /// A `width`-pixel frame drawn inside `rect`.
    pub fn stroke_rect(&mut self, rect: PxRect, width: i64, colour: [u8; 3]) {
        let w = width.min(rect.width()).min(rect.height()).max(0);
        let PxRect { x0, y0, x1, y1 } = rect;
        self.fill_rect(
            PxRect {
                x0,
                y0,
                x1,
                y1: y0 + w,
            },
            colour,
        );
        self.fill_rect(
            PxRect {
                x0,
                y0: y1 - w,
                x1,
                y1,
            },
            colour,
        );
        self.fill_rect(
            PxRect {
                x0,
                y0,
                x1: x0 + w,
                y1,
            },
            colour,
        );
        self.fill_rect(
            PxRect {
                x0: x1 - w,
                y0,
                x1,
                y1,
            },
            colour,
        );
    }

    /// Fills the pixels whose centres lie within `radius` of `centre`.
    pub fn disc(&mut self, centre: [f64; 2], radius: f64, colour: [u8; 3]) {
        self.fill_where(bounds(&[centre], radius), colour, |p| {
            dist2(p, centre) <= radius * radius
        });
    }

    /// A ring of `width` pixels centred on the circle of `radius` around `centre`.
    pub fn ring(&mut self, centre: [f64; 2], radius: f64, width: f64, colour: [u8; 3]) {
        let (inner, outer) = ((radius - width / 2.0).max(0.0), radius + width / 2.0);
        self.fill_where(bounds(&[centre], outer), colour, |p| {
            let d2 = dist2(p, centre);
            d2 <= outer * outer && d2 >= inner * inner
        });
    }

    /// A line `width` pixels thick from `a` to `b`, drawn by stamping discs at most half
    /// a pixel apart. Thin lines stamp discs of radius 0.75 so they stay connected.
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], width: f64, colour: [u8; 3]) {
        let radius = (width / 2.0).max(0.75);
        let c = &self.clip;
        let window = [
            c.x0 as f64 - radius,
            c.y0 as f64 - radius,
            c.x1 as f64 + radius,
            c.y1 as f64 + radius,
        ];
        // Only the part near the clip rectangle is stamped, so the cost is bounded by it.
        let Some((a, b)) = clip_segment(a, b, window) else {
            return;
        };
        let steps = (dist2(a, b).sqrt() * 2.0).ceil() as u64;
        for i in 0..=steps {
            let t = if steps == 0 {
                0.0
            } else {
                i as f64 / steps as f64
            };
            self.disc(
                [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t],
                radius,
                colour,
            );
        }
    }

    /// Fills a simple or self-intersecting polygon by the even-odd rule.
    pub fn polygon(&mut self, vertices: &[[f64; 2]], colour: [u8; 3]) {
        if vertices.len() < 3 || vertices.iter().flatten().any(|v| !v.is_finite()) {
            return;
        }
        let r = bounds(vertices, 0.0).intersect(&self.clip);
        let mut crossings = Vec::new();
        for y in r.y0..r.y1 {
            let yc = y as f64 + 0.5;
            crossings.clear();
            for (i, p) in vertices.iter().enumerate() {
                let q = vertices[(i + 1) % vertices.len()];
                if (p[1] <= yc) != (q[1] <= yc) {
                    crossings.push(p[0] + (yc - p[1]) * (q[0] - p[0]) / (q[1] - p[1]));
                }
            }
            crossings.sort_by(f64::total_cmp);
            for pair in crossings.chunks_exact(2) {
                let x_from = (pair[0] - 0.5).ceil() as i64;
                let x_to = (pair[1] - 0.5).ceil() as i64;
                for x in x_from.max(r.x0)..x_to.min(r.x1) {
                    self.put(x, y, colour);
                }
            }
        }
    }

    /// Draws `text` with its top-left corner at (`x`, `y`), each font pixel a
    /// `scale` x `scale` block.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: u32, colour: [u8; 3]) {
        self.glyph_pixels(text, scale, |gx, gy| [x + gx, y + gy], colour);
    }

    /// Draws `text` turned 90 degrees anticlockwise (reading upwards), with the start of
    /// the baseline-side edge at (`x`, `y`): the text occupies
    /// `[x, x + text_height) x [y - text_width, y)`.
    pub fn text_upwards(&mut self, x: i64, y: i64, text: &str, scale: u32, colour: [u8; 3]) {
        self.glyph_pixels(text, scale, |gx, gy| [x + gy, y - 1 - gx], colour);
    }

    /// Puts every set font pixel of `text`, mapped from text space (x along the text,
    /// y down) to the image by `place`.
    fn glyph_pixels(
        &mut self,
        text: &str,
        scale: u32,
        place: impl Fn(i64, i64) -> [i64; 2],
        colour: [u8; 3],
    ) {
        let s = i64::from(scale);
        for (i, ch) in text.chars().enumerate() {
            let left = i as i64 * i64::from(font::ADVANCE) * s;
            for fy in 0..font::GLYPH_H {
                for fx in (0..font::GLYPH_W).filter(|&fx| font::is_set(ch, fx, fy)) {
                    for dy in 0..s {
                        for dx in 0..s {
                            let [px, py] =
                                place(left + i64::from(fx) * s + dx, i64::from(fy) * s + dy);
                            self.put(px, py, colour);
                        }
                    }
                }
            }
        }
    }

    fn fill_where(&mut self, rect: PxRect, colour: [u8; 3], inside: impl Fn([f64; 2]) -> bool) {
        let r = rect.intersect(&self.clip);
        for y in r.y0..r.y1 {
            for x in r.x0..r.x1 {
                if inside([x as f64 + 0.5, y as f64 + 0.5]) {
                    self.put(x, y, colour);
                }
            }
        }
    }
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// The pixels that can hold centres within `margin` of `points`; empty for non-finite input.
fn bounds(points: &[[f64; 2]], margin: f64) -> PxRect {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k] - margin);
            hi[k] = hi[k].max(p[k] + margin);
        }
    }
    if lo.iter().chain(&hi).any(|v| !v.is_finite()) {
        return PxRect::new(0, 0, 0, 0);
    }
    // Clamping keeps absurd coordinates from overflowing; the clip bounds the loops.
    let px = |v: f64| v.clamp(-1.0e9, 1.0e9) as i64;
    PxRect {
        x0: px(lo[0].floor()),
        y0: px(lo[1].floor()),
        x1: px(hi[0].ceil()) + 1,
        y1: px(hi[1].ceil()) + 1,
    }
}

/// The part of segment `a`-`b` inside `window` = `[x0, y0, x1, y1]` (Liang-Barsky), or
/// `None` when it misses the window or has non-finite ends.
fn clip_segment(a: [f64; 2], b: [f64; 2], window: [f64; 4]) -> Option<([f64; 2], [f64; 2])> {
    if a.iter().chain(&b).any(|v| !v.is_finite()) {
        return None;
    }
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    let edges = [
        (-d[0], a[0] - window[0]),
        (d[0], window[2] - a[0]),
        (-d[1], a[1] - window[1]),
        (d[1], window[3] - a[1]),
    ];
    for (p, q) in edges {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else if p < 0.0 {
            t0 = t0.max(q / p);
        } else {
            t1 = t1.min(q / p);
        }
    }
    let at = |t: f64| [a[0] + d[0] * t, a[1] + d[1] * t];
    (t0 <= t1).then(|| (at(t0), at(t1)))
}

/// True when no pixel of `rect` in `image` differs from `background`; for tests.
#[cfg(test)]
pub(crate) fn is_blank(image: &image::RgbImage, rect: PxRect, background: [u8; 3]) -> bool {
    (rect.y0..rect.y1)
        .all(|y| (rect.x0..rect.x1).all(|x| image.get_pixel(x as u32, y as u32).0 == background))
}

#[cfg(test)]
mod tests {
    use super::*;

    const WHITE: [u8; 3] = [255; 3];
    const RED: [u8; 3] = [255, 0, 0];

    fn count(image: &RgbImage, colour: [u8; 3]) -> usize {
        image.pixels().filter(|p| p.0 == colour).count()
    }

    #[test]
    fn disc_covers_about_pi_r_squared_pixels() {
        let mut canvas = Canvas::new(100, 100, WHITE);
        canvas.disc([50.0, 50.0], 20.0, RED);
        let area = count(&canvas.into_image(), RED) as f64;
        let expected = std::f64::consts::PI * 400.0;
        assert!(
            (area - expected).abs() < 0.02 * expected,
            "{area} vs {expected}"
        );
    }

    #[test]
    fn thick_line_covers_its_capsule_and_nothing_else() {
        let (a, b, width) = ([10.0, 20.0], [90.0, 70.0], 6.0);
        let mut canvas = Canvas::new(100, 100, WHITE);
        canvas.line(a, b, width, RED);
        let image = canvas.into_image();
        for (x, y, p) in image.enumerate_pixels() {
            let c = [f64::from(x) + 0.5, f64::from(y) + 0.5];
            // Distance from the pixel centre to the segment.
            let d = [b[0] - a[0], b[1] - a[1]];
            let t = (((c[0] - a[0]) * d[0] + (c[1] - a[1]) * d[1]) / (d[0] * d[0] + d[1] * d[1]))
                .clamp(0.0, 1.0);
            let dist = (c[0] - a[0] - t * d[0]).hypot(c[1] - a[1] - t * d[1]);
            if dist <= width / 2.0 - 0.5 {
                assert_eq!(p.0, RED, "gap at ({x}, {y})");
            } else if dist > width / 2.0 {
                assert_eq!(p.0, WHITE, "spill at ({x}, {y})");
            }
        }
    }

    #[test]
    fn thin_diagonal_line_is_connected() {
        let mut canvas = Canvas::new(50, 50, WHITE);
        canvas.line([0.0, 0.0], [50.0, 50.0], 1.0, RED);
        let image = canvas.into_image();
        // A 45 degree line through pixel corners: every pixel on the diagonal is set.
        assert!((0..50).all(|i| image.get_pixel(i, i).0 == RED));
    }

    #[test]
    fn triangle_fill_matches_point_in_triangle() {
        let tri = [[10.0, 80.0], [50.0, 10.0], [90.0, 80.0]];
        let mut canvas = Canvas::new(100, 100, WHITE);
        canvas.polygon(&tri, RED);
        let image = canvas.into_image();
        let cross = |o: [f64; 2], a: [f64; 2], p: [f64; 2]| {
            (a[0] - o[0]) * (p[1] - o[1]) - (a[1] - o[1]) * (p[0] - o[0])
        };
        for (x, y, px) in image.enumerate_pixels() {
            let c = [f64::from(x) + 0.5, f64::from(y) + 0.5];
            let s = [
                cross(tri[0], tri[1], c),
                cross(tri[1], tri[2], c),
                cross(tri[2], tri[0], c),
            ];
            let inside = s.iter().all(|v| *v > 1.0) || s.iter().all(|v| *v < -1.0);
            let outside = s.iter().any(|v| *v > 1.0) && s.iter().any(|v| *v < -1.0);
            if inside {
                assert_eq!(px.0, RED, "hole at ({x}, {y})");
            } else if outside {
                assert_eq!(px.0, WHITE, "spill at ({x}, {y})");
            }
        }
    }

    #[test]
    fn clip_rectangle_and_absurd_coordinates_are_safe() {
        let mut canvas = Canvas::new(40, 40, WHITE);
        canvas.set_clip(Some(PxRect::new(10, 10, 20, 20)));
        canvas.line([-1e300, 20.0], [1e300, 20.0], 4.0, RED);
        canvas.line([f64::NAN, 0.0], [5.0, 5.0], 4.0, RED);
        canvas.disc([1e18, -1e18], 1e20, RED);
        canvas.polygon(&[[-1e300, -1e300], [1e300, 0.0], [0.0, 1e300]], RED);
        canvas.fill_rect(PxRect::new(-100, -100, 1000, 1000), RED);
        canvas.text(-5000, 35, "clipped", 2, RED);
        let image = canvas.into_image();
        for (x, y, p) in image.enumerate_pixels() {
            let inside = (10..30).contains(&x) && (10..30).contains(&y);
            assert_eq!(p.0 == RED, inside, "({x}, {y})");
        }
    }

    #[test]
    fn text_stays_in_its_box_and_marks_it() {
        let (x, y, scale, text) = (7, 5, 2, "Tandem 0.25 m");
        let (w, h) = (font::text_width(text, scale), font::text_height(scale));
        let mut canvas = Canvas::new(200, 40, WHITE);
        canvas.text(x, y, text, scale, RED);
        let image = canvas.into_image();
        let text_box = PxRect::new(x, y, i64::from(w), i64::from(h));
        for (px, py, p) in image.enumerate_pixels() {
            if p.0 == RED {
                assert!(
                    text_box.contains(i64::from(px), i64::from(py)),
                    "ink outside at ({px}, {py})"
                );
            }
        }
        assert!(count(&image, RED) > 100);
        // Every non-space character puts ink in its own cell.
        for (i, ch) in text.chars().enumerate().filter(|(_, ch)| *ch != ' ') {
            let left = x + (i as i64) * i64::from(font::ADVANCE * scale);
            let cell = PxRect::new(left, y, i64::from(font::GLYPH_W * scale), i64::from(h));
            assert!(!is_blank(&image, cell, WHITE), "{ch:?} drew nothing");
        }
    }

    #[test]
    fn different_characters_render_differently() {
        let render = |ch: char| {
            let mut canvas = Canvas::new(12, 16, WHITE);
            canvas.text(1, 0, &ch.to_string(), 2, RED);
            canvas.into_image()
        };
        let glyphs: Vec<RgbImage> = ('!'..='~').map(render).collect();
        for (i, a) in glyphs.iter().enumerate() {
            for b in &glyphs[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    #[test]
    fn upward_text_is_the_horizontal_text_turned() {
        let text = "Ab1";
        let (w, h) = (
            font::text_width(text, 2) as i64,
            font::text_height(2) as i64,
        );
        let mut flat = Canvas::new(w as u32, h as u32, WHITE);
        flat.text(0, 0, text, 2, RED);
        let mut up = Canvas::new(h as u32, w as u32, WHITE);
        up.text_upwards(0, w, text, 2, RED);
        let (flat, up) = (flat.into_image(), up.into_image());
        // Turning anticlockwise maps (x, y) to (y, w - 1 - x).
        for (x, y, p) in flat.enumerate_pixels() {
            assert_eq!(up.get_pixel(y, w as u32 - 1 - x), p);
        }
    }
}
