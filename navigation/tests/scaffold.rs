//! Planning on the scaffold-shaped traversability grid, as the mission does.

#[path = "support/scaffold.rs"]
mod scaffold;

use navigation::{
    PlannerStatus, RrtStar, RrtStarConfig, Termination, TraversabilityCost, TraversabilityParams,
    grid_optimal_path, path_cost, shortest_feasible_length,
};

#[test]
fn planners_take_the_walkway_and_ramp() {
    let grid = scaffold::traversability();
    let cost = TraversabilityCost::new(&grid, TraversabilityParams::default()).unwrap();
    let optimum = grid_optimal_path(
        &cost,
        &cost,
        grid.geometry(),
        scaffold::START,
        scaffold::GOAL,
    )
    .unwrap();
    // Walkway east to the ramp (x ≈ 6.96), down it, then to the goal: ≥ 5.96 + 2.2 + 1.2 m.
    assert!(optimum.length_m > 9.3, "{}", optimum.length_m);
    let along = |x0: f64, x1: f64, y0: f64, y1: f64| {
        optimum
            .path
            .iter()
            .any(|p| p.x > x0 && p.x < x1 && p.y > y0 && p.y < y1)
    };
    assert!(along(4.0, 6.0, 4.2, 4.5), "walks the walkway's free band");
    assert!(along(6.8, 7.1, 2.2, 3.5), "walks down the ramp's free band");
    let feasible = shortest_feasible_length(&grid, 0.3, scaffold::START, scaffold::GOAL).unwrap();
    // Theta* is near-shortest, not exactly shortest: allow 2% either way.
    assert!(feasible <= 1.02 * optimum.length_m && feasible > 0.95 * optimum.length_m);
    for seed in 0..3 {
        let config = RrtStarConfig {
            seed,
            ..Default::default()
        };
        let rrt = RrtStar::new(&cost, &cost, cost.sampling_bounds(), config).unwrap();
        let plan = rrt.plan(
            scaffold::START,
            scaffold::GOAL,
            &Termination::iterations(20_000),
        );
        assert_eq!(plan.status, PlannerStatus::ExactSolution);
        assert_eq!(path_cost(&cost, &plan.path), Some(plan.cost));
        assert!(
            plan.length_m >= 0.98 * feasible,
            "no path beats the shortest feasible one"
        );
        assert!(
            plan.cost.value() < 1.05 * optimum.cost.value(),
            "seed {seed}: {:?} vs {:?}",
            plan.cost,
            optimum.cost
        );
    }
}
