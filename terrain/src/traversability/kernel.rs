//! Row kernels of the traversability windows: column (vertical) sums, window (row) sums
//! and the plane fit, per chunk of an output row. Sums are built in register blocks of
//! `LANES` columns and the fit is branch-free, so all of it vectorizes on baseline x86-64.
//!
//! Every height-dependent sum is added in a fixed order (rows, then columns, ascending),
//! so any sub-rectangle recomputes bit-identical values. The mask moments (count and
//! coordinate sums in cells) are small integers, exact in `f64` whatever the order.

/// Column sums of one output row, over the output columns padded by the window
/// half-width on both sides; padding outside the grid stays zero.
#[derive(Debug, Clone, Default)]
pub(super) struct Columns {
    /// Known-cell count, `Σ dy`, `Σ dy²` (cells), `Σ z`, `Σ dy·z`, `Σ z²` per column.
    n: Vec<f64>,
    sy: Vec<f64>,
    syy: Vec<f64>,
    sz: Vec<f64>,
    syz: Vec<f64>,
    szz: Vec<f64>,
    /// Min and max known height over the step rows (±∞ when none).
    lo: Vec<f32>,
    hi: Vec<f32>,
}

impl Columns {
    /// Sizes and clears the columns; once per rectangle is enough, as the rows of a
    /// rectangle all write the same columns and leave the padding alone.
    pub(super) fn reset(&mut self, width: usize) {
        for v in [
            &mut self.n,
            &mut self.sy,
            &mut self.syy,
            &mut self.sz,
            &mut self.syz,
            &mut self.szz,
        ] {
            v.clear();
            v.resize(width, 0.0);
        }
        self.lo.clear();
        self.lo.resize(width, f32::INFINITY);
        self.hi.clear();
        self.hi.resize(width, f32::NEG_INFINITY);
    }

    /// Plane column sums of `rows` (grid row slices, same columns, with their vertical
    /// offset in cells) into columns `offset..`, in blocks of `LANES` columns kept in
    /// registers.
    pub(super) fn add_plane_rows(&mut self, rows: &[(&[f32], f64)], offset: usize) {
        let Some(w) = rows.first().map(|(r, _)| r.len()) else {
            return;
        };
        let blocked = w - w % LANES;
        for j in (0..blocked).step_by(LANES) {
            self.plane_block::<LANES>(rows, offset, j);
        }
        for j in blocked..w {
            self.plane_block::<1>(rows, offset, j);
        }
    }

    #[inline(always)]
    fn plane_block<const L: usize>(&mut self, rows: &[(&[f32], f64)], offset: usize, j: usize) {
        let mut acc = [[0.0_f64; L]; 6];
        for &(row, dy) in rows {
            // The slice has length L, so the fallback is never taken.
            let h: &[f32; L] = row[j..j + L].try_into().unwrap_or(&[f32::NAN; L]);
            for l in 0..L {
                let (m, z) = if h[l].is_nan() {
                    (0.0, 0.0)
                } else {
                    (1.0, f64::from(h[l]))
                };
                acc[0][l] += m;
                acc[1][l] += m * dy;
                acc[2][l] += m * dy * dy;
                acc[3][l] += z;
                acc[4][l] += z * dy;
                acc[5][l] += z * z;
            }
        }
        let o = offset + j;
        for (dst, src) in [
            &mut self.n,
            &mut self.sy,
            &mut self.syy,
            &mut self.sz,
            &mut self.syz,
            &mut self.szz,
        ]
        .into_iter()
        .zip(acc)
        {
            dst[o..o + L].copy_from_slice(&src);
        }
    }

    /// Step column min/max of `rows` into columns `offset..` (NaN is ignored).
    pub(super) fn add_step_rows(&mut self, rows: &[&[f32]], offset: usize) {
        let w = rows.first().map_or(0, |r| r.len());
        self.lo[offset..offset + w].fill(f32::INFINITY);
        self.hi[offset..offset + w].fill(f32::NEG_INFINITY);
        for row in rows {
            let lo = &mut self.lo[offset..offset + row.len()];
            let hi = &mut self.hi[offset..offset + row.len()];
            for ((lo, hi), &h) in lo.iter_mut().zip(hi.iter_mut()).zip(row.iter()) {
                *lo = lo.min(h);
                *hi = hi.max(h);
            }
        }
    }

    /// Step (max − min of the known heights) of output columns `start..start + out.len()`,
    /// `|dx| ≤ ks` around padded column `j + k.pad`; `lo`, `hi` are reused buffers.
    pub(super) fn step_row(&self, k: HalfWidths, start: usize, out: &mut [f32]) {
        let w = out.len();
        let first = start + k.pad - k.step;
        let mut lo = [f32::INFINITY; CHUNK];
        let mut hi = [f32::NEG_INFINITY; CHUNK];
        let (lo, hi) = (&mut lo[..w], &mut hi[..w]);
        for d in 0..=2 * k.step {
            let (clo, chi) = (
                &self.lo[first + d..first + d + w],
                &self.hi[first + d..first + d + w],
            );
            for j in 0..w {
                lo[j] = lo[j].min(clo[j]);
                hi[j] = hi[j].max(chi[j]);
            }
        }
        for j in 0..w {
            out[j] = hi[j] - lo[j];
        }
    }
}

/// Plane window sums of every output column of a row (coordinates in cells relative to
/// the window centre), structure of arrays so the fit vectorizes.
#[derive(Debug, Clone, Default)]
pub(super) struct Windows {
    n: Vec<f64>,
    sx: Vec<f64>,
    sxx: Vec<f64>,
    sy: Vec<f64>,
    syy: Vec<f64>,
    sxy: Vec<f64>,
    sz: Vec<f64>,
    sxz: Vec<f64>,
    syz: Vec<f64>,
    szz: Vec<f64>,
}

impl Windows {
    /// Sums of output columns `start..start + width` (`width ≤ CHUNK`) over padded columns `j + k.pad + dx`,
    /// `dx = −kp..=kp` in that order, in blocks of `LANES` outputs kept in registers.
    pub(super) fn sum(&mut self, columns: &Columns, k: HalfWidths, start: usize, width: usize) {
        // Every output column is written below: only grow the buffers.
        for v in self.all_mut() {
            if v.len() < width {
                v.resize(width, 0.0);
            }
        }
        let blocked = width - width % LANES;
        for j in (0..blocked).step_by(LANES) {
            self.sum_block::<LANES>(columns, k, start, j);
        }
        for j in blocked..width {
            self.sum_block::<1>(columns, k, start, j);
        }
    }

    fn all_mut(&mut self) -> [&mut Vec<f64>; 10] {
        [
            &mut self.n,
            &mut self.sx,
            &mut self.sxx,
            &mut self.sy,
            &mut self.syy,
            &mut self.sxy,
            &mut self.sz,
            &mut self.sxz,
            &mut self.syz,
            &mut self.szz,
        ]
    }

    #[inline(always)]
    fn sum_block<const L: usize>(
        &mut self,
        columns: &Columns,
        k: HalfWidths,
        start: usize,
        j: usize,
    ) {
        let mut acc = [[0.0_f64; L]; 10];
        let c = columns;
        for d in 0..=2 * k.plane {
            let dx = d as f64 - k.plane as f64;
            let p = start + j + k.pad - k.plane + d;
            // The slice has length L, so the fallback is never taken.
            let load = |v: &[f64]| -> [f64; L] { v[p..p + L].try_into().unwrap_or([0.0; L]) };
            let (cn, cy, cyy) = (load(&c.n), load(&c.sy), load(&c.syy));
            let (cz, cyz, czz) = (load(&c.sz), load(&c.syz), load(&c.szz));
            for l in 0..L {
                acc[0][l] += cn[l];
                acc[1][l] += dx * cn[l];
                acc[2][l] += dx * dx * cn[l];
                acc[3][l] += cy[l];
                acc[4][l] += cyy[l];
                acc[5][l] += dx * cy[l];
                acc[6][l] += cz[l];
                acc[7][l] += dx * cz[l];
                acc[8][l] += cyz[l];
                acc[9][l] += czz[l];
            }
        }
        for (dst, src) in self.all_mut().into_iter().zip(acc) {
            dst[j..j + L].copy_from_slice(&src);
        }
    }

    /// `(slope_rad, roughness_m)` of the least-squares plane of every column into
    /// `slope`, `roughness`; NaN when fewer than 3 cells or collinear ones are known.
    /// Works on `n`-scaled covariances (`n·Σxx − (Σx)²`, …), exact integers for the
    /// coordinates, with one division; branch-free so it vectorizes.
    pub(super) fn fit(&self, inv_resolution: f64, slope: &mut [f32], roughness: &mut [f32]) {
        let w = slope.len().min(roughness.len()).min(self.n.len());
        let (n, sx, sxx, sy, syy) = (
            &self.n[..w],
            &self.sx[..w],
            &self.sxx[..w],
            &self.sy[..w],
            &self.syy[..w],
        );
        let (sxy, sz, sxz, syz, szz) = (
            &self.sxy[..w],
            &self.sz[..w],
            &self.sxz[..w],
            &self.syz[..w],
            &self.szz[..w],
        );
        let (slope, roughness) = (&mut slope[..w], &mut roughness[..w]);
        for j in 0..w {
            let n = n[j];
            let cxx = n * sxx[j] - sx[j] * sx[j];
            let cyy = n * syy[j] - sy[j] * sy[j];
            let cxy = n * sxy[j] - sx[j] * sy[j];
            let det = cxx * cyy - cxy * cxy;
            // `det / n² < 1e-6` on the unscaled covariances, as the reference's test.
            let valid = n >= 3.0 && det >= 1e-6 * n * n;
            let cxz = n * sxz[j] - sx[j] * sz[j];
            let cyz = n * syz[j] - sy[j] * sz[j];
            let czz = n * szz[j] - sz[j] * sz[j];
            let inv = 1.0 / if valid { det * n } else { 1.0 };
            let inv_det = inv * n;
            let b = (cyy * cxz - cxy * cyz) * inv_det;
            let c = (cxx * cyz - cxy * cxz) * inv_det;
            let sse_n = (czz - b * cxz - c * cyz).max(0.0);
            let gradient = (b * b + c * c).sqrt() * inv_resolution;
            let (s, r) = (gradient as f32, (sse_n.sqrt() * inv * det) as f32);
            slope[j] = if valid { s } else { f32::NAN };
            roughness[j] = if valid { r } else { f32::NAN };
        }
        for s in slope.iter_mut() {
            *s = atan_nonneg_f32(*s);
        }
    }
}

/// `atan(g)` for `g ≥ 0` (NaN passes through), branch-free with one division so it
/// vectorizes (four lanes): `g > 1` is reflected to `π/2 − atan(1/g)`, then `x ∈ [0, 1]`
/// is rotated by `θ ∈ {0, π/8, π/4}` to `u = tan(atan x − θ)`, `|u| ≤ tan(π/16)`, kept as
/// a fraction `num / den` until the end; `atan(u)` by its Taylor series to `u¹¹`
/// (truncation below 2e-9). Error a few `f32` ulp.
#[inline]
pub(super) fn atan_nonneg_f32(g: f32) -> f32 {
    // Keeps `den · sin` finite; atan(1e30) is π/2 in f32.
    let g = if g > 1e30 { 1e30 } else { g };
    let big = g > 1.0;
    let (num, den) = if big { (1.0, g) } else { (g, 1.0) };
    let (base, sign) = if big {
        (std::f32::consts::FRAC_PI_2, -1.0)
    } else {
        (0.0, 1.0)
    };
    let (theta, cos, sin) = if num > TAN_3PI_16 as f32 * den {
        (
            std::f32::consts::FRAC_PI_4,
            COS_PI_4 as f32,
            COS_PI_4 as f32,
        )
    } else if num > TAN_PI_16 as f32 * den {
        (
            std::f32::consts::FRAC_PI_8,
            COS_PI_8 as f32,
            SIN_PI_8 as f32,
        )
    } else {
        (0.0, 1.0, 0.0)
    };
    let u = (num * cos - den * sin) / (den * cos + num * sin);
    let u2 = u * u;
    let mut series = 1.0 / 11.0;
    for i in (0..5).rev() {
        series = 1.0 / (2 * i + 1) as f32 - u2 * series;
    }
    base + sign * (theta + u * series)
}

const TAN_PI_16: f64 = 0.198_912_367_379_658;
const TAN_3PI_16: f64 = 0.668_178_637_919_298_9;
const COS_PI_4: f64 = std::f64::consts::FRAC_1_SQRT_2;
const COS_PI_8: f64 = 0.923_879_532_511_286_7;
const SIN_PI_8: f64 = 0.382_683_432_365_089_8;

/// Output columns per chunk of a row, so a chunk's window sums stay in L1.
pub(super) const CHUNK: usize = 64;

/// Columns per register block of the row kernels.
const LANES: usize = 4;

/// Reused buffers of one output row.
#[derive(Debug, Clone, Default)]
pub(super) struct Scratch {
    pub columns: Columns,
    pub windows: Windows,
}

/// Window half-widths of a row computation: plane, step, and the padding `k = max`.
#[derive(Debug, Clone, Copy)]
pub(super) struct HalfWidths {
    pub plane: usize,
    pub step: usize,
    pub pad: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn atan_is_within_a_few_ulp_over_the_whole_range() {
        let mut worst32 = 0.0_f64;
        for i in 0..200_000 {
            let g = i as f32 * 1e-4;
            for x in [g, g * g, 1.0 / (g + 1e-3), 1e6 * g, 1e36 * g] {
                let exact = f64::from(x).atan();
                worst32 = worst32.max((f64::from(atan_nonneg_f32(x)) - exact).abs());
            }
        }
        assert!(worst32 < 4e-7, "{worst32}");
        assert!(atan_nonneg_f32(f32::NAN).is_nan());
        assert_eq!(atan_nonneg_f32(f32::MAX), std::f32::consts::FRAC_PI_2);
        assert_eq!(atan_nonneg_f32(0.0), 0.0);
    }

    #[test]
    fn reduction_constants_match_their_definition() {
        assert!((TAN_PI_16 - (PI / 16.0).tan()).abs() < 1e-16);
        assert!((TAN_3PI_16 - (3.0 * PI / 16.0).tan()).abs() < 1e-16);
        assert!((COS_PI_8 - (PI / 8.0).cos()).abs() < 1e-16);
        assert!((SIN_PI_8 - (PI / 8.0).sin()).abs() < 1e-16);
    }
}
