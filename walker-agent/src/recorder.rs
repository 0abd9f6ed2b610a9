//! What happened during a run, for the report and the pictures: the walked path, every
//! adopted plan, events (obstacle added, first seen, avoided), batches received.

use nalgebra::Point2;

use crate::body::{SimulatedWalker, StepOutcome, WorldChange};
use crate::local_map::LocalTerrain;
use crate::navigator::PlanDecision;
use crate::report::MissionEvent;

/// A solid put down by a scenario event, as the scorer sees it (ground truth).
#[derive(Debug, Clone, PartialEq)]
struct WatchedObstacle {
    id: String,
    min: Point2<f64>,
    max: Point2<f64>,
    top_m: f64,
    seen_at_s: Option<f64>,
    /// Whether a plan adopted since it was put down ran through it.
    blocked_a_plan: bool,
    avoided_at_s: Option<f64>,
}

/// A plan the walker adopted, in the map frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanSnapshot {
    pub t_s: f64,
    pub path: Vec<Point2<f64>>,
}

pub struct Recorder {
    goal: Point2<f64>,
    walked: Vec<Point2<f64>>,
    walked_length_m: f64,
    plans: Vec<PlanSnapshot>,
    events: Vec<MissionEvent>,
    obstacles: Vec<WatchedObstacle>,
    min_clearance_m: f64,
    falls: u32,
    collisions: u32,
    batches: u32,
    next_sample_s: f64,
    last_position: Option<Point2<f64>>,
}

impl Recorder {
    pub fn new(scenario: &sim::Scenario, _seed: u64) -> Self {
        Self {
            goal: Point2::from(scenario.walker.goal_xy_m),
            walked: Vec::new(),
            walked_length_m: 0.0,
            plans: Vec::new(),
            events: Vec::new(),
            obstacles: Vec::new(),
            min_clearance_m: f64::INFINITY,
            falls: 0,
            collisions: 0,
            batches: 0,
            next_sample_s: 0.0,
            last_position: None,
        }
    }

    pub fn goal(&self) -> Point2<f64> {
        self.goal
    }

    pub fn walked(&self) -> &[Point2<f64>] {
        &self.walked
    }

    pub fn walked_length_m(&self) -> f64 {
        self.walked_length_m
    }

    pub fn plans(&self) -> &[PlanSnapshot] {
        &self.plans
    }

    pub fn events(&self) -> &[MissionEvent] {
        &self.events
    }

    pub fn min_clearance_m(&self) -> f64 {
        self.min_clearance_m
    }

    pub fn falls(&self) -> u32 {
        self.falls
    }

    pub fn collisions(&self) -> u32 {
        self.collisions
    }

    pub fn batches(&self) -> u32 {
        self.batches
    }

    /// Obstacles put down during the run (for the pictures): footprint corners.
    pub fn obstacle_boxes(&self) -> Vec<(Point2<f64>, Point2<f64>)> {
        self.obstacles.iter().map(|o| (o.min, o.max)).collect()
    }

    pub fn event(&mut self, t_s: f64, kind: &str, detail: Option<String>) {
        tracing::info!(
            t_s = format!("{t_s:.1}"),
            kind,
            detail = detail.as_deref().unwrap_or(""),
            "event"
        );
        self.events.push(MissionEvent {
            t_s,
            kind: kind.to_string(),
            detail,
        });
    }

    pub fn obstacle_event(&mut self, t_s: f64, change: WorldChange) {
        match change {
            WorldChange::Added {
                id,
                min,
                max,
                top_m,
            } => {
                self.event(
                    t_s,
                    "obstacle_added",
                    Some(format!(
                        "{id} at ({:.2}, {:.2})",
                        (min.x + max.x) / 2.0,
                        (min.y + max.y) / 2.0
                    )),
                );
                self.obstacles.push(WatchedObstacle {
                    id,
                    min,
                    max,
                    top_m,
                    seen_at_s: None,
                    blocked_a_plan: false,
                    avoided_at_s: None,
                });
            }
            WorldChange::Removed { id } => self.event(t_s, "obstacle_removed", Some(id)),
        }
    }

    pub fn batch_applied(&mut self, t_s: f64, batch: u64, cells: usize) {
        self.batches += 1;
        tracing::debug!(t_s, batch, cells, "terrain batch applied");
    }

    /// Records the ground-truth walk (sampled at 10 Hz) and the judge's verdicts.
    pub fn record_step(&mut self, t_s: f64, body: &SimulatedWalker, outcome: &StepOutcome) {
        let at = body.position();
        if let Some(previous) = self.last_position.replace(at) {
            self.walked_length_m += (at - previous).norm();
        }
        if t_s >= self.next_sample_s {
            self.next_sample_s = t_s + 0.1;
            self.walked.push(at);
        }
        self.min_clearance_m = self.min_clearance_m.min(outcome.clearance_m);
        self.falls += u32::from(outcome.fell);
        self.collisions += u32::from(outcome.collided);
    }

    /// After each laser fusion: has the walker's own map seen an added obstacle yet?
    pub fn laser_fused(&mut self, t_s: f64, terrain: &LocalTerrain) {
        let map = terrain.elevation();
        let geometry = *map.geometry();
        let mut seen = Vec::new();
        for o in self.obstacles.iter_mut().filter(|o| o.seen_at_s.is_none()) {
            let rect = geometry.rect_covering(o.min, o.max);
            let threshold = (o.top_m - 0.1) as f32;
            if rect
                .iter()
                .any(|c| map.height(c).is_some_and(|h| h >= threshold))
            {
                o.seen_at_s = Some(t_s);
                seen.push(o.id.clone());
            }
        }
        for id in seen {
            self.event(t_s, "obstacle_first_seen", Some(id));
        }
    }

    /// Keeps every adopted plan; notes the first plan that routes around a seen obstacle.
    pub fn planned(&mut self, t_s: f64, decision: &PlanDecision, path: &[Point2<f64>]) {
        if !matches!(decision, PlanDecision::Adopted { .. }) {
            return;
        }
        self.plans.push(PlanSnapshot {
            t_s,
            path: path.to_vec(),
        });
        let mut avoided = Vec::new();
        for o in self
            .obstacles
            .iter_mut()
            .filter(|o| o.avoided_at_s.is_none())
        {
            if crosses_box(path, o.min, o.max) {
                o.blocked_a_plan = true;
            } else if o.blocked_a_plan && o.seen_at_s.is_some() {
                o.avoided_at_s = Some(t_s);
                avoided.push(o.id.clone());
            }
        }
        for id in avoided {
            self.event(t_s, "path_changed_around_obstacle", Some(id));
        }
    }
}

/// Whether a polyline passes through an axis-aligned box (sampled every 2 cm).
fn crosses_box(path: &[Point2<f64>], min: Point2<f64>, max: Point2<f64>) -> bool {
    path.windows(2).any(|w| {
        let n = ((w[1] - w[0]).norm() / 0.02).ceil().max(1.0) as usize;
        (0..=n).any(|k| {
            let p = w[0] + (w[1] - w[0]) * (k as f64 / n as f64);
            p.x >= min.x && p.x <= max.x && p.y >= min.y && p.y <= max.y
        })
    })
}
