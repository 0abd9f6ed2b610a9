//! Merging drone trajectories with unknown relative start poses, and refusing unrelated ones.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use mapping::merge::{self, MergeConfig, MergeLandmark, Pair};
use mapping::synthetic::{Flight, FlightConfig};
use mapping::{LandmarkMap, RobotId};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_start(rng: &mut impl Rng) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-20.0..20.0),
            rng.random_range(-20.0..20.0),
            rng.random_range(-2.0..2.0),
        ),
        UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        ),
    )
}

fn second_flight(seed: u64) -> FlightConfig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    FlightConfig {
        world_from_odom: random_start(&mut rng),
        altitude_m: 4.5,
        line_spacing_m: 2.5,
        area_min: (0.5, 0.5),
        area_max: (11.5, 7.5),
        ..FlightConfig::new("drone-2")
    }
}

fn feed(map: &mut LandmarkMap, flight: &Flight) -> Vec<(RobotId, mapping::Merged)> {
    let mut merged = Vec::new();
    for chunk in flight.keyframes.chunks(8) {
        merged.extend(map.add_keyframes(chunk.iter().cloned()).merged);
    }
    merged
}

/// Rotation angle (degrees) and translation (m) between two transforms.
fn error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (d.rotation.angle().to_degrees(), d.translation.vector.norm())
}

fn without_drift(mut c: FlightConfig) -> FlightConfig {
    c.position_drift = 0.0;
    c.yaw_drift_deg = 0.0;
    c
}

#[test]
fn two_flights_with_unknown_start_merge_to_the_true_transform() {
    for seed in 0..3u64 {
        merge_case(seed, without_drift, 0.05, 0.5);
    }
}

/// With drifting odometry the reference frames themselves are off by the drift (about
/// 2 cm and 0.15° over a flight here), so the bound grows by that much.
#[test]
fn drifting_flights_merge_within_their_drift() {
    for seed in 3..5u64 {
        merge_case(seed, |c| c, 0.08, 0.5);
    }
}

fn merge_case(seed: u64, adjust: fn(FlightConfig) -> FlightConfig, max_m: f64, max_deg: f64) {
    {
        let scene = common::scene(10 + seed);
        let a = common::flight(&scene, &adjust(FlightConfig::new("drone-1")), 20 + seed);
        let b = common::flight(&scene, &adjust(second_flight(30 + seed)), 40 + seed);
        let mut map = common::map();
        assert!(feed(&mut map, &a).is_empty());
        let merged = feed(&mut map, &b);
        assert_eq!(
            merged.len(),
            1,
            "seed {seed}: merged {} times",
            merged.len()
        );
        let truth = a.world_from_odom.inverse() * b.world_from_odom;
        let estimate = map.map_from_odom(&RobotId::from("drone-2")).unwrap();
        let (deg, m) = error(&truth, &estimate);
        let m0 = &merged[0].1;
        println!(
            "seed {seed}: merge error {:.2} cm {deg:.3}°, inliers {} of {} matches, rms {:.2} cm",
            m * 100.0,
            m0.inliers.len(),
            m0.matches,
            m0.rms_m * 100.0
        );
        assert!(m < max_m && deg < max_deg, "seed {seed}: {m} m {deg}°");
        assert!(m0.inliers.len() >= 20);
        let corrections = map.take_changes(None).trajectory_corrections;
        assert!(
            corrections
                .iter()
                .any(|(r, t)| r.0 == "drone-2" && *t == estimate)
        );
        // Matched landmarks were fused: shared scene points appear once.
        let flights = [&a, &b];
        let mut seen = std::collections::HashMap::new();
        let mut shared = 0;
        for l in map.landmarks() {
            let trajectories: std::collections::HashSet<u32> =
                l.observations.iter().map(|o| o.trajectory).collect();
            shared += usize::from(trajectories.len() == 2);
            if let (Some(t), _) = common::truth_of(l, &flights) {
                *seen.entry(t).or_insert(0) += 1;
            }
        }
        let duplicated = seen.values().filter(|&&n| n > 1).count();
        println!(
            "seed {seed}: {shared} landmarks seen by both, {duplicated} scene points duplicated"
        );
        assert!(
            shared > 100 && duplicated * 50 < seen.len(),
            "{shared} shared, {duplicated} duplicated"
        );
        // Keyframes of the merged flight are where they truly are in the map.
        let kf = &b.keyframes[b.keyframes.len() / 2];
        let pose = map.keyframe_pose_in_map(&kf.robot, kf.seq).unwrap();
        let true_pose = a.world_from_odom.inverse() * b.world_from_camera[b.keyframes.len() / 2];
        assert!(error(&pose, &true_pose).1 < 0.1);
    }
}

#[test]
fn unrelated_flights_are_refused() {
    let scene = common::scene(1);
    let other = common::scene(2);
    let a = common::flight(&scene, &FlightConfig::new("drone-1"), 3);
    let b = common::flight(&other, &second_flight(4), 5);
    let mut map = common::map();
    feed(&mut map, &a);
    let mut refusals = Vec::new();
    for chunk in b.keyframes.chunks(8) {
        let report = map.add_keyframes(chunk.iter().cloned());
        assert!(report.merged.is_empty());
        refusals.extend(report.refused);
    }
    println!(
        "refusals: {:?}",
        refusals.iter().map(|r| r.1.to_string()).collect::<Vec<_>>()
    );
    assert!(!refusals.is_empty(), "merge never attempted");
    assert!(map.map_from_odom(&RobotId::from("drone-2")).is_none());
    assert!(
        map.landmarks().all(|l| l.trajectory == 0),
        "unmerged landmarks served"
    );
}

/// The geometric check alone refuses matches that agree in appearance but not in shape:
/// the same descriptors on a scrambled copy of the landmarks.
#[test]
fn matching_descriptors_with_inconsistent_geometry_are_refused() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let config = MergeConfig::default();
    let mut worst_inliers = 0;
    for _ in 0..20 {
        let descriptors: Vec<vision::Descriptor> = (0..400)
            .map(|_| vision::Descriptor::random(&mut rng))
            .collect();
        let noisy: Vec<vision::Descriptor> = descriptors
            .iter()
            .map(|&d| mapping::synthetic::noisy(d, 10, &mut rng))
            .collect();
        let mut landmark = |d: vision::Descriptor| MergeLandmark {
            position: Point3::new(
                rng.random_range(0.0..12.0),
                rng.random_range(0.0..8.0),
                rng.random_range(0.0..0.3),
            ),
            descriptor: d,
            variance_m2: 1e-4,
        };
        let map: Vec<MergeLandmark> = descriptors.iter().map(|&d| landmark(d)).collect();
        let scrambled: Vec<MergeLandmark> = noisy.iter().map(|&d| landmark(d)).collect();
        match merge::merge(&scrambled, &map, &config) {
            Err(mapping::MergeRefusal::TooFewInliers { inliers, .. }) => {
                worst_inliers = worst_inliers.max(inliers)
            }
            other => panic!("expected refusal, got {other:?}"),
        }
    }
    println!(
        "scrambled geometry: at most {worst_inliers} inliers of 400 matches (needed {})",
        config.min_inliers
    );
}

/// With half the matches wrong the transform is still found exactly.
#[test]
fn ransac_finds_the_transform_with_half_outliers() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let truth = random_start(&mut rng);
    let pairs: Vec<Pair> = (0..200)
        .map(|i| {
            let p = Point3::new(
                rng.random_range(0.0..12.0),
                rng.random_range(0.0..8.0),
                rng.random_range(0.0..1.0),
            );
            let q = if i % 2 == 0 {
                truth * p
                    + Vector3::new(
                        rng.random_range(-0.02..0.02),
                        rng.random_range(-0.02..0.02),
                        rng.random_range(-0.02..0.02),
                    )
            } else {
                Point3::new(
                    rng.random_range(-30.0..30.0),
                    rng.random_range(-30.0..30.0),
                    rng.random_range(-2.0..2.0),
                )
            };
            Pair::new(p, q)
        })
        .collect();
    let (model, inliers, _) = merge::verify(&pairs, &MergeConfig::default()).unwrap();
    assert!(inliers.len() >= 100 && inliers.iter().filter(|&&i| i % 2 == 1).count() <= 2);
    let (deg, m) = error(&truth, &model);
    assert!(m < 0.01 && deg < 0.1, "{m} m {deg}°");
}

/// A map big enough that matching goes through the descriptor index.
#[test]
fn large_maps_merge_through_the_index() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let truth = random_start(&mut rng);
    let map: Vec<MergeLandmark> = (0..8000)
        .map(|_| MergeLandmark {
            position: Point3::new(
                rng.random_range(0.0..60.0),
                rng.random_range(0.0..60.0),
                rng.random_range(0.0..2.0),
            ),
            descriptor: vision::Descriptor::random(&mut rng),
            variance_m2: 1e-4,
        })
        .collect();
    let new: Vec<MergeLandmark> = map[..1500]
        .iter()
        .map(|l| MergeLandmark {
            position: truth.inverse() * l.position
                + Vector3::new(
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                ),
            descriptor: mapping::synthetic::noisy(l.descriptor, 20, &mut rng),
            variance_m2: 1e-4,
        })
        .collect();
    let merged = merge::merge(&new, &map, &MergeConfig::default()).unwrap();
    let correct = merged.inliers.iter().filter(|(i, j)| i == j).count();
    assert!(
        correct >= 1450 && correct == merged.inliers.len(),
        "{correct} of {}",
        merged.inliers.len()
    );
    let (deg, m) = error(&truth, &merged.map_from_odom);
    assert!(m < 0.01 && deg < 0.05, "{m} m {deg}°");
}

/// Both drones flying at once: keyframes interleave and the second merges once the
/// overlap suffices.
#[test]
fn interleaved_flights_merge() {
    let scene = common::scene(50);
    let a = common::flight(&scene, &without_drift(FlightConfig::new("drone-1")), 51);
    let b = common::flight(&scene, &without_drift(second_flight(52)), 53);
    let mut map = common::map();
    let mut merges = 0;
    for (ca, cb) in a.keyframes.chunks(5).zip(b.keyframes.chunks(5)) {
        merges += map.add_keyframes(ca.iter().chain(cb).cloned()).merged.len();
    }
    assert_eq!(merges, 1);
    let truth = a.world_from_odom.inverse() * b.world_from_odom;
    let (deg, m) = error(
        &truth,
        &map.map_from_odom(&RobotId::from("drone-2")).unwrap(),
    );
    println!("interleaved: {:.2} cm {deg:.3}°", m * 100.0);
    assert!(m < 0.05 && deg < 0.5);
}
