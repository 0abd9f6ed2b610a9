//! Approximate nearest-neighbour search over binary descriptors by multi-index hashing:
//! the 256 bits are cut into 32 bytes and each byte value indexes a bucket. A descriptor
//! within d flipped bits of the query shares at least one byte exactly with high
//! probability (about 98 % at d = 60, essentially always at the 20-bit distances of true
//! matches), and only descriptors sharing a byte are compared, a few times fewer than
//! brute force on maps of thousands.

use vision::Descriptor;

const CHUNKS: usize = 32;

/// Buckets of descriptor indices per (byte position, byte value).
#[derive(Debug, Clone)]
pub struct DescriptorIndex {
    descriptors: Vec<Descriptor>,
    buckets: Vec<Vec<u32>>,
}

/// Best and second-best distance found for a query, with the best's index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Nearest {
    pub index: usize,
    pub distance: u32,
    /// Second-best distance among the candidates compared (`u32::MAX` if none).
    pub second: u32,
}

fn byte(d: &Descriptor, chunk: usize) -> usize {
    ((d.0[chunk / 8] >> ((chunk % 8) * 8)) & 0xff) as usize
}

impl DescriptorIndex {
    /// Indexes a copy of `descriptors`; results refer to positions in that slice.
    pub fn new(descriptors: &[Descriptor]) -> Self {
        let mut buckets = vec![Vec::new(); CHUNKS * 256];
        for (i, d) in descriptors.iter().enumerate() {
            for c in 0..CHUNKS {
                buckets[c * 256 + byte(d, c)].push(i as u32);
            }
        }
        Self {
            descriptors: descriptors.to_vec(),
            buckets,
        }
    }

    pub fn len(&self) -> usize {
        self.descriptors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.descriptors.is_empty()
    }

    /// Nearest and second nearest among descriptors sharing a byte with `query`.
    /// `seen` is scratch space of [`Self::len`] entries reused across queries (cleared
    /// here), so a batch of queries allocates nothing.
    pub fn nearest(&self, query: &Descriptor, seen: &mut Vec<bool>) -> Option<Nearest> {
        seen.clear();
        seen.resize(self.descriptors.len(), false);
        let (mut best, mut second, mut arg) = (u32::MAX, u32::MAX, None);
        for c in 0..CHUNKS {
            for &i in &self.buckets[c * 256 + byte(query, c)] {
                let i = i as usize;
                if std::mem::replace(&mut seen[i], true) {
                    continue;
                }
                let d = query.hamming(&self.descriptors[i]);
                if d < best {
                    (second, best, arg) = (best, d, Some(i));
                } else if d < second {
                    second = d;
                }
            }
        }
        arg.map(|index| Nearest {
            index,
            distance: best,
            second,
        })
    }
}
