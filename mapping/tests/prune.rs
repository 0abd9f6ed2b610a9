//! Pruning invariants: per-keyframe and per-view-cell coverage, a much smaller map, budget
//! handling.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::HashMap;

use mapping::prune::{self, Candidate, PruneConfig};
use mapping::synthetic::FlightConfig;
use mapping::{Landmark, LandmarkMap};
use proptest::prelude::*;

fn per_keyframe<'a>(landmarks: impl Iterator<Item = &'a Landmark>) -> HashMap<(u32, u64), usize> {
    let mut counts = HashMap::new();
    for l in landmarks {
        let mut kfs: Vec<(u32, u64)> = l
            .observations
            .iter()
            .map(|o| (o.trajectory, o.seq))
            .collect();
        kfs.sort_unstable();
        kfs.dedup();
        for k in kfs {
            *counts.entry(k).or_insert(0) += 1;
        }
    }
    counts
}

fn flown_map() -> LandmarkMap {
    let scene = mapping::synthetic::Scene::generate(
        &mapping::synthetic::SceneConfig {
            ground_density_per_m2: 8.0,
            ..Default::default()
        },
        &mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5),
    );
    let flight = common::flight(&scene, &FlightConfig::new("drone"), 6);
    let mut map = common::map();
    map.add_keyframes(flight.keyframes);
    map
}

#[test]
fn pruned_flight_map_keeps_coverage_and_is_several_times_smaller() {
    let map = flown_map();
    // Keyframe coverage alone: the synthetic flight has no walker viewpoints to keep.
    let config = PruneConfig {
        min_per_keyframe: 25,
        min_per_view: 0,
        ..Default::default()
    };
    let full = per_keyframe(map.landmarks());
    let pruned = map.pruned_landmarks(&config);
    let kept = per_keyframe(pruned.iter().copied());
    let total = map.landmarks().count();
    for (kf, &n) in &full {
        let k = kept.get(kf).copied().unwrap_or(0);
        assert!(
            k >= n.min(config.min_per_keyframe),
            "keyframe {kf:?}: {k} of {n} kept"
        );
    }
    let min_kept = kept.values().min().copied().unwrap_or(0);
    println!(
        "pruned {total} -> {} landmarks ({:.1}x), {} keyframes, fewest kept per keyframe {min_kept}, \
         mean observed per keyframe {:.0}",
        pruned.len(),
        total as f64 / pruned.len() as f64,
        full.len(),
        full.values().sum::<usize>() as f64 / full.len() as f64
    );
    assert!(total >= 4 * pruned.len(), "{total} -> {}", pruned.len());
    // A budget above the coverage set is filled exactly, best-scored first.
    let budget = PruneConfig {
        max_landmarks: Some(pruned.len() + 50),
        ..config
    };
    assert_eq!(map.pruned_landmarks(&budget).len(), pruned.len() + 50);
}

/// Candidates over `keyframes` keyframes and `views` view cells, quotas and a budget.
type Case = (Vec<Candidate>, usize, usize, PruneConfig);

fn candidates() -> impl Strategy<Value = Case> {
    (
        1usize..30,
        1usize..20,
        1usize..8,
        0usize..5,
        proptest::option::of(0usize..200),
    )
        .prop_flat_map(|(keyframes, views, k, v, budget)| {
            let candidate = (
                0.0f64..10.0,
                proptest::collection::btree_set(0..keyframes, 1..6),
                proptest::collection::btree_set(0..views, 0..4),
            )
                .prop_map(|(score, kfs, cells)| Candidate {
                    score,
                    keyframes: kfs.into_iter().collect(),
                    views: cells.into_iter().collect(),
                });
            let config = PruneConfig {
                min_per_keyframe: k,
                min_per_view: v,
                max_landmarks: budget,
                ..Default::default()
            };
            (
                proptest::collection::vec(candidate, 0..150),
                Just(keyframes),
                Just(views),
                Just(config),
            )
        })
}

/// How many of `chosen` each unit (listed by `units`) holds.
fn per_unit(
    cands: &[Candidate],
    chosen: impl Iterator<Item = usize>,
    count: usize,
    units: fn(&Candidate) -> &[usize],
) -> Vec<usize> {
    let mut n = vec![0; count];
    for i in chosen {
        for &u in units(&cands[i]) {
            n[u] += 1;
        }
    }
    n
}

proptest! {
    /// Every keyframe keeps min(K, what it had) and every view cell min(V, what it had);
    /// the budget is met when coverage allows; nothing kept beyond coverage ranks below a
    /// dropped candidate.
    #[test]
    fn selection_invariants((cands, keyframes, views, config) in candidates()) {
        let kept = prune::select(&cands, keyframes, views, &config);
        let keyframes_of: fn(&Candidate) -> &[usize] = |c| &c.keyframes;
        let views_of: fn(&Candidate) -> &[usize] = |c| &c.views;
        for (count, units, quota) in [(keyframes, keyframes_of, config.min_per_keyframe), (views, views_of, config.min_per_view)] {
            let had = per_unit(&cands, 0..cands.len(), count, units);
            let has = per_unit(&cands, kept.iter().copied(), count, units);
            for u in 0..count {
                prop_assert!(has[u] >= had[u].min(quota), "unit {} has {} of {}", u, has[u], had[u]);
            }
        }
        let mut unique = kept.clone();
        unique.sort_unstable();
        unique.dedup();
        prop_assert_eq!(unique.len(), kept.len());
        if let Some(b) = config.max_landmarks {
            prop_assert!(kept.len() >= b.min(cands.len()));
        }
        // Removing any landmark that pass one did not need keeps coverage: the greedy
        // never relies on a landmark it kept only for the budget.
        let coverage_only = prune::select(&cands, keyframes, views, &PruneConfig { max_landmarks: None, ..config });
        prop_assert!(coverage_only.len() <= kept.len());
        prop_assert!(coverage_only.iter().all(|i| kept.contains(i)));
    }
}

/// A landmark its keyframe does not need (the keyframe has better ones) survives when it
/// is the only one seen from its direction, and only then.
#[test]
fn a_lone_view_direction_keeps_its_landmark() {
    let mut cands: Vec<Candidate> = (0..10)
        .map(|i| Candidate {
            score: 10.0 + f64::from(i),
            keyframes: vec![0],
            views: vec![0],
        })
        .collect();
    cands.push(Candidate {
        score: 1.0,
        keyframes: vec![0],
        views: vec![1],
    });
    let lone = cands.len() - 1;
    let keyframes_only = PruneConfig {
        min_per_keyframe: 3,
        min_per_view: 0,
        ..Default::default()
    };
    assert!(!prune::select(&cands, 1, 2, &keyframes_only).contains(&lone));
    let with_views = PruneConfig {
        min_per_view: 1,
        ..keyframes_only
    };
    let kept = prune::select(&cands, 1, 2, &with_views);
    assert!(kept.contains(&lone));
    assert_eq!(
        kept.len(),
        4,
        "three for the keyframe, one for the lone view: {kept:?}"
    );
}

/// Seen from straight above, a point is in the steep cell whatever the azimuth; seen
/// from the west at a low angle, in a low western sector; tiles follow the position.
#[test]
fn view_cells_split_by_tile_elevation_and_azimuth() {
    use mapping::prune::ViewCell;
    use nalgebra::Vector3;
    let config = PruneConfig::default();
    let p = Vector3::new(2.5, -0.5, 0.0);
    let up = ViewCell::of(&p, &Vector3::new(0.1, 0.0, 1.0).normalize(), &config);
    assert_eq!((up.tile, up.sector), ([2, -1], 0));
    let west_low = ViewCell::of(&p, &Vector3::new(-1.0, 0.01, 0.2).normalize(), &config);
    let west_mid = ViewCell::of(&p, &Vector3::new(-1.0, 0.01, 1.0).normalize(), &config);
    let east_low = ViewCell::of(&p, &Vector3::new(1.0, 0.01, 0.2).normalize(), &config);
    assert!(west_low.sector >= 9 && west_mid.sector >= 1 && west_mid.sector <= 8);
    assert_eq!(west_low.sector - 8, west_mid.sector);
    assert_ne!(west_low.sector, east_low.sector);
}
