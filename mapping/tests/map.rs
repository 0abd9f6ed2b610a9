//! The published delta stream reproduces the served map; keyframe poses re-anchor.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;

use mapping::synthetic::FlightConfig;
use mapping::{Landmark, LandmarkMap, PruneConfig, RobotId};

fn apply(
    replica: &mut BTreeMap<u64, Landmark>,
    map: &mut LandmarkMap,
    prune: Option<&PruneConfig>,
) -> usize {
    let changes = map.take_changes(prune);
    for id in &changes.removed {
        assert!(
            replica.remove(id).is_some(),
            "removed {id} was never published"
        );
    }
    let n = changes.upserted.len();
    for l in changes.upserted {
        replica.insert(l.id, l);
    }
    n
}

fn served(map: &LandmarkMap, prune: Option<&PruneConfig>) -> BTreeMap<u64, Landmark> {
    match prune {
        Some(c) => map
            .pruned_landmarks(c)
            .into_iter()
            .map(|l| (l.id, l.clone()))
            .collect(),
        None => map.landmarks().map(|l| (l.id, l.clone())).collect(),
    }
}

#[test]
fn deltas_replay_to_the_served_map() {
    let scene = common::scene(21);
    let flight = common::flight(&scene, &FlightConfig::new("drone"), 22);
    let prune = PruneConfig::default();
    for p in [None, Some(&prune)] {
        let mut map = common::map();
        let mut replica = BTreeMap::new();
        let mut upserts = 0;
        for chunk in flight.keyframes.chunks(10) {
            map.add_keyframes(chunk.iter().cloned());
            upserts += apply(&mut replica, &mut map, p);
            assert_eq!(replica, served(&map, p));
        }
        assert_eq!(
            apply(&mut replica, &mut map, p),
            0,
            "a second cut with no change is empty"
        );
        println!(
            "pruned {}: {} served, {upserts} upserts over the flight",
            p.is_some(),
            replica.len()
        );
    }
}

#[test]
fn first_trajectory_defines_the_map_and_keyframes_are_posed_in_it() {
    let scene = common::scene(23);
    let flight = common::flight(&scene, &FlightConfig::new("drone"), 24);
    let mut map = common::map();
    // Keyframes may arrive out of order and repeated.
    let mut kfs = flight.keyframes.clone();
    kfs.reverse();
    kfs.extend(flight.keyframes.iter().take(5).cloned());
    map.add_keyframes(kfs);
    let robot = RobotId::from("drone");
    assert_eq!(
        map.map_from_odom(&robot),
        Some(nalgebra::Isometry3::identity())
    );
    let kf = &flight.keyframes[17];
    assert_eq!(
        map.keyframe_pose_in_map(&robot, kf.seq),
        Some(kf.odom_from_camera)
    );
    assert_eq!(
        map.trajectory(&robot).unwrap().len(),
        flight.keyframes.len()
    );
    assert!(map.keyframe_pose_in_map(&robot, 10_000).is_none());
    assert!(
        map.keyframe_pose_in_map(&RobotId::from("nobody"), 0)
            .is_none()
    );
    let changes = map.take_changes(None);
    assert_eq!(changes.trajectory_corrections, Vec::new());
    assert!(changes.upserted.len() > 300);
}

#[test]
fn keyframes_with_non_finite_values_are_dropped() {
    let scene = common::scene(25);
    let flight = common::flight(&scene, &FlightConfig::new("drone"), 26);
    let mut kfs = flight.keyframes[..12].to_vec();
    kfs[3].observations[0].pixel.x = f64::NAN;
    kfs[5].covariance[(2, 2)] = f64::INFINITY;
    kfs[7].odom_from_camera.translation.vector.x = f64::NAN;
    let mut map = common::map();
    let report = map.add_keyframes(kfs);
    assert_eq!((report.rejected, report.keyframes), (3, 9));
    assert!(
        map.landmarks()
            .all(|l| l.position.coords.iter().all(|v| v.is_finite()))
    );
}
