//! Terrain from a digital elevation model: the comma-separated height files scenario
//! `heightfield` solids read, and the solid they describe.
//!
//! The solid fills the space between `base_z_m` and the surface `z = f(x, y)`, bilinear
//! between samples, over the rectangle the samples span. Height queries and rays are
//! exact on that bilinear surface (a ray meets it where a quadratic in the ray parameter
//! vanishes, cell by cell along the ray), so the drone's camera, the walker's laser and
//! the judge's feet all see the same terrain. Shape overlap (the judge's body box, the
//! landmark probe) is exact when a separating plane exists, which is the common case of
//! a body above the ground, and otherwise tested against triangles that stay within
//! [`TRIANGLE_TOLERANCE_M`] of the bilinear surface.

use std::path::Path;

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d_f64::query::Ray;
use parry3d_f64::shape::{Shape, Triangle};

/// Largest distance between the bilinear surface and the triangles the fallback overlap
/// test uses, metres: well below the 4 cm map cells and the 12 cm step limit.
pub const TRIANGLE_TOLERANCE_M: f64 = 1e-3;

/// Why a height file could not be read; `line` is 1-based (0 = the file as a whole).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}{}: {message}", if *line > 0 { format!(":{line}") } else { String::new() })]
pub struct DemError {
    pub file: String,
    pub line: usize,
    pub message: String,
}

/// Heights as written in the file, row-major: row `i` south to north, column `j` west to
/// east, in the file's own units.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightSamples {
    pub rows: usize,
    pub cols: usize,
    pub values: Vec<f64>,
    /// 1-based file line of each row, so later checks can name the line.
    pub lines: Vec<usize>,
}

impl HeightSamples {
    pub fn get(&self, row: usize, col: usize) -> f64 {
        self.values[row * self.cols + col]
    }

    /// Reads a height file (see [`HeightSamples::parse`]).
    pub fn read(path: &Path) -> Result<HeightSamples, DemError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| DemError {
            file: file.clone(),
            line: 0,
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, &file)
    }

    /// Comma-separated heights, one row per line. Fields in double quotes are labels:
    /// a first line made only of labels (a header) is skipped and a leading label on a
    /// row (R's row names, as `write.csv` writes them) is dropped; blank lines are
    /// skipped. Any other field must be a finite number, every row must have as many as
    /// the first, and there must be at least 2 rows and 2 columns.
    pub fn parse(text: &str, file: &str) -> Result<HeightSamples, DemError> {
        let err = |line: usize, message: String| DemError {
            file: file.to_owned(),
            line,
            message,
        };
        let is_label = |f: &str| f.len() >= 2 && f.starts_with('"') && f.ends_with('"');
        let mut values = Vec::new();
        let mut lines = Vec::new();
        let mut cols: Option<(usize, usize)> = None;
        let mut first = true;
        for (k, raw) in text.lines().enumerate() {
            let line = k + 1;
            let raw = raw.trim();
            if raw.is_empty() {
                continue;
            }
            let fields: Vec<&str> = raw.split(',').map(str::trim).collect();
            if std::mem::take(&mut first) && fields.iter().all(|f| f.is_empty() || is_label(f)) {
                continue;
            }
            let skip = usize::from(is_label(fields[0]));
            let row = &fields[skip..];
            for (j, f) in row.iter().enumerate() {
                match f.parse::<f64>() {
                    Ok(v) if v.is_finite() => values.push(v),
                    _ => {
                        return Err(err(
                            line,
                            format!("column {}: `{f}` is not a finite number", j + 1 + skip),
                        ));
                    }
                }
            }
            match cols {
                None => cols = Some((row.len(), line)),
                Some((n, first_line)) if n != row.len() => {
                    return Err(err(
                        line,
                        format!(
                            "{} heights, the first row (line {first_line}) has {n}",
                            row.len()
                        ),
                    ));
                }
                Some(_) => {}
            }
            lines.push(line);
        }
        let cols = cols.map_or(0, |c| c.0);
        let rows = lines.len();
        if rows < 2 || cols < 2 {
            return Err(err(
                0,
                format!("needs at least 2 rows and 2 columns of heights, got {rows} × {cols}"),
            ));
        }
        Ok(HeightSamples {
            rows,
            cols,
            values,
            lines,
        })
    }
}

/// The solid: absolute surface heights on a regular grid, and its bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightField {
    origin_xy_m: [f64; 2],
    cell_m: f64,
    rows: usize,
    cols: usize,
    /// Surface z (m) at each sample, row-major.
    z_m: Vec<f64>,
    base_z_m: f64,
    max_z_m: f64,
}

/// One cell's bilinear surface `a + b·u + c·v + e·u·v` in local `u, v ∈ [0, 1]`.
#[derive(Debug, Clone, Copy)]
struct Bilinear {
    a: f64,
    b: f64,
    c: f64,
    e: f64,
}

impl Bilinear {
    fn at(&self, u: f64, v: f64) -> f64 {
        self.a + self.b * u + self.c * v + self.e * u * v
    }
}

impl HeightField {
    /// Surface `base_z_m + scale_z · height`. The caller has checked every surface value
    /// is finite and not below `base_z_m`.
    pub fn new(
        samples: &HeightSamples,
        origin_xy_m: [f64; 2],
        cell_m: f64,
        scale_z: f64,
        base_z_m: f64,
    ) -> HeightField {
        let z_m: Vec<f64> = samples
            .values
            .iter()
            .map(|h| base_z_m + scale_z * h)
            .collect();
        let max_z_m = z_m.iter().copied().fold(base_z_m, f64::max);
        HeightField {
            origin_xy_m,
            cell_m,
            rows: samples.rows,
            cols: samples.cols,
            z_m,
            base_z_m,
            max_z_m,
        }
    }

    /// `(min, max)` corners of the solid.
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let [x0, y0] = self.origin_xy_m;
        (
            Point3::new(x0, y0, self.base_z_m),
            Point3::new(
                x0 + (self.cols - 1) as f64 * self.cell_m,
                y0 + (self.rows - 1) as f64 * self.cell_m,
                self.max_z_m,
            ),
        )
    }

    fn z(&self, row: usize, col: usize) -> f64 {
        self.z_m[row * self.cols + col]
    }

    /// The cell (row, col) holding grid coordinates `(gx, gy)` (in cells from the
    /// origin), clamped so the far edges belong to the last cell.
    fn cell_of(&self, gx: f64, gy: f64) -> (usize, usize) {
        let col = (gx.floor().max(0.0) as usize).min(self.cols - 2);
        let row = (gy.floor().max(0.0) as usize).min(self.rows - 2);
        (row, col)
    }

    fn patch(&self, row: usize, col: usize) -> Bilinear {
        let (z00, z10) = (self.z(row, col), self.z(row, col + 1));
        let (z01, z11) = (self.z(row + 1, col), self.z(row + 1, col + 1));
        Bilinear {
            a: z00,
            b: z10 - z00,
            c: z01 - z00,
            e: z00 - z10 - z01 + z11,
        }
    }

    fn grid_xy(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        (
            (x_m - self.origin_xy_m[0]) / self.cell_m,
            (y_m - self.origin_xy_m[1]) / self.cell_m,
        )
    }

    fn contains_grid(&self, gx: f64, gy: f64) -> bool {
        (0.0..=(self.cols - 1) as f64).contains(&gx) && (0.0..=(self.rows - 1) as f64).contains(&gy)
    }

    /// Surface height at (x, y); `None` outside the sampled rectangle.
    pub fn surface_z(&self, x_m: f64, y_m: f64) -> Option<f64> {
        let (gx, gy) = self.grid_xy(x_m, y_m);
        if !self.contains_grid(gx, gy) {
            return None;
        }
        let (row, col) = self.cell_of(gx, gy);
        Some(self.patch(row, col).at(gx - col as f64, gy - row as f64))
    }

    /// Upward unit normal of the surface at (x, y) (inside the rectangle).
    pub fn surface_normal(&self, x_m: f64, y_m: f64) -> Vector3<f64> {
        let (gx, gy) = self.grid_xy(x_m, y_m);
        let (row, col) = self.cell_of(gx, gy);
        let p = self.patch(row, col);
        let (u, v) = (gx - col as f64, gy - row as f64);
        let dzdx = (p.b + p.e * v) / self.cell_m;
        let dzdy = (p.c + p.e * u) / self.cell_m;
        Vector3::new(-dzdx, -dzdy, 1.0).normalize()
    }

    /// The ray's parameter interval inside the solid's bounding box and the outward
    /// normal of the face it enters by, or `None` when it misses the box within range.
    fn clip(&self, ray: &Ray, max_t: f64) -> Option<(f64, f64, Vector3<f64>)> {
        let (lo, hi) = self.bounds();
        let (mut t0, mut t1) = (0.0_f64, max_t);
        let mut entry_normal = Vector3::zeros();
        for axis in 0..3 {
            let (o, d) = (ray.origin[axis], ray.dir[axis]);
            if d.abs() < 1e-300 {
                if o < lo[axis] || o > hi[axis] {
                    return None;
                }
                continue;
            }
            let (mut a, mut b) = ((lo[axis] - o) / d, (hi[axis] - o) / d);
            let mut n = -Vector3::ith(axis, 1.0);
            if a > b {
                std::mem::swap(&mut a, &mut b);
                n = -n;
            }
            if a > t0 {
                t0 = a;
                entry_normal = n;
            }
            t1 = t1.min(b);
            if t0 > t1 {
                return None;
            }
        }
        Some((t0, t1, entry_normal))
    }

    /// First hit `(t, outward normal)` of the ray within `max_t` (unit `ray.dir`). A ray
    /// starting inside hits at 0. Cost: O(cells crossed).
    pub fn cast_ray(&self, ray: &Ray, max_t: f64) -> Option<(f64, Vector3<f64>)> {
        let (t0, t1, entry_normal) = self.clip(ray, max_t)?;
        if let Some(hit) = self.entry_hit(ray, t0, entry_normal) {
            return Some(hit);
        }
        // March the xy cells the ray crosses between t0 and t1, in order.
        let o = ray.point_at(t0);
        let (gx0, gy0) = self.grid_xy(o.x, o.y);
        let (dgx, dgy) = (ray.dir.x / self.cell_m, ray.dir.y / self.cell_m);
        let next_line = |g: f64, dg: f64| -> f64 {
            if dg > 0.0 {
                (g.floor() + 1.0 - g) / dg
            } else if dg < 0.0 {
                let f = g.ceil() - 1.0;
                let f = if f >= g { f - 1.0 } else { f };
                (f - g) / dg
            } else {
                f64::INFINITY
            }
        };
        let (step_x, step_y) = (
            if dgx != 0.0 {
                1.0 / dgx.abs()
            } else {
                f64::INFINITY
            },
            if dgy != 0.0 {
                1.0 / dgy.abs()
            } else {
                f64::INFINITY
            },
        );
        let (mut nx, mut ny) = (next_line(gx0, dgx), next_line(gy0, dgy));
        let span = t1 - t0;
        let mut s = 0.0_f64;
        while s < span {
            let s_end = nx.min(ny).min(span);
            let mid = 0.5 * (s + s_end);
            let (row, col) = self.cell_of(gx0 + dgx * mid, gy0 + dgy * mid);
            if let Some(t) = self.hit_in_cell(ray, row, col, t0 + s, t0 + s_end) {
                return Some((t, self.surface_normal_at(ray.point_at(t))));
            }
            if nx <= ny {
                nx += step_x;
            } else {
                ny += step_y;
            }
            if s_end <= s {
                break;
            }
            s = s_end;
        }
        None
    }

    /// The same first hit by testing every cell: O(cells). A reference for tests.
    pub fn cast_ray_brute_force(&self, ray: &Ray, max_t: f64) -> Option<(f64, Vector3<f64>)> {
        let (t0, t1, entry_normal) = self.clip(ray, max_t)?;
        if let Some(hit) = self.entry_hit(ray, t0, entry_normal) {
            return Some(hit);
        }
        let mut best: Option<f64> = None;
        for row in 0..self.rows - 1 {
            for col in 0..self.cols - 1 {
                // The ray's interval over this cell's square.
                let (x0, y0) = (
                    self.origin_xy_m[0] + col as f64 * self.cell_m,
                    self.origin_xy_m[1] + row as f64 * self.cell_m,
                );
                let (mut a, mut b) = (t0, t1);
                for (o, d, lo) in [(ray.origin.x, ray.dir.x, x0), (ray.origin.y, ray.dir.y, y0)] {
                    let hi = lo + self.cell_m;
                    if d.abs() < 1e-300 {
                        if o < lo || o > hi {
                            b = f64::NEG_INFINITY;
                        }
                        continue;
                    }
                    let (p, q) = ((lo - o) / d, (hi - o) / d);
                    a = a.max(p.min(q));
                    b = b.min(p.max(q));
                }
                if a <= b
                    && let Some(t) = self.hit_in_cell(ray, row, col, a, b)
                    && best.is_none_or(|x| t < x)
                {
                    best = Some(t);
                }
            }
        }
        best.map(|t| (t, self.surface_normal_at(ray.point_at(t))))
    }

    fn surface_normal_at(&self, p: Point3<f64>) -> Vector3<f64> {
        self.surface_normal(p.x, p.y)
    }

    /// A hit where the ray enters the box: it starts inside the solid (t = 0) or comes in
    /// through a side below the surface.
    fn entry_hit(
        &self,
        ray: &Ray,
        t0: f64,
        entry_normal: Vector3<f64>,
    ) -> Option<(f64, Vector3<f64>)> {
        let p = ray.point_at(t0);
        // The entry point is on the box by construction; rounding may put it a hair out.
        let (lo, hi) = self.bounds();
        let z = self.surface_z(p.x.clamp(lo.x, hi.x), p.y.clamp(lo.y, hi.y))?;
        if p.z <= z && p.z >= self.base_z_m {
            let normal = if t0 > 0.0 && entry_normal != Vector3::zeros() {
                entry_normal
            } else {
                self.surface_normal(p.x, p.y)
            };
            return Some((t0, normal));
        }
        None
    }

    /// Smallest `t ∈ [ta, tb]` at which the ray, above the surface at `ta`, reaches the
    /// surface of cell (row, col): a root of `z(t) − f(u(t), v(t))`, quadratic in `t`.
    fn hit_in_cell(&self, ray: &Ray, row: usize, col: usize, ta: f64, tb: f64) -> Option<f64> {
        let p = self.patch(row, col);
        let o = ray.point_at(ta);
        let (gx, gy) = self.grid_xy(o.x, o.y);
        let (u0, v0) = (gx - col as f64, gy - row as f64);
        let (du, dv) = (ray.dir.x / self.cell_m, ray.dir.y / self.cell_m);
        // g(s) = g0 + g1·s + g2·s², s = t − ta.
        let g0 = o.z - p.at(u0, v0);
        let g1 = ray.dir.z - (p.b * du + p.c * dv + p.e * (u0 * dv + v0 * du));
        let g2 = -p.e * du * dv;
        let span = tb - ta;
        if g0 <= 0.0 {
            return Some(ta);
        }
        let roots: [Option<f64>; 2] = if g2.abs() < 1e-14 * (g1.abs() + g0.abs()).max(1e-300) {
            [(g1 != 0.0).then(|| -g0 / g1), None]
        } else {
            let disc = g1 * g1 - 4.0 * g2 * g0;
            if disc < 0.0 {
                [None, None]
            } else {
                // Numerically stable pair of roots.
                let q = -0.5 * (g1 + g1.signum() * disc.sqrt());
                [Some(q / g2), (q != 0.0).then(|| g0 / q)]
            }
        };
        let first = roots
            .into_iter()
            .flatten()
            .filter(|s| (0.0..=span).contains(s))
            .fold(None, |best: Option<f64>, s| {
                Some(best.map_or(s, |b| b.min(s)))
            });
        first.map(|s| ta + s)
    }

    /// The rectangle of cells `[col0, col1] × [row0, row1]` under an xy box, or `None`
    /// when the box misses the sampled rectangle.
    fn cells_under(&self, lo: [f64; 2], hi: [f64; 2]) -> Option<(usize, usize, usize, usize)> {
        let (gx0, gy0) = self.grid_xy(lo[0], lo[1]);
        let (gx1, gy1) = self.grid_xy(hi[0], hi[1]);
        let (cmax, rmax) = ((self.cols - 1) as f64, (self.rows - 1) as f64);
        if gx1 < 0.0 || gy1 < 0.0 || gx0 > cmax || gy0 > rmax {
            return None;
        }
        let (c0, r0) = self.cell_of(gx0.max(0.0), gy0.max(0.0));
        let (c1, r1) = self.cell_of(gx1.min(cmax), gy1.min(rmax));
        Some((c0, c1, r0, r1))
    }

    /// Whether `shape` at `map_from_shape` overlaps the solid.
    pub fn intersects(&self, shape: &dyn Shape, map_from_shape: &Isometry3<f64>) -> bool {
        let aabb = shape.compute_aabb(map_from_shape);
        if aabb.maxs.z < self.base_z_m || aabb.mins.z > self.max_z_m {
            return false;
        }
        let (lo, hi) = ([aabb.mins.x, aabb.mins.y], [aabb.maxs.x, aabb.maxs.y]);
        let Some((r0, r1, c0, c1)) = self
            .cells_under(lo, hi)
            .map(|(c0, c1, r0, r1)| (r0, r1, c0, c1))
        else {
            return false;
        };
        // A shape whose centre is buried overlaps; one that overlaps without a buried
        // centre crosses the surface or a side, which the tests below find.
        let centre = map_from_shape.translation.vector;
        if let Some(z) = self.surface_z(centre.x, centre.y)
            && centre.z <= z
            && centre.z >= self.base_z_m
        {
            return true;
        }
        // Separating planes: if the shape's lowest point along n lies above the highest
        // surface point along n over the cells under it, nothing below the surface there
        // can touch it. n·(x, y, f) is bilinear on each cell, so its maximum over a
        // rectangle is at a corner.
        if let Some(support) = shape.as_support_map() {
            let mid = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
            let (gx, gy) = self.grid_xy(mid[0], mid[1]);
            let local = if self.contains_grid(gx, gy) {
                self.surface_normal(mid[0], mid[1])
            } else {
                Vector3::z()
            };
            for n in [Vector3::z(), local] {
                let lowest = support.support_point(map_from_shape, &(-n)).coords.dot(&n);
                if lowest > self.max_along(&n, lo, hi, (r0, r1, c0, c1)) {
                    return false;
                }
            }
        }
        self.triangles_under(lo, hi, (r0, r1, c0, c1)).any(|tri| {
            let ta = tri.local_aabb();
            ta.maxs.x >= aabb.mins.x
                && ta.mins.x <= aabb.maxs.x
                && ta.maxs.y >= aabb.mins.y
                && ta.mins.y <= aabb.maxs.y
                && ta.maxs.z >= aabb.mins.z
                && ta.mins.z <= aabb.maxs.z
                && parry3d_f64::query::intersection_test(
                    map_from_shape,
                    shape,
                    &Isometry3::identity(),
                    &tri,
                )
                .unwrap_or(true)
        })
    }

    /// Highest value of `n · (x, y, f(x, y))` over the xy box clipped to the cells.
    fn max_along(
        &self,
        n: &Vector3<f64>,
        lo: [f64; 2],
        hi: [f64; 2],
        (r0, r1, c0, c1): (usize, usize, usize, usize),
    ) -> f64 {
        let (x0, y0) = (self.origin_xy_m[0], self.origin_xy_m[1]);
        let mut best = f64::NEG_INFINITY;
        for row in r0..=r1 {
            let ya = (y0 + row as f64 * self.cell_m).max(lo[1]);
            let yb = (y0 + (row + 1) as f64 * self.cell_m).min(hi[1]);
            for col in c0..=c1 {
                let xa = (x0 + col as f64 * self.cell_m).max(lo[0]);
                let xb = (x0 + (col + 1) as f64 * self.cell_m).min(hi[0]);
                let p = self.patch(row, col);
                for x in [xa, xb] {
                    for y in [ya, yb] {
                        let (gx, gy) = self.grid_xy(x, y);
                        let f = p.at(gx - col as f64, gy - row as f64);
                        best = best.max(n.x * x + n.y * y + n.z * f);
                    }
                }
            }
        }
        best
    }

    /// Triangles within [`TRIANGLE_TOLERANCE_M`] of the surface over the cells under the
    /// xy box, and the side walls of those cells that lie on the rectangle's border.
    fn triangles_under(
        &self,
        lo: [f64; 2],
        hi: [f64; 2],
        (r0, r1, c0, c1): (usize, usize, usize, usize),
    ) -> impl Iterator<Item = Triangle> + '_ {
        let (x0, y0, c) = (self.origin_xy_m[0], self.origin_xy_m[1], self.cell_m);
        (r0..=r1).flat_map(move |row| {
            (c0..=c1).flat_map(move |col| {
                let p = self.patch(row, col);
                // The triangulation of a sub-cell of side 1/k deviates by |e|/(4k²).
                let k = ((p.e.abs() / (4.0 * TRIANGLE_TOLERANCE_M)).sqrt().ceil() as usize)
                    .clamp(1, 64);
                let point = move |u: f64, v: f64| {
                    Point3::new(
                        x0 + (col as f64 + u) * c,
                        y0 + (row as f64 + v) * c,
                        p.at(u, v),
                    )
                };
                let inv = 1.0 / k as f64;
                let surface = (0..k * k).flat_map(move |s| {
                    let (i, j) = ((s % k) as f64 * inv, (s / k) as f64 * inv);
                    let (a, b) = (point(i, j), point(i + inv, j));
                    let (d, e) = (point(i, j + inv), point(i + inv, j + inv));
                    [Triangle::new(a, b, e), Triangle::new(a, e, d)]
                });
                let base = self.base_z_m;
                let wall = move |ua: f64, va: f64, ub: f64, vb: f64| {
                    let (a, b) = (point(ua, va), point(ub, vb));
                    let (a0, b0) = (Point3::new(a.x, a.y, base), Point3::new(b.x, b.y, base));
                    [Triangle::new(a0, b0, b), Triangle::new(a0, b, a)]
                };
                let mut walls = Vec::new();
                if col == 0 && lo[0] <= x0 {
                    walls.extend(wall(0.0, 0.0, 0.0, 1.0));
                }
                if col == self.cols - 2 && hi[0] >= x0 + (self.cols - 1) as f64 * c {
                    walls.extend(wall(1.0, 0.0, 1.0, 1.0));
                }
                if row == 0 && lo[1] <= y0 {
                    walls.extend(wall(0.0, 0.0, 1.0, 0.0));
                }
                if row == self.rows - 2 && hi[1] >= y0 + (self.rows - 1) as f64 * c {
                    walls.extend(wall(0.0, 1.0, 1.0, 1.0));
                }
                surface.chain(walls)
            })
        })
    }

    /// The cells' surface corners for landmark scattering: per cell its x, y origin and
    /// the corner heights `[z00, z10, z01, z11]` (x first).
    pub fn cells(&self) -> impl Iterator<Item = ([f64; 2], [f64; 4])> + '_ {
        (0..self.rows - 1).flat_map(move |row| {
            (0..self.cols - 1).map(move |col| {
                (
                    [
                        self.origin_xy_m[0] + col as f64 * self.cell_m,
                        self.origin_xy_m[1] + row as f64 * self.cell_m,
                    ],
                    [
                        self.z(row, col),
                        self.z(row, col + 1),
                        self.z(row + 1, col),
                        self.z(row + 1, col + 1),
                    ],
                )
            })
        })
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    pub fn base_z_m(&self) -> f64 {
        self.base_z_m
    }

    /// Border walls as quads `(a, b)` of surface points along the border, south, east,
    /// north and west, each from the base up to the surface.
    pub fn border(&self) -> Vec<(Point3<f64>, Point3<f64>)> {
        let (x0, y0, c) = (self.origin_xy_m[0], self.origin_xy_m[1], self.cell_m);
        let p = |row: usize, col: usize| {
            Point3::new(x0 + col as f64 * c, y0 + row as f64 * c, self.z(row, col))
        };
        let (r, k) = (self.rows - 1, self.cols - 1);
        let mut out = Vec::new();
        for col in 0..k {
            out.push((p(0, col + 1), p(0, col)));
            out.push((p(r, col), p(r, col + 1)));
        }
        for row in 0..r {
            out.push((p(row, k), p(row + 1, k)));
            out.push((p(row + 1, 0), p(row, 0)));
        }
        out
    }
}
