//! 256-bit binary keypoint descriptors (BRISK/ORB-like), compared by Hamming distance.

use serde::{Deserialize, Serialize};

/// Number of bits in a [`Descriptor`].
pub const DESCRIPTOR_BITS: usize = 256;

/// A 256-bit binary descriptor stored as four little-endian words.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct Descriptor(pub [u64; 4]);

impl Descriptor {
    /// Number of differing bits: the distance descriptor matchers threshold on.
    #[inline]
    pub fn hamming(&self, other: &Self) -> u32 {
        self.0
            .iter()
            .zip(other.0.iter())
            .map(|(a, b)| (a ^ b).count_ones())
            .sum()
    }

    /// Value of bit `i` (0..256).
    #[inline]
    pub fn bit(&self, i: usize) -> bool {
        (self.0[i / 64] >> (i % 64)) & 1 == 1
    }

    /// Inverts bit `i` (0..256); the simulator uses it for viewpoint-dependent changes.
    #[inline]
    pub fn flip(&mut self, i: usize) {
        self.0[i / 64] ^= 1 << (i % 64);
    }

    /// Draws a uniformly random descriptor.
    pub fn random(rng: &mut impl rand::Rng) -> Self {
        Self([rng.random(), rng.random(), rng.random(), rng.random()])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hamming_counts_flipped_bits() {
        let a = Descriptor([0xdead_beef, 1, 2, 3]);
        let mut b = a;
        for i in [0, 63, 64, 200, 255] {
            b.flip(i);
        }
        assert_eq!(a.hamming(&b), 5);
        assert_eq!(a.hamming(&a), 0);
        assert_ne!(a.bit(255), b.bit(255));
    }
}
