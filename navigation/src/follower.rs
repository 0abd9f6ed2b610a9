//! Path following (paper II-F): PID on the pose error to a body-frame velocity command.
//!
//! Runs in the odometry frame (the continuous control frame): the caller passes the robot's
//! pose `odom_from_body` and a path already transformed into the odometry frame. The robot
//! tracks the current segment (previous node → target node) with a PID on the signed
//! cross-track error, moves along it with a P law on the remaining path length (which slows
//! it down near the goal), and faces the segment direction when far from the goal. Within
//! `side_step_distance_m` of the goal it keeps its yaw and steps sideways as needed. Before a
//! node it brakes (at `braking_mps2`) to a speed that shrinks with the turn there, so it does
//! not overshoot corners of narrow passages.

use nalgebra::{Point2, Rotation2, Vector2};
use serde::{Deserialize, Serialize};
use tracing::warn;

/// A planar pose: position (m) and yaw (rad) of the body in some frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

impl Pose2 {
    pub fn position(&self) -> Point2<f64> {
        Point2::new(self.x_m, self.y_m)
    }
}

/// Desired body-frame velocity: `vx` forward, `vy` left, yaw rate counter-clockwise.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct VelocityCommand {
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_radps: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FollowStatus {
    Following,
    GoalReached,
    NoPath,
}

/// One control step's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowUpdate {
    pub command: VelocityCommand,
    pub status: FollowStatus,
    /// Signed distance from the current segment's line, positive to its left, metres.
    pub cross_track_error_m: f64,
    /// Index of the path node currently steered to.
    pub target_index: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Bound on the integral term's contribution `|ki · ∫e|`.
    pub integral_limit: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FollowerConfig {
    pub max_speed_mps: f64,
    /// Bound on the body-frame sideways speed while walking forward (far from the goal).
    pub max_lateral_speed_mps: f64,
    pub max_yaw_rate_radps: f64,
    /// Deceleration planned for when approaching a turn or the goal, m/s².
    pub braking_mps2: f64,
    /// P gain (1/s) from the remaining path length to the speed along the path.
    pub along_gain_per_s: f64,
    pub cross_track: PidGains,
    pub yaw: PidGains,
    /// Below this remaining path length the robot keeps its yaw and steps sideways.
    pub side_step_distance_m: f64,
    /// An intermediate node counts as reached within this distance (or once passed).
    pub node_tolerance_m: f64,
    /// Within this distance of the goal the robot counts as arrived once it stops getting
    /// closer (or is within a fifth of it): stopping at the circle's edge would add the
    /// whole tolerance to the map's own error at the goal.
    pub goal_tolerance_m: f64,
}

impl Default for FollowerConfig {
    fn default() -> Self {
        Self {
            max_speed_mps: 0.4,
            max_lateral_speed_mps: 0.15,
            max_yaw_rate_radps: 0.8,
            braking_mps2: 0.5,
            along_gain_per_s: 1.0,
            cross_track: PidGains {
                kp: 2.5,
                ki: 0.3,
                kd: 0.05,
                integral_limit: 0.05,
            },
            yaw: PidGains {
                kp: 1.5,
                ki: 0.0,
                kd: 0.05,
                integral_limit: 0.0,
            },
            side_step_distance_m: 0.5,
            node_tolerance_m: 0.05,
            goal_tolerance_m: 0.05,
        }
    }
}

#[derive(Debug, Clone, Default)]
struct Pid {
    integral: f64,
    previous_error: Option<f64>,
}

impl Pid {
    fn update(&mut self, gains: &PidGains, error: f64, dt_secs: f64) -> f64 {
        let mut derivative = 0.0;
        if dt_secs > 0.0 && dt_secs.is_finite() {
            if gains.ki != 0.0 {
                let bound = (gains.integral_limit / gains.ki).abs();
                self.integral = limit(self.integral + error * dt_secs, bound);
            }
            derivative = self
                .previous_error
                .map_or(0.0, |prev| (error - prev) / dt_secs);
        }
        self.previous_error = Some(error);
        gains.kp * error + gains.ki * self.integral + gains.kd * derivative
    }

    /// Forgets the error history (a new segment makes the old derivative meaningless).
    fn restart(&mut self) {
        self.previous_error = None;
    }
}

/// Follows one path at a time; see the module doc for the control law.
#[derive(Debug, Clone)]
pub struct PathFollower {
    config: FollowerConfig,
    path_odom: Vec<Point2<f64>>,
    target: usize,
    segment_start: Point2<f64>,
    cross_pid: Pid,
    yaw_pid: Pid,
    /// Closest distance to the goal so far once within the goal tolerance, and the time
    /// since it last shrank by [`CLOSER_M`].
    closest_to_goal: Option<(f64, f64)>,
}

/// Change of the goal distance, m, that counts as getting closer or moving away (pose
/// noise stays below it).
const CLOSER_M: f64 = 0.002;
/// Time without getting closer after which a robot within the tolerance has arrived.
const SETTLE_S: f64 = 0.5;

impl PathFollower {
    pub fn new(config: FollowerConfig) -> Self {
        Self {
            config,
            path_odom: Vec::new(),
            target: 0,
            segment_start: Point2::origin(),
            cross_pid: Pid::default(),
            yaw_pid: Pid::default(),
            closest_to_goal: None,
        }
    }

    /// Replaces the path (odometry frame). The first segment runs from the robot's current
    /// position to the first node, so trim passed poses first ([`crate::trim_passed_poses`]).
    pub fn set_path(&mut self, path_odom: Vec<Point2<f64>>, odom_from_body: Pose2) {
        self.path_odom = path_odom;
        self.target = 0;
        self.segment_start = odom_from_body.position();
        self.cross_pid = Pid::default();
        self.yaw_pid = Pid::default();
        self.closest_to_goal = None;
    }

    /// Whether the robot, `distance_m` from the goal, has arrived: within the tolerance
    /// and no longer getting closer, or within a fifth of it.
    fn arrived(&mut self, distance_m: f64, dt_secs: f64) -> bool {
        let tolerance = self.config.goal_tolerance_m;
        if distance_m >= tolerance {
            self.closest_to_goal = None;
            return false;
        }
        let dt = if dt_secs.is_finite() {
            dt_secs.max(0.0)
        } else {
            0.0
        };
        let (closest, since_closer_s) = match self.closest_to_goal {
            Some((closest, _)) if distance_m < closest - CLOSER_M => (distance_m, 0.0),
            Some((closest, since)) => (closest, since + dt),
            None => (distance_m, 0.0),
        };
        self.closest_to_goal = Some((closest, since_closer_s));
        distance_m < 0.2 * tolerance || distance_m > closest + CLOSER_M || since_closer_s > SETTLE_S
    }

    pub fn path(&self) -> &[Point2<f64>] {
        &self.path_odom
    }

    /// Moves the path by `correction` (new odometry frame from old) and keeps the
    /// progress along it: a map correction moved where the plan lies in the control frame.
    pub fn transform_path(&mut self, correction: &nalgebra::Isometry2<f64>) {
        for p in &mut self.path_odom {
            *p = correction * *p;
        }
        self.segment_start = correction * self.segment_start;
    }

    /// One control step. `dt_secs` is the time since the previous call (used by the I and D
    /// terms; a non-positive or non-finite value disables them for this step).
    pub fn update(&mut self, odom_from_body: Pose2, dt_secs: f64) -> FollowUpdate {
        let Some(&goal) = self.path_odom.last() else {
            return self.stopped(FollowStatus::NoPath, 0.0);
        };
        if !(odom_from_body.x_m.is_finite()
            && odom_from_body.y_m.is_finite()
            && odom_from_body.yaw_rad.is_finite())
        {
            warn!(?odom_from_body, "non-finite pose, commanding zero velocity");
            return self.stopped(FollowStatus::Following, 0.0);
        }
        let robot = odom_from_body.position();
        self.advance(robot);
        if self.target + 1 == self.path_odom.len() && self.arrived((goal - robot).norm(), dt_secs) {
            self.cross_pid = Pid::default();
            self.yaw_pid = Pid::default();
            return self.stopped(FollowStatus::GoalReached, 0.0);
        }
        let target = self.path_odom[self.target];
        let direction = unit_or(target - self.segment_start, target - robot);
        let normal = Vector2::new(-direction.y, direction.x);
        let cross_track = (robot - self.segment_start).dot(&normal);
        let remaining = (target - robot).dot(&direction) + self.length_after_target();

        let c = &self.config;
        // Brake so the robot arrives at the target no faster than the turn there allows.
        let to_target = (target - robot).dot(&direction).max(0.0);
        let arrival_speed = c.max_speed_mps * self.turn_cosine_at_target().max(0.0);
        let braking_limit =
            (arrival_speed.powi(2) + 2.0 * c.braking_mps2.max(0.0) * to_target).sqrt();
        let mut along = limit(
            c.along_gain_per_s * remaining,
            c.max_speed_mps.min(braking_limit),
        );
        let lateral = -self.cross_pid.update(&c.cross_track, cross_track, dt_secs);
        let side_stepping = remaining < c.side_step_distance_m;
        let mut yaw_rate = 0.0;
        if !side_stepping {
            let yaw_error = wrap_angle(direction.y.atan2(direction.x) - odom_from_body.yaw_rad);
            yaw_rate = limit(
                self.yaw_pid.update(&c.yaw, yaw_error, dt_secs),
                c.max_yaw_rate_radps,
            );
            // Prefer walking forward: turn towards the segment before moving along it.
            along *= yaw_error.cos().max(0.0);
        }
        let velocity_odom = direction * along + normal * lateral;
        let mut velocity_body = Rotation2::new(-odom_from_body.yaw_rad) * velocity_odom;
        if !side_stepping {
            velocity_body.y = limit(velocity_body.y, c.max_lateral_speed_mps);
        }
        let speed = velocity_body.norm();
        if speed > c.max_speed_mps {
            velocity_body *= c.max_speed_mps / speed;
        }
        FollowUpdate {
            command: VelocityCommand {
                vx_mps: velocity_body.x,
                vy_mps: velocity_body.y,
                yaw_rate_radps: yaw_rate,
            },
            status: FollowStatus::Following,
            cross_track_error_m: cross_track,
            target_index: self.target,
        }
    }

    /// Moves the target past intermediate nodes that are reached or passed.
    fn advance(&mut self, robot: Point2<f64>) {
        while self.target + 1 < self.path_odom.len() {
            let target = self.path_odom[self.target];
            let segment = target - self.segment_start;
            let passed = segment.norm_squared() > 0.0
                && (robot - self.segment_start).dot(&segment) >= segment.norm_squared();
            if (target - robot).norm() >= self.config.node_tolerance_m && !passed {
                break;
            }
            self.segment_start = target;
            self.target += 1;
            self.cross_pid.restart();
            self.yaw_pid.restart();
        }
    }

    /// Cosine of the heading change at the target node; 0 at the goal (the robot stops there).
    fn turn_cosine_at_target(&self) -> f64 {
        let Some(&next) = self.path_odom.get(self.target + 1) else {
            return 0.0;
        };
        let target = self.path_odom[self.target];
        let (incoming, outgoing) = (target - self.segment_start, next - target);
        let norms = incoming.norm() * outgoing.norm();
        if norms > 0.0 {
            incoming.dot(&outgoing) / norms
        } else {
            1.0
        }
    }

    fn length_after_target(&self) -> f64 {
        self.path_odom[self.target..]
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .sum()
    }

    fn stopped(&self, status: FollowStatus, cross_track_error_m: f64) -> FollowUpdate {
        FollowUpdate {
            command: VelocityCommand::default(),
            status,
            cross_track_error_m,
            target_index: self.target,
        }
    }
}

/// `v` normalised, or `fallback` normalised when `v` is degenerate (zero if both are).
fn unit_or(v: Vector2<f64>, fallback: Vector2<f64>) -> Vector2<f64> {
    [v, fallback]
        .into_iter()
        .find(|u| u.norm() > 1e-9)
        .map_or_else(Vector2::zeros, |u| u.normalize())
}

/// Clamps to `[-max, max]` without panicking on a negative or NaN bound (gives 0 then).
fn limit(v: f64, max: f64) -> f64 {
    let max = if max.is_nan() { 0.0 } else { max.abs() };
    v.max(-max).min(max)
}

fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_path_and_goal_reached_give_zero_commands() {
        let mut f = PathFollower::new(FollowerConfig::default());
        let pose = Pose2 {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: 0.3,
        };
        assert_eq!(f.update(pose, 0.02).status, FollowStatus::NoPath);
        f.set_path(vec![Point2::new(1.005, 1.0)], pose);
        let u = f.update(pose, 0.02);
        assert_eq!(u.status, FollowStatus::GoalReached);
        assert_eq!(u.command, VelocityCommand::default());
    }

    #[test]
    fn inside_the_tolerance_it_closes_in_until_it_stops_getting_closer() {
        let mut f = PathFollower::new(FollowerConfig::default());
        let at = |x_m| Pose2 {
            x_m,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        f.set_path(vec![Point2::new(1.0, 0.0)], at(0.96));
        // 4 cm short, inside the 5 cm tolerance: it keeps walking on.
        let u = f.update(at(0.96), 0.02);
        assert_eq!(u.status, FollowStatus::Following);
        assert!(u.command.vx_mps > 0.0);
        assert_eq!(f.update(at(0.97), 0.02).status, FollowStatus::Following);
        // Moving away again: arrived where it was closest.
        assert_eq!(f.update(at(0.96), 0.02).status, FollowStatus::GoalReached);

        // A robot that no longer moves arrives after the settling time.
        f.set_path(vec![Point2::new(1.0, 0.0)], at(0.96));
        let steps = (SETTLE_S / 0.02) as usize + 2;
        let statuses: Vec<_> = (0..steps)
            .map(|_| f.update(at(0.96), 0.02).status)
            .collect();
        assert!(
            statuses[..steps - 3]
                .iter()
                .all(|s| *s == FollowStatus::Following)
        );
        assert_eq!(statuses.last(), Some(&FollowStatus::GoalReached));
    }

    #[test]
    fn far_target_walks_forward_and_turns_towards_it() {
        let mut f = PathFollower::new(FollowerConfig::default());
        let pose = Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        f.set_path(vec![Point2::new(3.0, 0.0)], pose);
        let ahead = f.update(pose, 0.02).command;
        assert!((ahead.vx_mps - 0.4).abs() < 1e-9 && ahead.vy_mps.abs() < 1e-9);
        // Target to the left: turn counter-clockwise, do not walk sideways at full speed.
        f.set_path(vec![Point2::new(0.0, 3.0)], pose);
        let left = f.update(pose, 0.02).command;
        assert!(left.yaw_rate_radps > 0.5);
        assert!(left.vx_mps.abs() < 1e-9 && left.vy_mps.abs() < 1e-9);
    }

    #[test]
    fn near_goal_steps_sideways_without_turning() {
        let mut f = PathFollower::new(FollowerConfig::default());
        let pose = Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        f.set_path(vec![Point2::new(0.0, 0.3)], pose);
        let c = f.update(pose, 0.02).command;
        assert_eq!(c.yaw_rate_radps, 0.0);
        assert!(
            (c.vy_mps - 0.3).abs() < 1e-9,
            "P law: 1/s × 0.3 m, got {c:?}"
        );
        assert!(c.vx_mps.abs() < 1e-9);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for a in [-7.0, -3.2, 0.0, 3.2, 10.0] {
            let w = wrap_angle(a);
            assert!((-std::f64::consts::PI..std::f64::consts::PI).contains(&w));
            assert!(
                ((a - w) / std::f64::consts::TAU - ((a - w) / std::f64::consts::TAU).round()).abs()
                    < 1e-9
            );
        }
    }
}
