//! The reduced camera system `S = U - W V^-1 W^T`: its sparsity pattern (fixed per
//! problem, so every block has a precomputed slot) and its assembly into the skyline.

use std::collections::HashMap;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::problem::Problem;
use crate::projection::Projection;
use crate::skyline::Skyline;

/// Storage size of a camera block: 6 pose parameters plus up to 3 intrinsics.
pub(crate) const CB: usize = 9;
pub(crate) type CamMat = SMatrix<f64, CB, CB>;
pub(crate) type CamVec = SVector<f64, CB>;
pub(crate) type CamPt = SMatrix<f64, CB, 3>;

/// Which camera blocks each point couples, and where each coupling is accumulated.
pub(crate) struct Reduced {
    dim: usize,
    n_free: usize,
    /// Per point, its observations from free poses as (observation, slot), by slot.
    point_start: Vec<usize>,
    entries: Vec<(usize, usize)>,
    /// Per point, the block of each pair (k, l <= k) of its entries.
    pair_start: Vec<usize>,
    pairs: Vec<usize>,
    /// Block positions (row slot >= column slot) and their accumulators.
    blocks: Vec<(usize, usize)>,
    values: Vec<CamMat>,
    diagonal: Vec<usize>,
    /// Block of each prior's cross term, when both its poses are free.
    prior_blocks: Vec<Option<usize>>,
    sky: Skyline,
}

/// Inputs of one assembly: the normal equations and the damping.
pub(crate) struct Normal<'a> {
    pub u: &'a [CamMat],
    pub gc: &'a [CamVec],
    pub v: &'a [Matrix3<f64>],
    pub gp: &'a [Vector3<f64>],
    pub w: &'a [CamPt],
    /// Cross blocks of the priors (row slot > column slot), by prior.
    pub cross: &'a [Option<CamMat>],
}

impl Reduced {
    pub fn new<C: Projection>(
        problem: &Problem<C>,
        slot: &[Option<usize>],
        n_free: usize,
        dim: usize,
    ) -> Self {
        let n_points = problem.points.len();
        let mut per_point: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n_points];
        for (k, o) in problem.observations.iter().enumerate() {
            if let Some(s) = slot[o.pose] {
                per_point[o.point].push((k, s));
            }
        }
        let mut index: HashMap<(usize, usize), usize> = HashMap::new();
        let mut blocks = Vec::new();
        let mut block_of = |row: usize, col: usize| {
            *index.entry((row, col)).or_insert_with(|| {
                blocks.push((row, col));
                blocks.len() - 1
            })
        };
        let diagonal: Vec<usize> = (0..n_free).map(|s| block_of(s, s)).collect();
        let (mut point_start, mut entries) = (vec![0], Vec::new());
        let (mut pair_start, mut pairs) = (vec![0], Vec::new());
        for mut list in per_point {
            list.sort_by_key(|&(_, s)| s);
            for (k, &(_, sk)) in list.iter().enumerate() {
                for &(_, sl) in &list[..=k] {
                    pairs.push(block_of(sk, sl));
                }
            }
            entries.extend(list);
            point_start.push(entries.len());
            pair_start.push(pairs.len());
        }
        let prior_blocks = problem
            .priors
            .iter()
            .map(|p| match (slot[p.a], slot[p.b]) {
                (Some(a), Some(b)) => Some(block_of(a.max(b), a.min(b))),
                _ => None,
            })
            .collect();
        let mut first: Vec<usize> = (0..n_free).collect();
        for &(row, col) in &blocks {
            first[row] = first[row].min(col);
        }
        let sky = Skyline::new((0..n_free * dim).map(|r| first[r / dim] * dim).collect());
        let values = vec![CamMat::zeros(); blocks.len()];
        Self {
            dim,
            n_free,
            point_start,
            entries,
            pair_start,
            pairs,
            blocks,
            values,
            diagonal,
            prior_blocks,
            sky,
        }
    }

    /// Entries kept in the skyline (the cost of one factorization is about this times
    /// the mean band width).
    pub fn profile(&self) -> usize {
        self.sky.stored()
    }

    /// Free observations of point `j` as (observation, slot).
    pub fn point_entries(&self, j: usize) -> &[(usize, usize)] {
        &self.entries[self.point_start[j]..self.point_start[j + 1]]
    }

    /// Solves the damped system for the camera steps (`None` when not positive
    /// definite) and returns the damped inverse point blocks for back-substitution.
    pub fn solve(
        &mut self,
        eq: &Normal<'_>,
        damp: impl Fn(f64) -> f64,
    ) -> Option<(Vec<CamVec>, Vec<Matrix3<f64>>)> {
        let d = self.dim;
        self.values.iter_mut().for_each(|b| b.fill(0.0));
        let mut rhs = vec![0.0; self.n_free * d];
        for (s, (u, g)) in eq.u.iter().zip(eq.gc).enumerate() {
            let block = &mut self.values[self.diagonal[s]];
            *block += u;
            for i in 0..d {
                block[(i, i)] += damp(u[(i, i)]);
                rhs[s * d + i] = -g[i];
            }
        }
        for (cross, block) in eq.cross.iter().zip(&self.prior_blocks) {
            if let (Some(c), Some(b)) = (cross, block) {
                self.values[*b] += c;
            }
        }
        let mut v_inv = Vec::with_capacity(eq.v.len());
        let mut y: Vec<CamPt> = Vec::new();
        for (j, v) in eq.v.iter().enumerate() {
            let mut vd = *v;
            for i in 0..3 {
                vd[(i, i)] += damp(v[(i, i)]);
            }
            let inv = vd
                .cholesky()
                .map(|c| c.inverse())
                .unwrap_or_else(Matrix3::zeros);
            v_inv.push(inv);
            let entries = &self.entries[self.point_start[j]..self.point_start[j + 1]];
            y.clear();
            y.extend(entries.iter().map(|&(k, _)| eq.w[k] * inv));
            let mut pair = self.pair_start[j];
            for (k, &(_, sk)) in entries.iter().enumerate() {
                let add = y[k] * eq.gp[j];
                for i in 0..d {
                    rhs[sk * d + i] += add[i];
                }
                for (l, &(ol, sl)) in entries[..=k].iter().enumerate() {
                    let mut b = y[k] * eq.w[ol].transpose();
                    if sl == sk && l != k {
                        b += b.transpose();
                    }
                    self.values[self.pairs[pair]] -= b;
                    pair += 1;
                }
            }
        }
        self.fill_skyline();
        if !self.sky.factorize() {
            return None;
        }
        self.sky.solve(&mut rhs);
        let cameras = (0..self.n_free)
            .map(|s| {
                let mut c = CamVec::zeros();
                c.rows_mut(0, d).copy_from_slice(&rhs[s * d..(s + 1) * d]);
                c
            })
            .collect();
        Some((cameras, v_inv))
    }

    fn fill_skyline(&mut self) {
        let d = self.dim;
        self.sky.clear();
        for (&(row, col), block) in self.blocks.iter().zip(&self.values) {
            for a in 0..d {
                let r = row * d + a;
                let first = self.sky.first(r);
                let line = self.sky.row_mut(r);
                let end = if row == col { a + 1 } else { d };
                for b in 0..end {
                    line[col * d + b - first] += block[(a, b)];
                }
            }
        }
    }
}
