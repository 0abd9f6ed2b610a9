//! A traversability grid shaped like the `scaffold` mission (design "Simulation"): deck,
//! 0.9 m walkway and ramp with blocked drop-off edges, and a big blocked obstacle.
//! Shared by the scaffold test and the RRT* bench.

use nalgebra::Point2;
use terrain::grid::{Grid, GridGeometry, segment_distance_squared};

pub const START: Point2<f64> = Point2::new(1.0, 4.0);
pub const GOAL: Point2<f64> = Point2::new(7.5, 0.8);

/// Half width of the blocked strip along every drop-off edge, metres.
const EDGE_HALF_WIDTH_M: f64 = 0.05;

pub fn traversability() -> Grid<f32> {
    let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(9.5, 6.0), 0.04);
    let p = Point2::new;
    // Outline of deck ∪ walkway ∪ ramp; the ramp's foot (6.5..7.4 at y 1.9) is open.
    let edges = [
        (p(7.4, 1.9), p(7.4, 4.8)),
        (p(7.4, 4.8), p(0.3, 4.8)),
        (p(0.3, 4.8), p(0.3, 3.2)),
        (p(0.3, 3.2), p(2.3, 3.2)),
        (p(2.3, 3.2), p(2.3, 3.9)),
        (p(2.3, 3.9), p(6.5, 3.9)),
        (p(6.5, 3.9), p(6.5, 1.9)),
    ];
    let inside = |q: Point2<f64>, (x0, y0, x1, y1): (f64, f64, f64, f64)| {
        q.x >= x0 && q.x <= x1 && q.y >= y0 && q.y <= y1
    };
    let mut grid = Grid::filled(geo, 0.9f32);
    for c in geo.bounds().iter() {
        let q = geo.center_of(c);
        let on_edge = edges.iter().any(|&(a, b)| {
            segment_distance_squared(q, a, b) <= EDGE_HALF_WIDTH_M * EDGE_HALF_WIDTH_M
        });
        grid[c] = if on_edge || inside(q, (2.6, 0.4, 6.0, 3.6)) {
            0.0
        } else if inside(q, (6.5, 1.9, 7.4, 3.9)) {
            0.7 // the 14° ramp
        } else if inside(q, (0.3, 3.2, 2.3, 4.8)) || inside(q, (2.3, 3.9, 7.4, 4.8)) {
            1.0 // flat deck and walkway
        } else {
            0.9
        };
    }
    grid
}
