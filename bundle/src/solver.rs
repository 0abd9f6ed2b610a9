//! Levenberg-Marquardt with the Schur complement on the points, embedded point
//! iterations and geodesic acceleration.
//!
//! Each iteration linearizes every residual once (analytic Jacobians, IRLS weights for
//! the robust loss), eliminates the 3x3 point blocks, factorizes the reduced camera
//! system (skyline Cholesky in keyframe order: banded for a trajectory, dense at worst)
//! and back-substitutes the points. The trust region follows Ceres' LM: damping
//! `lambda * diag(J^T J)` with the diagonal clamped to `[1e-6, 1e32]`, the radius (here
//! `1 / lambda`) scaled by `max(1/3, 1 - (2 rho - 1)^3)` on success and halved, then
//! quartered, ... on failure.
//!
//! After the step every point is re-solved on its own with the cameras held (a few
//! damped Gauss-Newton steps of its 3x3 problem; Ceres calls these inner iterations).
//! Far from the optimum the linear model of a point's response to a camera step is poor:
//! the joint step moves points along tangents of their (curved) valleys, and some fly off
//! or cross behind a camera into a spurious basin. Re-solving the points makes the
//! iteration behave like variable projection, which converges from much farther away,
//! for about one more residual pass per iteration. The gain ratio then credits the step
//! with the model decrease plus what the point iterations gained, as Ceres does.
//!
//! Down the long curved valleys a bundle adjustment ends in (per-camera focal lengths
//! against point depths, far points) Gauss-Newton steps follow the tangent and the gain
//! ratio stays near 0.6 for tens of iterations. Each step is therefore bent along the
//! residuals' curvature (geodesic acceleration, Transtrum and Sethna 2012): one more
//! residual pass and a solve on the step's own factorization, which halves the
//! iterations to a given cost from KITTI's hard starts.
//!
//! Linearization, the Schur complement, evaluation and the point iterations run over
//! contiguous point ranges on [`SolverOptions::threads`] threads; the factorization of
//! the (small) reduced camera system stays on one.

use std::ops::{AddAssign, Range};
use std::time::Instant;

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, SMatrix, SVector, Vector2, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use tracing::debug;

use crate::geometry::{adjoint, retract, rotation_matrix, skew, so3_left_jacobian_inv};
use crate::loss::RobustLoss;
use crate::parallel::{balanced_ranges, run_each, split_at_ends};
use crate::problem::{InverseDepthResidual, PosePrior, Problem, RelativePrior};
use crate::projection::Projection;
use crate::schur::{CB, CamMat, CamPt, CamVec, Normal, Reduced};

const MIN_DIAGONAL: f64 = 1e-6;
const MAX_DIAGONAL: f64 = 1e32;
const MAX_LAMBDA: f64 = 1e16;
/// Fewer observations than this per thread are not worth a thread.
const MIN_OBSERVATIONS_PER_THREAD: usize = 4096;
/// A point iteration that lowers the point's cost by less than this fraction ends them.
const POINT_FUNCTION_TOLERANCE: f64 = 1e-6;
/// Finite-difference step (a fraction of the LM step) of the geodesic acceleration, and
/// the largest `2 |a| / |v|` it is used at (Transtrum and Sethna's 0.1 and 0.75).
const GEODESIC_PROBE: f64 = 0.1;
const GEODESIC_MAX_RATIO: f64 = 0.75;

/// Stopping rules, the robust loss and the work split; the LM defaults are Ceres'.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SolverOptions {
    pub max_iterations: usize,
    pub loss: RobustLoss,
    /// Loss of the stereo inverse-depth residuals. A wrong disparity lands tens of sigmas
    /// off and mostly on the near side, so under a convex loss the few mismatches pull
    /// every depth, and with them the map's scale, one way (0.1 to 0.25 % with Huber).
    pub depth_loss: RobustLoss,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub function_tolerance: f64,
    /// Stop when the largest gradient entry falls below this.
    pub gradient_tolerance: f64,
    /// Stop when the step is this small relative to the parameters.
    pub parameter_tolerance: f64,
    /// Initial damping (Ceres: the inverse of its initial trust-region radius).
    pub initial_lambda: f64,
    /// Stop as soon as the plain RMS reprojection error reaches this (benchmarks).
    pub stop_at_rms_px: Option<f64>,
    /// Stop as soon as the cost reaches this (benchmarks: time to a peer's final cost).
    pub stop_at_cost: Option<f64>,
    /// Gauss-Newton iterations of each point on its own after every step, cameras held
    /// (0: none, plain LM).
    pub point_iterations: usize,
    /// Bend each step along the residuals' curvature (geodesic acceleration): one more
    /// residual pass and back-substitution per iteration, far fewer iterations down the
    /// long curved valleys a bundle adjustment ends in (KITTI's per-camera focal
    /// lengths and far points).
    pub geodesic_acceleration: bool,
    /// Threads for linearization, the Schur complement, evaluation and the point
    /// iterations (1: all on the calling thread). Results differ between thread counts
    /// only by the order of floating-point sums.
    pub threads: usize,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            loss: RobustLoss::None,
            depth_loss: RobustLoss::Cauchy { scale: 2.0 },
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            initial_lambda: 1e-4,
            stop_at_rms_px: None,
            stop_at_cost: None,
            point_iterations: 5,
            geodesic_acceleration: true,
            threads: 1,
        }
    }
}

/// Why the solver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Termination {
    FunctionTolerance,
    GradientTolerance,
    ParameterTolerance,
    TargetRms,
    TargetCost,
    MaxIterations,
    /// The damping grew without finding a step that lowers the cost.
    NoProgress,
    /// Nothing to optimize.
    Empty,
}

/// Outcome of a solve. RMS values are the plain (non-robust) reprojection errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub initial_rms_px: f64,
    pub final_rms_px: f64,
    /// `0.5 * sum rho(|r / sigma|^2)` plus the prior terms.
    pub initial_cost: f64,
    pub final_cost: f64,
    /// LM iterations, successful and rejected.
    pub iterations: usize,
    pub successful_steps: usize,
    pub seconds: f64,
    pub converged: bool,
    pub termination: Termination,
}

impl<C: Projection + Send + Sync> Problem<C> {
    /// Optimizes the free poses, their intrinsics (if the model has any) and the points.
    pub fn solve(&mut self, options: &SolverOptions) -> Summary {
        let start = Instant::now();
        let mut solver = Solver::new(self, options);
        let mut summary = solver.run();
        let state = solver.state;
        state.write_back(self);
        summary.seconds = start.elapsed().as_secs_f64();
        summary
    }
}

/// Parameters being optimized.
#[derive(Clone)]
struct State<C> {
    poses: Vec<Isometry3<f64>>,
    cameras: Vec<C>,
    points: Vec<Point3<f64>>,
}

impl<C: Projection> State<C> {
    fn write_back(self, problem: &mut Problem<C>) {
        for (block, (pose, camera)) in problem
            .poses
            .iter_mut()
            .zip(self.poses.into_iter().zip(self.cameras))
        {
            block.camera_from_world = pose;
            block.camera = camera;
        }
        problem.points = self.points;
    }
}

/// Cost and plain pixel error of a state.
#[derive(Debug, Clone, Copy, Default)]
struct Evaluation {
    cost: f64,
    squared_px: f64,
    valid: usize,
    invalid: usize,
}

impl Evaluation {
    fn rms(&self) -> f64 {
        if self.valid == 0 {
            0.0
        } else {
            (self.squared_px / self.valid as f64).sqrt()
        }
    }
}

impl AddAssign for Evaluation {
    fn add_assign(&mut self, other: Self) {
        self.cost += other.cost;
        self.squared_px += other.squared_px;
        self.valid += other.valid;
        self.invalid += other.invalid;
    }
}

/// The normal equations at one state, kept while the damping changes.
struct Linearization {
    eval: Evaluation,
    /// Camera diagonal blocks, lower triangles only.
    u: Vec<CamMat>,
    gc: Vec<CamVec>,
    v: Vec<Matrix3<f64>>,
    gp: Vec<Vector3<f64>>,
    /// Camera-point blocks in point-major order (see [`Solver::point_obs`]).
    w: Vec<CamPt>,
    /// Prior cross blocks (row slot > column slot), by prior.
    cross: Vec<Option<CamMat>>,
}

/// The camera-side sums of one point range.
struct CameraSums {
    eval: Evaluation,
    u: Vec<CamMat>,
    gc: Vec<CamVec>,
}

/// One point's cost, normal equations and plain squared pixel error at a position.
struct PointNormal {
    cost: f64,
    h: Matrix3<f64>,
    g: Vector3<f64>,
    squared_px: f64,
}

struct Solver<'a, C: Projection> {
    problem: &'a Problem<C>,
    options: SolverOptions,
    dim: usize,
    slot: Vec<Option<usize>>,
    n_free: usize,
    reduced: Reduced,
    state: State<C>,
    /// Observations grouped by point: those of point `j` are
    /// `point_obs[point_start[j]..point_start[j + 1]]`. Per-observation data of the
    /// linearization is stored in this order, so a point range owns a contiguous slice.
    point_start: Vec<usize>,
    point_obs: Vec<usize>,
    /// Point ranges, one per thread.
    ranges: Vec<Range<usize>>,
}

impl<'a, C: Projection + Send + Sync> Solver<'a, C> {
    fn new(problem: &'a Problem<C>, options: &SolverOptions) -> Self {
        let dim = 6 + C::INTRINSICS.min(CB - 6);
        let mut slot = vec![None; problem.poses.len()];
        let mut n_free = 0;
        for (s, pose) in slot.iter_mut().zip(&problem.poses) {
            if !pose.fixed {
                *s = Some(n_free);
                n_free += 1;
            }
        }
        let n_points = problem.points.len();
        let mut point_start = vec![0; n_points + 1];
        for o in &problem.observations {
            point_start[o.point + 1] += 1;
        }
        for j in 0..n_points {
            point_start[j + 1] += point_start[j];
        }
        let mut next = point_start.clone();
        let mut point_obs = vec![0; problem.observations.len()];
        for (k, o) in problem.observations.iter().enumerate() {
            point_obs[next[o.point]] = k;
            next[o.point] += 1;
        }
        let threads = options.threads.clamp(
            1,
            (problem.observations.len() / MIN_OBSERVATIONS_PER_THREAD).max(1),
        );
        let ranges = balanced_ranges(&point_start, threads);
        let reduced = Reduced::new(problem, &slot, n_free, dim, &point_start, &point_obs);
        debug!(
            free_poses = n_free,
            profile = reduced.profile(),
            threads = ranges.len(),
            "reduced camera system"
        );
        let state = State {
            poses: problem.poses.iter().map(|p| p.camera_from_world).collect(),
            cameras: problem.poses.iter().map(|p| p.camera.clone()).collect(),
            points: problem.points.clone(),
        };
        Self {
            problem,
            options: *options,
            dim,
            slot,
            n_free,
            reduced,
            state,
            point_start,
            point_obs,
            ranges,
        }
    }

    fn run(&mut self) -> Summary {
        let mut lin = self.linearize();
        let initial = lin.eval;
        let mut summary = Summary {
            initial_rms_px: initial.rms(),
            final_rms_px: initial.rms(),
            initial_cost: initial.cost,
            final_cost: initial.cost,
            iterations: 0,
            successful_steps: 0,
            seconds: 0.0,
            converged: false,
            termination: Termination::Empty,
        };
        if self.problem.observations.is_empty()
            && self.problem.priors.is_empty()
            && self.problem.pose_priors.is_empty()
        {
            summary.converged = true;
            return summary;
        }
        let mut lambda = self.options.initial_lambda;
        let mut nu = 2.0;
        let termination = loop {
            if self
                .options
                .stop_at_rms_px
                .is_some_and(|t| lin.eval.rms() <= t)
            {
                break Termination::TargetRms;
            }
            if self
                .options
                .stop_at_cost
                .is_some_and(|t| lin.eval.cost <= t)
            {
                break Termination::TargetCost;
            }
            if summary.iterations >= self.options.max_iterations {
                break Termination::MaxIterations;
            }
            if self.gradient_norm(&lin) <= self.options.gradient_tolerance {
                break Termination::GradientTolerance;
            }
            summary.iterations += 1;
            let step = self
                .compute_step(&lin, lambda)
                .filter(|s| s.model_decrease > 0.0 && s.model_decrease.is_finite());
            let Some(mut step) = step else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > MAX_LAMBDA {
                    break Termination::NoProgress;
                }
                continue;
            };
            if step.norm
                <= self.options.parameter_tolerance
                    * (self.state_norm() + self.options.parameter_tolerance)
            {
                break Termination::ParameterTolerance;
            }
            let accelerated =
                self.options.geodesic_acceleration && self.accelerate(&lin, &mut step);
            let mut candidate = self.apply(&step);
            let (stepped, eval) = self.evaluate_candidate(&mut candidate);
            let actual = lin.eval.cost - eval.cost;
            // The point iterations' gain is credited to the model, so rho still measures
            // how well the quadratic model predicted the step (Ceres' inner iterations).
            let model_decrease = step.model_decrease + (stepped.cost - eval.cost);
            let rho = actual / model_decrease;
            let valid = eval.invalid <= lin.eval.invalid && eval.cost.is_finite();
            debug!(
                iteration = summary.iterations,
                cost = eval.cost,
                step_cost = stepped.cost,
                accelerated,
                rho,
                lambda,
                "lm step"
            );
            if valid && rho > 1e-3 {
                self.state = candidate;
                summary.successful_steps += 1;
                lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                nu = 2.0;
                let relative = actual / lin.eval.cost.max(f64::MIN_POSITIVE);
                lin = self.linearize();
                if relative <= self.options.function_tolerance {
                    break Termination::FunctionTolerance;
                }
            } else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > MAX_LAMBDA {
                    break Termination::NoProgress;
                }
            }
        };
        summary.final_rms_px = lin.eval.rms();
        summary.final_cost = lin.eval.cost;
        summary.termination = termination;
        summary.converged = !matches!(
            termination,
            Termination::MaxIterations | Termination::NoProgress
        );
        summary
    }

    fn gradient_norm(&self, lin: &Linearization) -> f64 {
        let cams = lin.gc.iter().map(|g| g.rows(0, self.dim).amax());
        let pts = lin.gp.iter().map(|g| g.amax());
        cams.chain(pts).fold(0.0, f64::max)
    }

    fn state_norm(&self) -> f64 {
        let poses: f64 = self
            .state
            .poses
            .iter()
            .map(|p| p.translation.vector.norm_squared() + p.rotation.scaled_axis().norm_squared())
            .sum();
        let points: f64 = self
            .state
            .points
            .iter()
            .map(|p| p.coords.norm_squared())
            .sum();
        (poses + points).sqrt()
    }

    fn observations_of(&self, j: usize) -> &[usize] {
        &self.point_obs[self.point_start[j]..self.point_start[j + 1]]
    }

    /// The candidate's cost right after the LM step and after the point iterations
    /// (which move the candidate's points); the two are equal without point iterations.
    fn evaluate_candidate(&self, candidate: &mut State<C>) -> (Evaluation, Evaluation) {
        let priors = self.prior_cost(&candidate.poses);
        let (mut stepped, mut refined) = if self.options.point_iterations == 0 {
            let e = self.evaluate_points(candidate);
            (e, e)
        } else {
            self.refine_points(candidate)
        };
        stepped.cost += priors;
        refined.cost += priors;
        (stepped, refined)
    }

    /// Observation cost of every point, summed over the point ranges in parallel.
    fn evaluate_points(&self, state: &State<C>) -> Evaluation {
        let rotations: Vec<Matrix3<f64>> = state.poses.iter().map(rotation_matrix).collect();
        let parts = run_each(self.ranges.clone(), |range| {
            let mut eval = Evaluation::default();
            for j in range {
                eval += self.point_cost(state, &rotations, j, &state.points[j].coords);
            }
            eval
        });
        parts.into_iter().fold(Evaluation::default(), |mut a, b| {
            a += b;
            a
        })
    }

    /// Cost of the observations of point `j` if it were at `x`.
    fn point_cost(
        &self,
        state: &State<C>,
        rotations: &[Matrix3<f64>],
        j: usize,
        x: &Vector3<f64>,
    ) -> Evaluation {
        let mut eval = Evaluation::default();
        for &k in self.observations_of(j) {
            let o = &self.problem.observations[k];
            let p = rotations[o.pose] * x + state.poses[o.pose].translation.vector;
            match state.cameras[o.pose].project(&p) {
                Some(px) => {
                    let e = px - o.pixel;
                    let s = e.norm_squared() * o.inv_sigma * o.inv_sigma;
                    eval.cost += 0.5 * self.options.loss.evaluate(s).0;
                    eval.squared_px += e.norm_squared();
                    eval.valid += 1;
                    if let Some(d) = &o.inverse_depth {
                        let r = d.whitened(p.z);
                        eval.cost += 0.5 * self.options.depth_loss.evaluate(r * r).0;
                    }
                }
                None => eval.invalid += 1,
            }
        }
        eval
    }

    /// Cost and 3x3 normal equations of point `j` at `x`, cameras held; `None` when an
    /// observation cannot be imaged there.
    fn point_normal(
        &self,
        state: &State<C>,
        rotations: &[Matrix3<f64>],
        j: usize,
        x: &Vector3<f64>,
    ) -> Option<PointNormal> {
        let mut n = PointNormal {
            cost: 0.0,
            h: Matrix3::zeros(),
            g: Vector3::zeros(),
            squared_px: 0.0,
        };
        for &k in self.observations_of(j) {
            let o = &self.problem.observations[k];
            let rotation = &rotations[o.pose];
            let translation = &state.poses[o.pose].translation.vector;
            let p = rotation * x + translation;
            let (px, dp, _) = state.cameras[o.pose].project_with_jacobians(&p)?;
            let e = px - o.pixel;
            let residual = e * o.inv_sigma;
            let d_point = dp * rotation * o.inv_sigma;
            let (rho, weight) = self.options.loss.evaluate(residual.norm_squared());
            n.cost += 0.5 * rho;
            n.squared_px += e.norm_squared();
            let jt = d_point.transpose() * weight;
            n.h += jt * d_point;
            n.g += jt * residual;
            if let Some(d) = &o.inverse_depth {
                let ld = inverse_depth(rotation, translation, x, d);
                let (rho, weight) = self.options.depth_loss.evaluate(ld.residual * ld.residual);
                n.cost += 0.5 * rho;
                let jt = ld.d_point.transpose() * weight;
                n.h += jt * ld.d_point;
                n.g += jt * ld.residual;
            }
        }
        Some(n)
    }

    /// Embedded point iterations: each point's own damped Gauss-Newton with the cameras
    /// held, on the point ranges in parallel. Returns the observation cost before and
    /// after. A point with an observation it cannot be imaged in is left where it is.
    fn refine_points(&self, state: &mut State<C>) -> (Evaluation, Evaluation) {
        let rotations: Vec<Matrix3<f64>> = state.poses.iter().map(rotation_matrix).collect();
        let mut points = std::mem::take(&mut state.points);
        let pieces = split_at_ends(&mut points, self.ranges.iter().map(|r| r.end));
        let jobs: Vec<_> = self.ranges.iter().cloned().zip(pieces).collect();
        let state_ref = &*state;
        let parts = run_each(jobs, |(range, piece)| {
            let (mut before, mut after) = (Evaluation::default(), Evaluation::default());
            for (j, point) in range.zip(piece.iter_mut()) {
                let (b, a) = self.refine_point(state_ref, &rotations, j, point);
                before += b;
                after += a;
            }
            (before, after)
        });
        state.points = points;
        parts.into_iter().fold(
            (Evaluation::default(), Evaluation::default()),
            |(mut b, mut a), (pb, pa)| {
                b += pb;
                a += pa;
                (b, a)
            },
        )
    }

    fn refine_point(
        &self,
        state: &State<C>,
        rotations: &[Matrix3<f64>],
        j: usize,
        point: &mut Point3<f64>,
    ) -> (Evaluation, Evaluation) {
        let mut x = point.coords;
        let Some(mut current) = self.point_normal(state, rotations, j, &x) else {
            let eval = self.point_cost(state, rotations, j, &x);
            return (eval, eval);
        };
        let valid = self.observations_of(j).len();
        let before = Evaluation {
            cost: current.cost,
            squared_px: current.squared_px,
            valid,
            invalid: 0,
        };
        let (mut cost, mut squared_px) = (current.cost, current.squared_px);
        let mut mu = 1e-8;
        let mut accepted = 0;
        for _ in 0..2 * self.options.point_iterations {
            let mut damped = current.h;
            for i in 0..3 {
                damped[(i, i)] += mu * current.h[(i, i)].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
            }
            let Some(cholesky) = damped.cholesky() else {
                mu = (mu * 10.0).max(1e-6);
                continue;
            };
            let dx = -cholesky.solve(&current.g);
            // Gauss-Newton's predicted decrease; a converged point costs no trial.
            if -0.5 * dx.dot(&current.g) <= POINT_FUNCTION_TOLERANCE * cost {
                break;
            }
            let trial = x + dx;
            let eval = self.point_cost(state, rotations, j, &trial);
            if eval.invalid > 0 || eval.cost >= cost {
                mu = (mu * 10.0).max(1e-6);
                continue;
            }
            let gain = (cost - eval.cost) / cost.max(f64::MIN_POSITIVE);
            (x, cost, squared_px) = (trial, eval.cost, eval.squared_px);
            accepted += 1;
            mu = (mu / 3.0).max(1e-12);
            if accepted == self.options.point_iterations || gain <= POINT_FUNCTION_TOLERANCE {
                break;
            }
            match self.point_normal(state, rotations, j, &x) {
                Some(next) => current = next,
                None => break,
            }
        }
        *point = Point3::from(x);
        let after = Evaluation {
            cost,
            squared_px,
            valid,
            invalid: 0,
        };
        (before, after)
    }

    fn prior_cost(&self, poses: &[Isometry3<f64>]) -> f64 {
        let mut cost = 0.0;
        for prior in &self.problem.priors {
            let r = prior_residual(&poses[prior.a], &poses[prior.b], &prior.a_from_b);
            cost += 0.5 * r.dot(&(prior.information * r));
        }
        for prior in &self.problem.pose_priors {
            let r = pose_prior_residual(&poses[prior.pose], &prior.world_from_camera);
            cost += 0.5 * r.dot(&(prior.information * r));
        }
        cost
    }

    fn linearize(&self) -> Linearization {
        let problem = self.problem;
        let state = &self.state;
        let rotations: Vec<Matrix3<f64>> = state.poses.iter().map(rotation_matrix).collect();
        let mut v = vec![Matrix3::zeros(); problem.points.len()];
        let mut gp = vec![Vector3::zeros(); problem.points.len()];
        let mut w = vec![CamPt::zeros(); problem.observations.len()];
        let ends = || self.ranges.iter().map(|r| r.end);
        let jobs: Vec<_> = self
            .ranges
            .iter()
            .cloned()
            .zip(split_at_ends(&mut v, ends()))
            .zip(split_at_ends(&mut gp, ends()))
            .zip(split_at_ends(
                &mut w,
                ends().map(|end| self.point_start[end]),
            ))
            .map(|(((range, v), gp), w)| (range, v, gp, w))
            .collect();
        let parts = run_each(jobs, |(range, v, gp, w)| {
            self.linearize_points(&rotations, range, v, gp, w)
        });
        let mut parts = parts.into_iter();
        let mut sums = parts.next().unwrap_or_else(|| CameraSums {
            eval: Evaluation::default(),
            u: vec![CamMat::zeros(); self.n_free],
            gc: vec![CamVec::zeros(); self.n_free],
        });
        for part in parts {
            sums.eval += part.eval;
            for (a, b) in sums.u.iter_mut().zip(&part.u) {
                *a += b;
            }
            for (a, b) in sums.gc.iter_mut().zip(&part.gc) {
                *a += b;
            }
        }
        let mut lin = Linearization {
            eval: sums.eval,
            u: sums.u,
            gc: sums.gc,
            v,
            gp,
            w,
            cross: Vec::with_capacity(problem.priors.len()),
        };
        for prior in &problem.priors {
            self.linearize_prior(prior, &mut lin);
        }
        for prior in &problem.pose_priors {
            self.linearize_pose_prior(prior, &mut lin);
        }
        lin
    }

    /// Normal equations of the observations of the points in `range`: their point
    /// blocks (`v`, `gp`, indexed from `range.start`), their camera-point blocks (`w`,
    /// indexed from the range's first observation) and the camera sums they add to.
    fn linearize_points(
        &self,
        rotations: &[Matrix3<f64>],
        range: Range<usize>,
        v: &mut [Matrix3<f64>],
        gp: &mut [Vector3<f64>],
        w: &mut [CamPt],
    ) -> CameraSums {
        let state = &self.state;
        let mut sums = CameraSums {
            eval: Evaluation::default(),
            u: vec![CamMat::zeros(); self.n_free],
            gc: vec![CamVec::zeros(); self.n_free],
        };
        let first = self.point_start[range.start];
        for (j, (vj, gj)) in range.zip(v.iter_mut().zip(gp.iter_mut())) {
            let x = state.points[j].coords;
            for pos in self.point_start[j]..self.point_start[j + 1] {
                let o = &self.problem.observations[self.point_obs[pos]];
                let Some(lr) = reprojection(
                    &rotations[o.pose],
                    &state.poses[o.pose].translation.vector,
                    &state.cameras[o.pose],
                    &x,
                    &o.pixel,
                    o.inv_sigma,
                ) else {
                    sums.eval.invalid += 1;
                    continue;
                };
                let s = lr.residual.norm_squared();
                let (rho, weight) = self.options.loss.evaluate(s);
                sums.eval.cost += 0.5 * rho;
                sums.eval.squared_px += s / (o.inv_sigma * o.inv_sigma);
                sums.eval.valid += 1;
                let mut block = Block {
                    dim: self.dim,
                    v: &mut *vj,
                    gp: &mut *gj,
                    w: &mut w[pos - first],
                    slot: self.slot[o.pose],
                    sums: &mut sums,
                };
                block.add(&lr.d_camera, &lr.d_point, &lr.residual, weight);
                if let Some(d) = &o.inverse_depth {
                    let ld = inverse_depth(
                        &rotations[o.pose],
                        &state.poses[o.pose].translation.vector,
                        &x,
                        d,
                    );
                    let (rho, weight) = self.options.depth_loss.evaluate(ld.residual * ld.residual);
                    block.sums.eval.cost += 0.5 * rho;
                    let residual = SVector::<f64, 1>::new(ld.residual);
                    block.add(&ld.d_camera, &ld.d_point, &residual, weight);
                }
            }
        }
        sums
    }

    fn linearize_pose_prior(&self, prior: &PosePrior, lin: &mut Linearization) {
        let (r, j) = pose_prior_jacobian(&self.state.poses[prior.pose], &prior.world_from_camera);
        let info = &prior.information;
        lin.eval.cost += 0.5 * r.dot(&(info * r));
        if let Some(s) = self.slot[prior.pose] {
            let jt = j.transpose() * info;
            lin.u[s].fixed_view_mut::<6, 6>(0, 0).add_assign(&(jt * j));
            lin.gc[s].fixed_rows_mut::<6>(0).add_assign(&(jt * r));
        }
    }

    fn linearize_prior(&self, prior: &RelativePrior, lin: &mut Linearization) {
        let (r, ja, jb) = prior_jacobians(
            &self.state.poses[prior.a],
            &self.state.poses[prior.b],
            &prior.a_from_b,
        );
        let info = &prior.information;
        lin.eval.cost += 0.5 * r.dot(&(info * r));
        let (sa, sb) = (self.slot[prior.a], self.slot[prior.b]);
        let mut add_diag = |s: usize, j: &Matrix6<f64>| {
            let jt = j.transpose() * info;
            let h = jt * j;
            let g = jt * r;
            lin.u[s].fixed_view_mut::<6, 6>(0, 0).add_assign(&h);
            lin.gc[s].fixed_rows_mut::<6>(0).add_assign(&g);
        };
        if let Some(s) = sa {
            add_diag(s, &ja);
        }
        if let Some(s) = sb {
            add_diag(s, &jb);
        }
        let cross = match (sa, sb) {
            (Some(sa), Some(sb)) => {
                let hab = ja.transpose() * info * jb;
                let mut block = CamMat::zeros();
                let oriented = if sa > sb { hab } else { hab.transpose() };
                block.fixed_view_mut::<6, 6>(0, 0).copy_from(&oriented);
                Some(block)
            }
            _ => None,
        };
        lin.cross.push(cross);
    }

    /// Solves the damped normal equations by the Schur complement on the points;
    /// `None` when the reduced system is not positive definite.
    fn compute_step(&mut self, lin: &Linearization, lambda: f64) -> Option<Step> {
        let damp = |x: f64| lambda * x.clamp(MIN_DIAGONAL, MAX_DIAGONAL);
        let eq = Normal {
            u: &lin.u,
            gc: &lin.gc,
            v: &lin.v,
            gp: &lin.gp,
            w: &lin.w,
            cross: &lin.cross,
        };
        let (cameras, v_inv) = self.reduced.solve(&eq, damp, &self.ranges)?;
        let points = self
            .reduced
            .back_substitute(&eq, &cameras, &v_inv, &self.ranges);
        let mut step = self.finish_step(lin, lambda, cameras, points);
        step.v_inv = v_inv;
        Some(step)
    }

    /// Step norm and the decrease the damped quadratic model predicts for it.
    fn finish_step(
        &self,
        lin: &Linearization,
        lambda: f64,
        cameras: Vec<CamVec>,
        points: Vec<Vector3<f64>>,
    ) -> Step {
        let d = self.dim;
        let mut model = 0.0;
        let mut norm2 = 0.0;
        for (s, c) in cameras.iter().enumerate() {
            for i in 0..d {
                let dg = lambda * lin.u[s][(i, i)].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
                model += c[i] * (dg * c[i] - lin.gc[s][i]);
                norm2 += c[i] * c[i];
            }
        }
        for (j, p) in points.iter().enumerate() {
            for i in 0..3 {
                let dg = lambda * lin.v[j][(i, i)].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
                model += p[i] * (dg * p[i] - lin.gp[j][i]);
                norm2 += p[i] * p[i];
            }
        }
        Step {
            cameras,
            points,
            model_decrease: 0.5 * model,
            norm: norm2.sqrt(),
            v_inv: Vec::new(),
        }
    }

    fn apply(&self, step: &Step) -> State<C> {
        self.apply_scaled(step, 1.0)
    }

    fn apply_scaled(&self, step: &Step, h: f64) -> State<C> {
        let mut next = self.state.clone();
        for (pose, s) in self.slot.iter().enumerate() {
            if let Some(s) = s {
                let c = &(step.cameras[*s] * h);
                next.poses[pose] = retract(&next.poses[pose], &c.fixed_rows::<6>(0).into_owned());
                if C::INTRINSICS > 0 {
                    next.cameras[pose].update_intrinsics(&c.fixed_rows::<3>(6).into_owned());
                }
            }
        }
        for (p, dp) in next.points.iter_mut().zip(&step.points) {
            p.coords += dp * h;
        }
        next
    }

    /// The geodesic acceleration of `step` (Transtrum and Sethna, "Improvements to the
    /// Levenberg-Marquardt algorithm for nonlinear least-squares minimization", 2012):
    /// `a = -(J^T J + lambda D)^-1 J^T r_vv`, where `r_vv`, the second directional
    /// derivative of the residuals along the step, is a finite difference over
    /// [`GEODESIC_PROBE`] of it. Reuses the factorization of the step's system.
    fn acceleration(&self, lin: &Linearization, step: &Step) -> (Vec<CamVec>, Vec<Vector3<f64>>) {
        let (gc, gp) = self.acceleration_gradient(step, GEODESIC_PROBE);
        let cameras = self
            .reduced
            .solve_again(&gc, &gp, &lin.w, &step.v_inv, &self.ranges);
        let eq = Normal {
            u: &lin.u,
            gc: &gc,
            v: &lin.v,
            gp: &gp,
            w: &lin.w,
            cross: &lin.cross,
        };
        let points = self
            .reduced
            .back_substitute(&eq, &cameras, &step.v_inv, &self.ranges);
        (cameras, points)
    }

    /// `J^T r_vv` with `r_vv = (2/h) ((r(x + h v) - r(x)) / h - J v)`, robust-loss
    /// weighted as the normal equations are, over every residual.
    fn acceleration_gradient(&self, step: &Step, h: f64) -> (Vec<CamVec>, Vec<Vector3<f64>>) {
        let state = &self.state;
        let probe = self.apply_scaled(step, h);
        let rotations: Vec<Matrix3<f64>> = state.poses.iter().map(rotation_matrix).collect();
        let probe_rotations: Vec<Matrix3<f64>> = probe.poses.iter().map(rotation_matrix).collect();
        let second =
            |at_probe: f64, here: f64, linear: f64| ((at_probe - here) / h - linear) * (2.0 / h);
        let mut gp = vec![Vector3::zeros(); state.points.len()];
        let pieces = split_at_ends(&mut gp, self.ranges.iter().map(|r| r.end));
        let jobs: Vec<_> = self.ranges.iter().cloned().zip(pieces).collect();
        let parts = run_each(jobs, |(range, gp)| {
            let mut gc = vec![CamVec::zeros(); self.n_free];
            for (j, gpj) in range.zip(gp.iter_mut()) {
                let (x, x_probe) = (state.points[j].coords, probe.points[j].coords);
                for &k in self.observations_of(j) {
                    let o = &self.problem.observations[k];
                    let translation = &state.poses[o.pose].translation.vector;
                    let Some(lr) = reprojection(
                        &rotations[o.pose],
                        translation,
                        &state.cameras[o.pose],
                        &x,
                        &o.pixel,
                        o.inv_sigma,
                    ) else {
                        continue;
                    };
                    let p_probe =
                        probe_rotations[o.pose] * x_probe + probe.poses[o.pose].translation.vector;
                    let Some(px_probe) = probe.cameras[o.pose].project(&p_probe) else {
                        continue;
                    };
                    let slot = self.slot[o.pose];
                    let camera_step = slot.map(|s| &step.cameras[s]);
                    let linear = |d_camera: &SMatrix<f64, 2, CB>, d_point: &SMatrix<f64, 2, 3>| {
                        let mut v = d_point * step.points[j];
                        if let Some(c) = camera_step {
                            v += d_camera * c;
                        }
                        v
                    };
                    let jv = linear(&lr.d_camera, &lr.d_point);
                    let r_probe = (px_probe - o.pixel) * o.inv_sigma;
                    let rvv = Vector2::new(
                        second(r_probe.x, lr.residual.x, jv.x),
                        second(r_probe.y, lr.residual.y, jv.y),
                    );
                    let (_, weight) = self.options.loss.evaluate(lr.residual.norm_squared());
                    *gpj += lr.d_point.transpose() * rvv * weight;
                    if let Some(s) = slot {
                        gc[s] += lr.d_camera.transpose() * rvv * weight;
                    }
                    if let Some(d) = &o.inverse_depth {
                        let ld = inverse_depth(&rotations[o.pose], translation, &x, d);
                        let mut jv = (ld.d_point * step.points[j])[0];
                        if let Some(c) = camera_step {
                            jv += (ld.d_camera * c)[0];
                        }
                        let rvv = second(d.whitened(p_probe.z), ld.residual, jv);
                        let (_, weight) =
                            self.options.depth_loss.evaluate(ld.residual * ld.residual);
                        *gpj += ld.d_point.transpose() * (rvv * weight);
                        if let Some(s) = slot {
                            gc[s] += ld.d_camera.transpose() * (rvv * weight);
                        }
                    }
                }
            }
            gc
        });
        let mut gc = vec![CamVec::zeros(); self.n_free];
        for part in parts {
            for (a, b) in gc.iter_mut().zip(part) {
                *a += b;
            }
        }
        let pose_step = |pose: usize| {
            self.slot[pose].map_or(Vector6::zeros(), |s| {
                step.cameras[s].fixed_rows::<6>(0).into_owned()
            })
        };
        let mut add = |pose: usize, j: &Matrix6<f64>, info_rvv: &Vector6<f64>| {
            if let Some(s) = self.slot[pose] {
                gc[s]
                    .fixed_rows_mut::<6>(0)
                    .add_assign(&(j.transpose() * info_rvv));
            }
        };
        for prior in &self.problem.priors {
            let (a, b) = (&state.poses[prior.a], &state.poses[prior.b]);
            let (r, ja, jb) = prior_jacobians(a, b, &prior.a_from_b);
            let r_probe = prior_residual(
                &probe.poses[prior.a],
                &probe.poses[prior.b],
                &prior.a_from_b,
            );
            let jv = ja * pose_step(prior.a) + jb * pose_step(prior.b);
            let rvv = Vector6::from_fn(|i, _| second(r_probe[i], r[i], jv[i]));
            let info_rvv = prior.information * rvv;
            add(prior.a, &ja, &info_rvv);
            add(prior.b, &jb, &info_rvv);
        }
        for prior in &self.problem.pose_priors {
            let (r, j) = pose_prior_jacobian(&state.poses[prior.pose], &prior.world_from_camera);
            let r_probe = pose_prior_residual(&probe.poses[prior.pose], &prior.world_from_camera);
            let jv = j * pose_step(prior.pose);
            let rvv = Vector6::from_fn(|i, _| second(r_probe[i], r[i], jv[i]));
            add(prior.pose, &j, &(prior.information * rvv));
        }
        (gc, gp)
    }

    /// Adds half the geodesic acceleration to `step` when it is small next to the step
    /// (`2 |a| <= alpha |v|` in the damping metric, Transtrum's test that the
    /// second-order correction is trustworthy); `true` when it did.
    ///
    /// The step keeps the velocity's model decrease for the gain ratio: the quadratic
    /// model knows nothing of the curvature the acceleration follows, and along the
    /// accelerated step it would predict less (at times a rise) where the cost falls
    /// more, which would shrink the trust region exactly when the step did well.
    fn accelerate(&self, lin: &Linearization, step: &mut Step) -> bool {
        let (cameras, points) = self.acceleration(lin, step);
        let d = self.dim;
        let (mut a2, mut v2) = (0.0, 0.0);
        for (s, (a, v)) in cameras.iter().zip(&step.cameras).enumerate() {
            for i in 0..d {
                let dg = lin.u[s][(i, i)].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
                a2 += dg * a[i] * a[i];
                v2 += dg * v[i] * v[i];
            }
        }
        for (j, (a, v)) in points.iter().zip(&step.points).enumerate() {
            for i in 0..3 {
                let dg = lin.v[j][(i, i)].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
                a2 += dg * a[i] * a[i];
                v2 += dg * v[i] * v[i];
            }
        }
        // False on a NaN too.
        let trusted = 2.0 * a2.sqrt() <= GEODESIC_MAX_RATIO * v2.sqrt();
        if !trusted {
            return false;
        }
        let mut norm2 = 0.0;
        for (v, a) in step.cameras.iter_mut().zip(&cameras) {
            *v += a * 0.5;
            norm2 += v.rows(0, d).norm_squared();
        }
        for (v, a) in step.points.iter_mut().zip(&points) {
            *v += a * 0.5;
            norm2 += v.norm_squared();
        }
        step.norm = norm2.sqrt();
        true
    }
}

/// Where one observation's residual block accumulates: its point's blocks, its own
/// camera-point block and (for a free pose) its camera's sums.
struct Block<'b> {
    dim: usize,
    v: &'b mut Matrix3<f64>,
    gp: &'b mut Vector3<f64>,
    w: &'b mut CamPt,
    slot: Option<usize>,
    sums: &'b mut CameraSums,
}

impl Block<'_> {
    /// Adds one whitened residual block (a pixel or an inverse depth) with its
    /// robust-loss `weight`.
    fn add<const R: usize>(
        &mut self,
        d_camera: &SMatrix<f64, R, CB>,
        d_point: &SMatrix<f64, R, 3>,
        residual: &SVector<f64, R>,
        weight: f64,
    ) {
        let jp_w = d_point.transpose() * weight;
        *self.v += jp_w * d_point;
        *self.gp += jp_w * residual;
        if let Some(s) = self.slot {
            let jc_w = d_camera.transpose() * weight;
            add_lower_gram(&mut self.sums.u[s], d_camera, weight, self.dim);
            self.sums.gc[s] += jc_w * residual;
            *self.w += jc_w * d_point;
        }
    }
}

/// `target += weight J^T J` on the lower triangle of the leading `d x d` block: a camera's
/// diagonal block, of which only the lower half is ever read (the skyline keeps the lower
/// triangle, the damping the diagonal).
#[inline]
fn add_lower_gram<const R: usize>(
    target: &mut CamMat,
    j: &SMatrix<f64, R, CB>,
    weight: f64,
    d: usize,
) {
    let columns = j.as_slice();
    for (c, column) in target
        .as_mut_slice()
        .chunks_exact_mut(CB)
        .take(d)
        .enumerate()
    {
        let jc = &columns[c * R..(c + 1) * R];
        let rows = c..d;
        for (t, jr) in column[rows]
            .iter_mut()
            .zip(columns[c * R..d * R].chunks_exact(R))
        {
            let dot: f64 = jc.iter().zip(jr).map(|(a, b)| a * b).sum();
            *t += weight * dot;
        }
    }
}

struct Step {
    cameras: Vec<CamVec>,
    points: Vec<Vector3<f64>>,
    model_decrease: f64,
    norm: f64,
    v_inv: Vec<Matrix3<f64>>,
}

/// Whitened reprojection residual with its Jacobians in the camera block
/// (pose tangent then intrinsics) and in the point.
pub(crate) struct Reprojection {
    pub residual: Vector2<f64>,
    pub d_camera: SMatrix<f64, 2, CB>,
    pub d_point: SMatrix<f64, 2, 3>,
}

#[inline]
pub(crate) fn reprojection<C: Projection>(
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    camera: &C,
    point: &Vector3<f64>,
    pixel: &Vector2<f64>,
    inv_sigma: f64,
) -> Option<Reprojection> {
    let p = rotation * point + translation;
    let (px, dp, di) = camera.project_with_jacobians(&p)?;
    let dp = dp * inv_sigma;
    let mut d_camera = SMatrix::<f64, 2, CB>::zeros();
    // d P / d(omega, v) = [-[P]x, I].
    d_camera
        .fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(-dp * skew(&p)));
    d_camera.fixed_view_mut::<2, 3>(0, 3).copy_from(&dp);
    d_camera
        .fixed_view_mut::<2, 3>(0, 6)
        .copy_from(&(di * inv_sigma));
    Some(Reprojection {
        residual: (px - pixel) * inv_sigma,
        d_camera,
        d_point: dp * rotation,
    })
}

/// Whitened inverse-depth residual `(1/z − measured)/σ` with its Jacobians in the camera
/// block and in the point.
pub(crate) struct InverseDepth {
    pub residual: f64,
    pub d_camera: SMatrix<f64, 1, CB>,
    pub d_point: SMatrix<f64, 1, 3>,
}

#[inline]
pub(crate) fn inverse_depth(
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    point: &Vector3<f64>,
    measured: &InverseDepthResidual,
) -> InverseDepth {
    let p = rotation * point + translation;
    // The pixel residual already refused points at or behind the camera.
    let iz = 1.0 / p.z;
    // d(1/z)/dP = (0, 0, -1/z²), whitened.
    let dz = SMatrix::<f64, 1, 3>::new(0.0, 0.0, -iz * iz * measured.inv_sigma_m);
    let mut d_camera = SMatrix::<f64, 1, CB>::zeros();
    d_camera
        .fixed_view_mut::<1, 3>(0, 0)
        .copy_from(&(-dz * skew(&p)));
    d_camera.fixed_view_mut::<1, 3>(0, 3).copy_from(&dz);
    InverseDepth {
        residual: measured.whitened(p.z),
        d_camera,
        d_point: dz * rotation,
    }
}

/// Error of a relative-pose prior: `E = Z^-1 T_a T_b^-1` as (Log R_E, t_E).
pub(crate) fn prior_residual(
    a: &Isometry3<f64>,
    b: &Isometry3<f64>,
    a_from_b: &Isometry3<f64>,
) -> Vector6<f64> {
    let e = a_from_b.inverse() * a * b.inverse();
    let phi = e.rotation.scaled_axis();
    Vector6::new(
        phi.x,
        phi.y,
        phi.z,
        e.translation.x,
        e.translation.y,
        e.translation.z,
    )
}

/// Prior residual with its Jacobians in the left perturbations of `a` and `b`.
pub(crate) fn prior_jacobians(
    a: &Isometry3<f64>,
    b: &Isometry3<f64>,
    a_from_b: &Isometry3<f64>,
) -> (Vector6<f64>, Matrix6<f64>, Matrix6<f64>) {
    let z_inv = a_from_b.inverse();
    let e = z_inv * a * b.inverse();
    let phi = e.rotation.scaled_axis();
    let t = e.translation.vector;
    // r = (Log R_E, t_E) under E <- [Exp(xi_w) | xi_v] E.
    let mut d = Matrix6::zeros();
    d.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&so3_left_jacobian_inv(&phi));
    d.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-skew(&t)));
    d.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&Matrix3::identity());
    // E = Z^-1 Exp(da) T_a T_b^-1 = Exp(Ad(Z^-1) da) E;  E Exp(-db)... = Exp(-Ad(E) db) E.
    let ja = d * adjoint(&z_inv);
    let jb = -d * adjoint(&e);
    let r = Vector6::new(phi.x, phi.y, phi.z, t.x, t.y, t.z);
    (r, ja, jb)
}

/// Error of a pose prior in world terms: (Log(R_wc R_prior⁻¹), c − c_prior), where
/// `R_wc` is the camera's orientation in the world and `c` its centre.
pub(crate) fn pose_prior_residual(
    camera_from_world: &Isometry3<f64>,
    world_from_camera: &Isometry3<f64>,
) -> Vector6<f64> {
    let current = camera_from_world.inverse();
    let phi = (current.rotation * world_from_camera.rotation.inverse()).scaled_axis();
    let dc = current.translation.vector - world_from_camera.translation.vector;
    Vector6::new(phi.x, phi.y, phi.z, dc.x, dc.y, dc.z)
}

/// Pose prior residual with its Jacobian in the left perturbation of the
/// `camera_from_world` pose: `R_wc ← Exp(−R_wc ω) R_wc` and `c ← c − R_wc v`.
pub(crate) fn pose_prior_jacobian(
    camera_from_world: &Isometry3<f64>,
    world_from_camera: &Isometry3<f64>,
) -> (Vector6<f64>, Matrix6<f64>) {
    let r = pose_prior_residual(camera_from_world, world_from_camera);
    let r_wc = rotation_matrix(camera_from_world).transpose();
    let phi = Vector3::new(r[0], r[1], r[2]);
    let mut j = Matrix6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-so3_left_jacobian_inv(&phi) * r_wc));
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-r_wc));
    (r, j)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::BalCamera;
    use nalgebra::{Translation3, UnitQuaternion};

    fn pose(rx: f64, ry: f64, rz: f64, x: f64, y: f64, z: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_scaled_axis(Vector3::new(rx, ry, rz)),
        )
    }

    fn unit(i: usize, h: f64) -> Vector6<f64> {
        let mut d = Vector6::zeros();
        d[i] = h;
        d
    }

    #[test]
    fn pose_prior_jacobian_matches_finite_differences() {
        let camera_from_world = pose(0.3, -0.2, 0.5, 1.0, -2.0, 0.5);
        let world_from_camera = pose(0.25, -0.1, 0.45, 0.9, -1.9, 0.6).inverse();
        let (r, j) = pose_prior_jacobian(&camera_from_world, &world_from_camera);
        assert!((r - pose_prior_residual(&camera_from_world, &world_from_camera)).norm() < 1e-12);
        let h = 1e-6;
        for i in 0..6 {
            let plus = pose_prior_residual(
                &retract(&camera_from_world, &unit(i, h)),
                &world_from_camera,
            );
            let minus = pose_prior_residual(
                &retract(&camera_from_world, &unit(i, -h)),
                &world_from_camera,
            );
            let fd = (plus - minus) / (2.0 * h);
            assert!(
                (fd - j.column(i)).norm() < 1e-6,
                "col {i}: {fd} vs {}",
                j.column(i)
            );
        }
    }

    #[test]
    fn prior_jacobians_match_finite_differences() {
        let a = pose(0.3, -0.2, 0.5, 1.0, -2.0, 0.5);
        let b = pose(-0.1, 0.4, 0.2, 0.3, 0.7, -1.2);
        let z = pose(0.2, 0.1, -0.3, 0.5, 0.1, 0.2);
        let (r, ja, jb) = prior_jacobians(&a, &b, &z);
        assert!((r - prior_residual(&a, &b, &z)).norm() < 1e-12);
        let h = 1e-6;
        for i in 0..6 {
            let fa = (prior_residual(&retract(&a, &unit(i, h)), &b, &z)
                - prior_residual(&retract(&a, &unit(i, -h)), &b, &z))
                / (2.0 * h);
            let fb = (prior_residual(&a, &retract(&b, &unit(i, h)), &z)
                - prior_residual(&a, &retract(&b, &unit(i, -h)), &z))
                / (2.0 * h);
            assert!(
                (fa - ja.column(i)).norm() < 1e-6,
                "a col {i}: {fa} vs {}",
                ja.column(i)
            );
            assert!(
                (fb - jb.column(i)).norm() < 1e-6,
                "b col {i}: {fb} vs {}",
                jb.column(i)
            );
        }
    }

    fn residual<C: Projection>(
        pose: &Isometry3<f64>,
        cam: &C,
        x: &Vector3<f64>,
        px: &Vector2<f64>,
    ) -> Vector2<f64> {
        reprojection(
            &rotation_matrix(pose),
            &pose.translation.vector,
            cam,
            x,
            px,
            0.5,
        )
        .expect("projects")
        .residual
    }

    fn check_reprojection<C: Projection>(cam: C, pose: Isometry3<f64>, x: Vector3<f64>) {
        let px = Vector2::new(3.0, -4.0);
        let lr = reprojection(
            &rotation_matrix(&pose),
            &pose.translation.vector,
            &cam,
            &x,
            &px,
            0.5,
        )
        .expect("projects");
        let h = 1e-6;
        for i in 0..6 {
            let fd = (residual(&retract(&pose, &unit(i, h)), &cam, &x, &px)
                - residual(&retract(&pose, &unit(i, -h)), &cam, &x, &px))
                / (2.0 * h);
            assert!(
                (fd - lr.d_camera.column(i)).norm() < 1e-5 * (1.0 + fd.norm()),
                "pose col {i}"
            );
        }
        for i in 0..C::INTRINSICS {
            let mut d = Vector3::zeros();
            d[i] = h;
            let (mut plus, mut minus) = (cam.clone(), cam.clone());
            plus.update_intrinsics(&d);
            minus.update_intrinsics(&(-d));
            let fd =
                (residual(&pose, &plus, &x, &px) - residual(&pose, &minus, &x, &px)) / (2.0 * h);
            assert!(
                (fd - lr.d_camera.column(6 + i)).norm() < 1e-5 * (1.0 + fd.norm()),
                "intrinsic {i}"
            );
        }
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = h;
            let fd = (residual(&pose, &cam, &(x + d), &px) - residual(&pose, &cam, &(x - d), &px))
                / (2.0 * h);
            assert!(
                (fd - lr.d_point.column(i)).norm() < 1e-5 * (1.0 + fd.norm()),
                "point col {i}"
            );
        }
    }

    fn dubrovnik(seed: u64) -> Problem<BalCamera> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/data/ba/dubrovnik-3-7-pre.txt"
        );
        let mut bal = crate::bal::read(std::path::Path::new(path)).expect("shared data present");
        bal.perturb(&crate::bal::Perturbation {
            rotation_sigma_deg: 0.5,
            translation_sigma_m: 0.05,
            point_sigma_m: 0.05,
            seed,
        });
        bal.to_problem().expect("valid")
    }

    /// A solver whose point ranges are split `parts` ways even on a tiny problem, so the
    /// threaded paths run.
    fn split_solver<'a>(problem: &'a Problem<BalCamera>, parts: usize) -> Solver<'a, BalCamera> {
        let options = SolverOptions {
            threads: parts,
            ..SolverOptions::default()
        };
        let mut solver = Solver::new(problem, &options);
        solver.ranges = balanced_ranges(&solver.point_start, parts);
        assert_eq!(solver.ranges.len(), parts.min(problem.num_points()));
        solver
    }

    /// The whole Jacobian (camera blocks of 9, then points) and residual vector at
    /// `state`, by brute force.
    fn dense_jacobian(
        problem: &Problem<BalCamera>,
        state: &State<BalCamera>,
    ) -> (nalgebra::DMatrix<f64>, nalgebra::DVector<f64>) {
        let (n_cam, n_pt) = (problem.num_poses(), problem.num_points());
        let m = 2 * problem.num_observations();
        let mut j = nalgebra::DMatrix::<f64>::zeros(m, 9 * n_cam + 3 * n_pt);
        let mut r = nalgebra::DVector::<f64>::zeros(m);
        for (k, o) in problem.observations.iter().enumerate() {
            let pose = &state.poses[o.pose];
            let lr = reprojection(
                &rotation_matrix(pose),
                &pose.translation.vector,
                &state.cameras[o.pose],
                &state.points[o.point].coords,
                &o.pixel,
                o.inv_sigma,
            )
            .expect("projects");
            j.view_mut((2 * k, 9 * o.pose), (2, 9))
                .copy_from(&lr.d_camera);
            j.view_mut((2 * k, 9 * n_cam + 3 * o.point), (2, 3))
                .copy_from(&lr.d_point);
            r.rows_mut(2 * k, 2).copy_from(&lr.residual);
        }
        (j, r)
    }

    fn stacked(cameras: &[CamVec], points: &[Vector3<f64>]) -> nalgebra::DVector<f64> {
        let n_cam = cameras.len();
        let mut x = nalgebra::DVector::<f64>::zeros(9 * n_cam + 3 * points.len());
        for (s, c) in cameras.iter().enumerate() {
            x.rows_mut(9 * s, 9).copy_from(c);
        }
        for (j, p) in points.iter().enumerate() {
            x.rows_mut(9 * n_cam + 3 * j, 3).copy_from(p);
        }
        x
    }

    #[test]
    fn schur_step_and_acceleration_match_dense_solves_of_the_damped_normal_equations() {
        let problem = dubrovnik(3);
        let start = split_solver(&problem, 1).state;
        let (j, r) = dense_jacobian(&problem, &start);
        let h = j.transpose() * &j;
        let g = j.transpose() * &r;
        let lambda = 1e-3;
        let mut damped = h.clone();
        for i in 0..h.nrows() {
            damped[(i, i)] += lambda * h[(i, i)].clamp(MIN_DIAGONAL, MAX_DIAGONAL);
        }
        let damped = damped.cholesky().expect("positive definite");
        let dense = -damped.solve(&g);
        for parts in [1, 3] {
            let mut solver = split_solver(&problem, parts);
            let lin = solver.linearize();
            let step = solver
                .compute_step(&lin, lambda)
                .expect("positive definite");
            let ours = stacked(&step.cameras, &step.points);
            let error = (&ours - &dense).norm() / dense.norm();
            assert!(error < 1e-9, "{parts} ranges: relative error {error}");
            // The damped model's decrease equals Ceres' -(J dx)^T (r + J dx / 2).
            let undamped = -(g.dot(&dense) + 0.5 * dense.dot(&(&h * &dense)));
            assert!((step.model_decrease - undamped).abs() < 1e-9 * undamped.abs());

            // Acceleration: r_vv by the same finite difference, then a dense solve.
            let probe = solver.apply_scaled(&step, GEODESIC_PROBE);
            let (_, r_probe) = dense_jacobian(&problem, &probe);
            let r_vv = ((&r_probe - &r) / GEODESIC_PROBE - &j * &ours) * (2.0 / GEODESIC_PROBE);
            let accel = -damped.solve(&(j.transpose() * &r_vv));
            let (cameras, points) = solver.acceleration(&lin, &step);
            let ours_accel = stacked(&cameras, &points);
            let error = (&ours_accel - &accel).norm() / accel.norm();
            assert!(
                error < 1e-6,
                "{parts} ranges: acceleration relative error {error}"
            );
            // The finite difference is the residuals' second derivative along the step
            // (a central difference with a hundredth of the probe agrees to first order).
            let eps = 1e-3;
            let (_, r_plus) = dense_jacobian(&problem, &solver.apply_scaled(&step, eps));
            let (_, r_minus) = dense_jacobian(&problem, &solver.apply_scaled(&step, -eps));
            let central = (&r_plus - &r * 2.0 + &r_minus) / (eps * eps);
            let cosine = central.dot(&r_vv) / (central.norm() * r_vv.norm());
            assert!(cosine > 0.99, "{parts} ranges: cosine {cosine}");
        }
    }

    #[test]
    fn point_iterations_reach_each_point_optimum_and_never_raise_the_cost() {
        let problem = dubrovnik(5);
        for parts in [1, 3] {
            let solver = split_solver(&problem, parts);
            let mut state = solver.state.clone();
            let (before, after) = solver.refine_points(&mut state);
            let direct = solver.evaluate_points(&state);
            assert!(after.cost <= before.cost, "{parts} ranges");
            assert!((direct.cost - after.cost).abs() < 1e-9 * direct.cost);
            assert!((direct.squared_px - after.squared_px).abs() < 1e-9 * direct.squared_px);
            // Cameras held, every point at (near) zero gradient of its own problem.
            let rotations: Vec<Matrix3<f64>> = state.poses.iter().map(rotation_matrix).collect();
            for j in 0..problem.num_points() {
                let x = state.points[j].coords;
                let n = solver
                    .point_normal(&state, &rotations, j, &x)
                    .expect("projects");
                let start = solver
                    .point_normal(&solver.state, &rotations, j, &solver.state.points[j].coords)
                    .expect("projects");
                assert!(
                    n.g.norm() < 1e-3 * start.g.norm().max(1e-9),
                    "point {j}: gradient {} from {}",
                    n.g.norm(),
                    start.g.norm()
                );
            }
        }
    }

    #[test]
    fn inverse_depth_jacobians_match_finite_differences() {
        let pose = pose(0.1, -0.3, 0.2, 0.2, -0.1, 0.3);
        let x = (pose.inverse() * nalgebra::Point3::new(0.4, -0.2, 2.0)).coords;
        let measured = InverseDepthResidual {
            per_m: 0.45,
            inv_sigma_m: 50.0,
        };
        let at = |p: &Isometry3<f64>, x: &Vector3<f64>| {
            inverse_depth(&rotation_matrix(p), &p.translation.vector, x, &measured)
        };
        let ld = at(&pose, &x);
        assert!((ld.residual - (0.5 - 0.45) * 50.0).abs() < 1e-9);
        let h = 1e-6;
        for i in 0..6 {
            let fd = (at(&retract(&pose, &unit(i, h)), &x).residual
                - at(&retract(&pose, &unit(i, -h)), &x).residual)
                / (2.0 * h);
            assert!(
                (fd - ld.d_camera[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                "pose col {i}"
            );
        }
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = h;
            let fd = (at(&pose, &(x + d)).residual - at(&pose, &(x - d)).residual) / (2.0 * h);
            assert!(
                (fd - ld.d_point[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                "point col {i}"
            );
        }
    }

    #[test]
    fn reprojection_jacobians_match_finite_differences() {
        let p = pose(0.1, -0.3, 0.2, 0.2, -0.1, 0.3);
        check_reprojection(
            vision::Camera::vi_sensor(),
            p,
            p.inverse() * Vector3::new(0.4, -0.2, 2.0),
        );
        let bal = BalCamera {
            focal_px: 600.0,
            k1: -0.1,
            k2: 0.02,
        };
        check_reprojection(bal, p, p.inverse() * Vector3::new(0.4, -0.2, -2.0));
    }
}
