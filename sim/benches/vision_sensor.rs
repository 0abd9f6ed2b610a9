//! Frames per second of the simulated camera against the landmark field: a drone frame
//! from the flight altitude and a walker frame, on the scaffold and on a rubble field
//! capped at 20 000 landmarks, with grid culling against testing every landmark (the
//! reference) in the same run. Prints landmark counts, keypoints per frame, frames/s and
//! the speed-up.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::landmarks::{LandmarkField, LandmarkParams};
use sim::vision_sensor::{VisionSensor, walker_camera_mount};
use sim::{DroneFlight, Scenario, World, drone_camera_mount};

struct Scene {
    name: &'static str,
    world: World,
    field: LandmarkField,
    poses: Vec<(&'static str, Isometry3<f64>)>,
    flight: DroneFlight,
}

fn scene(name: &'static str, drone_xy: [f64; 2]) -> Scene {
    let scenario = Scenario::builtin(name, 1).expect("bundled scenario");
    let world = World::new(&scenario).expect("world");
    let params = LandmarkParams {
        max_landmarks: 20_000,
    };
    let field = LandmarkField::generate_with(&world, &scenario, 1, params);
    let plan = scenario.drone.as_ref().expect("drone plan");
    let [wx, wy] = scenario.walker.start_xy_m;
    let walker = Isometry3::translation(wx, wy, world.height_at(wx, wy) + 0.45)
        * nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            scenario.walker.start_yaw_rad,
        )
        * walker_camera_mount();
    let drone = Isometry3::translation(drone_xy[0], drone_xy[1], plan.altitude_m)
        * drone_camera_mount(plan.camera_pitch_rad);
    Scene {
        name,
        flight: DroneFlight::new(plan, world.floor_height_m()),
        world,
        field,
        poses: vec![("drone", drone), ("walker", walker)],
    }
}

fn frames_per_s(s: &Scene, sensor: &VisionSensor, pose: &Isometry3<f64>, cull: bool) -> f64 {
    let reps = 50;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let start = Instant::now();
    for _ in 0..reps {
        let obs = if cull {
            sensor.observe(pose, &s.field, &s.world, &mut rng)
        } else {
            sensor.observe_without_culling(pose, &s.field, &s.world, &mut rng)
        };
        black_box(obs);
    }
    f64::from(reps) / start.elapsed().as_secs_f64()
}

/// Mean keypoints per frame along the drone's flight, one frame per second.
fn flight_mean(s: &Scene, sensor: &VisionSensor) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let times: Vec<f64> = (0..s.flight.duration_s() as usize)
        .map(|t| t as f64)
        .collect();
    let total: usize = times
        .iter()
        .map(|&t| {
            let pose = s.flight.camera_pose_at(t);
            sensor.observe(&pose, &s.field, &s.world, &mut rng).len()
        })
        .sum();
    total as f64 / times.len().max(1) as f64
}

fn bench(c: &mut Criterion) {
    let sensor = VisionSensor::default();
    for s in [scene("scaffold", [4.5, 2.5]), scene("rubble", [15.0, 15.0])] {
        println!(
            "{}: {} landmarks (density scale {:.2}); drone flight mean {:.0} keypoints/frame",
            s.name,
            s.field.len(),
            s.field.density_scale(),
            flight_mean(&s, &sensor)
        );
        for (who, pose) in &s.poses {
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let n = sensor.observe(pose, &s.field, &s.world, &mut rng).len();
            let fast = frames_per_s(&s, &sensor, pose, true);
            let slow = frames_per_s(&s, &sensor, pose, false);
            println!(
                "{} {who}: {n} keypoints, culled {fast:.0} frames/s ({:.2} ms), every landmark {slow:.0} frames/s, ratio {:.1}x",
                s.name,
                1e3 / fast,
                fast / slow
            );
            c.bench_function(&format!("observe {} {who}", s.name), |b| {
                let mut rng = ChaCha8Rng::seed_from_u64(6);
                b.iter(|| black_box(sensor.observe(pose, &s.field, &s.world, &mut rng)))
            });
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
