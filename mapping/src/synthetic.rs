//! Synthetic scenes and drone flights for tests and benchmarks: textured ground with
//! boxes, a lawnmower flight looking down, drifting odometry, noisy tracked keypoints
//! with descriptor bit flips, tracker jumps and spurious keypoints. Ground truth comes
//! along so tests can score against it.

use nalgebra::{
    Isometry3, Matrix6, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use vision::{Camera, Descriptor};

use crate::keyframe::{Keyframe, KeyframeObservation, RobotId};

/// An axis-aligned box standing on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

/// A textured point of the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneLandmark {
    pub position: Point3<f64>,
    /// Outward surface normal, for the incidence-angle limit.
    pub normal: Vector3<f64>,
    pub descriptor: Descriptor,
}

/// Size and texture of a generated scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneConfig {
    /// Ground extent from the origin (x, y) in metres.
    pub size_m: (f64, f64),
    pub ground_density_per_m2: f64,
    pub boxes: usize,
    pub box_density_per_m2: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            size_m: (12.0, 8.0),
            ground_density_per_m2: 4.0,
            boxes: 4,
            box_density_per_m2: 6.0,
        }
    }
}

/// A world to fly over.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub landmarks: Vec<SceneLandmark>,
    pub boxes: Vec<SceneBox>,
}

impl Scene {
    /// Ground landmarks uniformly on the plane z = 0 (none under boxes), boxes 0.4–1.5 m
    /// tall with landmarks on their tops and sides.
    pub fn generate(config: &SceneConfig, rng: &mut impl Rng) -> Self {
        let (sx, sy) = config.size_m;
        let boxes: Vec<SceneBox> = (0..config.boxes)
            .map(|_| {
                let (w, d, h) = (
                    rng.random_range(0.6..2.0),
                    rng.random_range(0.6..2.0),
                    rng.random_range(0.4..1.5),
                );
                let x = rng.random_range(0.0..(sx - w).max(0.1));
                let y = rng.random_range(0.0..(sy - d).max(0.1));
                SceneBox {
                    min: Point3::new(x, y, 0.0),
                    max: Point3::new(x + w, y + d, h),
                }
            })
            .collect();
        let mut landmarks = Vec::new();
        let ground = (config.ground_density_per_m2 * sx * sy).round() as usize;
        for _ in 0..ground {
            let p = Point3::new(rng.random_range(0.0..sx), rng.random_range(0.0..sy), 0.0);
            if !boxes.iter().any(|b| inside_xy(b, &p)) {
                landmarks.push(landmark(p, Vector3::z(), rng));
            }
        }
        for b in &boxes {
            box_landmarks(b, config.box_density_per_m2, rng, &mut landmarks);
        }
        Self { landmarks, boxes }
    }

    /// True when the segment from `eye` to `target` passes through a box before reaching
    /// the target.
    pub fn occluded(&self, eye: &Point3<f64>, target: &Point3<f64>) -> bool {
        self.boxes
            .iter()
            .any(|b| segment_entry(b, eye, target).is_some_and(|t| t < 1.0 - 1e-4))
    }
}

fn inside_xy(b: &SceneBox, p: &Point3<f64>) -> bool {
    p.x >= b.min.x && p.x <= b.max.x && p.y >= b.min.y && p.y <= b.max.y
}

fn landmark(position: Point3<f64>, normal: Vector3<f64>, rng: &mut impl Rng) -> SceneLandmark {
    SceneLandmark {
        position,
        normal,
        descriptor: Descriptor::random(rng),
    }
}

fn box_landmarks(b: &SceneBox, density: f64, rng: &mut impl Rng, out: &mut Vec<SceneLandmark>) {
    let e = b.max - b.min;
    // (normal, area, sampler) per face except the bottom.
    let faces: [(Vector3<f64>, f64); 5] = [
        (Vector3::z(), e.x * e.y),
        (Vector3::x(), e.y * e.z),
        (-Vector3::x(), e.y * e.z),
        (Vector3::y(), e.x * e.z),
        (-Vector3::y(), e.x * e.z),
    ];
    for (n, area) in faces {
        for _ in 0..(density * area).round() as usize {
            let mut p = Point3::new(
                rng.random_range(b.min.x..b.max.x),
                rng.random_range(b.min.y..b.max.y),
                rng.random_range(b.min.z..b.max.z),
            );
            for axis in 0..3 {
                if n[axis] > 0.5 {
                    p[axis] = b.max[axis];
                } else if n[axis] < -0.5 {
                    p[axis] = b.min[axis];
                }
            }
            out.push(landmark(p, n, rng));
        }
    }
}

/// Slab test: parameter in [0, 1] where the segment enters the box, if it does.
fn segment_entry(b: &SceneBox, a: &Point3<f64>, c: &Point3<f64>) -> Option<f64> {
    let d = c - a;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for axis in 0..3 {
        if d[axis].abs() < 1e-12 {
            if a[axis] < b.min[axis] || a[axis] > b.max[axis] {
                return None;
            }
            continue;
        }
        let (mut lo, mut hi) = (
            (b.min[axis] - a[axis]) / d[axis],
            (b.max[axis] - a[axis]) / d[axis],
        );
        if lo > hi {
            std::mem::swap(&mut lo, &mut hi);
        }
        t0 = t0.max(lo);
        t1 = t1.min(hi);
        if t0 > t1 {
            return None;
        }
    }
    Some(t0)
}

/// A lawnmower flight and its sensor imperfections.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightConfig {
    pub robot: RobotId,
    pub altitude_m: f64,
    pub line_spacing_m: f64,
    pub keyframe_spacing_m: f64,
    /// Lawnmower extent in world (x, y): lines run along x.
    pub area_min: (f64, f64),
    pub area_max: (f64, f64),
    /// Where the odometry frame starts in the world: unknown to the algorithms.
    pub world_from_odom: Isometry3<f64>,
    /// Random-walk drift of position (m per √m flown) and yaw (degrees per √m flown).
    pub position_drift: f64,
    pub yaw_drift_deg: f64,
    /// Random roll and pitch of the camera about straight down (degrees, uniform).
    pub tilt_jitter_deg: f64,
    pub pixel_sigma_px: f64,
    /// Mean number of descriptor bits flipped per observation.
    pub descriptor_flips: usize,
    /// Spurious keypoints per keyframe as a fraction of the real ones.
    pub spurious_fraction: f64,
    /// Probability that a tracked keypoint jumps 8–40 px (a tracker mismatch).
    pub mismatch_probability: f64,
    /// Probability per keyframe that a track is lost and restarts under a new id.
    pub track_break_probability: f64,
    pub max_incidence_deg: f64,
}

impl FlightConfig {
    /// A flight over the default scene at 4 m with mild noise.
    pub fn new(robot: &str) -> Self {
        Self {
            robot: RobotId::from(robot),
            altitude_m: 4.0,
            line_spacing_m: 2.0,
            keyframe_spacing_m: 0.5,
            area_min: (1.0, 1.0),
            area_max: (11.0, 7.0),
            world_from_odom: Isometry3::identity(),
            position_drift: 0.002,
            yaw_drift_deg: 0.02,
            tilt_jitter_deg: 3.0,
            pixel_sigma_px: 0.5,
            descriptor_flips: 10,
            spurious_fraction: 0.1,
            mismatch_probability: 0.01,
            track_break_probability: 0.03,
            max_incidence_deg: 75.0,
        }
    }
}

/// A flown trajectory with its ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    pub keyframes: Vec<Keyframe>,
    pub world_from_camera: Vec<Isometry3<f64>>,
    pub world_from_odom: Isometry3<f64>,
    /// Scene landmark of each observation (`None` for spurious keypoints).
    pub truth: Vec<Vec<Option<usize>>>,
    /// Observations displaced by a simulated tracker mismatch.
    pub mismatched: Vec<Vec<bool>>,
}

/// Flies `config` over `scene` and records keyframes as the drone would send them.
pub fn fly(scene: &Scene, camera: &Camera, config: &FlightConfig, rng: &mut impl Rng) -> Flight {
    let poses = lawnmower(config, rng);
    let mut odometry = DriftingOdometry::new(config);
    let mut tracker = Tracker::new(scene.landmarks.len());
    let mut flight = Flight {
        keyframes: Vec::new(),
        world_from_camera: Vec::new(),
        world_from_odom: config.world_from_odom,
        truth: Vec::new(),
        mismatched: Vec::new(),
    };
    let mut previous: Option<Point3<f64>> = None;
    for (seq, world_from_camera) in poses.into_iter().enumerate() {
        let here = Point3::from(world_from_camera.translation.vector);
        let step = previous.map_or(0.0, |p| (here - p).norm());
        previous = Some(here);
        let odom_true = config.world_from_odom.inverse() * world_from_camera;
        let (odom_from_camera, covariance) = odometry.step(&odom_true, step, rng);
        let (observations, truth, mismatched) =
            observe(scene, camera, config, &world_from_camera, &mut tracker, rng);
        flight.keyframes.push(Keyframe {
            robot: config.robot.clone(),
            seq: seq as u64,
            time_s: seq as f64 * 0.5,
            odom_from_camera,
            covariance,
            observations,
        });
        flight.world_from_camera.push(world_from_camera);
        flight.truth.push(truth);
        flight.mismatched.push(mismatched);
    }
    flight
}

/// Camera looking straight down, image top towards `yaw`, tilted by roll/pitch jitter.
pub fn downward_camera(position: Point3<f64>, yaw: f64, tilt: (f64, f64)) -> Isometry3<f64> {
    let f = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let y = -f;
    let z = -Vector3::z();
    let x = y.cross(&z);
    let base = Rotation3::from_basis_unchecked(&[x, y, z]);
    let jitter = Rotation3::from_euler_angles(tilt.0, tilt.1, 0.0);
    Isometry3::from_parts(
        Translation3::from(position.coords),
        UnitQuaternion::from_rotation_matrix(&(jitter * base)),
    )
}

fn lawnmower(config: &FlightConfig, rng: &mut impl Rng) -> Vec<Isometry3<f64>> {
    let (x0, y0) = config.area_min;
    let (x1, y1) = config.area_max;
    let mut corners = Vec::new();
    let mut y = y0;
    let mut forward = true;
    while y <= y1 + 1e-9 {
        let (a, b) = if forward { (x0, x1) } else { (x1, x0) };
        corners.push(Point2::new(a, y));
        corners.push(Point2::new(b, y));
        forward = !forward;
        y += config.line_spacing_m;
    }
    let jitter = config.tilt_jitter_deg.to_radians();
    let mut poses = Vec::new();
    let mut carry = 0.0;
    for w in corners.windows(2) {
        let d = w[1] - w[0];
        let len = d.norm();
        let yaw = d.y.atan2(d.x);
        let mut s = carry;
        while s < len {
            let p = w[0] + d * (s / len);
            let tilt = (
                rng.random_range(-jitter..=jitter),
                rng.random_range(-jitter..=jitter),
            );
            poses.push(downward_camera(
                Point3::new(p.x, p.y, config.altitude_m),
                yaw,
                tilt,
            ));
            s += config.keyframe_spacing_m;
        }
        carry = s - len;
    }
    poses
}

/// Visual-inertial odometry error: position and yaw random walks about the current
/// position (roll and pitch are observable through gravity and stay exact).
struct DriftingOdometry {
    drift: Isometry3<f64>,
    covariance: Matrix6<f64>,
    position_sigma: f64,
    yaw_sigma: f64,
}

impl DriftingOdometry {
    fn new(config: &FlightConfig) -> Self {
        let mut covariance = Matrix6::zeros();
        // Roll and pitch: small constant uncertainty, observable from gravity.
        covariance[(3, 3)] = 1e-6;
        covariance[(4, 4)] = 1e-6;
        covariance[(0, 0)] = 1e-6;
        covariance[(1, 1)] = 1e-6;
        covariance[(2, 2)] = 1e-6;
        covariance[(5, 5)] = 1e-6;
        Self {
            drift: Isometry3::identity(),
            covariance,
            position_sigma: config.position_drift,
            yaw_sigma: config.yaw_drift_deg.to_radians(),
        }
    }

    fn step(
        &mut self,
        odom_true: &Isometry3<f64>,
        distance: f64,
        rng: &mut impl Rng,
    ) -> (Isometry3<f64>, Matrix6<f64>) {
        let ps = self.position_sigma * distance.sqrt();
        let ys = self.yaw_sigma * distance.sqrt();
        let n = |s: f64, rng: &mut _| Normal::new(0.0, s.max(1e-15)).map_or(0.0, |d| d.sample(rng));
        let dt = Vector3::new(n(ps, rng), n(ps, rng), n(ps, rng));
        let dyaw = n(ys, rng);
        let here = self.drift * Point3::from(odom_true.translation.vector);
        let about_here = Translation3::from(here.coords)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), dyaw)
            * Translation3::from(-here.coords);
        self.drift = Translation3::from(dt) * about_here * self.drift;
        for i in 0..3 {
            self.covariance[(i, i)] += ps * ps;
        }
        self.covariance[(5, 5)] += ys * ys;
        (self.drift * odom_true, self.covariance)
    }
}

/// Keeps track ids stable while a landmark stays in view.
struct Tracker {
    last_seen: Vec<Option<(usize, u64)>>,
    frame: usize,
    next_id: u64,
}

impl Tracker {
    fn new(landmarks: usize) -> Self {
        Self {
            last_seen: vec![None; landmarks],
            frame: 0,
            next_id: 0,
        }
    }

    fn track(&mut self, landmark: usize, broken: bool) -> u64 {
        let id = match self.last_seen[landmark] {
            Some((frame, id)) if frame + 1 == self.frame && !broken => id,
            _ => self.fresh(),
        };
        self.last_seen[landmark] = Some((self.frame, id));
        id
    }

    fn fresh(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }
}

type Observed = (Vec<KeyframeObservation>, Vec<Option<usize>>, Vec<bool>);

fn observe(
    scene: &Scene,
    camera: &Camera,
    config: &FlightConfig,
    world_from_camera: &Isometry3<f64>,
    tracker: &mut Tracker,
    rng: &mut impl Rng,
) -> Observed {
    tracker.frame += 1;
    let eye = Point3::from(world_from_camera.translation.vector);
    let noise = Normal::new(0.0, config.pixel_sigma_px.max(1e-12)).ok();
    let cos_limit = config.max_incidence_deg.to_radians().cos();
    let (mut obs, mut truth, mut mismatched) = (Vec::new(), Vec::new(), Vec::new());
    for (i, l) in scene.landmarks.iter().enumerate() {
        let to_eye = (eye - l.position).normalize();
        if to_eye.dot(&l.normal) < cos_limit {
            continue;
        }
        let Some(px) = camera.project(&world_from_camera.inverse_transform_point(&l.position))
        else {
            continue;
        };
        if scene.occluded(&eye, &l.position) {
            continue;
        }
        let mut pixel = px;
        if let Some(n) = noise {
            pixel += nalgebra::Vector2::new(n.sample(rng), n.sample(rng));
        }
        let jump = rng.random_bool(config.mismatch_probability.clamp(0.0, 1.0));
        if jump {
            let (r, a) = (
                rng.random_range(8.0..40.0),
                rng.random_range(0.0..std::f64::consts::TAU),
            );
            pixel += nalgebra::Vector2::new(r * a.cos(), r * a.sin());
        }
        let broken = rng.random_bool(config.track_break_probability.clamp(0.0, 1.0));
        let track_id = tracker.track(i, broken);
        obs.push(KeyframeObservation::new(
            pixel,
            noisy(l.descriptor, config.descriptor_flips, rng),
            track_id,
        ));
        truth.push(Some(i));
        mismatched.push(jump);
    }
    let spurious = (obs.len() as f64 * config.spurious_fraction).round() as usize;
    let k = camera.intrinsics;
    for _ in 0..spurious {
        let pixel = Point2::new(
            rng.random_range(0.0..f64::from(k.width_px)),
            rng.random_range(0.0..f64::from(k.height_px)),
        );
        let track_id = tracker.fresh();
        obs.push(KeyframeObservation::new(
            pixel,
            Descriptor::random(rng),
            track_id,
        ));
        truth.push(None);
        mismatched.push(false);
    }
    (obs, truth, mismatched)
}

/// The descriptor with about `mean_flips` random bits inverted (between half and one
/// and a half times the mean).
pub fn noisy(mut d: Descriptor, mean_flips: usize, rng: &mut impl Rng) -> Descriptor {
    let flips = if mean_flips == 0 {
        0
    } else {
        rng.random_range(mean_flips / 2..=mean_flips * 3 / 2)
    };
    for _ in 0..flips {
        d.flip(rng.random_range(0..vision::descriptor::DESCRIPTOR_BITS));
    }
    d
}
