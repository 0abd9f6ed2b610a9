//! Bundle Adjustment in the Large (BAL) files: reader, writer and a one-call solve.
//!
//! Format: `cameras points observations`, then `camera point x y` per observation, then
//! 9 numbers per camera (Rodrigues rotation, translation, f, k1, k2), then 3 per point.
//! Each camera is a `camera_from_world` pose with a [`BalCamera`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use thiserror::Error;

use crate::problem::{PointId, PoseId, Problem, ProblemError};
use crate::projection::BalCamera;
use crate::solver::{SolverOptions, Summary};

/// Why a BAL file could not be used.
#[derive(Debug, Error)]
pub enum BalError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("line {line}: {message}")]
    Parse { line: usize, message: String },
    #[error("end of file after line {line}: expected {expected}")]
    Truncated { line: usize, expected: String },
    #[error("invalid problem: {0}")]
    Problem(#[from] ProblemError),
}

/// One observation: camera index, point index and pixel (origin at the image centre, y up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BalObservation {
    pub camera: usize,
    pub point: usize,
    pub pixel: Point2<f64>,
}

/// A BAL problem as stored in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct BalProblem {
    /// `camera_from_world` and intrinsics of each camera.
    pub cameras: Vec<(Isometry3<f64>, BalCamera)>,
    pub points: Vec<Point3<f64>>,
    pub observations: Vec<BalObservation>,
}

/// Seeded Gaussian noise for a perturbed copy of a problem: rotations turn about the
/// camera centre, which then moves by the translation noise; points move in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perturbation {
    pub rotation_sigma_deg: f64,
    pub translation_sigma_m: f64,
    pub point_sigma_m: f64,
    pub seed: u64,
}

/// Seeded bounded noise for a hard start: each camera turns about its centre by an angle
/// drawn uniformly in `[0, max_rotation_deg]` about a uniformly random axis, then its
/// centre and every point move by a length drawn uniformly in `[0, max_*_m]` in a
/// uniformly random direction. Bounds, unlike Gaussian sigmas, say exactly how far from
/// the optimum a start may be, which is what "converges from any start up to ..." needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundedPerturbation {
    pub max_rotation_deg: f64,
    pub max_translation_m: f64,
    pub max_point_m: f64,
    pub seed: u64,
}

/// Reads a BAL file.
pub fn read(path: &Path) -> Result<BalProblem, BalError> {
    let text = std::fs::read_to_string(path).map_err(|source| BalError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text)
}

/// Reads `path`, adjusts it with `options` and returns the summary: the map-server's
/// `bundle-adjust` subcommand.
pub fn adjust_file(path: &Path, options: &SolverOptions) -> Result<Summary, BalError> {
    let bal = read(path)?;
    let mut problem = bal.to_problem()?;
    Ok(problem.solve(options))
}

/// Token cursor that remembers the line of every token, for errors a user can act on.
struct Tokens<'a> {
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    current: std::str::SplitWhitespace<'a>,
    line: usize,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str) -> Self {
        Self {
            lines: text.lines().enumerate(),
            current: "".split_whitespace(),
            line: 0,
        }
    }

    fn next_token(&mut self, expected: &str) -> Result<&'a str, BalError> {
        loop {
            if let Some(t) = self.current.next() {
                return Ok(t);
            }
            let Some((i, l)) = self.lines.next() else {
                return Err(BalError::Truncated {
                    line: self.line,
                    expected: expected.to_string(),
                });
            };
            self.line = i + 1;
            self.current = l.split_whitespace();
        }
    }

    fn index(&mut self, what: &str, bound: usize) -> Result<usize, BalError> {
        let t = self.next_token(what)?;
        let v: usize = t
            .parse()
            .map_err(|_| self.error(format!("expected {what}, found '{t}'")))?;
        if v >= bound {
            return Err(self.error(format!("{what} {v} out of range (0..{bound})")));
        }
        Ok(v)
    }

    fn count(&mut self, what: &str) -> Result<usize, BalError> {
        self.index(what, usize::MAX)
    }

    fn number(&mut self, what: &str) -> Result<f64, BalError> {
        let t = self.next_token(what)?;
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.error(format!("expected {what} (a finite number), found '{t}'"))),
        }
    }

    fn error(&self, message: String) -> BalError {
        BalError::Parse {
            line: self.line,
            message,
        }
    }
}

/// Parses BAL text.
pub fn parse(text: &str) -> Result<BalProblem, BalError> {
    let mut tok = Tokens::new(text);
    let n_cameras = tok.count("number of cameras")?;
    let n_points = tok.count("number of points")?;
    let n_obs = tok.count("number of observations")?;
    let mut observations = Vec::with_capacity(n_obs.min(1 << 24));
    for _ in 0..n_obs {
        let camera = tok.index("camera index", n_cameras)?;
        let point = tok.index("point index", n_points)?;
        let x = tok.number("observation x")?;
        let y = tok.number("observation y")?;
        observations.push(BalObservation {
            camera,
            point,
            pixel: Point2::new(x, y),
        });
    }
    let mut cameras = Vec::with_capacity(n_cameras.min(1 << 20));
    for _ in 0..n_cameras {
        let mut v = [0.0; 9];
        for (i, x) in v.iter_mut().enumerate() {
            *x = tok.number(&format!("camera parameter {}", i + 1))?;
        }
        let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(v[0], v[1], v[2]));
        let pose = Isometry3::from_parts(Translation3::new(v[3], v[4], v[5]), rotation);
        cameras.push((
            pose,
            BalCamera {
                focal_px: v[6],
                k1: v[7],
                k2: v[8],
            },
        ));
    }
    let mut points = Vec::with_capacity(n_points.min(1 << 24));
    for _ in 0..n_points {
        let x = tok.number("point x")?;
        let y = tok.number("point y")?;
        let z = tok.number("point z")?;
        points.push(Point3::new(x, y, z));
    }
    if let Ok(extra) = tok.next_token("") {
        return Err(tok.error(format!("unexpected trailing data '{extra}'")));
    }
    Ok(BalProblem {
        cameras,
        points,
        observations,
    })
}

impl BalProblem {
    /// The solver's problem: every camera free with its own intrinsics, unit pixel sigma.
    pub fn to_problem(&self) -> Result<Problem<BalCamera>, BalError> {
        let default = self.cameras.first().map_or(
            BalCamera {
                focal_px: 1.0,
                k1: 0.0,
                k2: 0.0,
            },
            |c| c.1,
        );
        let mut problem = Problem::new(default);
        for (pose, camera) in &self.cameras {
            problem.add_pose_with_camera(*pose, *camera, false);
        }
        for p in &self.points {
            problem.add_point(*p);
        }
        for o in &self.observations {
            problem.add_observation(PoseId(o.camera), PointId(o.point), o.pixel, 1.0)?;
        }
        Ok(problem)
    }

    /// Takes the optimized cameras and points of a solved [`Self::to_problem`].
    pub fn update_from(&mut self, problem: &Problem<BalCamera>) {
        for (i, cam) in self.cameras.iter_mut().enumerate() {
            if let (Some(pose), Some(camera)) = (problem.pose(PoseId(i)), problem.camera(PoseId(i)))
            {
                *cam = (pose, *camera);
            }
        }
        for (i, p) in self.points.iter_mut().enumerate() {
            if let Some(q) = problem.point(PointId(i)) {
                *p = q;
            }
        }
    }

    /// Adds seeded Gaussian noise to cameras and points (see [`Perturbation`]).
    pub fn perturb(&mut self, perturbation: &Perturbation) {
        let mut rng = ChaCha8Rng::seed_from_u64(perturbation.seed);
        let rot = perturbation.rotation_sigma_deg.to_radians();
        let trans = perturbation.translation_sigma_m;
        let pt = perturbation.point_sigma_m;
        let mut draw = |sigma: &f64| {
            let v: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(&mut rng));
            Vector3::from(v) * *sigma
        };
        for (pose, _) in &mut self.cameras {
            let centre = pose.inverse_transform_point(&Point3::origin());
            let rotation = UnitQuaternion::from_scaled_axis(draw(&rot)) * pose.rotation;
            let centre = centre + draw(&trans);
            let t = -(rotation * centre.coords);
            *pose = Isometry3::from_parts(Translation3::from(t), rotation);
        }
        for p in &mut self.points {
            *p += draw(&pt);
        }
    }

    /// Adds seeded bounded noise to cameras and points (see [`BoundedPerturbation`]).
    /// The same seed gives the same problem on every machine (ChaCha8).
    pub fn perturb_bounded(&mut self, perturbation: &BoundedPerturbation) {
        let mut rng = ChaCha8Rng::seed_from_u64(perturbation.seed);
        let rot = perturbation.max_rotation_deg.to_radians();
        let mut draw = |max: f64| {
            let v: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(&mut rng));
            let length = max * rng.random::<f64>();
            // A standard normal vector points in a uniformly random direction.
            Vector3::from(v)
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::x)
                * length
        };
        for (pose, _) in &mut self.cameras {
            let centre = pose.inverse_transform_point(&Point3::origin());
            let rotation = UnitQuaternion::from_scaled_axis(draw(rot)) * pose.rotation;
            let centre = centre + draw(perturbation.max_translation_m);
            let t = -(rotation * centre.coords);
            *pose = Isometry3::from_parts(Translation3::from(t), rotation);
        }
        for p in &mut self.points {
            *p += draw(perturbation.max_point_m);
        }
    }

    /// The problem in BAL text.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{} {} {}",
            self.cameras.len(),
            self.points.len(),
            self.observations.len()
        );
        for o in &self.observations {
            let _ = writeln!(
                s,
                "{} {} {:.10e} {:.10e}",
                o.camera, o.point, o.pixel.x, o.pixel.y
            );
        }
        for (pose, cam) in &self.cameras {
            let r = pose.rotation.scaled_axis();
            let t = pose.translation.vector;
            for v in [r.x, r.y, r.z, t.x, t.y, t.z, cam.focal_px, cam.k1, cam.k2] {
                let _ = writeln!(s, "{v:.16e}");
            }
        }
        for p in &self.points {
            let _ = writeln!(s, "{:.16e}\n{:.16e}\n{:.16e}", p.x, p.y, p.z);
        }
        s
    }

    /// Writes the problem as a BAL file (e.g. a perturbed copy for a peer solver).
    pub fn write(&self, path: &Path) -> Result<(), BalError> {
        std::fs::write(path, self.to_text()).map_err(|source| BalError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TINY: &str = "2 2 3\n0 0 1.5 -2.0\n1 0 3.0 1.0\n1 1 -1.0 0.5\n\
        0.01\n0.02\n0.03\n0.1\n0.2\n0.3\n500\n-0.1\n0.01\n\
        0\n0\n0\n1\n0\n0\n400\n0\n0\n\
        0.5 0.2 -5\n-0.3 0.1 -6\n";

    fn parse_error_line(text: &str) -> usize {
        match parse(text) {
            Err(BalError::Parse { line, .. }) | Err(BalError::Truncated { line, .. }) => line,
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn parses_and_round_trips() {
        let bal = parse(TINY).expect("valid");
        assert_eq!(bal.cameras.len(), 2);
        assert_eq!(
            bal.observations[2],
            BalObservation {
                camera: 1,
                point: 1,
                pixel: Point2::new(-1.0, 0.5)
            }
        );
        assert_eq!(
            bal.cameras[0].1,
            BalCamera {
                focal_px: 500.0,
                k1: -0.1,
                k2: 0.01
            }
        );
        assert!((bal.cameras[0].0.translation.vector - Vector3::new(0.1, 0.2, 0.3)).norm() < 1e-15);
        let again = parse(&bal.to_text()).expect("round trip");
        assert!(
            (again.cameras[0].0.rotation.scaled_axis() - Vector3::new(0.01, 0.02, 0.03)).norm()
                < 1e-14
        );
        assert_eq!(again.points, bal.points);
        assert_eq!(again.observations, bal.observations);
    }

    #[test]
    fn errors_name_the_line() {
        assert_eq!(
            parse_error_line(&TINY.replace("1 0 3.0 1.0", "1 0 abc 1.0")),
            3
        );
        assert_eq!(parse_error_line(&TINY.replace("1 1 -1.0", "7 1 -1.0")), 4);
        assert_eq!(parse_error_line(&TINY.replace("400", "nan")), 20);
        assert_eq!(parse_error_line("2 2 3\n0 0 1.5 -2.0\n"), 2);
        assert_eq!(parse_error_line(&format!("{TINY}42\n")), 25);
        assert!(matches!(
            read(Path::new("/nonexistent.bal")),
            Err(BalError::Io { .. })
        ));
    }

    #[test]
    fn projection_matches_the_format_definition() {
        let data = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/data/ba/dubrovnik-3-7-pre.txt"
        );
        let bal = read(Path::new(data)).expect("shared data present");
        let problem = bal.to_problem().expect("valid");
        // P = R X + t, p = -P.xy / P.z, pixel = f (1 + k1 |p|^2 + k2 |p|^4) p, by hand.
        for (o, err) in bal
            .observations
            .iter()
            .zip(problem.reprojection_errors_px())
        {
            let (pose, cam) = &bal.cameras[o.camera];
            let r = pose.rotation.to_rotation_matrix();
            let p = r * bal.points[o.point].coords + pose.translation.vector;
            let x = -p.xy() / p.z;
            let n = x.norm_squared();
            let px = cam.focal_px * (1.0 + cam.k1 * n + cam.k2 * n * n) * x;
            let expected = (px - o.pixel.coords).norm();
            assert!((err.expect("projects") - expected).abs() < 1e-9);
        }
    }
}
