//! The reduced camera system `S = U - W V^-1 W^T`: its sparsity pattern (fixed per
//! problem, so every block has a precomputed slot) and its assembly into the skyline.

use std::collections::HashMap;
use std::ops::Range;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::parallel::{run_each, split_at_ends};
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
    /// Per point, its observations from free poses as (position in the point grouping,
    /// slot), by slot.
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

/// `target -= y w^T` on the leading `d x d` block, only its lower triangle when `lower`
/// (a diagonal block, of which the skyline keeps the lower half): the elimination's hot
/// loop, written on the column-major storage so it vectorizes and skips the unused rows
/// and columns of a camera model with fewer than [`CB`] parameters.
#[inline]
fn subtract_outer(target: &mut CamMat, y: &CamPt, w: &CamPt, d: usize, lower: bool) {
    let (y0, rest) = y.as_slice().split_at(CB);
    let (y1, y2) = rest.split_at(CB);
    let w = w.as_slice();
    for (c, column) in target
        .as_mut_slice()
        .chunks_exact_mut(CB)
        .take(d)
        .enumerate()
    {
        let (a, b, e) = (w[c], w[CB + c], w[2 * CB + c]);
        let start = if lower { c } else { 0 };
        let rows = start..d;
        for (((t, p), q), r) in column[rows.clone()]
            .iter_mut()
            .zip(&y0[rows.clone()])
            .zip(&y1[rows.clone()])
            .zip(&y2[rows])
        {
            *t -= p * a + q * b + r * e;
        }
    }
}

impl Reduced {
    /// The pattern of `problem`'s reduced camera system. `point_start`/`point_obs` group
    /// the observations by point (see the solver); the camera-point blocks `W` are
    /// indexed by position in that grouping.
    pub fn new<C: Projection>(
        problem: &Problem<C>,
        slot: &[Option<usize>],
        n_free: usize,
        dim: usize,
        point_start: &[usize],
        point_obs: &[usize],
    ) -> Self {
        let n_points = problem.points.len();
        let mut index: HashMap<(usize, usize), usize> = HashMap::new();
        let mut blocks = Vec::new();
        let mut block_of = |row: usize, col: usize| {
            *index.entry((row, col)).or_insert_with(|| {
                blocks.push((row, col));
                blocks.len() - 1
            })
        };
        let diagonal: Vec<usize> = (0..n_free).map(|s| block_of(s, s)).collect();
        let (mut entry_start, mut entries) = (vec![0], Vec::new());
        let (mut pair_start, mut pairs) = (vec![0], Vec::new());
        let mut list = Vec::new();
        for j in 0..n_points {
            list.clear();
            for pos in point_start[j]..point_start[j + 1] {
                if let Some(s) = slot[problem.observations[point_obs[pos]].pose] {
                    list.push((pos, s));
                }
            }
            list.sort_by_key(|&(_, s)| s);
            for (k, &(_, sk)) in list.iter().enumerate() {
                for &(_, sl) in &list[..=k] {
                    pairs.push(block_of(sk, sl));
                }
            }
            entries.extend_from_slice(&list);
            entry_start.push(entries.len());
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
            point_start: entry_start,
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

    /// Free observations of point `j` as (position in the point grouping, slot).
    fn point_entries(&self, j: usize) -> &[(usize, usize)] {
        &self.entries[self.point_start[j]..self.point_start[j + 1]]
    }

    /// Solves the damped system for the camera steps (`None` when not positive
    /// definite) and returns the damped inverse point blocks for back-substitution.
    /// The points' Schur terms are summed over `ranges` in parallel, each range into
    /// its own copy of the blocks.
    pub fn solve(
        &mut self,
        eq: &Normal<'_>,
        damp: impl Fn(f64) -> f64 + Sync,
        ranges: &[Range<usize>],
    ) -> Option<(Vec<CamVec>, Vec<Matrix3<f64>>)> {
        let d = self.dim;
        let n_blocks = self.blocks.len();
        let mut v_inv = vec![Matrix3::zeros(); eq.v.len()];
        let mut own = std::mem::take(&mut self.values);
        own.iter_mut().for_each(|b| b.fill(0.0));
        let mut accumulators = vec![own];
        accumulators.extend((1..ranges.len()).map(|_| vec![CamMat::zeros(); n_blocks]));
        let pieces = split_at_ends(&mut v_inv, ranges.iter().map(|r| r.end));
        let jobs: Vec<_> = ranges
            .iter()
            .cloned()
            .zip(pieces)
            .zip(accumulators)
            .collect();
        let this = &*self;
        let parts = run_each(jobs, |((range, v_inv), mut values)| {
            let mut rhs = vec![0.0; this.n_free * d];
            this.eliminate_points(eq, &damp, range, v_inv, &mut values, &mut rhs);
            (values, rhs)
        });
        let mut parts = parts.into_iter();
        let (mut values, mut rhs) = parts.next()?;
        for (other_values, other_rhs) in parts {
            for (a, b) in values.iter_mut().zip(&other_values) {
                *a += b;
            }
            for (a, b) in rhs.iter_mut().zip(&other_rhs) {
                *a += b;
            }
        }
        for (s, (u, g)) in eq.u.iter().zip(eq.gc).enumerate() {
            let block = &mut values[self.diagonal[s]];
            *block += u;
            for i in 0..d {
                block[(i, i)] += damp(u[(i, i)]);
                rhs[s * d + i] -= g[i];
            }
        }
        for (cross, block) in eq.cross.iter().zip(&self.prior_blocks) {
            if let (Some(c), Some(b)) = (cross, block) {
                values[*b] += c;
            }
        }
        self.values = values;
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

    /// The Schur terms of the points in `range`: `-W V^-1 W^T` into `values`,
    /// `W V^-1 g_p` into `rhs`, and each damped `V^-1` into `v_inv` (indexed from
    /// `range.start`).
    fn eliminate_points(
        &self,
        eq: &Normal<'_>,
        damp: &impl Fn(f64) -> f64,
        range: Range<usize>,
        v_inv: &mut [Matrix3<f64>],
        values: &mut [CamMat],
        rhs: &mut [f64],
    ) {
        let d = self.dim;
        let mut y: Vec<CamPt> = Vec::new();
        for (j, inv_out) in range.zip(v_inv.iter_mut()) {
            let v = &eq.v[j];
            let mut vd = *v;
            for i in 0..3 {
                vd[(i, i)] += damp(v[(i, i)]);
            }
            let inv = vd
                .cholesky()
                .map(|c| c.inverse())
                .unwrap_or_else(Matrix3::zeros);
            *inv_out = inv;
            let entries = self.point_entries(j);
            y.clear();
            y.extend(entries.iter().map(|&(pos, _)| eq.w[pos] * inv));
            let mut pair = self.pair_start[j];
            for (k, &(_, sk)) in entries.iter().enumerate() {
                let add = y[k] * eq.gp[j];
                for i in 0..d {
                    rhs[sk * d + i] += add[i];
                }
                for (l, &(pl, sl)) in entries[..=k].iter().enumerate() {
                    let block = &mut values[self.pairs[pair]];
                    if sl == sk && l != k {
                        // The same camera twice: both orders land in one diagonal block.
                        let b = y[k] * eq.w[pl].transpose();
                        *block -= b + b.transpose();
                    } else {
                        subtract_outer(block, &y[k], &eq.w[pl], d, l == k);
                    }
                    pair += 1;
                }
            }
        }
    }

    /// Camera steps for another gradient with the factorization of the last
    /// [`Self::solve`] (same damping): `S dc = -g_c + W V^-1 g_p`.
    pub fn solve_again(
        &self,
        gc: &[CamVec],
        gp: &[Vector3<f64>],
        w: &[CamPt],
        v_inv: &[Matrix3<f64>],
        ranges: &[Range<usize>],
    ) -> Vec<CamVec> {
        let d = self.dim;
        let parts = run_each(ranges.to_vec(), |range| {
            let mut rhs = vec![0.0; self.n_free * d];
            for j in range {
                let b = v_inv[j] * gp[j];
                for &(pos, s) in self.point_entries(j) {
                    let add = w[pos] * b;
                    for i in 0..d {
                        rhs[s * d + i] += add[i];
                    }
                }
            }
            rhs
        });
        let mut rhs = vec![0.0; self.n_free * d];
        for part in parts {
            for (a, b) in rhs.iter_mut().zip(part) {
                *a += b;
            }
        }
        for (s, g) in gc.iter().enumerate() {
            for i in 0..d {
                rhs[s * d + i] -= g[i];
            }
        }
        self.sky.solve(&mut rhs);
        (0..self.n_free)
            .map(|s| {
                let mut c = CamVec::zeros();
                c.rows_mut(0, d).copy_from_slice(&rhs[s * d..(s + 1) * d]);
                c
            })
            .collect()
    }

    /// The point steps `V^-1 (-g_p - W^T dc)` for camera steps `cameras`, over `ranges`
    /// in parallel.
    pub fn back_substitute(
        &self,
        eq: &Normal<'_>,
        cameras: &[CamVec],
        v_inv: &[Matrix3<f64>],
        ranges: &[Range<usize>],
    ) -> Vec<Vector3<f64>> {
        let mut points = vec![Vector3::zeros(); v_inv.len()];
        let pieces = split_at_ends(&mut points, ranges.iter().map(|r| r.end));
        let jobs: Vec<_> = ranges.iter().cloned().zip(pieces).collect();
        run_each(jobs, |(range, out)| {
            for (j, p) in range.zip(out.iter_mut()) {
                let mut b = -eq.gp[j];
                for &(pos, s) in self.point_entries(j) {
                    b -= eq.w[pos].transpose() * cameras[s];
                }
                *p = v_inv[j] * b;
            }
        });
        points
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
