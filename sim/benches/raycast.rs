//! Rays per second on the scaffold and on a rubble field: a depth frame and a laser
//! sweep through the BVH, against the brute-force reference (every part, no BVH) in the
//! same run. Prints throughputs and the speed-up.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::sensors::{DepthCameraConfig, RotatingLaserConfig};
use sim::{DepthCamera, RotatingLaser, Scenario, World, drone_camera_mount, walker_laser_mount};

type Rays = Vec<(Point3<f64>, Vector3<f64>)>;

/// The rays of one frame and of one 0.1 s sweep, as (origin, unit direction) pairs.
fn rays(world: &World) -> (Rays, Rays) {
    let cam = DepthCameraConfig::default().camera;
    let map_from_camera = Isometry3::translation(4.5, 2.5, 3.5) * drone_camera_mount(0.2);
    let origin: Point3<f64> = map_from_camera.translation.vector.into();
    let mut depth = Vec::new();
    for v in (4..cam.height_px).step_by(8) {
        for u in (4..cam.width_px).step_by(8) {
            depth.push((
                origin,
                map_from_camera.rotation * cam.ray_in_camera(f64::from(u), f64::from(v)),
            ));
        }
    }
    let laser = RotatingLaserConfig::default();
    let map_from_laser =
        Isometry3::translation(1.0, 4.0, world.height_at(1.0, 4.0) + 0.45) * walker_laser_mount();
    let origin: Point3<f64> = map_from_laser.translation.vector.into();
    let mut sweep = Vec::new();
    for line in 0..4 {
        let phase = laser.spin_rate_radps * f64::from(line) / laser.lines_per_s;
        let across = Vector3::new(0.0, phase.cos(), phase.sin());
        for k in 0..laser.beams_per_line {
            let a = laser.fan_fov_rad * (f64::from(k) / f64::from(laser.beams_per_line - 1) - 0.5);
            sweep.push((
                origin,
                map_from_laser.rotation * (Vector3::x() * a.cos() + across * a.sin()),
            ));
        }
    }
    (depth, sweep)
}

fn rays_per_s(world: &World, rays: &[(Point3<f64>, Vector3<f64>)], brute: bool) -> f64 {
    let reps = 20;
    let start = Instant::now();
    for _ in 0..reps {
        for (o, d) in rays {
            let hit = if brute {
                world.cast_ray_brute_force(o, d, 20.0)
            } else {
                world.cast_ray(o, d, 20.0)
            };
            black_box(hit);
        }
    }
    (reps * rays.len()) as f64 / start.elapsed().as_secs_f64()
}

fn bench(c: &mut Criterion) {
    for name in ["scaffold", "rubble"] {
        let scenario = Scenario::builtin(name, 1).expect("bundled scenario");
        let world = World::new(&scenario).expect("world");
        let (depth, sweep) = rays(&world);
        for (what, set) in [("depth frame", &depth), ("laser sweep", &sweep)] {
            let fast = rays_per_s(&world, set, false);
            let brute = rays_per_s(&world, set, true);
            println!(
                "{name} ({} parts) {what}: {} rays, BVH {:.2} Mrays/s, brute force {:.2} Mrays/s, ratio {:.1}x",
                world.part_count(),
                set.len(),
                fast / 1e6,
                brute / 1e6,
                fast / brute
            );
        }
        let mut group = c.benchmark_group(format!("raycast/{name}"));
        group.throughput(Throughput::Elements(depth.len() as u64));
        group.bench_function("depth_frame_bvh", |b| {
            b.iter(|| {
                depth
                    .iter()
                    .filter(|(o, d)| world.cast_ray(o, d, 20.0).is_some())
                    .count()
            })
        });
        group.bench_function("depth_frame_brute_force", |b| {
            b.iter(|| {
                depth
                    .iter()
                    .filter(|(o, d)| world.cast_ray_brute_force(o, d, 20.0).is_some())
                    .count()
            })
        });
        group.throughput(Throughput::Elements(sweep.len() as u64));
        group.bench_function("laser_sweep_bvh", |b| {
            b.iter(|| {
                sweep
                    .iter()
                    .filter(|(o, d)| world.cast_ray(o, d, 20.0).is_some())
                    .count()
            })
        });
        group.finish();
        let camera = DepthCamera::new(DepthCameraConfig::default());
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let pose = Isometry3::translation(4.5, 2.5, 3.5) * drone_camera_mount(0.0);
        c.bench_function(&format!("capture/{name}/depth_frame"), |b| {
            b.iter(|| camera.capture(&world, &pose, &mut rng))
        });
        let laser = RotatingLaser::new(RotatingLaserConfig::default());
        let pose = Isometry3::translation(1.0, 4.0, 0.95) * walker_laser_mount();
        c.bench_function(&format!("capture/{name}/laser_0.1s"), |b| {
            b.iter(|| laser.scan(&world, &pose, 0.0, 0.1, &mut rng))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(2)).warm_up_time(std::time::Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
