//! Any-angle shortest feasible length against analytic lengths.

use nalgebra::Point2;
use navigation::shortest_feasible_length;
use terrain::grid::{Grid, GridGeometry};

#[test]
fn open_grid_gives_the_straight_line() {
    let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(6.0, 4.0), 0.04);
    let grid = Grid::filled(geo, 1.0f32);
    let (a, b) = (Point2::new(0.5, 0.5), Point2::new(5.5, 3.5));
    let length = shortest_feasible_length(&grid, 0.3, a, b).unwrap();
    let straight = (b - a).norm();
    assert!(
        (length / straight - 1.0).abs() < 0.01,
        "{length} vs {straight}"
    );
}

#[test]
fn square_obstacle_gives_the_tangent_arc_length() {
    let res = 0.04;
    let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(8.0, 6.0), res);
    let mut grid = Grid::filled(geo, 1.0f32);
    let (centre, half) = (Point2::new(4.0, 3.0), 0.8);
    for c in geo.bounds().iter() {
        let d = geo.center_of(c) - centre;
        if d.x.abs() <= half && d.y.abs() <= half {
            grid[c] = 0.0;
        }
    }
    let r = 0.3;
    let (start, goal) = (Point2::new(1.0, 3.0), Point2::new(7.0, 3.0));
    let length = shortest_feasible_length(&grid, r, start, goal).unwrap();

    // Blocked cell centres span a square of half side `half − res/2`; the footprint centre
    // must stay r away from it, i.e. outside that square rounded by r. The shortest path goes
    // tangent to a corner circle, along one side, and tangent from the other corner circle.
    let s = half - res / 2.0;
    let corner = centre + nalgebra::Vector2::new(-s, s);
    let to_start = start - corner;
    let d = to_start.norm();
    let tangent = (d * d - r * r).sqrt();
    let phi = to_start
        .y
        .atan2(to_start.x)
        .rem_euclid(std::f64::consts::TAU);
    let arc = phi - (r / d).acos() - std::f64::consts::FRAC_PI_2;
    let analytic = 2.0 * (tangent + r * arc) + 2.0 * s;
    assert!(
        analytic > (goal - start).norm() + 0.3,
        "the obstacle must matter"
    );
    assert!(
        (length / analytic - 1.0).abs() < 0.03,
        "{length} vs analytic {analytic}"
    );
}

#[test]
fn walled_off_goal_has_no_length() {
    let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(4.0, 2.0), 0.05);
    let mut grid = Grid::filled(geo, 1.0f32);
    for c in geo.bounds().iter() {
        if (1.9..2.1).contains(&geo.center_of(c).x) {
            grid[c] = 0.0;
        }
    }
    assert_eq!(
        shortest_feasible_length(&grid, 0.3, Point2::new(0.5, 1.0), Point2::new(3.5, 1.0)),
        None
    );
    assert_eq!(
        shortest_feasible_length(&grid, 0.3, Point2::new(2.0, 1.0), Point2::new(3.5, 1.0)),
        None
    );
}
