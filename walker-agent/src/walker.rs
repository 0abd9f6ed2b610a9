//! One walker, stepped in simulated time: state estimation (400 Hz), visual localization
//! (5 Hz), laser mapping, traversability, planning, following and locomotion. No
//! networking here: the runtime feeds server batches in and takes laser patches out, so
//! the whole loop can be driven by a test.

use nalgebra::{Isometry2, Isometry3, Point2};
use navigation::{FollowStatus, PathFollower, TraversabilityCost, VelocityCommand};
use protocol::MapBatch;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use terrain::{RangeNoiseModel, RangeScan};

use crate::body::{SimulatedWalker, StepOutcome};
use crate::config::WalkerConfig;
use crate::estimator::OnboardEstimator;
use crate::local_map::LocalTerrain;
use crate::navigator::{Navigator, PlanDecision, planning_cost};
use crate::output::RunArtifacts;
use crate::pose::PoseEstimate;
use crate::pose_score::PoseScore;
use crate::recorder::Recorder;
use crate::report::{MissionReport, WalkerSummary};
use crate::scoring::GroundTruth;

/// Where the walker is in its mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the map it needs to start (first batch, or the drone's full coverage)
    /// and for a first localization in it.
    WaitingForMap,
    Walking,
    /// Standing still because its map is older than the bound.
    StoppedStaleMap,
    Finished(Outcome),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    ReachedGoal,
    Fell,
    Collided,
    TimedOut,
    /// The complete map shows no way to the goal (the planner's grid search proved it).
    GoalUnreachable,
    /// What the walker needs to start (its map, a first localization) never came.
    NeverStarted,
}

impl Outcome {
    /// The name in the report and the mission's events.
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::ReachedGoal => "reached_goal",
            Outcome::Fell => "fell",
            Outcome::Collided => "collided",
            Outcome::TimedOut => "timed_out",
            Outcome::GoalUnreachable => "goal_unreachable",
            Outcome::NeverStarted => "never_started",
        }
    }
}

/// The walker's whole onboard loop plus its simulated body.
pub struct Walker {
    config: WalkerConfig,
    body: SimulatedWalker,
    estimator: OnboardEstimator,
    pose_score: PoseScore,
    next_camera_s: f64,
    /// `map_from_odom` (planar) the follower's path was expressed with.
    path_map_from_odom: Option<Isometry2<f64>>,
    terrain: LocalTerrain,
    navigator: Navigator,
    /// The planner's cost over `terrain`'s planning layer, refreshed where it changed:
    /// built anew each control step it was most of the walker's CPU on a 40 m map.
    planning_cost: Option<TraversabilityCost>,
    follower: PathFollower,
    recorder: Recorder,
    phase: Phase,
    now_s: f64,
    walking_since_s: Option<f64>,
    /// When the walker's clock started: the start of its wait for map and localization.
    clock_started_s: f64,
    last_laser_s: f64,
    next_laser_s: f64,
    rng: ChaCha8Rng,
    map_complete: bool,
    batches_received: u32,
    elevation_at_start: Option<terrain::Grid<f32>>,
    start: Point2<f64>,
    /// Keyframes taken and not yet handed to the uplink, oldest first.
    unsent_keyframes: std::collections::VecDeque<protocol::KeyframeCapture>,
    /// Why the mission ended, where the outcome has a reason.
    outcome_detail: Option<String>,
    /// Since when the ground ahead has held the walker (unseen by laser and server).
    held_since_s: Option<f64>,
    held_for_unseen_ground_s: f64,
    /// The odometry-frame position at the last accepted localization.
    odom_at_fix: Option<nalgebra::Vector3<f64>>,
    /// Whether the walker stands waiting for a localization (for its event).
    waiting_for_fix: bool,
}

impl Walker {
    pub fn new(config: WalkerConfig, scenario: &sim::Scenario) -> Result<Self, sim::WorldError> {
        let body = SimulatedWalker::new(scenario, &config)?;
        let geometry = scenario.map_geometry();
        let estimator = OnboardEstimator::new(
            config.estimator.clone(),
            *body.camera(),
            body.camera_mount(),
            0.0,
        );
        let goal = Point2::from(scenario.walker.goal_xy_m);
        Ok(Self {
            terrain: LocalTerrain::new(
                geometry,
                config.traversability,
                config.hidden_step_radius_m,
            ),
            navigator: Navigator::new(config.navigator, goal),
            planning_cost: None,
            follower: PathFollower::new(config.follower),
            recorder: Recorder::new(scenario, config.seed),
            phase: Phase::WaitingForMap,
            now_s: 0.0,
            clock_started_s: 0.0,
            walking_since_s: None,
            last_laser_s: f64::NEG_INFINITY,
            next_laser_s: 0.0,
            rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0x1a5e_u64),
            map_complete: false,
            batches_received: 0,
            elevation_at_start: None,
            start: Point2::from(scenario.walker.start_xy_m),
            unsent_keyframes: Default::default(),
            outcome_detail: None,
            held_since_s: None,
            held_for_unseen_ground_s: 0.0,
            odom_at_fix: None,
            waiting_for_fix: false,
            body,
            estimator,
            pose_score: PoseScore::default(),
            next_camera_s: 0.0,
            path_map_from_odom: None,
            config,
        })
    }

    pub fn config(&self) -> &WalkerConfig {
        &self.config
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn now_s(&self) -> f64 {
        self.now_s
    }

    pub fn terrain(&self) -> &LocalTerrain {
        &self.terrain
    }

    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }

    /// Sets the walker's time to the clock's when it comes up (a late start in a team).
    pub fn start_clock_at(&mut self, now_s: f64) {
        self.now_s = now_s;
        self.clock_started_s = now_s;
        self.next_laser_s = now_s;
        self.next_camera_s = now_s;
        self.estimator = OnboardEstimator::new(
            self.config.estimator.clone(),
            *self.body.camera(),
            self.body.camera_mount(),
            now_s,
        );
    }

    /// The laser cells measured since the last patch, as a patch for the server.
    pub fn laser_patch(&mut self, robot: &protocol::RobotId) -> Option<protocol::TerrainPatch> {
        let cells = self.terrain.take_unsent_laser_cells();
        if cells.is_empty() {
            return None;
        }
        let geometry = *self.terrain.elevation().geometry();
        Some(protocol::TerrainPatch {
            robot: robot.clone(),
            seq: protocol::Seq(0),
            stamp_secs: self.now_s,
            geometry: protocol::convert::geometry_to_wire(&geometry),
            cells: protocol::convert::cells_to_wire(&geometry, &cells),
        })
    }

    /// The oldest keyframe not yet sent, as `robot`'s keyframe message. Keyframes wait
    /// until the walker has localized in the served map: that map exists only once the
    /// drone's trajectory founded it, so the walker's can never found it instead (the
    /// server's first trajectory defines the map frame, and a walker standing at its start
    /// in concurrent mode was once first).
    pub fn next_keyframe(&mut self, robot: &protocol::RobotId) -> Option<protocol::Keyframe> {
        if !self.estimator.is_localized() {
            return None;
        }
        let capture = self.unsent_keyframes.pop_front()?;
        Some(protocol::Keyframe::from_capture(
            robot.clone(),
            self.body.camera(),
            &capture,
        ))
    }

    /// The marker that ends `robot`'s keyframe stream, when it sent any.
    pub fn final_keyframe(&self, robot: &protocol::RobotId) -> Option<protocol::Keyframe> {
        if !self.estimator.is_localized() {
            return None;
        }
        let (taken, last) = self.estimator.keyframes_taken();
        Some(protocol::Keyframe::final_marker(
            robot.clone(),
            self.body.camera(),
            taken,
            self.now_s,
            &last?,
        ))
    }

    /// The pose telemetry message of this walker, once it knows where it is in the map.
    pub fn telemetry(&self, robot: &protocol::RobotId) -> Option<protocol::WalkerTelemetry> {
        let estimate = self.estimate()?;
        Some(protocol::WalkerTelemetry {
            robot: robot.clone(),
            stamp_secs: self.now_s,
            pose: protocol::convert::pose_with_covariance(
                &estimate.map_from_body,
                estimate.covariance,
            ),
            goal_reached: self.phase == Phase::Finished(Outcome::ReachedGoal),
        })
    }

    /// One INFO line of where the mission stands.
    pub fn log_progress(&self) {
        let at = self.body.position();
        tracing::info!(
            t_s = format!("{:.1}", self.now_s),
            phase = ?self.phase,
            x_m = format!("{:.2}", at.x),
            y_m = format!("{:.2}", at.y),
            to_goal_m = format!("{:.2}", (at - self.goal()).norm()),
            batches = self.batches_received,
            replans = self.navigator.replans(),
            "walker"
        );
    }

    /// A server batch: fills cells this walker has not measured (paper IV-C).
    pub fn on_map_batch(&mut self, batch: &MapBatch) {
        let geometry = *self.terrain.elevation().geometry();
        if protocol::convert::geometry(&batch.geometry) != geometry {
            tracing::warn!(
                batch = batch.batch.0,
                "terrain batch on another grid; ignored"
            );
            return;
        }
        let cells = protocol::convert::cell_updates(&geometry, &batch.cells);
        self.terrain.apply_server_cells(&cells);
        self.batches_received += 1;
        self.map_complete |= batch.complete;
        self.recorder
            .batch_applied(self.now_s, batch.batch.0, cells.len());
        self.estimator.on_map_batch(batch);
    }

    /// Advances the walker by one control period (the estimator by several steps).
    pub fn step(&mut self) {
        let dt = self.config.control_period_s;
        let t0 = self.now_s;
        self.now_s += dt;
        if matches!(self.phase, Phase::Finished(_)) {
            return;
        }
        self.camera_frame();
        if self.phase == Phase::WaitingForMap {
            if !self.may_start() {
                self.move_body(VelocityCommand::default(), t0, dt);
                return;
            }
            self.phase = Phase::Walking;
            self.walking_since_s = Some(self.now_s);
            self.elevation_at_start = Some(self.terrain.elevation().heights().clone());
            self.recorder.event(self.now_s, "walker_started", None);
        }
        let mission_s = self.mission_time_s();
        for added in self.body.advance_world_to(mission_s) {
            self.recorder.obstacle_event(self.now_s, added);
        }
        let Some(estimate) = self.estimate() else {
            self.move_body(VelocityCommand::default(), t0, dt);
            return;
        };
        self.sense(&estimate);
        let (command, status) = self.decide(&estimate);
        let outcome = self.move_body(command, t0, dt);
        self.recorder.record_step(self.now_s, &self.body, &outcome);
        if let Some(done) = self.outcome_after(&outcome, status) {
            self.finish(done);
        }
    }

    /// Seconds since the walker started walking: the time base of scenario events.
    pub fn mission_time_s(&self) -> f64 {
        self.walking_since_s.map_or(0.0, |t| self.now_s - t)
    }

    /// The pose the walker acts on (see [`PoseSource`](crate::config::PoseSource)).
    fn estimate(&self) -> Option<PoseEstimate> {
        match self.config.poses {
            crate::config::PoseSource::Estimated => self.estimator.estimate(),
            crate::config::PoseSource::GroundTruth => {
                let pose = self.body.map_from_body();
                Some(PoseEstimate {
                    map_from_body: pose,
                    odom_from_body: pose,
                    covariance: ground_truth_covariance(),
                })
            }
        }
    }

    fn may_start(&self) -> bool {
        let map = match self.config.mode {
            crate::config::Mode::Concurrent => self.batches_received > 0,
            crate::config::Mode::Sequential => self.map_complete,
        };
        map && self.estimate().is_some()
    }

    /// What the walker still waits for before it starts (`None`: nothing, or it has
    /// started), in words for the log.
    pub fn waiting_for(&self) -> Option<String> {
        if self.phase != Phase::WaitingForMap {
            return None;
        }
        let map = match self.config.mode {
            crate::config::Mode::Concurrent if self.batches_received == 0 => {
                Some("the first map batch".to_owned())
            }
            crate::config::Mode::Sequential if !self.map_complete => Some(format!(
                "the complete map (the drones' flights mapped and adjusted; {} batches so far)",
                self.batches_received
            )),
            _ => None,
        };
        let localized = self.estimate().is_some();
        match (map, localized) {
            (Some(map), true) => Some(map),
            (Some(map), false) => Some(format!("{map} and a first localization")),
            (None, false) => Some(format!(
                "a first localization in the map ({} landmarks served, {} camera frames tried)",
                self.estimator.landmark_count(),
                self.estimator.localization_log().len()
            )),
            (None, true) => None,
        }
    }

    /// The start wait has run out (the runtime measures it in wall time): the mission has
    /// failed, and the report says what never came.
    pub fn give_up_starting(&mut self, what: String) {
        tracing::error!(
            batches = self.batches_received,
            "walker never started: {what}"
        );
        self.outcome_detail = Some(what.clone());
        self.recorder.event(self.now_s, "never_started", Some(what));
        self.finish(Outcome::NeverStarted);
    }

    /// The body walks one control period under `command` while the estimator runs at
    /// its own rate on the IMU and the legs; the judge's verdicts of all substeps count.
    fn move_body(&mut self, command: VelocityCommand, t0: f64, dt: f64) -> StepOutcome {
        let n = self.config.estimator_substeps.max(1);
        let h = dt / n as f64;
        let mut merged: Option<StepOutcome> = None;
        let estimating = self.config.poses == crate::config::PoseSource::Estimated;
        for k in 1..=n {
            let outcome = self.body.step(command, h);
            let t = t0 + h * k as f64;
            if estimating {
                let (imu, legs) = self.body.proprioception(t);
                self.estimator.propagate(imu.as_ref(), &legs);
                self.pose_score.on_step(
                    t,
                    self.estimator.estimate().as_ref(),
                    &self.estimator.odom_from_body(),
                    &self.body.map_from_body(),
                );
            }
            let m = merged.get_or_insert(outcome);
            m.fell |= outcome.fell;
            m.collided |= outcome.collided;
            m.clearance_m = m.clearance_m.min(outcome.clearance_m);
            if outcome.fell || outcome.collided {
                break;
            }
        }
        merged.unwrap_or(StepOutcome {
            fell: false,
            collided: false,
            clearance_m: f64::INFINITY,
        })
    }

    /// A camera frame at 5 Hz: localized against the served map, graded on the truth.
    fn camera_frame(&mut self) {
        let estimating = self.config.poses == crate::config::PoseSource::Estimated;
        if !estimating || self.now_s + 1e-9 < self.next_camera_s {
            return;
        }
        self.next_camera_s = self.now_s + self.config.camera_period_s;
        let tracked = self.body.camera_frame(&mut self.rng);
        let keypoints: Vec<vision::Keypoint> = tracked
            .iter()
            .map(vision::TrackedKeypoint::keypoint)
            .collect();
        let record = self.estimator.on_camera_frame(self.now_s, &keypoints);
        if record.corrected_estimate()
            && let Some(estimate) = self.estimator.estimate()
        {
            self.odom_at_fix = Some(estimate.odom_from_body.translation.vector);
        }
        self.pose_score
            .on_localization(&record, &self.body.map_from_body());
        if let Some(capture) = self.estimator.keyframe(self.now_s, tracked) {
            self.unsent_keyframes.push_back(capture);
        }
    }

    /// Keeps the follower's path on the map when a localization moved `map_from_odom`:
    /// the plan moves in the control frame, the control-frame pose does not.
    fn follow_map_corrections(&mut self, estimate: &PoseEstimate) {
        let now = estimate.map_from_odom_2d();
        if let Some(before) = self.path_map_from_odom {
            let correction = now.inverse() * before;
            if correction.translation.vector.norm() > 1e-6
                || correction.rotation.angle().abs() > 1e-7
            {
                self.follower.transform_path(&correction);
            }
        }
        self.path_map_from_odom = Some(now);
    }

    fn sense(&mut self, estimate: &PoseEstimate) {
        if !self.config.laser_enabled || self.now_s + 1e-9 < self.next_laser_s {
            return;
        }
        self.next_laser_s = self.now_s + self.config.laser_period_s;
        let map_from_laser: Isometry3<f64> = estimate.map_from_body * self.body.laser_mount();
        let range2 = self.config.laser_fusion_range_m.powi(2) as f32;
        let mut points =
            self.body
                .scan_laser(self.now_s, self.config.laser_period_s, &mut self.rng);
        points.retain(|p| p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= range2);
        let (tilt_variance, height_variance) = self.laser_pose_variances(estimate);
        let scan = RangeScan {
            map_from_sensor: map_from_laser,
            points_in_sensor: &points,
            noise: RangeNoiseModel::laser(),
            max_height_m: Some(estimate.map_from_body.translation.z as f32),
            sensor_tilt_variance_rad2: tilt_variance,
            sensor_height_variance_m2: height_variance,
        };
        self.terrain.fuse_laser(&scan);
        self.last_laser_s = self.now_s;
        self.recorder.laser_fused(self.now_s, &self.terrain);
    }

    /// How uncertain the laser's pose in the map is, as (tilt variance rad², height
    /// variance m²): the estimator's on estimated poses; none on ground truth (whose
    /// covariance is only what telemetry claims).
    fn laser_pose_variances(&self, estimate: &PoseEstimate) -> (f32, f32) {
        match self.config.poses {
            crate::config::PoseSource::Estimated => (
                estimate.tilt_variance_rad2() as f32,
                estimate.height_variance_m2() as f32,
            ),
            crate::config::PoseSource::GroundTruth => (0.0, 0.0),
        }
    }

    /// The velocity command for this step and the follower's view of the mission.
    fn decide(&mut self, estimate: &PoseEstimate) -> (VelocityCommand, FollowStatus) {
        let map_age_s = self.now_s - self.last_laser_s;
        if self.config.laser_enabled && map_age_s > self.config.max_map_age_s {
            if self.phase != Phase::StoppedStaleMap {
                self.recorder.event(
                    self.now_s,
                    "stopped_stale_map",
                    Some(format!("{map_age_s:.2} s")),
                );
            }
            self.phase = Phase::StoppedStaleMap;
            return (VelocityCommand::default(), FollowStatus::NoPath);
        }
        self.phase = Phase::Walking;
        self.follow_map_corrections(estimate);
        let robot = estimate.position_in_map();
        let changed = self.terrain.take_changed_rect();
        match &mut self.planning_cost {
            Some(cost) => cost.refresh(self.terrain.planning_layer(), changed),
            None => {
                self.planning_cost = planning_cost(
                    self.terrain.planning_layer(),
                    self.config.navigator.footprint,
                )
            }
        }
        let Some(cost) = &self.planning_cost else {
            return (VelocityCommand::default(), FollowStatus::NoPath);
        };
        if self.navigator.is_due(self.now_s, changed, cost) {
            let planning_started = std::time::Instant::now();
            let decision = self.navigator.plan(self.now_s, robot, cost);
            tracing::debug!(
                t_s = self.now_s,
                ?decision,
                ms = planning_started.elapsed().as_secs_f64() * 1e3,
                x = robot.x,
                y = robot.y,
                "planning round"
            );
            self.recorder
                .planned(self.now_s, &decision, self.navigator.path_in_map());
            match decision {
                PlanDecision::Adopted { .. } => {
                    let odom_from_body = estimate.odom_pose2();
                    let path_in_odom = estimate.map_to_odom(self.navigator.path_in_map());
                    self.follower.set_path(path_in_odom, odom_from_body);
                }
                PlanDecision::NoPath(_) => {
                    self.follower.set_path(Vec::new(), estimate.odom_pose2());
                    if let Some(proof) = self.goal_unreachable_proof() {
                        tracing::warn!("goal unreachable: {proof}");
                        self.outcome_detail = Some(proof);
                        self.finish(Outcome::GoalUnreachable);
                        return (VelocityCommand::default(), FollowStatus::NoPath);
                    }
                }
                PlanDecision::Kept => {}
            }
        }
        let update = self
            .follower
            .update(estimate.odom_pose2(), self.config.control_period_s);
        if update.status == FollowStatus::GoalReached {
            return (VelocityCommand::default(), update.status);
        }
        let command = self.limit_to_seen_ground(update.command, estimate);
        (
            self.limit_to_localized_walk(command, estimate),
            update.status,
        )
    }

    /// Stands the walker still once it has walked `max_walk_without_fix_m` on odometry
    /// alone since a localization last corrected its estimate, and turns it slowly on the
    /// spot (the feet stay on the ground walked) so that its camera sweeps for landmarks,
    /// until the next one does: standing still looking one way, a rubble walker never got
    /// one. A pose the alignment filter rejects does not count: an estimate that drifted
    /// past its own covariance rejects good poses, and walking on it took a rubble walker
    /// 0.6 m off its goal; standing, the rejected poses agree and relocalize it.
    fn limit_to_localized_walk(
        &mut self,
        command: VelocityCommand,
        estimate: &PoseEstimate,
    ) -> VelocityCommand {
        if self.config.poses != crate::config::PoseSource::Estimated {
            return command;
        }
        let walked_m = self.odom_at_fix.map_or(0.0, |at| {
            (estimate.odom_from_body.translation.vector - at)
                .xy()
                .norm()
        });
        let waiting = walked_m > self.config.max_walk_without_fix_m;
        if waiting != self.waiting_for_fix {
            self.waiting_for_fix = waiting;
            let kind = if waiting {
                "waiting_for_localization"
            } else {
                "localized_again"
            };
            self.recorder.event(
                self.now_s,
                kind,
                Some(format!("{walked_m:.2} m on odometry")),
            );
        }
        if !waiting {
            return command;
        }
        VelocityCommand {
            vx_mps: 0.0,
            vy_mps: 0.0,
            yaw_rate_radps: RELOCALIZING_YAW_RATE_RADPS,
        }
    }

    /// The paper plans through unknown cells (traversability 0.1), but the walker steps
    /// only where its laser or the server's map has seen the ground: the command is
    /// slowed so that the walker can stop within ground seen under its footprint, and
    /// after standing a while before ground that stays unseen (a hole its laser cannot
    /// look into) that ground counts as blocked and the planner goes around it.
    fn limit_to_seen_ground(
        &mut self,
        command: VelocityCommand,
        estimate: &PoseEstimate,
    ) -> VelocityCommand {
        let body = crate::pose::planar(&estimate.map_from_body);
        let speed = command.vx_mps.hypot(command.vy_mps);
        let velocity_in_map =
            body.rotation * nalgebra::Vector2::new(command.vx_mps, command.vy_mps);
        let direction = if speed > 1e-6 {
            velocity_in_map / speed
        } else {
            nalgebra::Vector2::zeros()
        };
        let guard = &self.config.seen_ground;
        let reach_m = guard.stopping_distance_m(self.config.follower.max_speed_mps);
        let seen_m = if speed < 1e-6 {
            reach_m
        } else {
            self.terrain.seen_ahead_m(
                body.translation.vector.into(),
                direction,
                guard.feet_radius_m,
                reach_m,
            )
        };
        let allowed = guard.speed_to_stop_within(seen_m);
        if speed <= allowed + 1e-9 {
            self.held_since_s = None;
            return command;
        }
        let since = *self.held_since_s.get_or_insert(self.now_s);
        self.held_for_unseen_ground_s += self.config.control_period_s;
        if allowed < 1e-3 && self.now_s - since > guard.wait_for_laser_s {
            // The circle that stopped the walker and one a step past it.
            let radius_m = guard.feet_radius_m;
            let stopped_at =
                body.translation.vector + direction * (seen_m + 0.5 * guard.block_step_m);
            let at = body.translation.vector + direction * (seen_m + guard.block_step_m);
            let blocked = self
                .terrain
                .block_unseen_around(stopped_at.into(), radius_m)
                + self.terrain.block_unseen_around(at.into(), radius_m);
            tracing::info!(
                x_m = format!("{:.2}", at.x),
                y_m = format!("{:.2}", at.y),
                cells = blocked,
                "ground ahead stayed unseen: counted as blocked, planning around it"
            );
            self.recorder.event(
                self.now_s,
                "unseen_ground_blocked",
                Some(format!("{blocked} cells")),
            );
            self.held_since_s = None;
        }
        let scale = allowed / speed;
        VelocityCommand {
            vx_mps: command.vx_mps * scale,
            vy_mps: command.vy_mps * scale,
            yaw_rate_radps: command.yaw_rate_radps,
        }
    }

    /// The judge's verdict (ground truth) ends a run at once; otherwise the walker ends it
    /// when its own estimate says it has arrived, or the time limit passes.
    fn outcome_after(&self, outcome: &StepOutcome, status: FollowStatus) -> Option<Outcome> {
        if outcome.fell {
            return Some(Outcome::Fell);
        }
        if outcome.collided {
            return Some(Outcome::Collided);
        }
        if status == FollowStatus::GoalReached && self.navigator.aims_at_goal() {
            return Some(Outcome::ReachedGoal);
        }
        (self.mission_time_s() > self.config.time_limit_s).then_some(Outcome::TimedOut)
    }

    fn goal(&self) -> Point2<f64> {
        self.recorder.goal()
    }

    /// Why the goal cannot be reached, once the map is complete and the planner's grid
    /// search (complete on the grid, unknown cells passable) has found no way for long
    /// enough that a transient reading cannot be the cause.
    fn goal_unreachable_proof(&self) -> Option<String> {
        if !self.map_complete {
            return None;
        }
        let (since_s, why) = self.navigator.unreachable_since()?;
        (self.now_s - since_s >= self.config.navigator.unreachable_after_s).then(|| {
            format!(
                "{why} on the complete map for {:.1} s (goal at {:.2}, {:.2})",
                self.now_s - since_s,
                self.goal().x,
                self.goal().y
            )
        })
    }

    fn finish(&mut self, outcome: Outcome) {
        self.phase = Phase::Finished(outcome);
        self.recorder
            .event(self.now_s, outcome.as_str(), self.outcome_detail.clone());
    }

    /// Grades the run against ground truth (the world as it is now, events included).
    pub fn report(
        &self,
        scenario: &sim::Scenario,
        truth: &GroundTruth,
        wall_time_s: f64,
    ) -> MissionReport {
        let r = &self.recorder;
        let outcome = match self.phase {
            Phase::Finished(o) => Some(o),
            _ => None,
        };
        let final_distance_m = (self.body.position() - r.goal()).norm();
        let reached_goal = final_distance_m <= self.config.success_radius_m;
        let footprint_m = self.config.navigator.footprint.footprint_radius_m;
        let mut controls = std::collections::BTreeMap::new();
        if !self.config.laser_enabled {
            controls.insert("walker_laser".into(), "off".into());
        }
        let estimated = self.config.poses == crate::config::PoseSource::Estimated;
        if !estimated {
            controls.insert("poses".into(), "ground-truth".into());
        }
        if !self.config.estimator.localization_enabled {
            controls.insert("localization".into(), "off".into());
        }
        if self.config.navigator.planner == crate::navigator::PlannerKind::StraightLine {
            controls.insert("planner".into(), "straight-line".into());
        }
        MissionReport {
            scenario: scenario.name.clone(),
            seed: self.config.seed,
            mode: self.config.mode.as_str().into(),
            success: reached_goal
                && r.falls() == 0
                && r.collisions() == 0
                && outcome == Some(Outcome::ReachedGoal),
            outcome: outcome.map_or("", Outcome::as_str).to_owned(),
            outcome_detail: self.outcome_detail.clone(),
            reached_goal,
            falls: r.falls(),
            collisions: r.collisions(),
            sim_time_s: self.now_s,
            wall_time_s,
            walker: WalkerSummary {
                path_length_m: r.walked_length_m(),
                optimal_length_m: truth.optimal_length_m(footprint_m, self.start, r.goal()),
                replans: self.navigator.replans(),
                min_clearance_m: r.min_clearance_m(),
                final_distance_to_goal_m: final_distance_m,
                batches_received: self.batches_received,
                batches_fetched: 0,
                stopped_for_stale_map_s: 0.0,
                held_for_unseen_ground_s: self.held_for_unseen_ground_s,
                max_loop_lag_s: 0.0,
                max_network_wait_s: 0.0,
            },
            map: truth.grade_map(self.terrain.elevation()),
            localization: estimated.then(|| {
                self.pose_score
                    .localization(self.estimator.localization_log())
            }),
            estimation: estimated.then(|| self.pose_score.estimation()),
            mapping: None,
            events: r.events().to_vec(),
            network: Default::default(),
            controls,
        }
    }

    /// What the pictures need, borrowed from this walker and the ground truth.
    pub fn artifacts<'a>(
        &'a self,
        truth: &'a GroundTruth,
        drone_trajectory: Vec<[f64; 2]>,
    ) -> RunArtifacts<'a> {
        RunArtifacts {
            elevation: self.terrain.elevation().heights(),
            elevation_at_start: self.elevation_at_start.as_ref(),
            traversability: &self.terrain.traversability().traversability,
            ground_truth_elevation: truth.elevation.heights(),
            recorder: &self.recorder,
            start: self.start,
            drone_trajectory,
            localization_log: self.estimator.localization_log(),
            localization_errors: &self.pose_score.localization_errors,
            pose_track: &self.pose_score.track,
        }
    }

    /// The simulated world as it is now (for scoring).
    pub fn world(&self) -> &sim::World {
        self.body.world()
    }
}

/// 1 cm and 0.5° standard deviations: what a ground-truth pose claims.
/// How fast a walker waiting for a localization turns on the spot: a slow sweep keeps
/// the camera's frames sharp and tracked.
const RELOCALIZING_YAW_RATE_RADPS: f64 = 0.3;

fn ground_truth_covariance() -> [f64; 36] {
    let mut covariance = [0.0; 36];
    for i in 0..6 {
        covariance[i * 7] = if i < 3 {
            1e-4
        } else {
            0.5f64.to_radians().powi(2)
        };
    }
    covariance
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A walker with no map says what it waits for, and giving up ends the mission as
    /// never started with that reason in the report.
    #[test]
    fn a_walker_without_a_map_says_what_it_waits_for_and_gives_up() {
        let scenario = sim::Scenario::resolve("scaffold", 1).unwrap();
        let config = WalkerConfig {
            mode: crate::config::Mode::Sequential,
            ..WalkerConfig::default()
        };
        let mut walker = Walker::new(config, &scenario).unwrap();
        walker.start_clock_at(100.0);
        for _ in 0..100 {
            walker.step();
        }
        assert_eq!(walker.phase(), Phase::WaitingForMap);
        let what = walker.waiting_for().unwrap();
        assert!(what.contains("complete map"), "{what}");
        walker.give_up_starting(what.clone());
        assert_eq!(walker.phase(), Phase::Finished(Outcome::NeverStarted));
        assert_eq!(walker.waiting_for(), None);
        assert_eq!(walker.outcome_detail.as_deref(), Some(what.as_str()));
    }
}
