//! The OMPL peer plans with a C++ port of our validity check and cost: it must price every
//! motion exactly as `TraversabilityCost` does, or the comparison would not be of the same
//! problem. Builds the port's standalone scorer with g++ (no OMPL needed).

use std::path::PathBuf;

use nalgebra::{Point2, Vector2};
use navigation::ompl_peer::{CostScorer, PeerProblem, obstacle_field};
use navigation::{
    OptimizationObjective, RrtStar, RrtStarConfig, StateValidityChecker, Termination,
    TraversabilityCost, TraversabilityParams,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use terrain::grid::{Grid, GridGeometry};

fn work_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ompl-peer-test")
}

/// Random traversability with blocked, unknown (NaN) and out-of-range cells on an offset
/// origin, so every branch of the effective-traversability rule is exercised.
fn rough_grid(rng: &mut ChaCha8Rng) -> Grid<f32> {
    let geo = GridGeometry::covering(Point2::new(-1.3, 0.7), Point2::new(3.1, 4.2), 0.04);
    let mut grid = Grid::filled(geo, 1.0f32);
    for v in grid.as_mut_slice() {
        let u: f64 = rng.random();
        *v = if u < 0.0015 {
            0.0
        } else if u < 0.05 {
            f32::NAN
        } else if u < 0.06 {
            1.3
        } else {
            rng.random_range(0.06..1.0)
        };
    }
    grid
}

fn compare_on(grid: &Grid<f32>, params: TraversabilityParams, name: &str, rng: &mut ChaCha8Rng) {
    let cost = TraversabilityCost::new(grid, params).expect("valid params");
    let (lo, hi) = cost.sampling_bounds();
    let pad = Vector2::new(0.3, 0.3);
    let mut paths: Vec<Vec<Point2<f64>>> = Vec::new();
    for _ in 0..400 {
        let n = rng.random_range(1..6);
        let mut path = vec![Point2::new(
            rng.random_range(lo.x - pad.x..hi.x + pad.x),
            rng.random_range(lo.y - pad.y..hi.y + pad.y),
        )];
        for _ in 1..n {
            let last = path[path.len() - 1];
            let step = if rng.random_bool(0.05) {
                Vector2::zeros()
            } else {
                Vector2::new(rng.random_range(-0.9..0.9), rng.random_range(-0.9..0.9))
            };
            path.push(last + step);
        }
        paths.push(path);
    }
    // Paths the planner produced: long valid chains through the map.
    let config = RrtStarConfig {
        shortcut: false,
        ..Default::default()
    };
    let planner = RrtStar::new(&cost, &cost, cost.sampling_bounds(), config).expect("valid config");
    for seed in 0..3 {
        let start = paths
            .iter()
            .flatten()
            .copied()
            .filter(|p| cost.is_valid(*p))
            .nth(seed)
            .expect("the random paths hold valid states");
        let plan = planner.plan(start, hi - pad, &Termination::iterations(2000));
        if plan.path.len() > 1 {
            paths.push(plan.path);
        }
    }
    let file = work_dir().join(format!("{name}.problem"));
    std::fs::create_dir_all(work_dir()).expect("work dir");
    PeerProblem {
        traversability: grid,
        params,
        start: lo,
        goal: hi,
        max_step_m: 0.6,
        goal_bias: 0.05,
    }
    .write(&file)
    .expect("problem file");
    let scorer = CostScorer::build(&work_dir()).expect("g++ builds the scorer");
    let scored = scorer.score(&file, &paths).expect("the scorer runs");
    let (mut valid, mut invalid, mut states) = (0, 0, [0, 0]);
    for (path, s) in paths.iter().zip(&scored) {
        for (p, &v) in path.iter().zip(&s.states_valid) {
            assert_eq!(cost.is_valid(*p), v, "{name}: state {p:?}");
            states[usize::from(v)] += 1;
        }
        for (w, c) in path.windows(2).zip(&s.edge_costs) {
            match (cost.edge_cost(w[0], w[1]), c) {
                (Some(ours), Some(theirs)) => {
                    // The port repeats every operation in the same order: the same bits.
                    assert_eq!(ours.value(), *theirs, "{name}: edge {w:?}");
                    valid += 1;
                }
                (None, None) => invalid += 1,
                (ours, theirs) => panic!("{name}: edge {w:?}: ours {ours:?}, C++ {theirs:?}"),
            }
        }
    }
    assert!(
        valid > 150 && invalid > 150 && states[0] > 100 && states[1] > 100,
        "{name}: both outcomes must be exercised: {valid} valid, {invalid} invalid edges, states {states:?}"
    );
}

#[test]
fn ompl_peer_prices_paths_like_navigation() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let walker = TraversabilityParams {
        footprint_radius_m: 0.28,
        ..Default::default()
    };
    compare_on(&rough_grid(&mut rng), walker, "rough", &mut rng);
    let weighted = TraversabilityParams {
        footprint_radius_m: 0.21,
        unknown_traversability: 0.3,
        min_traversability: 0.055,
        length_weight: 0.7,
        traversability_weight: 1.9,
    };
    compare_on(&rough_grid(&mut rng), weighted, "weighted", &mut rng);
    compare_on(
        &obstacle_field(10.0, 0.05, 40, 3),
        walker,
        "field",
        &mut rng,
    );
}

#[test]
fn obstacle_field_is_repeatable_and_leaves_the_corners_free() {
    let a = obstacle_field(10.0, 0.05, 40, 3);
    let b = obstacle_field(10.0, 0.05, 40, 3);
    assert_eq!(a.as_slice().len(), 200 * 200);
    assert!(
        a.as_slice()
            .iter()
            .zip(b.as_slice())
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
    let blocked = a.as_slice().iter().filter(|&&v| v <= 0.05).count();
    assert!(
        blocked > 2000 && blocked < 16000,
        "{blocked} blocked cells: obstacles, not a wall"
    );
    let cost = TraversabilityCost::new(
        &a,
        TraversabilityParams {
            footprint_radius_m: 0.28,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(cost.is_valid(Point2::new(0.6, 0.6)));
    assert!(cost.is_valid(Point2::new(9.4, 9.4)));
}
