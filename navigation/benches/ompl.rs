//! Our RRT* against OMPL's RRT* and Informed RRT* on the same traversability grids, the
//! same footprint check and the same objective (see `navigation::ompl_peer`): the scaffold
//! and rubble worlds (ground-truth elevation → traversability) and a 10 × 10 m obstacle
//! field at 5 cm. Prints time to the first solution and cost at 100 ms, medians over
//! seeds with their spread, and our ratios against each OMPL planner.
//!
//! `cargo bench -p navigation --bench ompl`; `OMPL_BENCH_SEEDS=N` sets the number of
//! seeds (10), `OMPL_BENCH_R_NEAREST=0` drops the rows of OMPL's planners with r-nearest
//! rewiring (their default is k-nearest). Without OMPL (Debian `libompl-dev`) it says so
//! and prints ours only.

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::Point2;
use navigation::ompl_peer::{self, CompareOptions, CostScorer, OmplPeer, PeerProblem};
use navigation::{
    Cost, OptimizationObjective, RrtStar, RrtStarConfig, Termination, TraversabilityCost,
    TraversabilityParams, grid_optimal_path,
};
use terrain::{ElevationMap, Grid, TraversabilityMap};

struct Map {
    name: String,
    traversability: Grid<f32>,
    start: Point2<f64>,
    goal: Point2<f64>,
}

/// A bundled world's ground-truth traversability and its walker task.
fn world_map(name: &str, seed: u64) -> Map {
    let scenario = sim::Scenario::resolve(name, seed).expect("bundled scenario");
    let world = sim::World::new(&scenario).expect("world");
    let geometry = scenario.map_geometry();
    let elevation =
        ElevationMap::from_heights(geometry, world.ground_truth_heights(&geometry), 1e-4)
            .expect("heights on the map geometry");
    let traversability =
        TraversabilityMap::compute(&elevation, &terrain::TraversabilityParams::default())
            .traversability;
    let [sx, sy] = scenario.walker.start_xy_m;
    let [gx, gy] = scenario.walker.goal_xy_m;
    Map {
        name: format!(
            "{name} (seed {seed}, {} x {} cells at {} m)",
            geometry.cols, geometry.rows, geometry.resolution_m
        ),
        traversability,
        start: Point2::new(sx, sy),
        goal: Point2::new(gx, gy),
    }
}

fn obstacle_map() -> Map {
    let traversability = ompl_peer::obstacle_field(10.0, 0.05, 40, 3);
    Map {
        name: "obstacle field (10 x 10 m at 0.05 m, 40 obstacles)".to_owned(),
        traversability,
        start: Point2::new(0.6, 0.6),
        goal: Point2::new(9.4, 9.4),
    }
}

/// Checks that the C++ port prices our planner's paths exactly as the Rust objective does.
fn check_costs(
    scorer: &CostScorer,
    cost: &TraversabilityCost,
    problem: &PeerProblem<'_>,
    dir: &std::path::Path,
) {
    let planner = RrtStar::new(
        cost,
        cost,
        cost.sampling_bounds(),
        RrtStarConfig {
            shortcut: false,
            ..Default::default()
        },
    )
    .expect("valid config");
    let plan = planner.plan(problem.start, problem.goal, &Termination::iterations(3000));
    let file = dir.join("check.problem");
    problem.write(&file).expect("problem file");
    let paths = vec![plan.path.clone()];
    let scored = scorer.score(&file, &paths).expect("scorer runs");
    let mut worst: f64 = 0.0;
    for (w, c) in plan.path.windows(2).zip(&scored[0].edge_costs) {
        let ours = cost.edge_cost(w[0], w[1]).map(Cost::value);
        match (ours, c) {
            (Some(a), Some(b)) => worst = worst.max((a - b).abs() / a.max(1e-12)),
            (None, None) => {}
            _ => panic!("validity differs on {w:?}: {ours:?} vs {c:?}"),
        }
    }
    println!(
        "  cost check: C++ port and Rust agree on {} edges (largest relative difference {worst:.1e})",
        plan.path.len().saturating_sub(1)
    );
    assert!(worst < 1e-12, "the peer's cost differs from ours");
}

fn main() {
    let seeds: u64 = std::env::var("OMPL_BENCH_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ompl-peer");
    let t = Instant::now();
    let peer = OmplPeer::build(&dir);
    match &peer {
        Ok(_) => println!("OMPL peer ready ({:.1} s)", t.elapsed().as_secs_f64()),
        Err(e) => println!("OMPL peer unavailable, ours only: {e}"),
    }
    let scorer = CostScorer::build(&dir);
    let options = CompareOptions {
        seeds: (0..seeds).collect(),
        ompl_r_nearest: std::env::var("OMPL_BENCH_R_NEAREST").map_or(true, |v| v != "0"),
        ..Default::default()
    };
    // The walker's footprint and objective.
    let params = TraversabilityParams {
        footprint_radius_m: 0.28,
        ..Default::default()
    };
    let t = Instant::now();
    let maps = [
        world_map("scaffold", 1),
        world_map("rubble", 1),
        obstacle_map(),
    ];
    println!("maps built in {:.1} s", t.elapsed().as_secs_f64());
    for map in &maps {
        let problem = PeerProblem {
            traversability: &map.traversability,
            params,
            start: map.start,
            goal: map.goal,
            max_step_m: options.rrt.max_step_m,
            goal_bias: options.rrt.goal_bias,
        };
        let cost = TraversabilityCost::new(&map.traversability, params).expect("valid params");
        println!("\n{}: start {:?} goal {:?}", map.name, map.start, map.goal);
        let t = Instant::now();
        match grid_optimal_path(
            &cost,
            &cost,
            map.traversability.geometry(),
            map.start,
            map.goal,
        ) {
            Ok(optimum) => println!(
                "  grid optimum (16-connected A*): cost {:.3}, length {:.2} m ({:.0} ms)",
                optimum.cost.value(),
                optimum.length_m,
                t.elapsed().as_secs_f64() * 1e3
            ),
            Err(e) => println!("  grid optimum: {e}"),
        }
        match &scorer {
            Ok(scorer) => check_costs(scorer, &cost, &problem, &dir),
            Err(e) => println!("  cost check skipped: {e}"),
        }
        let comparison = ompl_peer::compare(&map.name, &problem, peer.as_ref(), &dir, &options)
            .expect("comparison runs");
        print!("{}", comparison.table());
    }
}
