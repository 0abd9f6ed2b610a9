//! Uniform bucket grid over the sampling box for the planner's nearest and radius queries.
//!
//! Written by hand instead of using a k-d tree crate: the tree grows one point at a time
//! inside a known, bounded 2D box and queries use radii close to the bucket size, so a bucket
//! grid gives O(1) inserts and near-constant queries with no rebalancing and no dependency.

use nalgebra::Point2;

#[derive(Debug, Clone)]
pub(crate) struct BucketIndex {
    min: Point2<f64>,
    bucket_m: f64,
    cols: usize,
    rows: usize,
    buckets: Vec<Vec<u32>>,
}

/// Upper bound on buckets so a huge box with a tiny radius cannot exhaust memory.
const MAX_BUCKETS: usize = 1 << 20;

impl BucketIndex {
    pub(crate) fn new(min: Point2<f64>, max: Point2<f64>, bucket_m: f64) -> Self {
        let extent = (max - min).map(|v| v.max(0.0));
        let area = (extent.x + bucket_m) * (extent.y + bucket_m);
        let bucket_m = bucket_m.max((area / MAX_BUCKETS as f64).sqrt());
        let cols = (extent.x / bucket_m).floor() as usize + 1;
        let rows = (extent.y / bucket_m).floor() as usize + 1;
        Self {
            min,
            bucket_m,
            cols,
            rows,
            buckets: vec![Vec::new(); cols * rows],
        }
    }

    /// Bucket of a point; points outside the box go to the nearest border bucket.
    fn bucket_of(&self, p: Point2<f64>) -> (usize, usize) {
        let clamp = |v: f64, n: usize| {
            let f = v.floor();
            if f.is_nan() || f < 0.0 {
                0
            } else {
                (f as usize).min(n - 1)
            }
        };
        (
            clamp((p.x - self.min.x) / self.bucket_m, self.cols),
            clamp((p.y - self.min.y) / self.bucket_m, self.rows),
        )
    }

    pub(crate) fn insert(&mut self, id: u32, p: Point2<f64>) {
        let (c, r) = self.bucket_of(p);
        self.buckets[r * self.cols + c].push(id);
    }

    /// The id of the point nearest to `p`, searching rings of buckets outwards.
    pub(crate) fn nearest(&self, p: Point2<f64>, points: &[Point2<f64>]) -> Option<u32> {
        let (pc, pr) = self.bucket_of(p);
        let mut best: Option<(f64, u32)> = None;
        for ring in 0..self.cols.max(self.rows) {
            self.for_ring(pc, pr, ring, |id| {
                let d2 = (points[id as usize] - p).norm_squared();
                if best.is_none_or(|(b, _)| d2 < b) {
                    best = Some((d2, id));
                }
            });
            // Points beyond this ring are at least `ring · bucket_m` away (for p inside the box;
            // for p outside, farther still).
            if let Some((d2, _)) = best {
                let reach = ring as f64 * self.bucket_m;
                if d2 <= reach * reach {
                    break;
                }
            }
        }
        best.map(|(_, id)| id)
    }

    /// Appends the ids of all points within `radius_m` of `p` to `out`.
    pub(crate) fn near(
        &self,
        p: Point2<f64>,
        radius_m: f64,
        points: &[Point2<f64>],
        out: &mut Vec<u32>,
    ) {
        let r = nalgebra::Vector2::new(radius_m, radius_m);
        let (c0, r0) = self.bucket_of(p - r);
        let (c1, r1) = self.bucket_of(p + r);
        let r2 = radius_m * radius_m;
        for row in r0..=r1 {
            for bucket in &self.buckets[row * self.cols + c0..=row * self.cols + c1] {
                out.extend(
                    bucket
                        .iter()
                        .copied()
                        .filter(|&id| (points[id as usize] - p).norm_squared() <= r2),
                );
            }
        }
    }

    fn for_ring(&self, pc: usize, pr: usize, ring: usize, mut f: impl FnMut(u32)) {
        let (pc, pr, ring) = (pc as i64, pr as i64, ring as i64);
        let (cols, rows) = (self.cols as i64, self.rows as i64);
        for row in (pr - ring).max(0)..=(pr + ring).min(rows - 1) {
            let on_edge = (row - pr).abs() == ring;
            let step = if on_edge { 1 } else { (2 * ring).max(1) };
            let mut col = pc - ring;
            while col <= pc + ring {
                if (0..cols).contains(&col) {
                    self.buckets[(row * cols + col) as usize]
                        .iter()
                        .copied()
                        .for_each(&mut f);
                }
                col += step;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn queries_equal_linear_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (min, max) = (Point2::new(-1.0, 2.0), Point2::new(8.0, 6.0));
        let mut index = BucketIndex::new(min, max, 0.3);
        let mut points = Vec::new();
        for i in 0..2000u32 {
            let p = Point2::new(
                rng.random_range(min.x..max.x),
                rng.random_range(min.y..max.y),
            );
            points.push(p);
            index.insert(i, p);
            let q = Point2::new(rng.random_range(-3.0..10.0), rng.random_range(0.0..8.0));
            let brute = (0..points.len())
                .min_by(|&a, &b| (points[a] - q).norm().total_cmp(&(points[b] - q).norm()))
                .unwrap();
            let got = index.nearest(q, &points).unwrap() as usize;
            assert!(((points[got] - q).norm() - (points[brute] - q).norm()).abs() < 1e-12);
            let radius = rng.random_range(0.0..1.5);
            let mut near = Vec::new();
            index.near(q, radius, &points, &mut near);
            near.sort();
            let expected: Vec<u32> = (0..points.len() as u32)
                .filter(|&j| (points[j as usize] - q).norm_squared() <= radius * radius)
                .collect();
            assert_eq!(near, expected);
        }
    }
}
