//! When to plan and which plan to walk: replanning on a period and when the map changes
//! along the path, warm-started with the previous path, trimmed by the 90° rule.
//!
//! Plans live in the map frame. The caller moves them into the odometry frame for the
//! follower, so a map correction moves the plan and never the control-frame pose.

use nalgebra::Point2;
use navigation::{
    Cost, OptimizationObjective, PlannerStatus, RrtStar, RrtStarConfig, StateValidityChecker,
    Termination, TraversabilityCost, TraversabilityParams as FootprintParams, path_cost,
    trim_passed_poses,
};
use serde::{Deserialize, Serialize};
use terrain::{CellRect, Grid};

/// Which planner the walker uses; `StraightLine` is the control that ignores the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PlannerKind {
    RrtStar,
    StraightLine,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavigatorConfig {
    pub planner: PlannerKind,
    pub replan_period_s: f64,
    /// Iteration budget of a plan (not a time budget: verdicts must not depend on load).
    pub iterations: usize,
    pub rrt: RrtStarConfig,
    pub footprint: FootprintParams,
    /// How far to look for a valid start when the footprint at the robot touches a
    /// blocked cell (a fresh laser return, an edge the robot stands close to).
    pub start_search_radius_m: f64,
    /// How far from the goal to aim instead while the goal itself reads as blocked (a
    /// noisy or half-mapped neighbourhood); the walker keeps replanning for the goal.
    pub goal_search_radius_m: f64,
    /// Wait after a failed planning round before the next one; it doubles with each
    /// failure in a row up to `max_retry_after_failure_s`. A round that finds no path
    /// searches the whole map (the grid search is complete), so a walker that stays cut
    /// off must not repeat it at the first wait's rate.
    pub retry_after_failure_s: f64,
    pub max_retry_after_failure_s: f64,
    /// A stand-in this close to a goal that reads as blocked counts as the goal: the
    /// footprint's margin to an obstacle beside the goal, seen through a pose estimate
    /// a few centimetres off, must not keep the walker from ever arriving. At 0.15 m a
    /// rubble walker stood on a stand-in 0.18 m off (one more 5 cm search ring) until
    /// its time limit; 0.2 m leaves 0.1 m of the 0.3 m success radius for pose error.
    pub arrival_radius_m: f64,
    /// How long the grid search must keep finding no way to the goal on a complete map
    /// before the walker gives up on it (a reading that blocks the way for a moment is
    /// not a proof).
    pub unreachable_after_s: f64,
}

impl Default for NavigatorConfig {
    fn default() -> Self {
        Self {
            planner: PlannerKind::RrtStar,
            replan_period_s: 2.0,
            iterations: 4000,
            rrt: RrtStarConfig::default(),
            // The circle around the feet (±0.25, ±0.15 m) with a little margin.
            footprint: FootprintParams {
                footprint_radius_m: 0.28,
                ..FootprintParams::default()
            },
            start_search_radius_m: 0.25,
            goal_search_radius_m: 0.6,
            retry_after_failure_s: 0.5,
            max_retry_after_failure_s: 8.0,
            arrival_radius_m: 0.2,
            unreachable_after_s: 5.0,
        }
    }
}

/// What one planning round decided.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanDecision {
    /// The new plan replaces the old one (`changed` when the route differs).
    Adopted { cost: Cost, changed: bool },
    /// The current path is still valid and no worse than the new plan.
    Kept,
    /// No valid path from here; the walker must stand still.
    NoPath(PlannerStatus),
}

/// Planning state of one walker.
pub struct Navigator {
    config: NavigatorConfig,
    goal: Point2<f64>,
    path_in_map: Vec<Point2<f64>>,
    last_plan_s: Option<f64>,
    last_failure_s: Option<f64>,
    failures_in_a_row: u32,
    /// Whether the current path ends at the goal (or a stand-in within the arrival radius).
    aims_at_goal: bool,
    /// Since when every round found no way at all (grid search included), and why.
    unreachable_since: Option<(f64, String)>,
    rounds: u64,
    replans: u32,
}

impl Navigator {
    pub fn new(config: NavigatorConfig, goal: Point2<f64>) -> Self {
        Self {
            config,
            goal,
            path_in_map: Vec::new(),
            last_plan_s: None,
            last_failure_s: None,
            failures_in_a_row: 0,
            aims_at_goal: false,
            unreachable_since: None,
            rounds: 0,
            replans: 0,
        }
    }

    pub fn path_in_map(&self) -> &[Point2<f64>] {
        &self.path_in_map
    }

    pub fn replans(&self) -> u32 {
        self.replans
    }

    /// Since when (and why) every planning round has found that no path exists on the
    /// current map: the any-angle grid search, which is complete on the grid and treats
    /// unknown cells as passable, found none, or no footprint fits near the goal.
    pub fn unreachable_since(&self) -> Option<(f64, &str)> {
        self.unreachable_since
            .as_ref()
            .map(|(t, why)| (*t, why.as_str()))
    }

    /// True when the current path ends at the goal rather than at a stand-in away from it.
    pub fn aims_at_goal(&self) -> bool {
        self.aims_at_goal && !self.path_in_map.is_empty()
    }

    /// True when a planning round is due: no plan yet, the period elapsed, or the map
    /// changed under the current path so that it is no longer valid.
    pub fn is_due(&self, now_s: f64, changed: CellRect, cost: &TraversabilityCost) -> bool {
        if self
            .last_failure_s
            .is_some_and(|t| now_s - t < self.retry_wait_s())
        {
            return false;
        }
        let Some(last) = self.last_plan_s else {
            return true;
        };
        let period_s = if self.aims_at_goal {
            self.config.replan_period_s
        } else {
            self.config.retry_after_failure_s
        };
        if self.path_in_map.is_empty() || now_s - last >= period_s {
            return true;
        }
        !changed.is_empty()
            && touches(&self.path_in_map, changed, cost)
            && !path_is_valid(cost, &self.path_in_map)
    }

    /// Plans from `robot_in_map` and adopts the new plan when the old one is invalid or
    /// the new one is cheaper on the current map.
    pub fn plan(
        &mut self,
        now_s: f64,
        robot_in_map: Point2<f64>,
        cost: &TraversabilityCost,
    ) -> PlanDecision {
        self.last_plan_s = Some(now_s);
        self.rounds += 1;
        if self.config.planner == PlannerKind::StraightLine {
            let first = self.path_in_map.is_empty();
            self.path_in_map = vec![robot_in_map, self.goal];
            self.aims_at_goal = true;
            return PlanDecision::Adopted {
                cost: Cost(0.0),
                changed: !first,
            };
        }
        let old = self.current_from(robot_in_map);
        let old_cost = old.as_deref().and_then(|p| path_cost(cost, p));
        let fresh = self.fresh_plan(robot_in_map, old.as_deref(), cost);
        match (fresh, old_cost) {
            (Ok((_, new_cost)), Some(kept)) if new_cost.0 >= kept.0 * 0.98 => PlanDecision::Kept,
            (Ok((path, new_cost)), _) => {
                let changed = !self.path_in_map.is_empty();
                if changed {
                    self.replans += 1;
                }
                self.aims_at_goal = path
                    .last()
                    .is_some_and(|end| (end - self.goal).norm() <= self.config.arrival_radius_m);
                self.path_in_map = path;
                self.last_failure_s = None;
                self.failures_in_a_row = 0;
                self.unreachable_since = None;
                PlanDecision::Adopted {
                    cost: new_cost,
                    changed,
                }
            }
            (Err(_), Some(_)) => PlanDecision::Kept,
            (Err(failure), None) => {
                self.path_in_map.clear();
                self.last_failure_s = Some(now_s);
                self.failures_in_a_row += 1;
                match failure.proof {
                    Some(why) => {
                        self.unreachable_since.get_or_insert((now_s, why));
                    }
                    None => self.unreachable_since = None,
                }
                PlanDecision::NoPath(failure.status)
            }
        }
    }

    /// How long to wait after the latest failure (see `retry_after_failure_s`).
    fn retry_wait_s(&self) -> f64 {
        let doublings = self.failures_in_a_row.saturating_sub(1).min(16);
        (self.config.retry_after_failure_s * f64::from(1u32 << doublings))
            .min(self.config.max_retry_after_failure_s)
    }

    /// The current path from the robot on, with passed poses trimmed (90° rule).
    fn current_from(&self, robot: Point2<f64>) -> Option<Vec<Point2<f64>>> {
        if self.path_in_map.len() < 2 {
            return None;
        }
        let rest = trim_passed_poses(&self.path_in_map, robot);
        let mut path = Vec::with_capacity(rest.len() + 1);
        path.push(robot);
        path.extend(rest.iter().copied().filter(|p| (p - robot).norm() > 1e-6));
        (path.len() >= 2).then_some(path)
    }

    fn fresh_plan(
        &self,
        robot: Point2<f64>,
        warm_start: Option<&[Point2<f64>]>,
        cost: &TraversabilityCost,
    ) -> Result<(Vec<Point2<f64>>, Cost), PlanFailure> {
        let start = valid_near(robot, self.config.start_search_radius_m, cost)
            .ok_or(PlanFailure::unproven(PlannerStatus::InvalidStart))?;
        let goal =
            valid_near(self.goal, self.config.goal_search_radius_m, cost).ok_or(PlanFailure {
                status: PlannerStatus::InvalidGoal,
                proof: Some(format!(
                    "no footprint fits within {:.2} m of the goal",
                    self.config.goal_search_radius_m
                )),
            })?;
        let config = RrtStarConfig {
            seed: self.config.rrt.seed.wrapping_add(self.rounds),
            ..self.config.rrt
        };
        let planner = RrtStar::new(cost, cost, cost.sampling_bounds(), config)
            .map_err(|_| PlanFailure::unproven(PlannerStatus::InvalidStart))?;
        let budget = Termination::iterations(self.config.iterations);
        let warm: Option<Vec<Point2<f64>>> = warm_start.map(|p| p[1..].to_vec());
        let mut plan = planner.plan_from(start, goal, warm.as_deref(), &budget);
        if plan.status != PlannerStatus::ExactSolution {
            // A narrow passage the samples missed: seed the tree with the any-angle grid
            // path (Theta*), so RRT* still optimises but no longer has to discover it.
            let seed =
                navigation::shortest_feasible_path(cost, start, goal).map_err(|e| PlanFailure {
                    status: plan.status,
                    proof: Some(format!("the grid search found no path ({e})")),
                })?;
            plan = planner.plan_from(start, goal, Some(&seed.path[1..]), &budget);
        }
        if plan.status != PlannerStatus::ExactSolution {
            return Err(PlanFailure::unproven(plan.status));
        }
        let mut path = plan.path;
        if start != robot {
            path.insert(0, robot);
        }
        let total = path_cost(cost, &path).unwrap_or(plan.cost);
        Ok((path, total))
    }
}

/// Why a round found no plan, and whether that proves there is none on this map.
struct PlanFailure {
    status: PlannerStatus,
    proof: Option<String>,
}

impl PlanFailure {
    fn unproven(status: PlannerStatus) -> Self {
        Self {
            status,
            proof: None,
        }
    }
}

/// `p` itself when the footprint there is valid, else the nearest valid position on rings
/// of one cell spacing out to `radius_m`.
fn valid_near(p: Point2<f64>, radius_m: f64, cost: &TraversabilityCost) -> Option<Point2<f64>> {
    if cost.is_valid(p) {
        return Some(p);
    }
    let step = cost.geometry().resolution_m;
    let rings = (radius_m / step).ceil() as usize;
    (1..=rings).find_map(|ring| {
        let r = ring as f64 * step;
        let n = (ring * 8).max(8);
        (0..n)
            .map(|k| {
                let a = k as f64 / n as f64 * std::f64::consts::TAU;
                p + nalgebra::Vector2::new(a.cos(), a.sin()) * r
            })
            .find(|q| cost.is_valid(*q))
    })
}

fn path_is_valid<O: OptimizationObjective>(objective: &O, path: &[Point2<f64>]) -> bool {
    path.windows(2)
        .all(|w| objective.edge_cost(w[0], w[1]).is_some())
}

/// Whether the changed rectangle comes within a footprint of any path edge.
fn touches(path: &[Point2<f64>], changed: CellRect, cost: &TraversabilityCost) -> bool {
    let g = cost.geometry();
    let r = cost.params().footprint_radius_m + g.resolution_m;
    let lo = g.center_of(changed.min);
    let hi = g.center_of(terrain::CellIndex::new(
        changed.max.col.saturating_sub(1),
        changed.max.row.saturating_sub(1),
    ));
    path.windows(2).any(|w| {
        let (min_x, max_x) = (w[0].x.min(w[1].x) - r, w[0].x.max(w[1].x) + r);
        let (min_y, max_y) = (w[0].y.min(w[1].y) - r, w[0].y.max(w[1].y) + r);
        !(hi.x < min_x || lo.x > max_x || hi.y < min_y || lo.y > max_y)
    })
}

/// The traversability layer the planner reads.
pub fn planning_cost(
    traversability: &Grid<f32>,
    footprint: FootprintParams,
) -> Option<TraversabilityCost> {
    TraversabilityCost::new(traversability, footprint).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use terrain::{CellIndex, GridGeometry};

    /// A 4 m square at 5 cm with a wall across it at x = 2 m, or without.
    fn square(walled: bool) -> Grid<f32> {
        let geometry = GridGeometry::covering(Point2::new(0.0, 0.0), Point2::new(4.0, 4.0), 0.05);
        let mut grid = Grid::filled(geometry, 1.0f32);
        if walled {
            for row in 0..geometry.rows {
                grid[CellIndex::new(40, row)] = 0.0;
            }
        }
        grid
    }

    /// Counts the planning rounds over `seconds` at the 100 Hz control rate.
    fn rounds_over(nav: &mut Navigator, cost: &TraversabilityCost, t0: f64, seconds: f64) -> u32 {
        let robot = Point2::new(0.5, 2.0);
        let mut rounds = 0;
        for k in 0..(seconds * 100.0) as u32 {
            let now = t0 + f64::from(k) * 0.01;
            if nav.is_due(now, CellRect::EMPTY, cost) {
                rounds += 1;
                nav.plan(now, robot, cost);
            }
        }
        rounds
    }

    #[test]
    fn a_walker_cut_off_from_its_goal_retries_less_and_less_often() {
        let config = NavigatorConfig {
            iterations: 500,
            ..NavigatorConfig::default()
        };
        let mut nav = Navigator::new(config, Point2::new(3.5, 2.0));
        let walled = TraversabilityCost::new(&square(true), config.footprint).unwrap();
        // Waits 0.5, 1, 2, 4, then 8 s: rounds at 0, 0.5, 1.5, 3.5, 7.5, 15.5, … 55.5 s.
        let rounds = rounds_over(&mut nav, &walled, 0.0, 60.0);
        assert_eq!(rounds, 11, "rounds in 60 s");
        assert!(nav.path_in_map().is_empty());
        // The wall goes: a path is found within one longest wait.
        let open = TraversabilityCost::new(&square(false), config.footprint).unwrap();
        rounds_over(&mut nav, &open, 60.0, config.max_retry_after_failure_s);
        assert!(nav.aims_at_goal(), "no path after the wall went");
        assert_eq!(nav.failures_in_a_row, 0);
    }
}
