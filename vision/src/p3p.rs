//! Minimal absolute pose from three bearing/point pairs, after Lambda Twist (Persson &
//! Nordberg, ECCV 2018): the three distance equations are homogenised into two conics in
//! the depths (λ1, λ2, λ3); a degenerate member of their pencil (a root of one cubic) is a
//! pair of real lines, and intersecting each line with one conic gives every real
//! solution through quadratics only (no quartic), then a few Gauss-Newton steps on the
//! depths polish them.
//!
//! Returned poses are **camera_from_world**: `λ_i · bearing_i = camera_from_world · point_i`.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Every real, physically valid (all depths positive) camera_from_world pose that maps the
/// three world points onto the three unit bearings (camera frame).
///
/// Returns at most four poses, none when the points are collinear or coincident, or the
/// bearings are degenerate. Cost: one to two microseconds, one allocation (the result).
///
/// ```
/// use nalgebra::{Isometry3, Point3};
/// let cam_from_world = Isometry3::translation(0.1, -0.2, 3.0);
/// let points = [
///     Point3::new(0.0, 0.0, 0.0),
///     Point3::new(1.0, 0.0, 0.5),
///     Point3::new(0.0, 1.0, -0.5),
/// ];
/// let bearings = points.map(|p| (cam_from_world * p).coords.normalize());
/// let poses = vision::p3p::solve(&bearings, &points);
/// assert!(poses.iter().any(|t| (t.translation.vector - cam_from_world.translation.vector).norm() < 1e-9));
/// ```
pub fn solve(bearings: &[Vector3<f64>; 3], points: &[Point3<f64>; 3]) -> Vec<Isometry3<f64>> {
    let mut out = Vec::with_capacity(4);
    let Some(problem) = Problem::new(bearings, points) else {
        return out;
    };
    for depths in problem.depths() {
        if let Some(pose) = problem.pose(&depths) {
            out.push(pose);
        }
    }
    out
}

/// Distance equations `λi² + λj² + b_ij λi λj = a_ij` and the data to rebuild the pose.
struct Problem {
    y: [Vector3<f64>; 3],
    x: [Point3<f64>; 3],
    a12: f64,
    a13: f64,
    a23: f64,
    b12: f64,
    b13: f64,
    b23: f64,
}

impl Problem {
    fn new(bearings: &[Vector3<f64>; 3], points: &[Point3<f64>; 3]) -> Option<Self> {
        let y = [
            bearings[0].try_normalize(1e-300)?,
            bearings[1].try_normalize(1e-300)?,
            bearings[2].try_normalize(1e-300)?,
        ];
        let d12 = points[0] - points[1];
        let d13 = points[0] - points[2];
        let area = d12.cross(&d13).norm();
        let scale = d12.norm_squared().max(d13.norm_squared());
        if area.is_nan() || area <= 1e-10 * scale {
            return None;
        }
        Some(Self {
            y,
            x: *points,
            a12: d12.norm_squared(),
            a13: d13.norm_squared(),
            a23: (points[1] - points[2]).norm_squared(),
            b12: -2.0 * y[0].dot(&y[1]),
            b13: -2.0 * y[0].dot(&y[2]),
            b23: -2.0 * y[1].dot(&y[2]),
        })
    }

    /// Quadratic forms of the three distance equations: `Λᵀ M_ij Λ = a_ij`.
    fn forms(&self) -> (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
        let (h12, h13, h23) = (0.5 * self.b12, 0.5 * self.b13, 0.5 * self.b23);
        let m12 = Matrix3::new(1.0, h12, 0.0, h12, 1.0, 0.0, 0.0, 0.0, 0.0);
        let m13 = Matrix3::new(1.0, 0.0, h13, 0.0, 0.0, 0.0, h13, 0.0, 1.0);
        let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, h23, 0.0, h23, 1.0);
        (m12, m13, m23)
    }

    /// All positive depth triples solving the three equations.
    fn depths(&self) -> Vec<Vector3<f64>> {
        let (m12, m13, m23) = self.forms();
        // Homogeneous conics: both vanish on every solution direction.
        let d1 = self.a23 * m12 - self.a12 * m23;
        let d2 = self.a23 * m13 - self.a13 * m23;
        let mut out: Vec<Vector3<f64>> = Vec::with_capacity(4);
        let Some((e1, e2, e3, s)) = line_pair(&d1, &d2) else {
            return out;
        };
        for sign in [1.0, -1.0] {
            let normal = e1 - sign * s * e2;
            let Some(w) = normal.cross(&e3).try_normalize(1e-300) else {
                continue;
            };
            for dir in line_conic_intersections(&d2, &e3, &w) {
                if let Some(l) = self.scale_depths(&dir, &m23)
                    && !out.iter().any(|o| (o - l).norm() <= 1e-9 * l.norm())
                {
                    out.push(l);
                }
            }
        }
        out
    }

    /// Scales a solution direction onto the equations and polishes it; `None` when the
    /// depths are not all positive.
    fn scale_depths(&self, dir: &Vector3<f64>, m23: &Matrix3<f64>) -> Option<Vector3<f64>> {
        let q = dir.dot(&(m23 * dir));
        if q.is_nan() || q <= 0.0 {
            return None;
        }
        let mut l = dir * (self.a23 / q).sqrt();
        if l.sum() < 0.0 {
            l = -l;
        }
        if l.iter().any(|&v| v <= 0.0) {
            return None;
        }
        self.refine(&mut l);
        l.iter().all(|&v| v > 0.0).then_some(l)
    }

    /// Gauss-Newton on the three distance equations (converges in one or two steps from
    /// the closed-form depths; it only removes rounding).
    fn refine(&self, l: &mut Vector3<f64>) {
        for _ in 0..3 {
            let (l1, l2, l3) = (l.x, l.y, l.z);
            let r = Vector3::new(
                l1 * l1 + l2 * l2 + self.b12 * l1 * l2 - self.a12,
                l1 * l1 + l3 * l3 + self.b13 * l1 * l3 - self.a13,
                l2 * l2 + l3 * l3 + self.b23 * l2 * l3 - self.a23,
            );
            if r.amax() < 1e-15 * self.a12.max(self.a13).max(self.a23) {
                return;
            }
            let j = Matrix3::new(
                2.0 * l1 + self.b12 * l2,
                2.0 * l2 + self.b12 * l1,
                0.0,
                2.0 * l1 + self.b13 * l3,
                0.0,
                2.0 * l3 + self.b13 * l1,
                0.0,
                2.0 * l2 + self.b23 * l3,
                2.0 * l3 + self.b23 * l2,
            );
            let Some(step) = j.lu().solve(&r) else {
                return;
            };
            let next = *l - step;
            if !next.iter().all(|v| v.is_finite()) {
                return;
            }
            *l = next;
        }
    }

    /// Rotation and translation from the three scaled rays (`R·[d12 d13 d12×d13] =
    /// [e12 e13 e12×e13]` with `e_ij = λi yi − λj yj`).
    fn pose(&self, l: &Vector3<f64>) -> Option<Isometry3<f64>> {
        let c = [self.y[0] * l.x, self.y[1] * l.y, self.y[2] * l.z];
        let (e12, e13) = (c[0] - c[1], c[0] - c[2]);
        let (d12, d13) = (self.x[0] - self.x[1], self.x[0] - self.x[2]);
        let ym = Matrix3::from_columns(&[e12, e13, e12.cross(&e13)]);
        let xm = Matrix3::from_columns(&[d12, d13, d12.cross(&d13)]);
        let r = ym * xm.try_inverse()?;
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let rotation = UnitQuaternion::new_normalize(q.into_inner());
        let t = c[0] - rotation * self.x[0].coords;
        t.iter()
            .all(|v| v.is_finite())
            .then(|| Isometry3::from_parts(Translation3::from(t), rotation))
    }
}

/// `(e1, e2, e3, s)` of [`line_pair`].
type LinePair = (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64);

/// `(σ1, e1, σ2, e2, e3)` of [`eigen_rank2`].
type Rank2Eigen = (f64, Vector3<f64>, f64, Vector3<f64>, Vector3<f64>);

/// A degenerate member `D0 = D1 + γ D2` of the pencil that splits into two real lines
/// through the point `e3`: `D0 = σ1 e1e1ᵀ + σ2 e2e2ᵀ`, lines `(e1 ∓ s e2)·Λ = 0` with
/// `s = √(−σ2/σ1)`. Among the cubic's real roots, the best-separated line pair is used.
fn line_pair(d1: &Matrix3<f64>, d2: &Matrix3<f64>) -> Option<LinePair> {
    let coeffs = pencil_determinant(d1, d2);
    let mut best: Option<(f64, LinePair)> = None;
    for gamma in real_cubic_roots(coeffs) {
        let d0 = d1 + gamma * d2;
        let Some((s1, e1, s2, e2, e3)) = eigen_rank2(&d0) else {
            continue;
        };
        let ratio = -s2 / s1;
        if ratio >= 0.0 && best.as_ref().is_none_or(|(r, _)| ratio > *r) {
            best = Some((ratio, (e1, e2, e3, ratio.sqrt())));
        }
    }
    best.map(|(_, v)| v)
}

/// Coefficients `[c3, c2, c1, c0]` of `det(A + γB)`.
fn pencil_determinant(a: &Matrix3<f64>, b: &Matrix3<f64>) -> [f64; 4] {
    let det_cols = |c0: Vector3<f64>, c1: Vector3<f64>, c2: Vector3<f64>| c0.dot(&c1.cross(&c2));
    let (a0, a1, a2) = (a.column(0).into(), a.column(1).into(), a.column(2).into());
    let (b0, b1, b2) = (b.column(0).into(), b.column(1).into(), b.column(2).into());
    [
        det_cols(b0, b1, b2),
        det_cols(a0, b1, b2) + det_cols(b0, a1, b2) + det_cols(b0, b1, a2),
        det_cols(b0, a1, a2) + det_cols(a0, b1, a2) + det_cols(a0, a1, b2),
        det_cols(a0, a1, a2),
    ]
}

/// Real roots of `c3 γ³ + c2 γ² + c1 γ + c0`, polished by Newton steps.
fn real_cubic_roots([c3, c2, c1, c0]: [f64; 4]) -> Vec<f64> {
    let scale = c3.abs().max(c2.abs()).max(c1.abs()).max(c0.abs());
    if scale == 0.0 {
        return Vec::new();
    }
    let roots = if c3.abs() < 1e-12 * scale {
        quadratic_roots(c2, c1, c0)
    } else {
        monic_cubic_roots(c2 / c3, c1 / c3, c0 / c3)
    };
    let f = |g: f64| ((c3 * g + c2) * g + c1) * g + c0;
    let df = |g: f64| (3.0 * c3 * g + 2.0 * c2) * g + c1;
    roots
        .into_iter()
        .map(|mut g| {
            for _ in 0..2 {
                let d = df(g);
                if d != 0.0 {
                    g -= f(g) / d;
                }
            }
            g
        })
        .filter(|g| g.is_finite())
        .collect()
}

/// Real roots of `a x² + b x + c` (stable form).
fn quadratic_roots(a: f64, b: f64, c: f64) -> Vec<f64> {
    if a == 0.0 {
        return if b == 0.0 { Vec::new() } else { vec![-c / b] };
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return Vec::new();
    }
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    if q == 0.0 {
        return vec![0.0];
    }
    vec![q / a, c / q]
}

/// Real roots of `x³ + a x² + b x + c` (trigonometric / Cardano).
fn monic_cubic_roots(a: f64, b: f64, c: f64) -> Vec<f64> {
    let q = (a * a - 3.0 * b) / 9.0;
    let r = (2.0 * a * a * a - 9.0 * a * b + 27.0 * c) / 54.0;
    let shift = a / 3.0;
    if r * r < q * q * q {
        let theta = (r / (q * q * q).sqrt()).clamp(-1.0, 1.0).acos();
        let m = -2.0 * q.sqrt();
        (0..3)
            .map(|k| m * ((theta + std::f64::consts::TAU * f64::from(k)) / 3.0).cos() - shift)
            .collect()
    } else {
        let big_a = -r.signum() * (r.abs() + (r * r - q * q * q).sqrt()).cbrt();
        let big_b = if big_a == 0.0 { 0.0 } else { q / big_a };
        vec![big_a + big_b - shift]
    }
}

/// Eigen-decomposition of a symmetric rank-2 matrix: the two non-zero eigenvalues
/// (`|σ1| ≥ |σ2|`) with unit eigenvectors, and the unit null vector.
fn eigen_rank2(m: &Matrix3<f64>) -> Option<Rank2Eigen> {
    let trace = m.trace();
    let minors = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)] + m[(0, 0)] * m[(2, 2)]
        - m[(0, 2)] * m[(2, 0)]
        + m[(1, 1)] * m[(2, 2)]
        - m[(1, 2)] * m[(2, 1)];
    let mut ev = quadratic_roots(1.0, -trace, minors);
    if ev.len() != 2 {
        // A symmetric matrix has real eigenvalues; a negative discriminant is rounding.
        ev = vec![0.5 * trace, 0.5 * trace];
    }
    let (mut s1, mut s2) = (ev[0], ev[1]);
    if s1.abs() < s2.abs() {
        std::mem::swap(&mut s1, &mut s2);
    }
    if s1 == 0.0 {
        return None;
    }
    let e3 = null_vector(m)?;
    let e1 = null_vector(&(m - Matrix3::identity() * s1))?;
    let e2 = e3.cross(&e1);
    Some((s1, e1, s2, e2, e3))
}

/// Unit vector spanning the (assumed one-dimensional) null space of `m`: the largest
/// cross product of two of its rows.
fn null_vector(m: &Matrix3<f64>) -> Option<Vector3<f64>> {
    let rows: [Vector3<f64>; 3] = [
        m.row(0).transpose(),
        m.row(1).transpose(),
        m.row(2).transpose(),
    ];
    [
        rows[0].cross(&rows[1]),
        rows[0].cross(&rows[2]),
        rows[1].cross(&rows[2]),
    ]
    .into_iter()
    .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))
    .and_then(|v| v.try_normalize(1e-300))
}

/// Directions `α u + β w` on the line spanned by `u`, `w` where the conic `d` vanishes.
fn line_conic_intersections(
    d: &Matrix3<f64>,
    u: &Vector3<f64>,
    w: &Vector3<f64>,
) -> Vec<Vector3<f64>> {
    let a = u.dot(&(d * u));
    let b = u.dot(&(d * w));
    let c = w.dot(&(d * w));
    // a α² + 2b αβ + c β² = 0
    if a.abs() >= c.abs() {
        quadratic_roots(a, 2.0 * b, c)
            .into_iter()
            .map(|t| u * t + w)
            .collect()
    } else {
        quadratic_roots(c, 2.0 * b, a)
            .into_iter()
            .map(|t| u + w * t)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_pose(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let angle = rng.random_range(0.0..std::f64::consts::PI);
        let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * angle);
        let t = Vector3::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
        );
        Isometry3::from_parts(Translation3::from(t), rot)
    }

    /// A random camera_from_world pose and three points in front of the camera within a
    /// 120° cone.
    fn random_case(rng: &mut ChaCha8Rng) -> (Isometry3<f64>, [Vector3<f64>; 3], [Point3<f64>; 3]) {
        let cam_from_world = random_pose(rng);
        let mut bearings = [Vector3::zeros(); 3];
        let mut points = [Point3::origin(); 3];
        for i in 0..3 {
            let p_cam = Point3::new(
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.0..1.0),
                1.0,
            ) * rng.random_range(0.5..10.0);
            bearings[i] = p_cam.coords.normalize();
            points[i] = cam_from_world.inverse() * p_cam;
        }
        (cam_from_world, bearings, points)
    }

    fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        let d = a * b.inverse();
        d.translation.vector.norm() + d.rotation.angle()
    }

    #[test]
    fn recovers_true_pose_and_every_solution_reprojects() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cases = 20_000;
        let mut found = 0;
        let mut worst = 0.0f64;
        for _ in 0..cases {
            let (truth, bearings, points) = random_case(&mut rng);
            let sols = solve(&bearings, &points);
            assert!(sols.len() <= 4);
            let err = sols
                .iter()
                .map(|s| pose_error(s, &truth))
                .fold(f64::INFINITY, f64::min);
            if err < 1e-6 {
                found += 1;
                worst = worst.max(err);
            }
            for s in &sols {
                for (b, p) in bearings.iter().zip(&points) {
                    let pc = s * p;
                    assert!(pc.coords.dot(b) > 0.0, "point behind the camera");
                    let angle = pc.coords.normalize().cross(b).norm();
                    assert!(angle < 1e-7, "solution does not reproject: {angle}");
                }
                let r = s.rotation.to_rotation_matrix();
                assert!((r.matrix().transpose() * r.matrix() - Matrix3::identity()).amax() < 1e-9);
            }
        }
        println!("true pose within 1e-6 in {found}/{cases} cases, worst such error {worst:.2e}");
        assert_eq!(found, cases, "true pose missed");
    }

    /// Independent count: for λ1 on (0, λmax] solve the first two equations for λ2 and λ3
    /// (two branches each) and count sign changes of the third equation's residual.
    fn brute_force_count(bearings: &[Vector3<f64>; 3], points: &[Point3<f64>; 3]) -> usize {
        let c12 = bearings[0].dot(&bearings[1]);
        let c13 = bearings[0].dot(&bearings[2]);
        let c23 = bearings[1].dot(&bearings[2]);
        let a12 = (points[0] - points[1]).norm_squared();
        let a13 = (points[0] - points[2]).norm_squared();
        let a23 = (points[1] - points[2]).norm_squared();
        let lmax = (a12 / (1.0 - c12 * c12))
            .sqrt()
            .min((a13 / (1.0 - c13 * c13)).sqrt());
        let steps = 100_000;
        let mut count = 0;
        for s2 in [-1.0, 1.0] {
            for s3 in [-1.0, 1.0] {
                let eval = |k: usize| {
                    // Denser near λmax where the square roots vary fastest.
                    let theta = std::f64::consts::FRAC_PI_2 * k as f64 / steps as f64;
                    let l1 = lmax * theta.sin();
                    let l2 = c12 * l1 + s2 * (a12 - l1 * l1 * (1.0 - c12 * c12)).max(0.0).sqrt();
                    let l3 = c13 * l1 + s3 * (a13 - l1 * l1 * (1.0 - c13 * c13)).max(0.0).sqrt();
                    let f = l2 * l2 + l3 * l3 - 2.0 * c23 * l2 * l3 - a23;
                    (f, l2 > 0.0 && l3 > 0.0)
                };
                let mut prev = eval(1);
                for k in 2..=steps {
                    let cur = eval(k);
                    if prev.0.signum() != cur.0.signum() && prev.1 && cur.1 {
                        count += 1;
                    }
                    prev = cur;
                }
            }
        }
        count
    }

    #[test]
    fn solution_count_matches_brute_force_root_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let cases = 300;
        let mut mismatches = 0;
        let mut histogram = [0usize; 5];
        for _ in 0..cases {
            let (_, bearings, points) = random_case(&mut rng);
            let n = solve(&bearings, &points).len();
            histogram[n] += 1;
            let bf = brute_force_count(&bearings, &points);
            if n != bf {
                mismatches += 1;
                println!("count mismatch: solver {n}, brute force {bf}");
            }
        }
        println!("solution-count histogram {histogram:?}, mismatches {mismatches}");
        assert!(
            histogram[4] + histogram[3] > 0,
            "multi-solution cases occur"
        );
        // One draw in a few hundred may sit on a tangency the sampling cannot resolve.
        assert!(mismatches <= 1, "{mismatches} of {cases} counts differ");
    }

    #[test]
    fn degenerate_inputs_give_no_solution() {
        let b = [
            Vector3::z(),
            Vector3::new(0.1, 0.0, 1.0),
            Vector3::new(0.0, 0.1, 1.0),
        ];
        let collinear = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
        ];
        assert!(solve(&b, &collinear).is_empty());
        let zero = [Vector3::zeros(), b[1], b[2]];
        let pts = [
            Point3::origin(),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        assert!(solve(&zero, &pts).is_empty());
    }
}
