//! RRT* (Karaman & Frazzoli 2011) over the footprint centre (x, y), paper II-E.
//!
//! Each iteration samples the box (the goal with probability `goal_bias`), steers from the
//! nearest node by at most `max_step_m`, picks the cheapest valid parent among the nodes within
//! `r(n) = min(γ·sqrt(ln n / n), max_near_radius_m)` with
//! `γ = 2·sqrt(1.5)·sqrt(area/π)` (the RRT* bound for d = 2, with the box area as an upper
//! bound on the free area), and rewires those nodes through the new one when that is cheaper.
//! Candidates are visited in order of the objective's lower bound so most exact edge
//! evaluations are skipped. Runs are repeatable: the sampler is a seeded ChaCha8.

use std::time::{Duration, Instant};

use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cost::{Cost, OptimizationObjective, StateValidityChecker};
use crate::spatial::BucketIndex;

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

/// RRT* tuning; the defaults suit a 4 cm grid and a 0.3 m footprint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RrtStarConfig {
    /// Longest edge added by one extension, metres.
    pub max_step_m: f64,
    /// Probability of sampling the goal itself.
    pub goal_bias: f64,
    /// Cap on the rewiring radius, metres.
    pub max_near_radius_m: f64,
    /// Shortcut the final path where a direct edge is valid and cheaper.
    pub shortcut: bool,
    /// Uniform draws per sample until one is a valid state (1 = plain uniform sampling).
    pub valid_sample_attempts: u32,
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

/// Result of a query. `path` runs start → goal (or the closest node); `cost` is its cost
/// after shortcutting, `tree_cost` the cost of the tree path it was shortcut from (what
/// other RRT* implementations report), the `first_solution_*` fields describe the first
/// tree path found.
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
        let mut tree = Tree::new(
            start,
            goal,
            self.sample_min,
            self.sample_max,
            self.config.max_near_radius_m,
        );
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

    /// A uniform sample, redrawn up to `valid_sample_attempts` times until it is a valid
    /// state (OMPL's valid-state sampler): in narrow passages (a 0.9 m walkway for a 0.6 m
    /// footprint) most uniform samples are useless, and this is cheap next to an edge check.
    fn valid_sample(&self, rng: &mut ChaCha8Rng) -> Point2<f64> {
        let mut draw = || {
            Point2::new(
                rng.random_range(self.sample_min.x..=self.sample_max.x),
                rng.random_range(self.sample_min.y..=self.sample_max.y),
            )
        };
        let mut sample = draw();
        for _ in 1..self.config.valid_sample_attempts.max(1) {
            if self.validity.is_valid(sample) {
                break;
            }
            sample = draw();
        }
        sample
    }

    fn iterate(&self, tree: &mut Tree, rng: &mut ChaCha8Rng, scratch: &mut Scratch) {
        let sample = if rng.random_bool(self.config.goal_bias) {
            tree.goal
        } else {
            self.valid_sample(rng)
        };
        let Some(nearest) = tree.index.nearest(sample, &tree.states) else {
            return;
        };
        let from = tree.states[nearest as usize];
        let offset = sample - from;
        let distance = offset.norm();
        let new = if distance <= self.config.max_step_m {
            sample
        } else {
            from + offset * (self.config.max_step_m / distance)
        };
        if distance < SAME_STATE_M || !self.validity.is_valid(new) {
            return;
        }
        let n = tree.states.len() as f64;
        let radius = (self.gamma * (n.ln() / n).sqrt()).min(self.config.max_near_radius_m);
        scratch.near.clear();
        tree.index.near(
            new,
            radius.max(distance.min(self.config.max_step_m)),
            &tree.states,
            &mut scratch.near,
        );
        if scratch
            .near
            .iter()
            .any(|&id| (tree.states[id as usize] - new).norm() < SAME_STATE_M)
        {
            return;
        }
        let Some((parent, edge)) =
            self.cheapest_parent(tree, new, &scratch.near, &mut scratch.candidates)
        else {
            return;
        };
        let id = tree.push(new, parent, edge);
        self.rewire(tree, id, parent, &scratch.near);
    }

    /// The near node giving `new` the lowest cost-to-come, visiting candidates by lower bound.
    fn cheapest_parent(
        &self,
        tree: &Tree,
        new: Point2<f64>,
        near: &[u32],
        candidates: &mut Vec<(f64, u32)>,
    ) -> Option<(u32, Cost)> {
        candidates.clear();
        candidates.extend(near.iter().map(|&id| {
            let p = tree.states[id as usize];
            (
                tree.cost[id as usize] + self.objective.edge_cost_lower_bound(p, new).0,
                id,
            )
        }));
        candidates.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let mut best: Option<(f64, u32, Cost)> = None;
        for &(bound, id) in candidates.iter() {
            if best.is_some_and(|(c, _, _)| bound >= c) {
                break;
            }
            if let Some(edge) = self.objective.edge_cost(tree.states[id as usize], new) {
                let total = tree.cost[id as usize] + edge.0;
                if best.is_none_or(|(c, _, _)| total < c) {
                    best = Some((total, id, edge));
                }
            }
        }
        best.map(|(_, id, edge)| (id, edge))
    }

    fn rewire(&self, tree: &mut Tree, new: u32, parent: u32, near: &[u32]) {
        let p_new = tree.states[new as usize];
        for &id in near {
            if id == parent {
                continue;
            }
            let p = tree.states[id as usize];
            let via_new =
                tree.cost[new as usize] + self.objective.edge_cost_lower_bound(p_new, p).0;
            if via_new >= tree.cost[id as usize] {
                continue;
            }
            if let Some(edge) = self.objective.edge_cost(p_new, p)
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
        let all: Vec<u32> = (0..tree.states.len() as u32).collect();
        let mut candidates = Vec::new();
        if let Some((parent, edge)) = self.cheapest_parent(tree, p, &all, &mut candidates) {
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
        let mut path = tree.path_to(end);
        let tree_cost = Cost(tree.cost[end as usize]);
        if self.config.shortcut {
            path = shortcut(self.objective, path);
        }
        Plan {
            status,
            cost: path_cost(self.objective, &path).unwrap_or(tree_cost),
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
/// edge is valid and cheaper than the sub-path it replaces. Never raises the cost.
fn shortcut<O: OptimizationObjective + ?Sized>(
    objective: &O,
    path: Vec<Point2<f64>>,
) -> Vec<Point2<f64>> {
    let mut prefix = vec![0.0];
    for w in path.windows(2) {
        let edge = objective
            .edge_cost(w[0], w[1])
            .map_or(f64::INFINITY, |c| c.0);
        prefix.push(prefix[prefix.len() - 1] + edge);
    }
    let mut kept = Vec::with_capacity(path.len());
    let mut i = 0;
    while i + 1 < path.len() {
        kept.push(path[i]);
        let mut next = i + 1;
        for j in (i + 2..path.len()).rev() {
            let replaced = prefix[j] - prefix[i];
            if objective
                .edge_cost(path[i], path[j])
                .is_some_and(|c| c.0 < replaced - 1e-12)
            {
                next = j;
                break;
            }
        }
        i = next;
    }
    kept.extend(path.last().copied());
    kept
}

#[derive(Default)]
struct Scratch {
    near: Vec<u32>,
    candidates: Vec<(f64, u32)>,
}

/// Nodes in struct-of-arrays form; node 0 is the start.
struct Tree {
    goal: Point2<f64>,
    states: Vec<Point2<f64>>,
    parent: Vec<u32>,
    /// Cost-to-come from the start.
    cost: Vec<f64>,
    children: Vec<Vec<u32>>,
    index: BucketIndex,
    goal_node: Option<u32>,
    closest_to_goal: u32,
}

impl Tree {
    fn new(
        start: Point2<f64>,
        goal: Point2<f64>,
        min: Point2<f64>,
        max: Point2<f64>,
        radius_m: f64,
    ) -> Self {
        let mut index = BucketIndex::new(min, max, radius_m / 2.0);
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

    fn path_to(&self, end: u32) -> Vec<Point2<f64>> {
        let mut path = Vec::new();
        let mut n = end;
        while n != NO_PARENT {
            path.push(self.states[n as usize]);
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

    #[test]
    fn shortcut_straightens_a_zigzag() {
        let cost = open_map();
        let zigzag: Vec<_> = (0..6)
            .map(|i| Point2::new(0.5 + 0.2 * i as f64, if i % 2 == 0 { 2.4 } else { 2.6 }))
            .collect();
        let before = path_cost(&cost, &zigzag).unwrap();
        let short = shortcut(&cost, zigzag.clone());
        assert_eq!(short.first(), zigzag.first());
        assert_eq!(short.last(), zigzag.last());
        assert!(short.len() < zigzag.len());
        assert!(path_cost(&cost, &short).unwrap() < before);
        let d = (short[1] - short[0]).normalize();
        assert!(d.x > 0.9);
    }
}
