//! Full and incremental traversability on the 9 × 5 m scaffold map at 4 cm, against the
//! per-cell reference (window gather + SVD plane fit per cell), same map, same run. The
//! printed times are the fastest run (least disturbed on a shared machine).

mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use terrain::reference::traversability_reference;
use terrain::{CellUpdate, ElevationMap, Grid, TraversabilityMap, TraversabilityParams};

fn traversability(c: &mut Criterion) {
    let mut elevation = scaffold_elevation(3);
    let params = TraversabilityParams::default();
    let geometry = *elevation.geometry();
    let budget = Duration::from_millis(1500);
    let full = common::min_time(budget, || {
        black_box(TraversabilityMap::compute(black_box(&elevation), &params));
    });
    let naive = common::min_time(budget, || {
        black_box(traversability_reference(black_box(&elevation), &params));
    });
    println!(
        "traversability full {}x{}: {:.3} ms (budget 1 ms, one core), per-cell reference {:.1} ms, ratio {:.0}x",
        geometry.cols,
        geometry.rows,
        full.as_secs_f64() * 1e3,
        naive.as_secs_f64() * 1e3,
        naive.as_secs_f64() / full.as_secs_f64()
    );

    // A 0.5 × 0.5 m box put down on the floor near the ramp's foot.
    let patch = geometry.rect_covering(Point2::new(6.75, 1.15), Point2::new(7.25, 1.65));
    let updates: Vec<_> = patch
        .iter()
        .map(|cell| CellUpdate {
            cell,
            height_m: 0.3,
            variance_m2: 1e-4,
        })
        .collect();
    let changed = elevation.fuse_cells(&updates);
    let mut map = TraversabilityMap::compute(&elevation, &params);
    let incremental = common::min_time(budget, || map.update(black_box(&elevation), changed));
    println!(
        "traversability update of a {}x{}-cell patch: {:.1} us ({:.0}x faster than full)",
        changed.cols(),
        changed.rows(),
        incremental.as_secs_f64() * 1e6,
        full.as_secs_f64() / incremental.as_secs_f64()
    );

    let mut group = c.benchmark_group("traversability");
    group.bench_function("compute_full_225x125", |b| {
        b.iter(|| black_box(TraversabilityMap::compute(black_box(&elevation), &params)))
    });
    group.bench_function("update_0.5m_patch", |b| {
        b.iter(|| map.update(black_box(&elevation), changed))
    });
    group.finish();
}

/// Deck, walkway, ramp and big obstacle of the design's scaffold layout, with 5 mm noise
/// and 5 % unknown cells.
fn scaffold_elevation(seed: u64) -> ElevationMap {
    let g = common::scaffold_geometry();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut heights = Grid::filled(g, f32::NAN);
    for c in g.bounds().iter() {
        let p = g.center_of(c);
        let inside =
            |x0: f64, x1: f64, y0: f64, y1: f64| p.x >= x0 && p.x < x1 && p.y >= y0 && p.y < y1;
        let z = if inside(0.3, 2.3, 3.2, 4.8) || inside(2.3, 7.4, 3.9, 4.8) {
            0.5
        } else if inside(6.5, 7.4, 1.9, 3.9) {
            0.5 * (p.y - 1.9) / 2.0
        } else if inside(2.6, 6.0, 0.4, 3.6) {
            1.5
        } else {
            0.0
        };
        if !rng.random_bool(0.05) {
            heights[c] = (z + rng.random_range(-0.005..0.005)) as f32;
        }
    }
    ElevationMap::from_heights(g, heights, 1e-4).expect("bench geometry matches")
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    targets = traversability
}
criterion_main!(benches);
