//! Symmetric positive-definite matrix in skyline (variable-band, lower) storage with an
//! in-place Cholesky factorization. The reduced camera system of a keyframe sequence is
//! banded (points are seen by nearby keyframes, priors link consecutive ones), so the
//! factorization costs `n b^2` instead of `n^3 / 3`, and no fill-in leaves the profile.
//! A fully connected problem degenerates gracefully to dense Cholesky.

/// Lower triangle of an `n x n` symmetric matrix, row `r` stored from column `first[r]`.
#[derive(Debug, Clone)]
pub(crate) struct Skyline {
    first: Vec<usize>,
    start: Vec<usize>,
    data: Vec<f64>,
}

impl Skyline {
    /// Zero matrix with the given first stored column of each row (`first[r] <= r`).
    pub fn new(first: Vec<usize>) -> Self {
        let mut start = Vec::with_capacity(first.len() + 1);
        let mut offset = 0;
        for (r, &f) in first.iter().enumerate() {
            debug_assert!(f <= r);
            start.push(offset);
            offset += r + 1 - f;
        }
        start.push(offset);
        Self {
            first,
            start,
            data: vec![0.0; offset],
        }
    }

    pub fn dim(&self) -> usize {
        self.first.len()
    }

    /// Stored entries (the profile), for logging the cost of the factorization.
    pub fn stored(&self) -> usize {
        self.data.len()
    }

    pub fn clear(&mut self) {
        self.data.fill(0.0);
    }

    /// Mutable entry `(r, c)` with `first[r] <= c <= r`.
    #[cfg(test)]
    #[inline]
    pub fn at(&mut self, r: usize, c: usize) -> &mut f64 {
        debug_assert!(c <= r && c >= self.first[r]);
        &mut self.data[self.start[r] + c - self.first[r]]
    }

    /// Row `r` from its first stored column to the diagonal.
    #[inline]
    pub fn row_mut(&mut self, r: usize) -> &mut [f64] {
        let (a, b) = (self.start[r], self.start[r + 1]);
        &mut self.data[a..b]
    }

    #[inline]
    pub fn first(&self, r: usize) -> usize {
        self.first[r]
    }

    /// Replaces the matrix by its Cholesky factor `L` (`A = L L^T`); `false` when the
    /// matrix is not positive definite.
    pub fn factorize(&mut self) -> bool {
        let n = self.dim();
        for r in 0..n {
            let fr = self.first[r];
            let sr = self.start[r];
            for c in fr..=r {
                let fc = self.first[c];
                let sc = self.start[c];
                let k0 = fr.max(fc);
                let (row_r, row_c) = if c < r {
                    let (head, tail) = self.data.split_at(sr);
                    (&tail[k0 - fr..c - fr], &head[sc + k0 - fc..sc + c - fc])
                } else {
                    let row = &self.data[sr + k0 - fr..sr + c - fr];
                    (row, row)
                };
                let dot = dot(row_r, row_c);
                let value = self.data[sr + c - fr] - dot;
                if c < r {
                    let diag = self.data[sc + c - fc];
                    self.data[sr + c - fr] = value / diag;
                } else {
                    if value.is_nan() || value <= 0.0 || value.is_infinite() {
                        return false;
                    }
                    self.data[sr + c - fr] = value.sqrt();
                }
            }
        }
        true
    }

    /// Solves `L L^T x = b` in place after [`Self::factorize`].
    pub fn solve(&self, b: &mut [f64]) {
        let n = self.dim();
        for r in 0..n {
            let fr = self.first[r];
            let row = &self.data[self.start[r]..self.start[r + 1]];
            let s = dot(&row[..r - fr], &b[fr..r]);
            b[r] = (b[r] - s) / row[r - fr];
        }
        for r in (0..n).rev() {
            let fr = self.first[r];
            let row = &self.data[self.start[r]..self.start[r + 1]];
            b[r] /= row[r - fr];
            let x = b[r];
            for (bk, l) in b[fr..r].iter_mut().zip(&row[..r - fr]) {
                *bk -= l * x;
            }
        }
    }
}

/// Dot product with four accumulators, so the compiler vectorizes it.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..4 {
            acc[i] += x[i] * y[i];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc[0] + acc[1] + acc[2] + acc[3] + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn solves_a_banded_system_like_dense_cholesky() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 40;
        let first: Vec<usize> = (0..n)
            .map(|r: usize| r.saturating_sub(rng.random_range(0..7)))
            .collect();
        let mut a = DMatrix::<f64>::zeros(n, n);
        for r in 0..n {
            for c in first[r]..r {
                let v: f64 = rng.random_range(-1.0..1.0);
                a[(r, c)] = v;
                a[(c, r)] = v;
            }
            a[(r, r)] = 10.0;
        }
        let mut sky = Skyline::new(first.clone());
        for r in 0..n {
            for c in first[r]..=r {
                *sky.at(r, c) = a[(r, c)];
            }
        }
        let b: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        assert!(sky.factorize());
        let mut x = b.clone();
        sky.solve(&mut x);
        let expected = a
            .cholesky()
            .expect("spd")
            .solve(&nalgebra::DVector::from_vec(b));
        for i in 0..n {
            assert!((x[i] - expected[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn refuses_an_indefinite_matrix() {
        let mut sky = Skyline::new(vec![0, 0]);
        *sky.at(0, 0) = 1.0;
        *sky.at(1, 0) = 2.0;
        *sky.at(1, 1) = 1.0;
        assert!(!sky.factorize());
    }
}
