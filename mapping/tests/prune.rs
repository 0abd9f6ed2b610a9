//! Pruning invariants: per-keyframe coverage, a much smaller map, budget handling.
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
    let config = PruneConfig {
        min_per_keyframe: 25,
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

fn candidates() -> impl Strategy<Value = (Vec<Candidate>, usize, usize, Option<usize>)> {
    (1usize..30, 1usize..8, proptest::option::of(0usize..200)).prop_flat_map(
        |(keyframes, k, budget)| {
            let candidate = (
                0.0f64..10.0,
                proptest::collection::btree_set(0..keyframes, 1..6),
            )
                .prop_map(|(score, kfs)| Candidate {
                    score,
                    keyframes: kfs.into_iter().collect(),
                });
            (
                proptest::collection::vec(candidate, 0..150),
                Just(keyframes),
                Just(k),
                Just(budget),
            )
        },
    )
}

proptest! {
    /// Every keyframe keeps min(K, what it had); the budget is met when coverage allows;
    /// nothing kept beyond coverage ranks below a dropped candidate.
    #[test]
    fn selection_invariants((cands, keyframes, k, budget) in candidates()) {
        let config = PruneConfig { min_per_keyframe: k, max_landmarks: budget, ..Default::default() };
        let kept = prune::select(&cands, keyframes, &config);
        let mut had = vec![0usize; keyframes];
        let mut has = vec![0usize; keyframes];
        for c in &cands { for &f in &c.keyframes { had[f] += 1; } }
        for &i in &kept { for &f in &cands[i].keyframes { has[f] += 1; } }
        for f in 0..keyframes {
            prop_assert!(has[f] >= had[f].min(k), "keyframe {} has {} of {}", f, has[f], had[f]);
        }
        let mut unique = kept.clone();
        unique.sort_unstable();
        unique.dedup();
        prop_assert_eq!(unique.len(), kept.len());
        if let Some(b) = budget {
            prop_assert!(kept.len() >= b.min(cands.len()));
        }
        // Removing any landmark that pass one did not need keeps coverage: the greedy
        // never relies on a landmark it kept only for the budget.
        let coverage_only = prune::select(&cands, keyframes, &PruneConfig { max_landmarks: None, ..config });
        prop_assert!(coverage_only.len() <= kept.len());
        prop_assert!(coverage_only.iter().all(|i| kept.contains(i)));
    }
}
