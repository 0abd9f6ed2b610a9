//! The drone's onboard loop in simulated time: fly the plan, and at 5 Hz take a camera
//! frame: semi-dense depth, tracked keypoints, and the drifting visual-inertial odometry
//! pose it was taken at; every so often the frame becomes a keyframe, whose keypoints the
//! stereo pair gives metric depths where it matches them. No networking here.
//!
//! The drone's map frame is its odometry frame, which starts at its true take-off pose
//! (the scenario's world frame is defined by that take-off). Nothing after take-off sees
//! ground truth: poses come from the odometry, keypoints from the simulated front end.

use nalgebra::Isometry3;
use protocol::{DepthAnchor, DepthBatch, Keyframe, KeyframeCapture, RobotId, Seq};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use terrain::{QuadraticSigma, RangeNoiseModel};

use vision::{KeyframePolicy, KeyframeSelector};

#[derive(Debug, thiserror::Error)]
pub enum DroneError {
    #[error("the scenario has no drone flight plan")]
    NoFlightPlan,
    #[error(transparent)]
    World(#[from] sim::WorldError),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneConfig {
    pub seed: u64,
    pub frame_period_s: f64,
    pub keyframes: KeyframePolicy,
    pub poses: link::cli::PoseSource,
}

impl Default for DroneConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            frame_period_s: 0.2,
            keyframes: KeyframePolicy::aerial(),
            poses: link::cli::PoseSource::GroundTruth,
        }
    }
}

/// What one camera frame produced for the map-server.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOutput {
    pub depth: DepthBatch,
    pub keyframe: Option<Keyframe>,
}

/// A keyframe's true camera pose, kept for scoring the map (ATE) and never sent.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KeyframeTruth {
    pub index: u64,
    pub world_from_camera_xyz_m: [f64; 3],
    pub odom_from_camera_xyz_m: [f64; 3],
}

/// The drone's simulated sensors over the ground truth.
struct Sensors {
    world: sim::World,
    flight: sim::DroneFlight,
    depth: sim::DepthCamera,
    vision: sim::vision_sensor::VisionSensor,
    landmarks: sim::landmarks::LandmarkField,
    tracker: sim::vision_sensor::FeatureTracker,
    stereo: sim::stereo::StereoMatcher,
    odometry: sim::vio::VisualInertialOdometry,
}

pub struct Drone {
    robot: RobotId,
    sensors: Sensors,
    rng: ChaCha8Rng,
    /// The stereo matcher's own draws, so the other sensors' streams do not depend on it.
    stereo_rng: ChaCha8Rng,
    config: DroneConfig,
    selector: KeyframeSelector,
    /// Index and `odom_from_camera` of the newest keyframe.
    last_keyframe: Option<(u64, Isometry3<f64>)>,
    keyframe_truth: Vec<KeyframeTruth>,
    next_frame_s: f64,
    frames: u64,
    /// Added to every keyframe number (see [`Drone::number_keyframes_from`]).
    keyframe_offset: u64,
}

impl Drone {
    /// Errors when the scenario has no flight plan or its world cannot be built.
    pub fn new(
        robot: RobotId,
        scenario: &sim::Scenario,
        config: DroneConfig,
    ) -> Result<Self, DroneError> {
        let plan = scenario.drone.as_ref().ok_or(DroneError::NoFlightPlan)?;
        let world = sim::World::new(scenario)?;
        let seed = config.seed;
        let sensors = Sensors {
            landmarks: sim::landmarks::LandmarkField::generate(&world, scenario, seed),
            flight: sim::DroneFlight::new(plan, scenario.floor.height_m),
            depth: sim::DepthCamera::default(),
            vision: sim::vision_sensor::VisionSensor::default(),
            tracker: sim::vision_sensor::FeatureTracker::new(Default::default(), seed ^ 0x7ac),
            stereo: sim::stereo::StereoMatcher::default(),
            odometry: sim::vio::VisualInertialOdometry::new(Default::default(), seed ^ 0x0d0),
            world,
        };
        Ok(Self {
            robot,
            sensors,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xd20e),
            stereo_rng: ChaCha8Rng::seed_from_u64(seed ^ 0x57e2e0),
            selector: KeyframeSelector::new(config.keyframes),
            config,
            last_keyframe: None,
            keyframe_truth: Vec::new(),
            next_frame_s: 0.0,
            frames: 0,
            keyframe_offset: 0,
        })
    }

    pub fn flight_duration_s(&self) -> f64 {
        self.sensors.flight.duration_s()
    }

    pub fn frame_period_s(&self) -> f64 {
        self.config.frame_period_s
    }

    pub fn frames_taken(&self) -> u64 {
        self.frames
    }

    pub fn keyframes_taken(&self) -> u64 {
        self.keyframe_truth.len() as u64
    }

    /// Numbers this flight's keyframes from `first`: a drone-agent that starts a new
    /// flight on an outbox that already sent keyframes must not reuse their numbers (the
    /// server keeps keyframes by robot and number).
    pub fn number_keyframes_from(&mut self, first: u64) {
        self.keyframe_offset = first;
    }

    fn next_keyframe_index(&self) -> u64 {
        self.keyframe_offset + self.keyframe_truth.len() as u64
    }

    /// True and estimated keyframe positions, for scoring only.
    pub fn keyframe_truth(&self) -> &[KeyframeTruth] {
        &self.keyframe_truth
    }

    /// Takes up the flight at `now_s`, as a drone-agent restarted mid-flight: the
    /// odometry and the feature tracker kept running while the agent was down (they are
    /// the sensor's, not the agent's), so they are brought forward over the frames missed,
    /// which are neither captured nor sent; the next frame is a keyframe, so the depth
    /// that follows anchors to a keyframe the server gets. Keyframes in the gap keep
    /// their numbers (never sent), so the numbering continues where the server left it.
    pub fn resume_at(&mut self, now_s: f64) {
        let mut skipped = 0u64;
        while self.next_frame_s < now_s && self.next_frame_s <= self.sensors.flight.duration_s() {
            self.advance_sensors(self.next_frame_s);
            self.next_frame_s += self.config.frame_period_s;
            skipped += 1;
        }
        if skipped > 0 {
            self.selector.restart();
            tracing::info!(skipped, t_s = now_s, "flight taken up mid-way");
        }
    }

    /// The odometry, tracker and keyframe numbering over one frame that is not sent.
    fn advance_sensors(&mut self, t_s: f64) {
        let s = &mut self.sensors;
        let world_from_body = s.flight.pose_at(t_s);
        let world_from_camera = world_from_body * s.flight.body_from_camera();
        let estimate = s.odometry.update(t_s, &world_from_body);
        let odom_from_body = if self.config.poses == link::cli::PoseSource::Estimated {
            estimate.odom_from_body
        } else {
            world_from_body
        };
        let observations =
            s.vision
                .observe(&world_from_camera, &s.landmarks, &s.world, &mut self.rng);
        s.tracker.track(&observations);
        let odom_from_camera = odom_from_body * s.flight.body_from_camera();
        if self.selector.offer(&odom_from_camera) {
            let index = self.next_keyframe_index();
            self.keyframe_truth.push(KeyframeTruth {
                index,
                world_from_camera_xyz_m: world_from_camera.translation.vector.into(),
                odom_from_camera_xyz_m: odom_from_camera.translation.vector.into(),
            });
        }
    }

    /// The frame due at or before `now_s`, if any (one per call, in order).
    pub fn next_frame(&mut self, now_s: f64) -> Option<FrameOutput> {
        let s = &mut self.sensors;
        if self.next_frame_s > now_s || self.next_frame_s > s.flight.duration_s() {
            return None;
        }
        let t_s = self.next_frame_s;
        self.next_frame_s += self.config.frame_period_s;
        self.frames += 1;
        let world_from_body = s.flight.pose_at(t_s);
        let body_from_camera = s.flight.body_from_camera();
        let world_from_camera = world_from_body * body_from_camera;
        let estimate = s.odometry.update(t_s, &world_from_body);
        let estimated = self.config.poses == link::cli::PoseSource::Estimated;
        let (odom_from_body, covariance) = if estimated {
            (estimate.odom_from_body, estimate.covariance)
        } else {
            (world_from_body, ground_truth_covariance())
        };
        let odom_from_camera = odom_from_body * body_from_camera;
        let covariance = protocol::convert::covariance_to_wire(&covariance);
        let observations =
            s.vision
                .observe(&world_from_camera, &s.landmarks, &s.world, &mut self.rng);
        let mut tracked = s.tracker.track(&observations);
        let next_index = self.keyframe_offset + self.keyframe_truth.len() as u64;
        let keyframe = self.selector.offer(&odom_from_camera).then(|| {
            let depths = s.stereo.match_keypoints(
                &world_from_camera,
                &observations,
                &s.landmarks,
                &s.world,
                &mut self.stereo_rng,
            );
            for (keypoint, depth) in tracked.iter_mut().zip(depths) {
                keypoint.inverse_depth = depth;
            }
            let index = next_index;
            self.last_keyframe = Some((index, odom_from_camera));
            self.keyframe_truth.push(KeyframeTruth {
                index,
                world_from_camera_xyz_m: world_from_camera.translation.vector.into(),
                odom_from_camera_xyz_m: odom_from_camera.translation.vector.into(),
            });
            let capture = KeyframeCapture {
                index,
                stamp_secs: t_s,
                odom_from_camera,
                covariance,
                tracked,
            };
            Keyframe::from_capture(self.robot.clone(), &s.vision.camera, &capture)
        });
        let frame = s.depth.capture(&s.world, &world_from_camera, &mut self.rng);
        // True poses need no re-anchoring: the depth stays where it was measured.
        let anchor =
            self.last_keyframe
                .filter(|_| estimated)
                .map(|(keyframe, odom_from_keyframe)| {
                    let (translation_m, rotation) = protocol::convert::rigid_to_wire(
                        &(odom_from_keyframe.inverse() * odom_from_camera),
                    );
                    DepthAnchor {
                        keyframe,
                        translation_m,
                        rotation,
                    }
                });
        let depth = DepthBatch {
            robot: self.robot.clone(),
            seq: Seq(0),
            stamp_secs: t_s,
            map_from_sensor: protocol::convert::pose_with_covariance(&odom_from_camera, covariance),
            noise: protocol::convert::noise_params(&self.noise_model()),
            max_height_m: None,
            points_in_sensor: frame.points_in_camera,
            flight_complete: false,
            anchor,
        };
        Some(FrameOutput { depth, keyframe })
    }

    /// The noise model of this drone's depth sensor, as the map-server must weigh it:
    /// along the ray the camera's own model, laterally one pixel's footprint.
    pub fn noise_model(&self) -> RangeNoiseModel {
        let config = &self.sensors.depth.config;
        RangeNoiseModel {
            along_ray: QuadraticSigma {
                c0_m: config.noise.sigma0_m as f32,
                c1: 0.0,
                c2_per_m: config.noise.quadratic_per_m as f32,
            },
            lateral: QuadraticSigma {
                c0_m: 0.001,
                c1: (1.0 / config.camera.focal_px) as f32,
                c2_per_m: 0.0,
            },
        }
    }

    /// The marker that ends the flight's depth stream: no points, `flight_complete` set.
    pub fn completion_marker(&self) -> DepthBatch {
        DepthBatch {
            robot: self.robot.clone(),
            seq: Seq(0),
            stamp_secs: self.sensors.flight.duration_s(),
            map_from_sensor: protocol::convert::pose_with_covariance(
                &Isometry3::identity(),
                [0.0; 36],
            ),
            noise: protocol::convert::noise_params(&RangeNoiseModel::stereo_depth()),
            max_height_m: None,
            points_in_sensor: Vec::new(),
            flight_complete: true,
            anchor: None,
        }
    }

    /// The marker that ends the keyframe stream: the last keyframe's pose, no keypoints.
    pub fn final_keyframe(&self) -> Keyframe {
        let pose = self
            .last_keyframe
            .map_or_else(Isometry3::identity, |(_, p)| p);
        Keyframe::final_marker(
            self.robot.clone(),
            &self.sensors.vision.camera,
            self.next_keyframe_index(),
            self.sensors.flight.duration_s(),
            &pose,
        )
    }

    /// True once every frame of the flight has been taken.
    pub fn flight_done(&self) -> bool {
        self.next_frame_s > self.sensors.flight.duration_s()
    }
}

/// 1 cm and 0.1° standard deviations: what a ground-truth pose claims.
fn ground_truth_covariance() -> nalgebra::Matrix6<f64> {
    let d = [1e-4, 1e-4, 1e-4, 3e-6, 3e-6, 3e-6];
    nalgebra::Matrix6::from_diagonal(&nalgebra::Vector6::from_row_slice(&d))
}
