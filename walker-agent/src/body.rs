//! The walker's body in the embedded simulator: the walking base, its sensors (rotating
//! laser, camera over the world's landmarks, IMU, leg kinematics of a trot) and the world
//! they live in. Ground truth stays in here; the onboard loop sees only sensor data, and
//! the judge's verdict and true pose for scoring.

use estimation::{ImuSample, LegKinematics};
use nalgebra::{Isometry3, Point2};
use rand_chacha::ChaCha8Rng;
use sim::gait::Gait;
use sim::imu::{ImuSimulator, MotionDifferentiator};
use sim::landmarks::LandmarkField;
use sim::scenario::{EventAction, Solid, TimedEvent};
use sim::vision_sensor::{FeatureTracker, TrackerParams, VisionSensor};
use sim::{RotatingLaser, Scenario, TruthCriteria, TruthMap, WalkingBase, World};

use crate::config::WalkerConfig;

/// What a step did, judged on ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub fell: bool,
    pub collided: bool,
    /// Distance from the body centre to the nearest hazardous ground-truth cell.
    pub clearance_m: f64,
}

/// A solid put down by a scenario event, as the scorer describes it.
#[derive(Debug, Clone, PartialEq)]
pub enum WorldChange {
    Added {
        id: String,
        min: Point2<f64>,
        max: Point2<f64>,
        top_m: f64,
    },
    Removed {
        id: String,
    },
}

pub struct SimulatedWalker {
    world: World,
    base: WalkingBase,
    laser: RotatingLaser,
    laser_mount: Isometry3<f64>,
    truth: TruthMap,
    events: Vec<TimedEvent>,
    next_event: usize,
    proprioception: Proprioception,
    camera: VisionSensor,
    /// The camera's front end: track ids across frames, for keyframes.
    tracker: FeatureTracker,
    camera_mount: Isometry3<f64>,
    landmarks: LandmarkField,
    landmark_seed: u64,
}

/// The IMU and the legs, fed with the true motion at the estimator's rate.
struct Proprioception {
    motion: MotionDifferentiator,
    imu: ImuSimulator,
    gait: Gait,
}

impl SimulatedWalker {
    /// The landmarks are the scenario's for `config.seed`, the same the drone sees.
    pub fn new(scenario: &Scenario, config: &WalkerConfig) -> Result<Self, sim::WorldError> {
        let world = World::new(scenario)?;
        let base = WalkingBase::from_scenario(&world, scenario);
        let truth = TruthMap::new(&world, &scenario.map_geometry(), TruthCriteria::default());
        let seed = config.seed;
        let proprioception = Proprioception {
            motion: MotionDifferentiator::new(),
            imu: ImuSimulator::new(Default::default(), Isometry3::identity(), seed ^ 0x1f0),
            gait: Gait::new(Default::default(), seed ^ 0x9a17),
        };
        Ok(Self {
            landmarks: LandmarkField::generate(&world, scenario, seed),
            landmark_seed: seed,
            proprioception,
            camera: VisionSensor::default(),
            tracker: FeatureTracker::new(TrackerParams::default(), seed ^ 0x7ac4),
            camera_mount: sim::vision_sensor::walker_camera_mount(),
            base,
            laser: RotatingLaser::default(),
            laser_mount: sim::walker_laser_mount(),
            truth,
            events: scenario.events.clone(),
            next_event: 0,
            world,
        })
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// Ground-truth `map_from_body`.
    pub fn map_from_body(&self) -> Isometry3<f64> {
        self.base.pose_3d()
    }

    pub fn position(&self) -> Point2<f64> {
        let s = self.base.state();
        Point2::new(s.x_m, s.y_m)
    }

    /// `body_from_laser`.
    pub fn laser_mount(&self) -> Isometry3<f64> {
        self.laser_mount
    }

    /// `body_from_camera` (a calibration the walker knows).
    pub fn camera_mount(&self) -> Isometry3<f64> {
        self.camera_mount
    }

    pub fn camera(&self) -> &vision::Camera {
        &self.camera.camera
    }

    /// The IMU sample completed by the motion up to `t_s` (one step behind: it needs the
    /// next pose to difference) and the stance feet at `t_s`.
    pub fn proprioception(&mut self, t_s: f64) -> (Option<ImuSample>, LegKinematics) {
        let pose = self.base.pose_3d();
        let p = &mut self.proprioception;
        let imu = p
            .motion
            .push(t_s, pose)
            .map(|motion| p.imu.measure(&motion));
        let legs = p.gait.update(t_s, &pose, &self.world);
        (imu, legs)
    }

    /// The tracked keypoints of a camera frame taken now.
    pub fn camera_frame(&mut self, rng: &mut ChaCha8Rng) -> Vec<vision::TrackedKeypoint> {
        let world_from_camera = self.base.pose_3d() * self.camera_mount;
        let observations =
            self.camera
                .observe(&world_from_camera, &self.landmarks, &self.world, rng);
        self.tracker.track(&observations)
    }

    /// A test driver on the true pose (not the walker's navigation): turn towards
    /// `target` (x, y), and walk at `speed_mps` once roughly facing it.
    pub fn command_towards(&self, target: [f64; 2], speed_mps: f64) -> navigation::VelocityCommand {
        let pose = self.map_from_body();
        let (dx, dy) = (
            target[0] - pose.translation.x,
            target[1] - pose.translation.y,
        );
        let heading_error = (dy.atan2(dx) - pose.rotation.euler_angles().2 + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        navigation::VelocityCommand {
            vx_mps: if heading_error.abs() < 0.5 {
                speed_mps
            } else {
                0.0
            },
            vy_mps: 0.0,
            yaw_rate_radps: (1.5 * heading_error).clamp(-0.6, 0.6),
        }
    }

    /// Applies the scenario's events due by `mission_s` (seconds since the walker set
    /// off) and says what changed.
    pub fn advance_world_to(&mut self, mission_s: f64) -> Vec<WorldChange> {
        let mut changes = Vec::new();
        while let Some(event) = self
            .events
            .get(self.next_event)
            .filter(|e| e.at_s <= mission_s)
        {
            changes.push(describe(event));
            self.next_event += 1;
        }
        if !changes.is_empty() && self.world.advance_to(mission_s) {
            self.truth =
                TruthMap::new(&self.world, self.truth.geometry(), TruthCriteria::default());
            self.update_landmarks(&changes);
        }
        changes
    }

    /// One laser period's points in the laser frame, taken from the true pose.
    pub fn scan_laser(&self, now_s: f64, duration_s: f64, rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        let map_from_laser = self.base.pose_3d() * self.laser_mount;
        self.laser
            .scan(&self.world, &map_from_laser, now_s, duration_s, rng)
            .points_in_laser
    }

    pub fn step(&mut self, command: navigation::VelocityCommand, dt_s: f64) -> StepOutcome {
        let cmd = sim::VelocityCommand {
            vx_mps: command.vx_mps,
            vy_mps: command.vy_mps,
            yaw_rate_radps: command.yaw_rate_radps,
        };
        let outcome = self.base.step(cmd, dt_s, &self.world);
        let (fell, collided) = match outcome {
            sim::StepOutcome::Incident(incident) => {
                (incident.kind.is_fall(), !incident.kind.is_fall())
            }
            _ => (false, false),
        };
        StepOutcome {
            fell,
            collided,
            clearance_m: self.truth.clearance_m(self.position()),
        }
    }
}

impl SimulatedWalker {
    /// Texture on solids put down or taken away by events.
    fn update_landmarks(&mut self, changes: &[WorldChange]) {
        for change in changes {
            match change {
                WorldChange::Added { id, .. } => {
                    if let Some(solid) = self.world.solids().find(|s| s.id.as_deref() == Some(id)) {
                        let solid = solid.clone();
                        self.landmarks
                            .add_solid(&solid, &self.world, self.landmark_seed ^ 0xadd);
                    }
                }
                WorldChange::Removed { id } => self.landmarks.remove_solid(id),
            }
        }
    }
}

fn describe(event: &TimedEvent) -> WorldChange {
    match &event.action {
        EventAction::Add(solid) => {
            let (min, max, top_m) = footprint(solid);
            WorldChange::Added {
                id: solid.id.clone().unwrap_or_else(|| "unnamed".into()),
                min,
                max,
                top_m,
            }
        }
        EventAction::Remove(id) => WorldChange::Removed { id: id.clone() },
    }
}

/// Axis-aligned footprint and top height of a solid.
fn footprint(solid: &Solid) -> (Point2<f64>, Point2<f64>, f64) {
    match sim::world::solid_bounds(solid) {
        Some((min, max)) => (Point2::new(min.x, min.y), Point2::new(max.x, max.y), max.z),
        None => (Point2::origin(), Point2::origin(), f64::NEG_INFINITY),
    }
}
