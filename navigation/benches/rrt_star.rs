//! RRT* on the scaffold-shaped grid: time and iterations to the first solution and to within
//! 5% of the lattice optimum, against the grid search that computes that optimum.

#[path = "../tests/support/scaffold.rs"]
mod scaffold;

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use navigation::{
    Cost, Plan, RrtStar, RrtStarConfig, Termination, TraversabilityCost, TraversabilityParams,
    grid_optimal_path, shortest_feasible_length,
};

const SEEDS: u64 = 20;

fn plan(cost: &TraversabilityCost, seed: u64, termination: &Termination) -> Plan {
    let config = RrtStarConfig {
        seed,
        ..Default::default()
    };
    let rrt = RrtStar::new(cost, cost, cost.sampling_bounds(), config).expect("valid config");
    rrt.plan(scaffold::START, scaffold::GOAL, termination)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs every seed once and prints median / worst time and iterations.
fn summarise(
    name: &str,
    cost: &TraversabilityCost,
    termination: &Termination,
    optimum: Cost,
    grid_ms: f64,
) {
    let (mut ms, mut iterations, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..SEEDS {
        let t = Instant::now();
        let p = plan(cost, seed, termination);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        iterations.push(p.iterations as f64);
        ratios.push(p.cost.value() / optimum.value());
    }
    let worst = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    println!(
        "{name}: median {:.2} ms (worst {:.2}), median {} iterations (worst {}), final cost / optimum median {:.3} (worst {:.3}); grid search / median = {:.1}x",
        median(ms.clone()),
        worst(&ms),
        median(iterations.clone()),
        worst(&iterations),
        median(ratios.clone()),
        worst(&ratios),
        grid_ms / median(ms)
    );
}

fn bench(c: &mut Criterion) {
    let grid = scaffold::traversability();
    let cost =
        TraversabilityCost::new(&grid, TraversabilityParams::default()).expect("valid params");
    let t = Instant::now();
    let optimum = grid_optimal_path(
        &cost,
        &cost,
        grid.geometry(),
        scaffold::START,
        scaffold::GOAL,
    )
    .expect("path");
    let grid_ms = t.elapsed().as_secs_f64() * 1e3;
    println!(
        "grid search (16-connected A*, {} cells): {grid_ms:.1} ms, cost {:.3}, length {:.3} m",
        grid.geometry().cell_count(),
        optimum.cost.value(),
        optimum.length_m
    );
    let budget = Termination::iterations(2_000_000).or_time(Duration::from_secs(5));
    let first = budget.or_first_solution();
    let within = budget.or_cost_within(optimum.cost, 0.05);
    summarise("rrt* first solution", &cost, &first, optimum.cost, grid_ms);
    summarise(
        "rrt* within 5% of optimum",
        &cost,
        &within,
        optimum.cost,
        grid_ms,
    );
    let tight = budget.or_cost_within(optimum.cost, 0.01);
    summarise(
        "rrt* within 1% (tree cost)",
        &cost,
        &tight,
        optimum.cost,
        grid_ms,
    );
    let t = Instant::now();
    let feasible =
        shortest_feasible_length(&grid, 0.3, scaffold::START, scaffold::GOAL).expect("feasible");
    println!(
        "shortest feasible length (Theta*): {feasible:.3} m in {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );

    let mut group = c.benchmark_group("scaffold");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(3));
    for (name, termination) in [
        ("rrt_star_first_solution", first),
        ("rrt_star_within_5pct", within),
    ] {
        group.bench_function(name, |b| {
            let mut seed = 0;
            b.iter(|| {
                seed = (seed + 1) % SEEDS;
                plan(&cost, seed, &termination)
            })
        });
    }
    group.sample_size(10);
    group.bench_function("grid_search_reference", |b| {
        b.iter(|| {
            grid_optimal_path(
                &cost,
                &cost,
                grid.geometry(),
                scaffold::START,
                scaffold::GOAL,
            )
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
