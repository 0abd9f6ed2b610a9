//! Throughput of `ElevationMap::fuse_scan` against the plain per-point reference
//! (f64 `Isometry3`, full covariance rotation, `fuse` per point), same scan, same run.

mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use terrain::reference::fuse_scan_reference;
use terrain::{ElevationMap, RangeNoiseModel, RangeScan};

const POINTS: usize = 200_000;

fn fusion(c: &mut Criterion) {
    let (map_from_sensor, points) = floor_scan(POINTS);
    let scan = RangeScan {
        map_from_sensor,
        points_in_sensor: &points,
        noise: RangeNoiseModel::laser(),
        max_height_m: Some(0.5),
        sensor_tilt_variance_rad2: 0.0,
        sensor_height_variance_m2: 0.0,
    };
    let mut fast_map = ElevationMap::new(common::scaffold_geometry());
    let mut slow_map = ElevationMap::new(common::scaffold_geometry());
    let budget = Duration::from_millis(1500);
    let fast = common::min_time(budget, || {
        black_box(fast_map.fuse_scan(black_box(&scan)));
        fast_map.take_changed();
    });
    let slow = common::min_time(budget, || {
        black_box(fuse_scan_reference(&mut slow_map, black_box(&scan)));
        slow_map.take_changed();
    });
    let rate = |t: Duration| POINTS as f64 / t.as_secs_f64() / 1e6;
    println!(
        "fuse_scan: {:.1} M points/s, reference {:.1} M points/s, ratio {:.1}x",
        rate(fast),
        rate(slow),
        slow.as_secs_f64() / fast.as_secs_f64()
    );

    let mut group = c.benchmark_group("fusion");
    group.throughput(Throughput::Elements(POINTS as u64));
    group.bench_function("fuse_scan", |b| {
        b.iter(|| {
            black_box(fast_map.fuse_scan(black_box(&scan)));
            fast_map.take_changed();
        })
    });
    group.bench_function("fuse_scan_reference", |b| {
        b.iter(|| black_box(fuse_scan_reference(&mut slow_map, black_box(&scan))))
    });
    group.finish();
}

/// A rotating-laser-like scan of a flat floor from 0.6 m up at the map centre: rays on an
/// azimuth × elevation grid hitting z = 0 within 6 m, in the sensor frame of a tilted head.
fn floor_scan(points: usize) -> (Isometry3<f64>, Vec<[f32; 3]>) {
    let map_from_sensor = Isometry3::from_parts(
        Translation3::new(4.5, 2.5, 0.6),
        UnitQuaternion::from_euler_angles(0.05, 0.3, 0.7),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut out = Vec::with_capacity(points);
    while out.len() < points {
        let azimuth: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let depression: f64 = rng.random_range(0.1..1.5);
        let d = Vector3::new(
            azimuth.cos() * depression.cos(),
            azimuth.sin() * depression.cos(),
            -depression.sin(),
        );
        let t = 0.6 / depression.sin();
        if t > 6.0 {
            continue;
        }
        let hit = Point3::new(4.5, 2.5, 0.6)
            + d * t
            + Vector3::new(0.0, 0.0, rng.random_range(-0.01..0.01));
        let p_s = map_from_sensor.inverse_transform_point(&hit);
        out.push([p_s.x as f32, p_s.y as f32, p_s.z as f32]);
    }
    (map_from_sensor, out)
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    targets = fusion
}
criterion_main!(benches);
