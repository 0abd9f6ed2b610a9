//! An incremental 2-d tree for the planner's nearest and radius queries.
//!
//! The tree grows one point at a time. Early on it is sparse over a large box (a 30 m map
//! with a few hundred nodes), where a uniform bucket grid pays for every empty bucket a
//! nearest query passes; a k-d tree pays O(log n) whatever the density. Points are
//! appended below the leaf they fall in, and the whole tree is rebuilt balanced (median
//! splits) each time it doubles, so insertion runs such as a straight extension (points
//! sorted along a line, which would otherwise form a chain) stay shallow: amortised
//! O(log n) per insert.

use nalgebra::Point2;

const NONE: u32 = u32::MAX;
/// The first balanced rebuild happens at this many points.
const FIRST_REBUILD: usize = 32;

#[derive(Debug, Clone, Copy)]
struct KdNode {
    point: [f64; 2],
    id: u32,
    /// Below (`0`) and at-or-above (`1`) the split on this node's axis.
    children: [u32; 2],
    /// 0 splits on x, 1 on y.
    axis: u8,
}

/// Stack entry of a query: node and a lower bound on the squared distance to its subtree.
pub(crate) type Frame = (u32, f64);

#[derive(Debug, Clone, Default)]
pub(crate) struct KdTree {
    nodes: Vec<KdNode>,
    root: u32,
    rebuild_at: usize,
}

impl KdTree {
    pub(crate) fn new() -> Self {
        Self {
            nodes: Vec::new(),
            root: NONE,
            rebuild_at: FIRST_REBUILD,
        }
    }

    pub(crate) fn insert(&mut self, id: u32, p: Point2<f64>) {
        let point = [p.x, p.y];
        let index = self.nodes.len() as u32;
        if self.root == NONE {
            self.nodes.push(KdNode {
                point,
                id,
                children: [NONE; 2],
                axis: 0,
            });
            self.root = index;
            return;
        }
        let mut n = self.root;
        loop {
            let node = &self.nodes[n as usize];
            let axis = node.axis as usize;
            let side = usize::from(point[axis] >= node.point[axis]);
            let child = node.children[side];
            if child == NONE {
                self.nodes[n as usize].children[side] = index;
                self.nodes.push(KdNode {
                    point,
                    id,
                    children: [NONE; 2],
                    axis: 1 - axis as u8,
                });
                break;
            }
            n = child;
        }
        if self.nodes.len() >= self.rebuild_at {
            self.rebuild();
            self.rebuild_at = 2 * self.nodes.len();
        }
    }

    fn rebuild(&mut self) {
        let mut items: Vec<([f64; 2], u32)> = self.nodes.iter().map(|n| (n.point, n.id)).collect();
        self.nodes.clear();
        self.root = self.build(&mut items, 0);
    }

    /// Balanced subtree of `items` split on `axis` at the median; returns its root.
    fn build(&mut self, items: &mut [([f64; 2], u32)], axis: usize) -> u32 {
        if items.is_empty() {
            return NONE;
        }
        let mid = items.len() / 2;
        items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
        // Everything at the median's coordinate must go right (inserts and queries send
        // ties to side 1): move the split to the first item with that coordinate.
        let split = items[mid].0[axis];
        let left = &mut items[..mid];
        let mut lo = 0;
        for k in 0..left.len() {
            if left[k].0[axis] < split {
                left.swap(lo, k);
                lo += 1;
            }
        }
        // Now items[..lo] < split and items[lo..] >= split; items[lo] has the split value.
        let mid = lo;
        let (point, id) = items[mid];
        let index = self.nodes.len() as u32;
        self.nodes.push(KdNode {
            point,
            id,
            children: [NONE; 2],
            axis: axis as u8,
        });
        let (below, rest) = items.split_at_mut(mid);
        let next = 1 - axis;
        let left_child = self.build(below, next);
        let right_child = self.build(&mut rest[1..], next);
        self.nodes[index as usize].children = [left_child, right_child];
        index
    }

    /// The id of the point nearest to `p` (ties: any of them).
    pub(crate) fn nearest(&self, p: Point2<f64>, stack: &mut Vec<Frame>) -> Option<u32> {
        if self.root == NONE {
            return None;
        }
        let q = [p.x, p.y];
        let mut best = (f64::INFINITY, NONE);
        stack.clear();
        stack.push((self.root, 0.0));
        while let Some((n, bound)) = stack.pop() {
            if bound >= best.0 {
                continue;
            }
            let node = &self.nodes[n as usize];
            let (dx, dy) = (node.point[0] - q[0], node.point[1] - q[1]);
            let d2 = dx * dx + dy * dy;
            if d2 < best.0 {
                best = (d2, node.id);
            }
            let axis = node.axis as usize;
            let diff = q[axis] - node.point[axis];
            let near_side = usize::from(diff >= 0.0);
            // Far side first so the near side is popped (and tightens `best`) first.
            let far = node.children[1 - near_side];
            if far != NONE {
                stack.push((far, bound.max(diff * diff)));
            }
            let near = node.children[near_side];
            if near != NONE {
                stack.push((near, bound));
            }
        }
        Some(best.1)
    }

    /// Appends the ids of all points within `radius_m` of `p` to `out`.
    pub(crate) fn near(
        &self,
        p: Point2<f64>,
        radius_m: f64,
        stack: &mut Vec<Frame>,
        out: &mut Vec<u32>,
    ) {
        if self.root == NONE {
            return;
        }
        let q = [p.x, p.y];
        let r2 = radius_m * radius_m;
        stack.clear();
        stack.push((self.root, 0.0));
        while let Some((n, _)) = stack.pop() {
            let node = &self.nodes[n as usize];
            let (dx, dy) = (node.point[0] - q[0], node.point[1] - q[1]);
            if dx * dx + dy * dy <= r2 {
                out.push(node.id);
            }
            let axis = node.axis as usize;
            let diff = q[axis] - node.point[axis];
            let near_side = usize::from(diff >= 0.0);
            let near = node.children[near_side];
            if near != NONE {
                stack.push((near, 0.0));
            }
            let far = node.children[1 - near_side];
            if far != NONE && diff * diff <= r2 {
                stack.push((far, 0.0));
            }
        }
    }

    #[cfg(test)]
    fn depth(&self) -> usize {
        fn go(t: &KdTree, n: u32) -> usize {
            if n == NONE {
                0
            } else {
                let c = t.nodes[n as usize].children;
                1 + go(t, c[0]).max(go(t, c[1]))
            }
        }
        go(self, self.root)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn check(points: &[Point2<f64>], index: &KdTree, q: Point2<f64>, radius: f64) {
        let mut stack = Vec::new();
        let brute = (0..points.len())
            .min_by(|&a, &b| (points[a] - q).norm().total_cmp(&(points[b] - q).norm()))
            .unwrap();
        let got = index.nearest(q, &mut stack).unwrap() as usize;
        assert!(((points[got] - q).norm() - (points[brute] - q).norm()).abs() < 1e-12);
        let mut near = Vec::new();
        index.near(q, radius, &mut stack, &mut near);
        near.sort();
        let expected: Vec<u32> = (0..points.len() as u32)
            .filter(|&j| (points[j as usize] - q).norm_squared() <= radius * radius)
            .collect();
        assert_eq!(near, expected);
    }

    #[test]
    fn queries_equal_linear_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (min, max) = (Point2::new(-1.0, 2.0), Point2::new(8.0, 6.0));
        let mut index = KdTree::new();
        let mut points = Vec::new();
        for i in 0..2000u32 {
            // Random points, runs along lines and exact duplicates of coordinates.
            let p = match i % 10 {
                0..=5 => Point2::new(
                    rng.random_range(min.x..max.x),
                    rng.random_range(min.y..max.y),
                ),
                6 | 7 => {
                    let last: Point2<f64> = points[points.len() - 1];
                    last + nalgebra::Vector2::new(0.1, 0.05)
                }
                8 => Point2::new(points[rng.random_range(0..points.len())].x, 3.0),
                _ => points[rng.random_range(0..points.len())],
            };
            points.push(p);
            index.insert(i, p);
            let q = Point2::new(rng.random_range(-3.0..10.0), rng.random_range(0.0..8.0));
            check(&points, &index, q, rng.random_range(0.0..1.5));
            // Query at a stored point, where ties with splits are exact.
            let at = points[rng.random_range(0..points.len())];
            check(&points, &index, at, 0.3);
        }
    }

    #[test]
    fn straight_runs_stay_shallow() {
        let mut index = KdTree::new();
        let n = 4096u32;
        for i in 0..n {
            // A straight extension: every point beyond the last on both axes.
            index.insert(i, Point2::new(0.6 * f64::from(i), 0.3 * f64::from(i)));
        }
        // Balanced would be 13; without rebuilds this would be a 4096-long chain.
        assert!(index.depth() < 40, "depth {}", index.depth());
    }
}
