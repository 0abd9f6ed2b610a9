//! Multi-index hashing (Norouzi, Punjani & Fleet, CVPR 2012) for no-prior look-up of
//! 256-bit descriptors against a landmark map.
//!
//! The code is cut into `m` disjoint chunks of `b` bits, each with its own hash table
//! (a counting-sorted bucket array, 2^b buckets). A query probes, in every table, the
//! buckets within `probe_radius` bits of its own chunk. By the pigeonhole principle any
//! landmark within `m·(probe_radius + 1) − 1` bits of the query agrees with it to within
//! `probe_radius` bits on at least one chunk, so the search is **exact** up to that
//! distance ([`DescriptorIndex::exact_radius`]); beyond it it is approximate, with a
//! recall that falls with the distance (measured in the tests).
//!
//! Default (12-bit chunks, radius 0): 21 tables, exact up to 20 bits; on a 10,000-landmark
//! map about 2.4 candidates per table, and a recall of the brute-force best of 99.7 % for
//! 0–40 random bit flips (97 % at exactly 40, see the tests).

use crate::Descriptor;
use crate::descriptor::DESCRIPTOR_BITS;

/// How the index cuts descriptors; trades recall for speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IndexParams {
    /// Bits per chunk, 4..=20; about log2 of the map size keeps buckets near one entry.
    /// Fewer bits mean more chunks, higher recall at large distances and more candidates.
    pub chunk_bits: u32,
    /// Bit-flip radius probed around each chunk (0..=2); each step multiplies the probes.
    pub probe_radius: u32,
}

impl Default for IndexParams {
    fn default() -> Self {
        Self {
            chunk_bits: 12,
            probe_radius: 0,
        }
    }
}

/// A landmark found for a query: its position in the indexed list and its distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Neighbor {
    pub index: usize,
    pub distance: u32,
}

/// Best and second-best neighbours within the search radius (for Lowe's ratio test).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NearestTwo {
    pub best: Option<Neighbor>,
    pub second: Option<Neighbor>,
}

impl NearestTwo {
    #[inline]
    fn offer(&mut self, index: usize, distance: u32) {
        let cand = Neighbor { index, distance };
        match (self.best, self.second) {
            (Some(b), _) if b.index == index => {}
            (_, Some(s)) if s.index == index => {}
            (None, _) => self.best = Some(cand),
            (Some(b), _) if distance < b.distance => {
                self.second = self.best;
                self.best = Some(cand);
            }
            (_, None) => self.second = Some(cand),
            (_, Some(s)) if distance < s.distance => self.second = Some(cand),
            _ => {}
        }
    }
}

/// Multi-index hash tables over a fixed set of descriptors.
#[derive(Debug, Clone)]
pub struct DescriptorIndex {
    descriptors: Vec<Descriptor>,
    chunk_bits: u32,
    chunks: usize,
    /// Per table, `2^b + 1` bucket starts into `entries`.
    offsets: Vec<u32>,
    /// Per table, the descriptor indices sorted by bucket.
    entries: Vec<u32>,
    /// XOR masks of every chunk value within `probe_radius` bits.
    probes: Vec<u32>,
    probe_radius: u32,
}

impl DescriptorIndex {
    /// Builds the tables (O(m·(n + 2^b))). Out-of-range parameters are clamped
    /// (`chunk_bits` to 4..=20, `probe_radius` to 0..=2); more than 67 million
    /// descriptors are not supported and the excess is ignored.
    pub fn new(descriptors: Vec<Descriptor>, params: IndexParams) -> Self {
        let mut descriptors = descriptors;
        descriptors.truncate(MAX_DESCRIPTORS);
        let chunk_bits = params.chunk_bits.clamp(4, 20);
        let probe_radius = params.probe_radius.min(2);
        let chunks = DESCRIPTOR_BITS / chunk_bits as usize;
        let buckets = 1usize << chunk_bits;
        let n = descriptors.len();
        let mut offsets = vec![0u32; chunks * (buckets + 1)];
        let mut entries = vec![0u32; chunks * n];
        for c in 0..chunks {
            let offs = &mut offsets[c * (buckets + 1)..(c + 1) * (buckets + 1)];
            let keys: Vec<usize> = descriptors
                .iter()
                .map(|d| chunk_key(d, c, chunk_bits))
                .collect();
            for &k in &keys {
                offs[k + 1] += 1;
            }
            for b in 0..buckets {
                offs[b + 1] += offs[b];
            }
            let mut fill: Vec<u32> = offs[..buckets].to_vec();
            let ents = &mut entries[c * n..(c + 1) * n];
            for (i, &k) in keys.iter().enumerate() {
                ents[fill[k] as usize] = i as u32;
                fill[k] += 1;
            }
        }
        Self {
            descriptors,
            chunk_bits,
            chunks,
            offsets,
            entries,
            probes: probe_masks(chunk_bits, probe_radius),
            probe_radius,
        }
    }

    /// Number of indexed descriptors.
    pub fn len(&self) -> usize {
        self.descriptors.len()
    }

    /// True when nothing is indexed.
    pub fn is_empty(&self) -> bool {
        self.descriptors.is_empty()
    }

    /// The indexed descriptors, in the order their indices refer to.
    pub fn descriptors(&self) -> &[Descriptor] {
        &self.descriptors
    }

    /// Largest Hamming distance up to which [`Self::nearest_two`] equals brute force.
    pub fn exact_radius(&self) -> u32 {
        self.chunks as u32 * (self.probe_radius + 1) - 1
    }

    /// Best and second-best descriptors within `max_distance` of `query`; exact for
    /// neighbours within [`Self::exact_radius`], approximate beyond. Cost: one bucket per
    /// table and probe plus a Hamming distance per candidate.
    pub fn nearest_two(&self, query: &Descriptor, max_distance: u32) -> NearestTwo {
        let mut out = NearestTwo::default();
        let n = self.descriptors.len();
        let stride = (1usize << self.chunk_bits) + 1;
        // Bucket ranges first: independent loads the CPU can overlap.
        let mut ranges = [(0u32, 0u32); MAX_RANGES];
        let mut count = 0;
        for c in 0..self.chunks {
            let key = chunk_key(query, c, self.chunk_bits);
            let base = c * stride;
            for &mask in &self.probes {
                let k = base + (key ^ mask as usize);
                let range = (
                    self.offsets[k] + (c * n) as u32,
                    self.offsets[k + 1] + (c * n) as u32,
                );
                if range.0 == range.1 {
                    continue;
                }
                if count == MAX_RANGES {
                    self.scan(&ranges, query, max_distance, &mut out);
                    count = 0;
                }
                ranges[count] = range;
                count += 1;
            }
        }
        self.scan(&ranges[..count], query, max_distance, &mut out);
        out
    }

    #[inline]
    fn scan(
        &self,
        ranges: &[(u32, u32)],
        query: &Descriptor,
        max_distance: u32,
        out: &mut NearestTwo,
    ) {
        for &(lo, hi) in ranges {
            for &i in &self.entries[lo as usize..hi as usize] {
                let d = hamming(&self.descriptors[i as usize], query);
                if d <= max_distance {
                    out.offer(i as usize, d);
                }
            }
        }
    }
}

/// Entries of all tables are addressed with `u32`.
const MAX_DESCRIPTORS: usize = (u32::MAX / 64) as usize;

/// Non-empty buckets gathered before scanning.
const MAX_RANGES: usize = 64;

/// Hamming distance with one SWAR pass over all four words (the byte counts are summed
/// before the final multiply), faster than four `count_ones` without a POPCNT target.
#[inline]
fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    const M1: u64 = 0x5555_5555_5555_5555;
    const M2: u64 = 0x3333_3333_3333_3333;
    const M4: u64 = 0x0f0f_0f0f_0f0f_0f0f;
    const M8: u64 = 0x00ff_00ff_00ff_00ff;
    const H0001: u64 = 0x0001_0001_0001_0001;
    let mut bytes = 0u64;
    for k in 0..4 {
        let x = a.0[k] ^ b.0[k];
        let x = x - ((x >> 1) & M1);
        let x = (x & M2) + ((x >> 2) & M2);
        bytes += (x + (x >> 4)) & M4;
    }
    // Pairs of bytes into 16-bit lanes: the total (≤ 256) does not fit in a byte.
    let lanes = (bytes & M8) + ((bytes >> 8) & M8);
    (lanes.wrapping_mul(H0001) >> 48) as u32
}

/// Reference linear scan with the same semantics as [`DescriptorIndex::nearest_two`]
/// (ties keep the lower index); O(n) per query, for tests and benchmarks.
pub fn brute_force_nearest_two(
    descriptors: &[Descriptor],
    query: &Descriptor,
    max_distance: u32,
) -> NearestTwo {
    let mut out = NearestTwo::default();
    for (i, d) in descriptors.iter().enumerate() {
        let dist = hamming(d, query);
        if dist <= max_distance {
            out.offer(i, dist);
        }
    }
    out
}

/// Value of chunk `c` (bits `c·b .. c·b + b`) of a descriptor.
#[inline]
fn chunk_key(d: &Descriptor, c: usize, bits: u32) -> usize {
    let start = c * bits as usize;
    let (w, off) = (start / 64, start % 64);
    let mut v = d.0[w] >> off;
    if off + bits as usize > 64 {
        v |= d.0[w + 1] << (64 - off);
    }
    (v & ((1u64 << bits) - 1)) as usize
}

/// XOR masks of weight 0..=radius over `bits` bits.
fn probe_masks(bits: u32, radius: u32) -> Vec<u32> {
    let mut masks = vec![0u32];
    if radius >= 1 {
        masks.extend((0..bits).map(|i| 1 << i));
    }
    if radius >= 2 {
        for i in 0..bits {
            masks.extend((i + 1..bits).map(|j| (1 << i) | (1 << j)));
        }
    }
    masks
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn flipped(d: &Descriptor, flips: usize, rng: &mut ChaCha8Rng) -> Descriptor {
        let mut out = *d;
        let mut bits: Vec<usize> = (0..DESCRIPTOR_BITS).collect();
        for k in 0..flips {
            let j = rng.random_range(k..DESCRIPTOR_BITS);
            bits.swap(k, j);
            out.flip(bits[k]);
        }
        out
    }

    fn distances(n: NearestTwo) -> (Option<u32>, Option<u32>) {
        (n.best.map(|b| b.distance), n.second.map(|s| s.distance))
    }

    #[test]
    fn exact_within_the_pigeonhole_radius() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for params in [
            IndexParams::default(),
            IndexParams {
                chunk_bits: 16,
                probe_radius: 1,
            },
        ] {
            // Clusters of near-duplicates so best and second best are both close.
            let centres: Vec<Descriptor> = (0..300).map(|_| Descriptor::random(&mut rng)).collect();
            let map: Vec<Descriptor> = centres
                .iter()
                .flat_map(|c| (0..8).map(|_| flipped(c, 6, &mut rng)).collect::<Vec<_>>())
                .collect();
            let index = DescriptorIndex::new(map.clone(), params);
            let radius = index.exact_radius();
            let mut checked = 0;
            for _ in 0..3000 {
                let q = flipped(&centres[rng.random_range(0..centres.len())], 6, &mut rng);
                let truth = brute_force_nearest_two(&map, &q, radius);
                assert_eq!(distances(index.nearest_two(&q, radius)), distances(truth));
                checked += usize::from(truth.second.is_some());
            }
            assert!(checked > 1000, "second neighbours exercised: {checked}");
        }
    }

    #[test]
    fn recall_against_brute_force_with_bit_flips() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let map: Vec<Descriptor> = (0..10_000).map(|_| Descriptor::random(&mut rng)).collect();
        let index = DescriptorIndex::new(map.clone(), IndexParams::default());
        let max_distance = 64;
        let mut recall = |flips: &dyn Fn(&mut ChaCha8Rng) -> usize| {
            let (mut hits, mut total) = (0, 0);
            for _ in 0..2000 {
                let f = flips(&mut rng);
                let q = flipped(&map[rng.random_range(0..map.len())], f, &mut rng);
                let truth = brute_force_nearest_two(&map, &q, max_distance);
                if let Some(t) = truth.best {
                    total += 1;
                    let got = index.nearest_two(&q, max_distance).best;
                    hits += usize::from(got.map(|g| g.distance) == Some(t.distance));
                }
            }
            hits as f64 / total as f64
        };
        let up_to_40 = recall(&|r| r.random_range(0..=40));
        let at_40 = recall(&|_| 40);
        let at_30 = recall(&|_| 30);
        println!("recall: flips 0..=40 {up_to_40:.4}, =30 {at_30:.4}, =40 {at_40:.4}");
        assert!(up_to_40 >= 0.97, "recall {up_to_40}");
        assert!(at_30 >= 0.99, "recall {at_30}");
        assert!(at_40 >= 0.95, "recall {at_40}");
    }

    #[test]
    fn swar_hamming_matches_count_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for _ in 0..10_000 {
            let (a, b) = (Descriptor::random(&mut rng), Descriptor::random(&mut rng));
            assert_eq!(hamming(&a, &b), a.hamming(&b));
            assert_eq!(hamming(&a, &a), 0);
        }
        let ones = Descriptor([u64::MAX; 4]);
        assert_eq!(hamming(&ones, &Descriptor::default()), 256);
    }

    #[test]
    fn nothing_within_radius_gives_none() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let map: Vec<Descriptor> = (0..1000).map(|_| Descriptor::random(&mut rng)).collect();
        let index = DescriptorIndex::new(map, IndexParams::default());
        let q = Descriptor::random(&mut rng);
        assert_eq!(index.nearest_two(&q, 20), NearestTwo::default());
        let empty = DescriptorIndex::new(Vec::new(), IndexParams::default());
        assert!(empty.is_empty());
        assert_eq!(empty.nearest_two(&q, 256), NearestTwo::default());
    }
}
