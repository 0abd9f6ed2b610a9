//! RRT* against the lattice optimum of the same objective in a hand-built maze.

use nalgebra::Point2;
use navigation::{
    PlannerStatus, RrtStar, RrtStarConfig, Termination, TraversabilityCost, TraversabilityParams,
    grid_optimal_path, path_cost,
};
use terrain::grid::{Grid, GridGeometry};

/// 6 × 6 m at 4 cm: four 0.2 m walls alternately open at the top and the bottom leave five
/// 1 m corridors (0.4 m of free band for the 0.3 m footprint), on terrain whose
/// traversability varies smoothly between 0.6 and 1.0.
fn maze() -> Grid<f32> {
    let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(6.0, 6.0), 0.04);
    let mut grid = Grid::filled(geo, 1.0f32);
    let walls = [
        (1.1, 0.0, 5.0),
        (2.3, 1.0, 6.0),
        (3.5, 0.0, 5.0),
        (4.7, 1.0, 6.0),
    ];
    for c in geo.bounds().iter() {
        let p = geo.center_of(c);
        let in_wall = walls
            .iter()
            .any(|&(x0, y0, y1)| p.x >= x0 && p.x <= x0 + 0.2 && p.y >= y0 && p.y <= y1);
        grid[c] = if in_wall {
            0.0
        } else {
            (0.8 + 0.2 * (2.0 * p.x).sin() * (1.5 * p.y).cos()) as f32
        };
    }
    grid
}

#[test]
fn rrt_star_is_within_ten_percent_of_the_grid_optimum() {
    let grid = maze();
    let cost = TraversabilityCost::new(&grid, TraversabilityParams::default()).unwrap();
    let (start, goal) = (Point2::new(0.55, 0.6), Point2::new(5.45, 3.0));
    let optimum = grid_optimal_path(&cost, &cost, grid.geometry(), start, goal).unwrap();
    assert_eq!(path_cost(&cost, &optimum.path), Some(optimum.cost));
    // The route must snake through all four gaps: far longer than the straight line.
    assert!(
        optimum.length_m > 20.0,
        "lattice optimum {} m",
        optimum.length_m
    );
    for seed in [1, 2, 3] {
        let config = RrtStarConfig {
            seed,
            ..Default::default()
        };
        let rrt = RrtStar::new(&cost, &cost, cost.sampling_bounds(), config).unwrap();
        let plan = rrt.plan(start, goal, &Termination::iterations(40_000));
        assert_eq!(plan.status, PlannerStatus::ExactSolution, "seed {seed}");
        assert_eq!(
            path_cost(&cost, &plan.path),
            Some(plan.cost),
            "the path is valid and priced"
        );
        let ratio = plan.cost.value() / optimum.cost.value();
        eprintln!("seed {seed}: RRT* / lattice optimum = {ratio:.4}");
        assert!(
            ratio < 1.10,
            "seed {seed}: RRT* {:?} vs optimum {:?} (ratio {ratio})",
            plan.cost,
            optimum.cost
        );
    }
}
