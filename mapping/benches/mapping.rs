//! Back-end throughput: descriptor matching for a merge (brute force, the reference is a
//! plain loop over Hamming distances measured in the same run), a whole merge, and
//! pruning of a flown map.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use mapping::merge::{self, MergeConfig, MergeLandmark};
use mapping::synthetic::{self, FlightConfig, Scene, SceneConfig};
use mapping::{LandmarkMap, MapConfig, PruneConfig};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use vision::{Camera, Descriptor};

fn landmarks(n: usize, rng: &mut impl Rng) -> Vec<MergeLandmark> {
    (0..n)
        .map(|_| MergeLandmark {
            position: Point3::new(
                rng.random_range(0.0..50.0),
                rng.random_range(0.0..50.0),
                rng.random_range(0.0..2.0),
            ),
            descriptor: Descriptor::random(rng),
            variance_m2: 1e-4,
        })
        .collect()
}

fn bench_merge(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let map = landmarks(10_000, &mut rng);
    let truth = Isometry3::from_parts(
        Translation3::new(3.0, -2.0, 0.4),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.0),
    );
    let unrelated = landmarks(1000, &mut rng);
    let new: Vec<MergeLandmark> = map[..2000]
        .iter()
        .map(|l| MergeLandmark {
            position: truth.inverse() * l.position,
            descriptor: synthetic::noisy(l.descriptor, 10, &mut rng),
            variance_m2: 1e-4,
        })
        .chain(unrelated)
        .collect();
    let config = MergeConfig::default();
    let q: Vec<Descriptor> = new.iter().map(|l| l.descriptor).collect();
    let r: Vec<Descriptor> = map.iter().map(|l| l.descriptor).collect();
    let pairs = (q.len() * r.len()) as f64;
    let mut group = c.benchmark_group("merge");
    group.sample_size(10);
    let brute = |q: &[Descriptor]| -> usize {
        q.iter()
            .filter_map(|d| {
                let n = vision::index::brute_force_nearest_two(&r, d, config.max_hamming);
                let best = n.best?;
                n.second
                    .is_none_or(|s| f64::from(best.distance) < config.ratio * f64::from(s.distance))
                    .then_some(best)
            })
            .count()
    };
    group.bench_function("reference: brute-force match 3k x 10k", |b| {
        b.iter(|| black_box(brute(&q)))
    });
    group.bench_function("match_descriptors 3k x 10k", |b| {
        b.iter(|| black_box(merge::match_descriptors(&q, &r, &config)))
    });
    group.bench_function("merge 3k into 10k", |b| {
        b.iter(|| black_box(merge::merge(&new, &map, &config)))
    });
    group.finish();
    let t = std::time::Instant::now();
    let exact = brute(&q);
    let t_brute = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let indexed = merge::match_descriptors(&q, &r, &config).len();
    let t_index = t.elapsed().as_secs_f64();
    println!(
        "match 3k x 10k ({pairs:.0} pairs): brute force {:.1} ms ({exact} matches), index {:.1} ms ({indexed} matches), speed-up {:.1}x",
        t_brute * 1e3,
        t_index * 1e3,
        t_brute / t_index
    );
}

fn bench_map(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let scene = Scene::generate(&SceneConfig::default(), &mut rng);
    let flight = synthetic::fly(
        &scene,
        &Camera::vi_sensor(),
        &FlightConfig::new("drone"),
        &mut rng,
    );
    let mut group = c.benchmark_group("map");
    group.sample_size(10);
    group.bench_function(
        format!("ingest flight of {} keyframes", flight.keyframes.len()),
        |b| {
            b.iter(|| {
                let mut map = LandmarkMap::new(Camera::vi_sensor(), MapConfig::default());
                map.add_keyframes(flight.keyframes.iter().cloned());
                black_box(map.landmarks().count())
            })
        },
    );
    let mut map = LandmarkMap::new(Camera::vi_sensor(), MapConfig::default());
    map.add_keyframes(flight.keyframes.iter().cloned());
    group.bench_function(
        format!("prune {} landmarks", map.landmarks().count()),
        |b| b.iter(|| black_box(map.pruned_landmarks(&PruneConfig::default()).len())),
    );
    group.finish();
}

criterion_group!(benches, bench_merge, bench_map);
criterion_main!(benches);
