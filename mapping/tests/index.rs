//! The descriptor index against brute force.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use mapping::index::DescriptorIndex;
use mapping::merge::brute_force;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vision::Descriptor;

#[test]
fn index_finds_what_brute_force_finds() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let map: Vec<Descriptor> = (0..10_000).map(|_| Descriptor::random(&mut rng)).collect();
    let index = DescriptorIndex::new(&map);
    let mut seen = Vec::new();
    for flips in [10usize, 20, 40, 60] {
        let trials = 500;
        let mut found = 0;
        for _ in 0..trials {
            let j = rng.random_range(0..map.len());
            let mut q = map[j];
            let mut bits: Vec<usize> = (0..256).collect();
            for k in 0..flips {
                let pick = rng.random_range(k..256);
                bits.swap(k, pick);
                q.flip(bits[k]);
            }
            let exact = brute_force(&q, &map).unwrap();
            assert_eq!(exact.index, j);
            if let Some(n) = index.nearest(&q, &mut seen) {
                assert!(n.distance >= exact.distance && n.second >= exact.second);
                found += usize::from(n.index == j);
            }
        }
        let recall = found as f64 / f64::from(trials);
        println!("{flips} flipped bits: recall {recall:.3}");
        let needed = if flips <= 40 { 1.0 } else { 0.95 };
        assert!(recall >= needed, "{flips} bits: recall {recall}");
    }
}
