//! Triangulation of noisy synthetic tracks against ground truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use mapping::synthetic::FlightConfig;
use mapping::triangulate::{self, TriangulateConfig, View};
use nalgebra::{Point2, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use vision::Camera;

#[test]
fn single_point_with_an_outlier_is_recovered_and_covariance_is_consistent() {
    let camera = Camera::vi_sensor();
    let config = TriangulateConfig {
        pixel_sigma_px: 0.5,
        ..Default::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let noise = Normal::new(0.0, 0.5).unwrap();
    let (mut nees, mut trials) = (0.0, 0);
    for _ in 0..300 {
        let point = Point3::new(
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
            0.0,
        );
        let mut views: Vec<View> = (0..6)
            .map(|k| {
                let pose = mapping::synthetic::downward_camera(
                    Point3::new(-1.5 + 0.6 * f64::from(k), 0.3, 4.0),
                    0.0,
                    (0.02, -0.03),
                );
                let px = camera
                    .project(&pose.inverse_transform_point(&point))
                    .unwrap();
                let pixel =
                    px + nalgebra::Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng));
                View {
                    frame_from_camera: pose,
                    pixel,
                }
            })
            .collect();
        views[2].pixel += nalgebra::Vector2::new(25.0, -10.0);
        let tri = triangulate::triangulate(&camera, &views, &config).unwrap();
        assert!(!tri.inliers.contains(&2), "outlier kept");
        assert_eq!(tri.inliers.len(), 5);
        let e: Vector3<f64> = tri.position - point;
        assert!(e.norm() < 0.05, "error {e}");
        nees += e.dot(&(tri.covariance.try_inverse().unwrap() * e));
        trials += 1;
    }
    let mean = nees / f64::from(trials);
    // Chi-square with 3 degrees of freedom: mean 3.
    assert!((2.4..3.6).contains(&mean), "mean NEES {mean}");
}

#[test]
fn too_little_parallax_or_too_few_views_is_refused() {
    let camera = Camera::vi_sensor();
    let config = TriangulateConfig::default();
    let point = Point3::new(0.0, 0.0, 0.0);
    let view = |x: f64| {
        let pose = mapping::synthetic::downward_camera(Point3::new(x, 0.0, 4.0), 0.0, (0.0, 0.0));
        View {
            frame_from_camera: pose,
            pixel: camera
                .project(&pose.inverse_transform_point(&point))
                .unwrap(),
        }
    };
    let close = [view(0.0), view(0.05), view(0.1)];
    assert!(matches!(
        triangulate::triangulate(&camera, &close, &config),
        Err(triangulate::TriangulationFailure::LowParallax(_))
    ));
    let two = [view(0.0), view(1.0)];
    assert!(triangulate::triangulate(&camera, &two, &config).is_err());
    let junk = [
        view(0.0),
        view(1.0),
        View {
            pixel: Point2::new(5.0, 5.0),
            ..view(2.0)
        },
    ];
    assert!(triangulate::triangulate(&camera, &junk, &config).is_err());
}

#[test]
fn flight_landmarks_match_ground_truth() {
    let scene = common::scene(3);
    let config = FlightConfig {
        position_drift: 0.0,
        yaw_drift_deg: 0.0,
        ..FlightConfig::new("drone")
    };
    let flight = common::flight(&scene, &config, 4);
    let mut map = common::map();
    for chunk in flight.keyframes.chunks(5) {
        map.add_keyframes(chunk.iter().cloned());
    }
    let mut errors = Vec::new();
    let (mut wrong, mut nees) = (0, 0.0);
    for l in map.landmarks() {
        let (truth, share) = common::truth_of(l, &[&flight]);
        match truth {
            Some(i) if share > 0.99 => {
                let e = l.position - common::position(&scene, i);
                nees += e.dot(&(l.covariance.try_inverse().unwrap() * e));
                errors.push(e.norm());
            }
            _ => wrong += 1,
        }
    }
    let n = map.landmarks().count();
    let visible = flight
        .truth
        .iter()
        .flatten()
        .flatten()
        .collect::<std::collections::HashSet<_>>()
        .len();
    let kept_mismatches = map
        .landmarks()
        .flat_map(|l| l.observations.iter())
        .filter(|o| flight.mismatched[o.seq as usize][o.index as usize])
        .count();
    let mean_nees = nees / errors.len() as f64;
    let median = common::percentile(errors.clone(), 0.5);
    let p95 = common::percentile(errors.clone(), 0.95);
    println!(
        "landmarks {n} (scene points seen {visible}), median error {:.2} cm, p95 {:.2} cm, \
         impure {wrong}, mismatched observations kept {kept_mismatches}, mean NEES {mean_nees:.2}",
        median * 100.0,
        p95 * 100.0
    );
    assert!(median < 0.01 && p95 < 0.03, "median {median} p95 {p95}");
    assert!(
        (2.0..4.5).contains(&mean_nees),
        "covariance inconsistent: NEES {mean_nees}"
    );
    assert!(wrong * 100 < n, "{wrong} of {n} landmarks mix points");
    assert!(
        n as f64 > 0.9 * visible as f64 && n <= visible,
        "{n} landmarks for {visible} points"
    );
    assert!(
        kept_mismatches * 200 < n,
        "{kept_mismatches} mismatches kept"
    );
}
