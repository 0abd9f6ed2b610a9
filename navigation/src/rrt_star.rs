//! RRT* (Karaman & Frazzoli 2011) over the footprint centre (x, y), paper II-E.
//!
//! Each iteration samples the box (the goal with probability `goal_bias`), steers from the
//! nearest node by at most `max_step_m`, picks the cheapest valid parent among the nodes within
//! `r(n) = min(γ·sqrt(ln n / n), max_near_radius_m)` with
//! `γ = 2·sqrt(1.5)·sqrt(area/π)` (the RRT* bound for d = 2, with the box area as an upper
//! bound on the free area), and rewires those nodes through the new one when that is cheaper.
//! Candidates are visited in order of the objective's lower bound so most exact edge
//! evaluations are skipped, and the rewiring reuses the edges the parent search evaluated
//! when the objective is symmetric. Runs are repeatable: the sampler is a seeded ChaCha8.
//!
//! Two phases, measured against OMPL's RRT* and Informed RRT* on the same problems
//! (`cargo bench --bench ompl`): until the first solution, each sample is chased until it is
//! reached or blocked (RRT-Connect's greedy extension), which on open maps reaches the goal
//! in a fraction of the iterations; after it, samples come from the informed ellipse of the
//! best cost (Informed RRT*), where any better path must lie. Nearest and radius queries use
//! an incremental k-d tree (`spatial.rs`), whose cost does not grow with the map's size.

use std::time::{Duration, Instant};

use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cost::{Cost, OptimizationObjective, StateValidityChecker};
use crate::spatial::{Frame, KdTree};

/// Outcome of a planning query, as in OMPL.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PlannerStatus {
    /// The path ends at the goal.
    ExactSolution,
    /// The goal was not reached; the path ends at the tree node closest to it.
    ApproximateSolution,
    /// The budget ran out before the tree got any closer to the goal than the start.
    Timeout,
    InvalidStart,
    InvalidGoal,
}

/// When to stop: any budget or condition that is set ends the run (they compose by "or").
///
/// Built from an iteration or time budget so a run always ends. An iteration is one drawn
/// sample, whether or not it adds a node. Missions use iteration
/// budgets so the result does not depend on machine load.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Termination {
    max_iterations: Option<usize>,
    max_duration: Option<Duration>,
    first_solution: bool,
    cost_target: Option<Cost>,
}

impl Termination {
    pub fn iterations(max_iterations: usize) -> Self {
        Self {
            max_iterations: Some(max_iterations),
            max_duration: None,
            first_solution: false,
            cost_target: None,
        }
    }

    pub fn time(budget: Duration) -> Self {
        Self {
            max_iterations: None,
            max_duration: Some(budget),
            first_solution: false,
            cost_target: None,
        }
    }

    pub fn or_iterations(mut self, max_iterations: usize) -> Self {
        self.max_iterations = Some(max_iterations);
        self
    }

    pub fn or_time(mut self, budget: Duration) -> Self {
        self.max_duration = Some(budget);
        self
    }

    /// Also stop as soon as the goal is reached once.
    pub fn or_first_solution(mut self) -> Self {
        self.first_solution = true;
        self
    }

    /// Also stop once the best cost is at most `bound · (1 + relative_tolerance)`.
    pub fn or_cost_within(mut self, bound: Cost, relative_tolerance: f64) -> Self {
        self.cost_target = Some(Cost(bound.0 * (1.0 + relative_tolerance)));
        self
    }

    fn should_stop(&self, iterations: usize, started: Instant, best: Option<Cost>) -> bool {
        self.max_iterations.is_some_and(|n| iterations >= n)
            || self.max_duration.is_some_and(|d| started.elapsed() >= d)
            || (self.first_solution && best.is_some())
            || self
                .cost_target
                .zip(best)
                .is_some_and(|(target, b)| b <= target)
    }
}

/// RRT* tuning; the defaults suit a 4 cm grid and a 0.3 m footprint. Fields missing from
/// a config file take their defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RrtStarConfig {
    /// Longest edge added by one extension, metres.
    pub max_step_m: f64,
    /// Probability of sampling the goal itself.
    pub goal_bias: f64,
    /// Cap on the rewiring radius, metres.
    pub max_near_radius_m: f64,
    /// Shortcut the final path where a direct edge is valid and cheaper.
    pub shortcut: bool,
    /// Uniform draws per sample until one is a valid state (1 = plain uniform sampling);
    /// not used while `connect_until_solution` explores.
    pub valid_sample_attempts: u32,
    /// Once a solution of cost `c` exists, sample only states that could lie on a cheaper
    /// one: the ellipse with the start and the goal as foci and major axis `c / k`, when the
    /// objective's lower bound is `k` times the length (Informed RRT*, Gammell et al. 2014).
    pub informed_sampling: bool,
    /// Until the first solution, draw samples uniformly and extend toward each until it is
    /// reached or blocked (RRT-Connect's greedy extension) instead of by one step.
    pub connect_until_solution: bool,
    pub seed: u64,
}

impl Default for RrtStarConfig {
    fn default() -> Self {
        Self {
            max_step_m: 0.6,
            goal_bias: 0.05,
            max_near_radius_m: 1.2,
            shortcut: true,
            valid_sample_attempts: 16,
            informed_sampling: true,
            connect_until_solution: true,
            seed: 0,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum PlannerConfigError {
    #[error("max_step_m and max_near_radius_m must be finite and positive")]
    Distance,
    #[error("goal_bias {0} must lie in [0, 1]")]
    GoalBias(f64),
    #[error("sampling box is empty or not finite")]
    Bounds,
}

/// Result of a query. `path` runs start → goal (or the closest node). With shortcutting,
/// `cost` is exactly [`path_cost`] of `path`; without, it is the tree's cost-to-come of the
/// end node, the same up to rounding. `tree_cost` is the cost of the tree path before
/// shortcutting (what other RRT* implementations report); the `first_solution_*` fields
/// describe the first tree path found.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub status: PlannerStatus,
    pub path: Vec<Point2<f64>>,
    pub cost: Cost,
    pub tree_cost: Cost,
    pub length_m: f64,
    pub iterations: usize,
    pub first_solution_iteration: Option<usize>,
    pub first_solution_cost: Option<Cost>,
}

/// An RRT* planner bound to one validity checker, one objective and one sampling box.
pub struct RrtStar<'a, V: ?Sized, O: ?Sized> {
    validity: &'a V,
    objective: &'a O,
    sample_min: Point2<f64>,
    sample_max: Point2<f64>,
    config: RrtStarConfig,
    gamma: f64,
}

const NO_PARENT: u32 = u32::MAX;

/// Two nodes closer than this are the same state.
const SAME_STATE_M: f64 = 1e-9;

impl<'a, V, O> RrtStar<'a, V, O>
where
    V: StateValidityChecker + ?Sized,
    O: OptimizationObjective + ?Sized,
{
    /// `sample_min`/`sample_max`: the box samples are drawn from (e.g.
    /// [`TraversabilityCost::sampling_bounds`](crate::TraversabilityCost::sampling_bounds)).
    pub fn new(
        validity: &'a V,
        objective: &'a O,
        (sample_min, sample_max): (Point2<f64>, Point2<f64>),
        config: RrtStarConfig,
    ) -> Result<Self, PlannerConfigError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(config.max_step_m) || !positive(config.max_near_radius_m) {
            return Err(PlannerConfigError::Distance);
        }
        if !(0.0..=1.0).contains(&config.goal_bias) {
            return Err(PlannerConfigError::GoalBias(config.goal_bias));
        }
        let extent = sample_max - sample_min;
        if !(extent.x.is_finite() && extent.y.is_finite() && extent.x >= 0.0 && extent.y >= 0.0) {
            return Err(PlannerConfigError::Bounds);
        }
        let area = (extent.x * extent.y).max(f64::MIN_POSITIVE);
        Ok(Self {
            validity,
            objective,
            sample_min,
            sample_max,
            config,
            gamma: 2.0 * 1.5f64.sqrt() * (area / std::f64::consts::PI).sqrt(),
        })
    }

    pub fn plan(&self, start: Point2<f64>, goal: Point2<f64>, termination: &Termination) -> Plan {
        self.plan_from(start, goal, None, termination)
    }

    /// Plans from scratch, first seeding the tree with `warm_start` (e.g. the previous path):
    /// each of its still-valid states is attached to its cheapest valid parent among the nodes
    /// already inserted. With the previous path from the same start, the result is never
    /// worse than that path.
    pub fn plan_from(
        &self,
        start: Point2<f64>,
        goal: Point2<f64>,
        warm_start: Option<&[Point2<f64>]>,
        termination: &Termination,
    ) -> Plan {
        let started = Instant::now();
        if !self.validity.is_valid(start) {
            return Plan::failed(PlannerStatus::InvalidStart);
        }
        if !self.validity.is_valid(goal) {
            return Plan::failed(PlannerStatus::InvalidGoal);
        }
        let mut tree = Tree::new(start, goal);
        for &p in warm_start.unwrap_or_default() {
            self.insert_warm_state(&mut tree, p);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        let mut scratch = Scratch::default();
        let mut iterations = 0;
        let mut first_solution = tree.best_goal_cost().map(|c| (0, c));
        while !termination.should_stop(iterations, started, tree.best_goal_cost()) {
            iterations += 1;
            self.iterate(&mut tree, &mut rng, &mut scratch);
            if first_solution.is_none() {
                first_solution = tree.best_goal_cost().map(|c| (iterations, c));
            }
        }
        self.finish(&tree, iterations, first_solution)
    }

    /// A sample, redrawn up to `valid_sample_attempts` times until it is a valid state
    /// (OMPL's valid-state sampler): in narrow passages (a 0.9 m walkway for a 0.6 m
    /// footprint) most uniform samples are useless, and a state check is cheap next to an
    /// edge. Uniform over the box, or over the informed set once `informed` is given.
    fn valid_sample(&self, rng: &mut ChaCha8Rng, informed: Option<&Ellipse>) -> Point2<f64> {
        let mut sample = self.draw(rng, informed);
        for _ in 1..self.config.valid_sample_attempts.max(1) {
            if self.validity.is_valid(sample) {
                break;
            }
            sample = self.draw(rng, informed);
        }
        sample
    }

    fn draw(&self, rng: &mut ChaCha8Rng, informed: Option<&Ellipse>) -> Point2<f64> {
        let (min, max) = (self.sample_min, self.sample_max);
        let uniform = |rng: &mut ChaCha8Rng| {
            Point2::new(
                rng.random_range(min.x..=max.x),
                rng.random_range(min.y..=max.y),
            )
        };
        let Some(ellipse) = informed else {
            return uniform(rng);
        };
        let in_box = |p: Point2<f64>| p.x >= min.x && p.y >= min.y && p.x <= max.x && p.y <= max.y;
        // Direct sampling when the ellipse is the smaller set, else the box with rejection
        // (as OMPL's informed samplers do); a bounded number of tries either way.
        let direct = ellipse.area() < (max.x - min.x) * (max.y - min.y);
        let draw = |rng: &mut ChaCha8Rng| {
            if direct {
                ellipse.sample(rng)
            } else {
                uniform(rng)
            }
        };
        let mut p = draw(rng);
        for _ in 1..INFORMED_TRIES {
            if in_box(p) && ellipse.contains(p) {
                break;
            }
            p = draw(rng);
        }
        p
    }

    /// The informed set of the current best solution: states `x` with
    /// `lb(start, x) + lb(x, goal) < best`, an ellipse when the objective's lower bound is
    /// proportional to length.
    fn informed_set(&self, tree: &Tree) -> Option<Ellipse> {
        if !self.config.informed_sampling {
            return None;
        }
        let per_m = self.objective.lower_bound_per_m()?;
        let best = tree.best_goal_cost()?;
        (per_m > 0.0 && best.0.is_finite())
            .then(|| Ellipse::new(tree.states[0], tree.goal, best.0 / per_m))
    }

    /// The RRT* connection radius for `n` nodes in a sampled set of `area_m2`.
    fn radius(&self, n: usize, area_m2: Option<f64>) -> f64 {
        let n = n.max(2) as f64;
        // γ scales with the square root of the sampled set's measure, as OMPL's informed
        // RRT* scales it with the pruned measure: on the box's γ, a walker half a metre
        // from its goal had every one of 4000 nodes of its small ellipse within the capped
        // radius of every other, and rounds took 3.5 s instead of 0.1 s.
        let gamma = area_m2.map_or(self.gamma, |area| {
            self.gamma
                .min(2.0 * 1.5f64.sqrt() * (area / std::f64::consts::PI).sqrt())
        });
        (gamma * (n.ln() / n).sqrt()).min(self.config.max_near_radius_m)
    }

    fn iterate(&self, tree: &mut Tree, rng: &mut ChaCha8Rng, scratch: &mut Scratch) {
        let informed = self.informed_set(tree);
        // Nodes sampled from the informed set: those added since the first solution.
        scratch.informed = informed.as_ref().map(|ellipse| {
            let since = *scratch.nodes_at_solution.get_or_insert(tree.states.len());
            (ellipse.area(), tree.states.len() - since)
        });
        let connect = self.config.connect_until_solution && tree.goal_node.is_none();
        // While exploring greedily, samples are plain uniform (RRT's Voronoi bias): an
        // extension toward a blocked sample still grows the tree up to the obstacle, so
        // redrawing it only costs state checks (measured: first solutions 1.5–2× sooner on
        // the scaffold and the obstacle field, the same cost after 4000 iterations).
        let sample = if rng.random_bool(self.config.goal_bias) {
            tree.goal
        } else if connect {
            self.draw(rng, None)
        } else {
            self.valid_sample(rng, informed.as_ref())
        };
        let Some(mut from) = tree.index.nearest(sample, &mut scratch.stack) else {
            return;
        };
        // Before the first solution, keep extending toward the sample (RRT-Connect's greedy
        // step): exploration needs far fewer iterations, and each added state still gets its
        // cheapest parent and rewires its neighbours.
        loop {
            let Some((id, reached)) = self.extend(tree, from, sample, scratch) else {
                return;
            };
            if reached || !connect || tree.goal_node.is_some() {
                return;
            }
            from = id;
        }
    }

    /// One RRT* extension from node `from` toward `sample`: the new node's id and whether it
    /// is the sample itself, or `None` when nothing was added.
    fn extend(
        &self,
        tree: &mut Tree,
        from: u32,
        sample: Point2<f64>,
        scratch: &mut Scratch,
    ) -> Option<(u32, bool)> {
        let from_p = tree.states[from as usize];
        let offset = sample - from_p;
        let distance = offset.norm();
        let reached = distance <= self.config.max_step_m;
        let new = if reached {
            sample
        } else {
            from_p + offset * (self.config.max_step_m / distance)
        };
        if distance < SAME_STATE_M || !self.validity.is_valid(new) {
            return None;
        }
        let radius = match scratch.informed {
            Some((area_m2, sampled)) => self.radius(sampled, Some(area_m2)),
            None => self.radius(tree.states.len(), None),
        };
        scratch.near.clear();
        tree.index.near(
            new,
            radius.max(distance.min(self.config.max_step_m)),
            &mut scratch.stack,
            &mut scratch.near,
        );
        if scratch
            .near
            .iter()
            .any(|&id| (tree.states[id as usize] - new).norm() < SAME_STATE_M)
        {
            return None;
        }
        let (parent, edge) = self.cheapest_parent(tree, new, scratch)?;
        let id = tree.push(new, parent, edge);
        self.rewire(tree, id, parent, scratch);
        Some((id, reached))
    }

    /// The near node giving `new` the lowest cost-to-come, visiting candidates by lower
    /// bound; every exact edge it evaluates is kept in `scratch.edges` for the rewiring.
    fn cheapest_parent(
        &self,
        tree: &Tree,
        new: Point2<f64>,
        scratch: &mut Scratch,
    ) -> Option<(u32, Cost)> {
        let Scratch {
            near,
            candidates,
            edges,
            ..
        } = scratch;
        candidates.clear();
        candidates.extend(near.iter().enumerate().map(|(k, &id)| {
            let p = tree.states[id as usize];
            (
                tree.cost[id as usize] + self.objective.edge_cost_lower_bound(p, new).0,
                k as u32,
            )
        }));
        candidates.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        edges.clear();
        edges.resize(near.len(), Edge::Unknown);
        let mut best: Option<(f64, u32, Cost)> = None;
        for &(bound, k) in candidates.iter() {
            if best.is_some_and(|(c, _, _)| bound >= c) {
                break;
            }
            let id = near[k as usize];
            let edge = self.objective.edge_cost(tree.states[id as usize], new);
            edges[k as usize] = edge.map_or(Edge::Invalid, Edge::Valid);
            if let Some(edge) = edge {
                let total = tree.cost[id as usize] + edge.0;
                if best.is_none_or(|(c, _, _)| total < c) {
                    best = Some((total, id, edge));
                }
            }
        }
        best.map(|(_, id, edge)| (id, edge))
    }

    fn rewire(&self, tree: &mut Tree, new: u32, parent: u32, scratch: &Scratch) {
        let p_new = tree.states[new as usize];
        let symmetric = self.objective.is_symmetric();
        for (k, &id) in scratch.near.iter().enumerate() {
            if id == parent {
                continue;
            }
            let p = tree.states[id as usize];
            let via_new =
                tree.cost[new as usize] + self.objective.edge_cost_lower_bound(p_new, p).0;
            if via_new >= tree.cost[id as usize] {
                continue;
            }
            let edge = match scratch.edges.get(k) {
                Some(Edge::Valid(c)) if symmetric => Some(*c),
                Some(Edge::Invalid) if symmetric => None,
                _ => self.objective.edge_cost(p_new, p),
            };
            if let Some(edge) = edge
                && tree.cost[new as usize] + edge.0 < tree.cost[id as usize]
            {
                tree.reparent(id, new, edge);
            }
        }
    }

    fn insert_warm_state(&self, tree: &mut Tree, p: Point2<f64>) {
        if !self.validity.is_valid(p) || tree.states.iter().any(|q| (q - p).norm() < SAME_STATE_M) {
            return;
        }
        let mut scratch = Scratch {
            near: (0..tree.states.len() as u32).collect(),
            ..Scratch::default()
        };
        if let Some((parent, edge)) = self.cheapest_parent(tree, p, &mut scratch) {
            tree.push(p, parent, edge);
        }
    }

    fn finish(
        &self,
        tree: &Tree,
        iterations: usize,
        first_solution: Option<(usize, Cost)>,
    ) -> Plan {
        let (status, end) = match tree.goal_node {
            Some(goal) => (PlannerStatus::ExactSolution, goal),
            None if tree.closest_to_goal != 0 => {
                (PlannerStatus::ApproximateSolution, tree.closest_to_goal)
            }
            None => {
                return Plan {
                    iterations,
                    ..Plan::failed(PlannerStatus::Timeout)
                };
            }
        };
        let nodes = tree.path_nodes(end);
        let mut path: Vec<Point2<f64>> = nodes.iter().map(|&n| tree.states[n as usize]).collect();
        let tree_cost = Cost(tree.cost[end as usize]);
        let mut cost = tree_cost;
        if self.config.shortcut {
            let prefix = nodes.iter().map(|&n| tree.cost[n as usize]).collect();
            (path, cost) = shortcut(self.objective, path, prefix);
        }
        Plan {
            status,
            cost,
            tree_cost,
            length_m: path.windows(2).map(|w| (w[1] - w[0]).norm()).sum(),
            path,
            iterations,
            first_solution_iteration: first_solution.map(|(i, _)| i),
            first_solution_cost: first_solution.map(|(_, c)| c),
        }
    }
}

impl Plan {
    fn failed(status: PlannerStatus) -> Self {
        Plan {
            status,
            path: Vec::new(),
            cost: Cost::INFINITY,
            tree_cost: Cost::INFINITY,
            length_m: 0.0,
            iterations: 0,
            first_solution_iteration: None,
            first_solution_cost: None,
        }
    }
}

/// Total cost of a polyline, `None` if an edge is invalid. An empty or one-point path costs 0.
pub fn path_cost<O: OptimizationObjective + ?Sized>(
    objective: &O,
    path: &[Point2<f64>],
) -> Option<Cost> {
    path.windows(2).try_fold(Cost::ZERO, |acc, w| {
        Some(acc + objective.edge_cost(w[0], w[1])?)
    })
}

/// Greedy shortcutting: from each kept state, jump to the farthest later state whose direct
/// edge is valid and cheaper than the sub-path it replaces. `prefix[i]` is the cost of the
/// path up to state `i` (the tree's cost-to-come). Returns the path and its cost, which is
/// exactly [`path_cost`] of it: every kept edge is evaluated forward once and summed in
/// order. Never raises the cost.
fn shortcut<O: OptimizationObjective + ?Sized>(
    objective: &O,
    path: Vec<Point2<f64>>,
    prefix: Vec<f64>,
) -> (Vec<Point2<f64>>, Cost) {
    let mut kept = Vec::with_capacity(path.len());
    let mut total = Cost::ZERO;
    let mut i = 0;
    while i + 1 < path.len() {
        kept.push(path[i]);
        let mut next = None;
        for j in (i + 2..path.len()).rev() {
            let replaced = prefix[j] - prefix[i];
            if let Some(c) = objective
                .edge_cost(path[i], path[j])
                .filter(|c| c.0 < replaced - 1e-12)
            {
                next = Some((j, c));
                break;
            }
        }
        let (j, edge) = next.unwrap_or_else(|| {
            let edge = objective.edge_cost(path[i], path[i + 1]);
            (i + 1, edge.unwrap_or(Cost(prefix[i + 1] - prefix[i])))
        });
        total = total + edge;
        i = j;
    }
    kept.extend(path.last().copied());
    (kept, total)
}

#[derive(Default)]
struct Scratch {
    stack: Vec<Frame>,
    near: Vec<u32>,
    /// (lower bound on the cost through the candidate, index into `near`).
    candidates: Vec<(f64, u32)>,
    /// The edge from each `near` node to the new state, as far as it was evaluated.
    edges: Vec<Edge>,
    /// The informed set's area and the nodes sampled from it, once there is a solution.
    informed: Option<(f64, usize)>,
    /// The tree's size when the informed sampling began.
    nodes_at_solution: Option<usize>,
}

#[derive(Debug, Clone, Copy)]
enum Edge {
    Unknown,
    Invalid,
    Valid(Cost),
}

/// Draws per informed sample before giving up on landing inside both the ellipse and the box.
const INFORMED_TRIES: usize = 32;

/// The set `{x : |x − f1| + |x − f2| ≤ major_m}`.
#[derive(Debug, Clone, Copy)]
struct Ellipse {
    f1: Point2<f64>,
    f2: Point2<f64>,
    centre: Point2<f64>,
    /// Unit vector along the major axis.
    axis: nalgebra::Vector2<f64>,
    major_m: f64,
    /// Semi-axes.
    a_m: f64,
    b_m: f64,
}

impl Ellipse {
    fn new(f1: Point2<f64>, f2: Point2<f64>, major_m: f64) -> Self {
        let d = f2 - f1;
        let focal = d.norm();
        let axis = if focal > 0.0 {
            d / focal
        } else {
            nalgebra::Vector2::x()
        };
        let major_m = major_m.max(focal);
        let a_m = major_m / 2.0;
        Self {
            f1,
            f2,
            centre: nalgebra::center(&f1, &f2),
            axis,
            major_m,
            a_m,
            b_m: (a_m * a_m - focal * focal / 4.0).max(0.0).sqrt(),
        }
    }

    fn area(&self) -> f64 {
        std::f64::consts::PI * self.a_m * self.b_m
    }

    fn contains(&self, p: Point2<f64>) -> bool {
        (p - self.f1).norm() + (p - self.f2).norm() <= self.major_m
    }

    /// Uniform over the ellipse: a uniform point of the unit disc, scaled and rotated.
    fn sample(&self, rng: &mut ChaCha8Rng) -> Point2<f64> {
        let r = rng.random::<f64>().sqrt();
        let theta = rng.random_range(0.0..std::f64::consts::TAU);
        let (x, y) = (r * theta.cos() * self.a_m, r * theta.sin() * self.b_m);
        let normal = nalgebra::Vector2::new(-self.axis.y, self.axis.x);
        self.centre + self.axis * x + normal * y
    }
}

/// Nodes in struct-of-arrays form; node 0 is the start.
struct Tree {
    goal: Point2<f64>,
    states: Vec<Point2<f64>>,
    parent: Vec<u32>,
    /// Cost-to-come from the start.
    cost: Vec<f64>,
    children: Vec<Vec<u32>>,
    index: KdTree,
    goal_node: Option<u32>,
    closest_to_goal: u32,
}

impl Tree {
    fn new(start: Point2<f64>, goal: Point2<f64>) -> Self {
        let mut index = KdTree::new();
        index.insert(0, start);
        let mut tree = Tree {
            goal,
            states: vec![start],
            parent: vec![NO_PARENT],
            cost: vec![0.0],
            children: vec![Vec::new()],
            index,
            goal_node: None,
            closest_to_goal: 0,
        };
        if (start - goal).norm() < SAME_STATE_M {
            tree.goal_node = Some(0);
        }
        tree
    }

    fn push(&mut self, p: Point2<f64>, parent: u32, edge: Cost) -> u32 {
        let id = self.states.len() as u32;
        self.states.push(p);
        self.parent.push(parent);
        self.cost.push(self.cost[parent as usize] + edge.0);
        self.children.push(Vec::new());
        self.children[parent as usize].push(id);
        self.index.insert(id, p);
        let to_goal = |q: Point2<f64>| (q - self.goal).norm();
        if to_goal(p) < SAME_STATE_M {
            self.goal_node = Some(id);
        }
        if to_goal(p) < to_goal(self.states[self.closest_to_goal as usize]) {
            self.closest_to_goal = id;
        }
        id
    }

    fn reparent(&mut self, id: u32, new_parent: u32, edge: Cost) {
        let old = self.parent[id as usize];
        let siblings = &mut self.children[old as usize];
        if let Some(k) = siblings.iter().position(|&c| c == id) {
            siblings.swap_remove(k);
        }
        self.children[new_parent as usize].push(id);
        self.parent[id as usize] = new_parent;
        let delta = self.cost[new_parent as usize] + edge.0 - self.cost[id as usize];
        let mut stack = vec![id];
        while let Some(n) = stack.pop() {
            self.cost[n as usize] += delta;
            stack.extend_from_slice(&self.children[n as usize]);
        }
    }

    fn best_goal_cost(&self) -> Option<Cost> {
        self.goal_node.map(|g| Cost(self.cost[g as usize]))
    }

    /// Node ids from the start to `end`.
    fn path_nodes(&self, end: u32) -> Vec<u32> {
        let mut path = Vec::new();
        let mut n = end;
        while n != NO_PARENT {
            path.push(n);
            n = self.parent[n as usize];
        }
        path.reverse();
        path
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cost::{TraversabilityCost, TraversabilityParams};
    use terrain::grid::{Grid, GridGeometry};

    fn open_map() -> TraversabilityCost {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(4.0, 3.0), 0.05);
        let mut g = Grid::filled(geo, 1.0f32);
        // A wall with a gap at the top.
        for c in geo.bounds().iter() {
            let p = geo.center_of(c);
            if (1.9..2.1).contains(&p.x) && p.y < 2.0 {
                g[c] = 0.0;
            }
        }
        TraversabilityCost::new(&g, TraversabilityParams::default()).unwrap()
    }

    fn planner(
        cost: &TraversabilityCost,
        seed: u64,
    ) -> RrtStar<'_, TraversabilityCost, TraversabilityCost> {
        RrtStar::new(
            cost,
            cost,
            cost.sampling_bounds(),
            RrtStarConfig {
                seed,
                ..Default::default()
            },
        )
        .unwrap()
    }

    #[test]
    fn typed_statuses_for_bad_queries() {
        let cost = open_map();
        let rrt = planner(&cost, 1);
        let t = Termination::iterations(500);
        let ok = Point2::new(0.5, 0.5);
        assert_eq!(
            rrt.plan(Point2::new(2.0, 1.0), ok, &t).status,
            PlannerStatus::InvalidStart
        );
        assert_eq!(
            rrt.plan(Point2::new(-1.0, 1.0), ok, &t).status,
            PlannerStatus::InvalidStart
        );
        assert_eq!(
            rrt.plan(ok, Point2::new(2.0, 0.5), &t).status,
            PlannerStatus::InvalidGoal
        );
        assert_eq!(
            rrt.plan(ok, Point2::new(3.9, 2.9), &t).status,
            PlannerStatus::InvalidGoal
        );
        let found = rrt.plan(ok, Point2::new(3.5, 0.5), &Termination::iterations(3000));
        assert_eq!(found.status, PlannerStatus::ExactSolution);
        assert_eq!(found.path.first(), Some(&ok));
        assert_eq!(found.path.last(), Some(&Point2::new(3.5, 0.5)));
        assert_eq!(path_cost(&cost, &found.path), Some(found.cost));
        assert!(found.first_solution_cost.unwrap() >= found.cost);
    }

    #[test]
    fn unreachable_goal_gives_approximate_solution() {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(4.0, 3.0), 0.05);
        let mut g = Grid::filled(geo, 1.0f32);
        for c in geo.bounds().iter() {
            if (1.9..2.1).contains(&geo.center_of(c).x) {
                g[c] = 0.0;
            }
        }
        let cost = TraversabilityCost::new(&g, TraversabilityParams::default()).unwrap();
        let plan = planner(&cost, 2).plan(
            Point2::new(0.5, 1.5),
            Point2::new(3.5, 1.5),
            &Termination::iterations(2000),
        );
        assert_eq!(plan.status, PlannerStatus::ApproximateSolution);
        let end = *plan.path.last().unwrap();
        // Blocked centres start at x = 1.925, so footprint centres stop at 1.625.
        assert!(
            end.x <= 1.625 && end.x > 1.3,
            "closest node {end:?} should sit at the wall"
        );
    }

    #[test]
    fn termination_conditions_compose() {
        let cost = open_map();
        let rrt = planner(&cost, 3);
        let (s, g) = (Point2::new(0.5, 0.5), Point2::new(3.5, 0.5));
        let first = rrt.plan(s, g, &Termination::iterations(100_000).or_first_solution());
        assert_eq!(Some(first.iterations), first.first_solution_iteration);
        let bound = Cost(
            2.0 * (first
                .path
                .windows(2)
                .map(|w| (w[1] - w[0]).norm())
                .sum::<f64>()),
        );
        let within = rrt.plan(
            s,
            g,
            &Termination::iterations(100_000).or_cost_within(bound, 0.5),
        );
        assert!(
            within.iterations <= first.iterations,
            "a looser target cannot take longer"
        );
        let timed = rrt.plan(s, g, &Termination::time(Duration::from_millis(20)));
        assert_eq!(timed.status, PlannerStatus::ExactSolution);
        assert_eq!(
            rrt.plan(s, g, &Termination::iterations(0)).status,
            PlannerStatus::Timeout
        );
    }

    #[test]
    fn warm_start_is_never_worse() {
        let cost = open_map();
        let (s, g) = (Point2::new(0.5, 0.5), Point2::new(3.5, 0.5));
        for seed in 0..4 {
            let rrt = planner(&cost, seed);
            let previous = rrt.plan(s, g, &Termination::iterations(800));
            assert_eq!(previous.status, PlannerStatus::ExactSolution);
            let fresh = planner(&cost, seed + 100);
            let warm = fresh.plan_from(s, g, Some(&previous.path), &Termination::iterations(50));
            assert_eq!(warm.status, PlannerStatus::ExactSolution);
            assert!(
                warm.cost.0 <= previous.cost.0 + 1e-9,
                "{:?} > {:?}",
                warm.cost,
                previous.cost
            );
            assert_eq!(warm.first_solution_iteration, Some(0));

            // Replanning from a point the robot reached along the old path (valid: it lies on a
            // valid edge): the new plan is no worse than walking the old path's remaining poses.
            let moved = nalgebra::center(&previous.path[0], &previous.path[1]);
            let remaining = crate::trim_passed_poses(&previous.path, moved);
            let mut via_old = vec![moved];
            via_old.extend_from_slice(remaining);
            let old_cost = path_cost(&cost, &via_old).unwrap();
            let replanned = fresh.plan_from(moved, g, Some(remaining), &Termination::iterations(0));
            assert_eq!(replanned.status, PlannerStatus::ExactSolution);
            assert!(replanned.cost.0 <= old_cost.0 + 1e-9);
        }
    }

    /// 20 × 20 m of open terrain with a 1 m disc between the start and the goal, which sit
    /// far apart in a box much larger than the informed ellipse.
    fn open_field() -> TraversabilityCost {
        let geo = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(20.0, 20.0), 0.05);
        let mut g = Grid::filled(geo, 1.0f32);
        for c in geo.bounds().iter() {
            if (geo.center_of(c) - Point2::new(10.0, 10.0)).norm() <= 1.0 {
                g[c] = 0.0;
            }
        }
        TraversabilityCost::new(&g, TraversabilityParams::default()).unwrap()
    }

    fn plan_with(
        cost: &TraversabilityCost,
        config: RrtStarConfig,
        termination: &Termination,
    ) -> Plan {
        RrtStar::new(cost, cost, cost.sampling_bounds(), config)
            .unwrap()
            .plan(Point2::new(2.0, 10.0), Point2::new(18.0, 10.0), termination)
    }

    #[test]
    fn ellipse_samples_are_uniform_over_the_ellipse() {
        // Foci 5 m apart, major axis 7 m: semi-axes 3.5 m and sqrt(6) m.
        let (f1, f2) = (Point2::new(1.0, 2.0), Point2::new(4.0, 6.0));
        let e = Ellipse::new(f1, f2, 7.0);
        assert!((e.area() - std::f64::consts::PI * 3.5 * 6f64.sqrt()).abs() < 1e-12);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 40_000;
        let normal = nalgebra::Vector2::new(-0.8, 0.6);
        let (mut su, mut sv, mut suu, mut svv, mut suv) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            let p = e.sample(&mut rng);
            assert!((p - f1).norm() + (p - f2).norm() <= 7.0 + 1e-12);
            let d = p - e.centre;
            let (u, v) = (d.dot(&nalgebra::Vector2::new(0.6, 0.8)), d.dot(&normal));
            (su, sv, suu, svv, suv) = (su + u, sv + v, suu + u * u, svv + v * v, suv + u * v);
        }
        let n = f64::from(n);
        // A uniform ellipse with semi-axes a, b has E[u²] = a²/4 and E[v²] = b²/4.
        assert!((su / n).abs() < 0.03 && (sv / n).abs() < 0.03);
        assert!(((suu / n) / (3.5 * 3.5 / 4.0) - 1.0).abs() < 0.03);
        assert!(((svv / n) / (6.0 / 4.0) - 1.0).abs() < 0.03);
        assert!((suv / n).abs() < 0.03);
    }

    #[test]
    fn informed_sampling_converges_faster() {
        let cost = open_field();
        let budget = Termination::iterations(1500);
        // No path is shorter than the straight line: 16 m at cost 2 per metre.
        let bound = 32.0;
        let (mut informed, mut uniform) = (0.0, 0.0);
        for seed in 0..6 {
            let config = RrtStarConfig {
                seed,
                shortcut: false,
                ..Default::default()
            };
            let with = plan_with(&cost, config, &budget);
            let without = plan_with(
                &cost,
                RrtStarConfig {
                    informed_sampling: false,
                    ..config
                },
                &budget,
            );
            assert_eq!(with.status, PlannerStatus::ExactSolution);
            informed += with.cost.0 - bound;
            uniform += without.cost.0 - bound;
        }
        assert!(
            informed < 0.7 * uniform,
            "excess over the straight line: informed {informed:.3}, uniform {uniform:.3}"
        );
    }

    #[test]
    fn greedy_extension_finds_a_first_solution_in_fewer_iterations() {
        let cost = open_field();
        let first = Termination::iterations(20_000).or_first_solution();
        let (mut connect, mut single) = (0, 0);
        for seed in 0..8 {
            let config = RrtStarConfig {
                seed,
                ..Default::default()
            };
            let with = plan_with(&cost, config, &first);
            let without = plan_with(
                &cost,
                RrtStarConfig {
                    connect_until_solution: false,
                    ..config
                },
                &first,
            );
            assert_eq!(with.status, PlannerStatus::ExactSolution);
            assert_eq!(without.status, PlannerStatus::ExactSolution);
            connect += with.first_solution_iteration.unwrap();
            single += without.first_solution_iteration.unwrap();
        }
        assert!(
            2 * connect < single,
            "iterations to a first solution: greedy {connect}, one step {single}"
        );
    }

    #[test]
    fn a_seed_gives_the_same_plan() {
        let cost = open_map();
        let (s, g) = (Point2::new(0.5, 0.5), Point2::new(3.5, 0.5));
        let a = planner(&cost, 5).plan(s, g, &Termination::iterations(1500));
        let b = planner(&cost, 5).plan(s, g, &Termination::iterations(1500));
        assert_eq!(a, b);
        let c = planner(&cost, 6).plan(s, g, &Termination::iterations(1500));
        assert_ne!(a.path, c.path, "another seed explores differently");
    }

    #[test]
    fn config_files_without_the_new_switches_still_load() {
        let old = r#"{"max_step_m": 0.5, "goal_bias": 0.1, "max_near_radius_m": 1.0,
            "shortcut": false, "valid_sample_attempts": 4, "seed": 3}"#;
        let config: RrtStarConfig = serde_json::from_str(old).unwrap();
        assert_eq!(
            config,
            RrtStarConfig {
                max_step_m: 0.5,
                goal_bias: 0.1,
                max_near_radius_m: 1.0,
                shortcut: false,
                valid_sample_attempts: 4,
                seed: 3,
                ..Default::default()
            }
        );
        assert!(serde_json::from_str::<RrtStarConfig>(r#"{"max_stepm": 0.5}"#).is_err());
    }

    #[test]
    fn shortcut_straightens_a_zigzag() {
        let cost = open_map();
        let zigzag: Vec<_> = (0..6)
            .map(|i| Point2::new(0.5 + 0.2 * i as f64, if i % 2 == 0 { 2.4 } else { 2.6 }))
            .collect();
        let before = path_cost(&cost, &zigzag).unwrap();
        let mut prefix = vec![0.0];
        for w in zigzag.windows(2) {
            prefix.push(prefix[prefix.len() - 1] + cost.edge_cost(w[0], w[1]).unwrap().0);
        }
        let (short, short_cost) = shortcut(&cost, zigzag.clone(), prefix);
        assert_eq!(path_cost(&cost, &short), Some(short_cost));
        assert_eq!(short.first(), zigzag.first());
        assert_eq!(short.last(), zigzag.last());
        assert!(short.len() < zigzag.len());
        assert!(path_cost(&cost, &short).unwrap() < before);
        let d = (short[1] - short[0]).normalize();
        assert!(d.x > 0.9);
    }
}
