//! Colour maps that turn a normalised value into a colour.

/// A continuous colour map over `t` in `0..=1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Colormap {
    /// Perceptually uniform dark violet (low) to yellow (high); for elevation.
    Viridis,
    /// ColorBrewer RdYlGn: red (0, not traversable) through yellow to green (1, safe);
    /// for traversability.
    RedYellowGreen,
}

/// matplotlib's viridis sampled at 10 evenly spaced points.
const VIRIDIS: [[u8; 3]; 10] = [
    [0x44, 0x01, 0x54],
    [0x48, 0x28, 0x78],
    [0x3E, 0x4A, 0x89],
    [0x31, 0x68, 0x8E],
    [0x26, 0x82, 0x8E],
    [0x1F, 0x9E, 0x89],
    [0x35, 0xB7, 0x79],
    [0x6D, 0xCD, 0x59],
    [0xB4, 0xDE, 0x2C],
    [0xFD, 0xE7, 0x25],
];

/// ColorBrewer's 11-class RdYlGn.
const RED_YELLOW_GREEN: [[u8; 3]; 11] = [
    [0xA5, 0x00, 0x26],
    [0xD7, 0x30, 0x27],
    [0xF4, 0x6D, 0x43],
    [0xFD, 0xAE, 0x61],
    [0xFE, 0xE0, 0x8B],
    [0xFF, 0xFF, 0xBF],
    [0xD9, 0xEF, 0x8B],
    [0xA6, 0xD9, 0x6A],
    [0x66, 0xBD, 0x63],
    [0x1A, 0x98, 0x50],
    [0x00, 0x68, 0x37],
];

impl Colormap {
    /// The colour at `t`, linearly interpolated between the map's anchors. `t` outside
    /// `0..=1` is clamped; NaN gives the low end.
    ///
    /// ```
    /// use pictures::Colormap;
    ///
    /// assert_eq!(Colormap::RedYellowGreen.colour(1.0), [0x00, 0x68, 0x37]);
    /// assert_eq!(Colormap::Viridis.colour(-1.0), Colormap::Viridis.colour(0.0));
    /// ```
    pub fn colour(self, t: f32) -> [u8; 3] {
        let anchors: &[[u8; 3]] = match self {
            Colormap::Viridis => &VIRIDIS,
            Colormap::RedYellowGreen => &RED_YELLOW_GREEN,
        };
        let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
        let last = anchors.len() - 1;
        let pos = t * last as f32;
        let i = (pos.floor() as usize).min(last - 1);
        let frac = pos - i as f32;
        let (a, b) = (anchors[i], anchors[i + 1]);
        std::array::from_fn(|k| {
            let v = f32::from(a[k]) + (f32::from(b[k]) - f32::from(a[k])) * frac;
            v.round() as u8
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_are_the_first_and_last_anchor() {
        assert_eq!(Colormap::Viridis.colour(0.0), VIRIDIS[0]);
        assert_eq!(Colormap::Viridis.colour(1.0), VIRIDIS[9]);
        assert_eq!(Colormap::RedYellowGreen.colour(0.0), RED_YELLOW_GREEN[0]);
        assert_eq!(Colormap::RedYellowGreen.colour(1.0), RED_YELLOW_GREEN[10]);
    }

    #[test]
    fn anchors_are_hit_exactly_and_midpoints_interpolate() {
        // 11 anchors: 0.5 is anchor 5, the pale yellow middle.
        assert_eq!(Colormap::RedYellowGreen.colour(0.5), RED_YELLOW_GREEN[5]);
        // Halfway between viridis anchors 0 and 1.
        let mid = Colormap::Viridis.colour(0.5 / 9.0);
        for k in 0..3 {
            let expected = (f32::from(VIRIDIS[0][k]) + f32::from(VIRIDIS[1][k])) / 2.0;
            assert!(
                (f32::from(mid[k]) - expected).abs() <= 0.5,
                "channel {k}: {mid:?}"
            );
        }
    }

    #[test]
    fn out_of_range_and_nan_clamp() {
        for map in [Colormap::Viridis, Colormap::RedYellowGreen] {
            assert_eq!(map.colour(-3.0), map.colour(0.0));
            assert_eq!(map.colour(7.0), map.colour(1.0));
            assert_eq!(map.colour(f32::INFINITY), map.colour(1.0));
            assert_eq!(map.colour(f32::NAN), map.colour(0.0));
        }
    }

    #[test]
    fn viridis_brightens_monotonically() {
        let luma = |c: [u8; 3]| {
            0.299 * f32::from(c[0]) + 0.587 * f32::from(c[1]) + 0.114 * f32::from(c[2])
        };
        let samples: Vec<f32> = (0..=100)
            .map(|i| luma(Colormap::Viridis.colour(i as f32 / 100.0)))
            .collect();
        assert!(samples.windows(2).all(|w| w[1] >= w[0] - 0.5));
    }
}
