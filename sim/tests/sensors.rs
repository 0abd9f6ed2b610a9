//! Sensor statistics against their models, over many seeded samples.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::sensors::{DepthCameraConfig, RotatingLaserConfig};
use sim::{DepthCamera, RotatingLaser, Scenario, World, drone_camera_mount, walker_laser_mount};

fn flat_world(texture: f64) -> World {
    let text = format!(
        "name = \"flat\"\n[area]\nx_m = [-50.0, 50.0]\ny_m = [-50.0, 50.0]\n[floor]\ntexture = {texture}\n\
         [walker]\nstart_xy_m = [0.0, 0.0]\ngoal_xy_m = [1.0, 1.0]\n"
    );
    World::new(&Scenario::from_toml_str(&text, "flat").expect("flat scenario")).expect("flat world")
}

/// A level drone body at `height_m` with the down-looking camera.
fn camera_at(height_m: f64) -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, height_m) * drone_camera_mount(0.0)
}

#[test]
fn vi_sensor_intrinsics_give_120_degrees_diagonal() {
    let cam = sim::sensors::PinholeCamera::vi_sensor();
    let corner = cam.ray_in_camera(0.0, 0.0);
    let opposite = cam.ray_in_camera(752.0, 480.0);
    assert!((corner.angle(&opposite).to_degrees() - 120.0).abs() < 1e-9);
}

#[test]
fn camera_mount_looks_down_with_image_top_forward() {
    let m = drone_camera_mount(0.0);
    assert!((m.rotation * Vector3::z() - -Vector3::z()).norm() < 1e-12);
    assert!((m.rotation * -Vector3::y() - Vector3::x()).norm() < 1e-12);
    let tilted = drone_camera_mount(0.3) * Vector3::z();
    assert!(
        tilted.x > 0.0 && tilted.z < 0.0,
        "tilt leans the optical axis forward: {tilted}"
    );
}

#[test]
fn coverage_is_lower_on_low_texture() {
    let cam = DepthCamera::new(DepthCameraConfig::default());
    let count = |texture: f64| {
        let w = flat_world(texture);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        (0..5)
            .map(|_| {
                cam.capture(&w, &camera_at(3.0), &mut rng)
                    .points_in_camera
                    .len()
            })
            .sum::<usize>()
    };
    let (none, low, high) = (count(0.0), count(5.0), count(100.0));
    assert_eq!(none, 0, "a textureless floor gives no depth");
    assert!(low * 3 < high, "low {low} vs high {high}");
    // Kept fraction against the model's keep probability.
    let w = flat_world(5.0);
    let total = cam
        .capture(
            &World::clone(&flat_world(1e6)),
            &camera_at(3.0),
            &mut ChaCha8Rng::seed_from_u64(2),
        )
        .points_in_camera
        .len();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let kept: usize = (0..20)
        .map(|_| {
            cam.capture(&w, &camera_at(3.0), &mut rng)
                .points_in_camera
                .len()
        })
        .sum();
    let fraction = kept as f64 / (20 * total) as f64;
    assert!(
        (fraction - cam.keep_probability(5.0)).abs() < 0.02,
        "{fraction} vs {}",
        cam.keep_probability(5.0)
    );
}

#[test]
fn depth_noise_grows_with_distance_as_modelled() {
    let cam = DepthCamera::new(DepthCameraConfig::default());
    let w = flat_world(1e6);
    let mut stats = Vec::new();
    for height_m in [1.0, 4.0] {
        let map_from_camera = camera_at(height_m);
        let camera_z_m = map_from_camera.translation.vector.z;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (mut sum_sq, mut sum_norm_sq, mut n) = (0.0, 0.0, 0usize);
        for _ in 0..10 {
            for p in cam.capture(&w, &map_from_camera, &mut rng).points_in_camera {
                let p = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                // The ray's true range to the floor: its z in camera is the depth below.
                let true_range = camera_z_m * p.norm() / p.z;
                let err = p.norm() - true_range;
                sum_sq += err * err;
                sum_norm_sq += (err / cam.config.noise.sigma_m(true_range)).powi(2);
                n += 1;
            }
        }
        assert!(n > 10_000);
        stats.push(((sum_sq / n as f64).sqrt(), (sum_norm_sq / n as f64).sqrt()));
    }
    let (near, far) = (stats[0], stats[1]);
    assert!(
        far.0 > 3.0 * near.0,
        "rms error near {} far {}",
        near.0,
        far.0
    );
    for (_, normalised) in stats {
        assert!(
            (normalised - 1.0).abs() < 0.03,
            "normalised rms {normalised}"
        );
    }
}

#[test]
fn laser_sees_the_floor_with_centimetre_noise() {
    let laser = RotatingLaser::new(RotatingLaserConfig::default());
    let w = flat_world(0.0);
    let map_from_body = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.45),
        UnitQuaternion::identity(),
    );
    let map_from_laser = map_from_body * walker_laser_mount();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let scan = laser.scan(&w, &map_from_laser, 0.0, 0.1, &mut rng);
    assert!(
        (1000..=2200).contains(&scan.points_in_laser.len()),
        "{} points",
        scan.points_in_laser.len()
    );
    let mut sum_sq = 0.0;
    for p in &scan.points_in_laser {
        let p_map = map_from_laser * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let r = (p_map.coords - map_from_laser.translation.vector).norm();
        assert!((0.1..=10.1).contains(&r));
        // Along-ray error of 1 cm projects to |dz| = 1 cm · |cos| at most.
        sum_sq += p_map.z * p_map.z;
    }
    let rms_z = (sum_sq / scan.points_in_laser.len() as f64).sqrt();
    assert!(rms_z > 0.002 && rms_z < 0.01, "rms height error {rms_z}");
    // The spin covers both sides over a full half turn.
    let full = laser.scan(&w, &map_from_laser, 0.0, 1.0, &mut rng);
    let left = full.points_in_laser.iter().filter(|p| p[1] > 0.5).count();
    let right = full.points_in_laser.iter().filter(|p| p[1] < -0.5).count();
    assert!(left > 1000 && right > 1000, "left {left} right {right}");
}

/// Depth points taken from the drone, moved into the map frame with the camera pose, lie
/// on the ground-truth surface: the sensor's frames and the pose agree.
#[test]
fn drone_depth_points_land_on_the_true_surface() {
    use rand::SeedableRng;
    let scenario = sim::Scenario::builtin("scaffold", 1).unwrap();
    let world = sim::World::new(&scenario).unwrap();
    let plan = scenario.drone.as_ref().unwrap();
    let flight = sim::DroneFlight::new(plan, scenario.floor.height_m);
    let camera = sim::DepthCamera::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut errors = Vec::new();
    for k in 0..20 {
        let map_from_camera = flight.camera_pose_at(k as f64 * 3.0);
        for p in camera
            .capture(&world, &map_from_camera, &mut rng)
            .points_in_camera
        {
            let q = map_from_camera
                * nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            errors.push((q.z - world.height_at(q.x, q.y)).abs());
        }
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    assert!(errors.len() > 10_000);
    assert!(
        median < 0.03,
        "median height error {median} m over {} points",
        errors.len()
    );
}
