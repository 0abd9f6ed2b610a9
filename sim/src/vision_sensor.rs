//! Keypoint observations of the landmark field through the distorted VI-Sensor camera,
//! and a simulated feature tracker that numbers them the way a front end would.
//!
//! A landmark is observed when it is in range, in the image, faces the camera within the
//! incidence limit, is not occluded by the terrain (a ray from the camera first hits the
//! world within a few millimetres of it), and the detector does not miss it. Under the
//! keypoint budget the strongest landmarks win, as a corner detector keeps its best
//! responses. Pixels get Gaussian noise; a few per cent of keypoints are outliers (random
//! pixel, random descriptor).
//!
//! Descriptor model. Let `v` be the unit direction from the landmark to the camera, and
//! `s = (v·t₁, v·t₂)` its component in the surface plane (|s| = sin of the incidence
//! angle; t₁, t₂ the landmark's tangent frame). Bit `i` is flipped from the base
//! descriptor when `s·aᵢ > cᵢ`, with `aᵢ` a fixed unit direction per bit and `cᵢ`
//! uniform in `[0, C]` per landmark and bit. So the expected number of flips from the
//! frontal view is `256·|s| / (π·C)` (`viewpoint_flips_at_grazing` at |s| = 1), and two
//! views of the same landmark differ by a number of bits that grows with the distance
//! between their `s`: nearby viewpoints give near-identical descriptors, the walker's
//! oblique view of a spot the drone saw from above differs by tens of bits. On top of
//! that each observation flips every bit independently with `noise_flip_probability`
//! (image noise).

use std::collections::HashMap;
use std::sync::OnceLock;

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::Rng;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Binomial, Distribution, StandardNormal};
use vision::descriptor::DESCRIPTOR_BITS;
use vision::{Camera, Descriptor};

use crate::landmarks::{Landmark, LandmarkField};
use crate::world::World;

/// Sensor and detector behaviour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionParams {
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Largest angle between the viewing ray and the surface normal.
    pub max_incidence_rad: f64,
    /// Standard deviation of the keypoint position per axis.
    pub pixel_sigma_px: f64,
    /// Probability that a visible landmark is detected in a frame.
    pub detection_probability: f64,
    /// Share of the output that is outliers.
    pub outlier_fraction: f64,
    /// Detector budget: at most this many true keypoints per frame, strongest first.
    pub max_keypoints: usize,
    /// Expected viewpoint flips at grazing view (see the module docs).
    pub viewpoint_flips_at_grazing: f64,
    /// Per-bit flip probability of every observation.
    pub noise_flip_probability: f64,
    /// Visible when the first ray hit is within this of the landmark.
    pub occlusion_tolerance_m: f64,
}

impl Default for VisionParams {
    /// A BRISK-like front end on the VI-Sensor: 0.7 px noise, 90 % detection, 3 %
    /// outliers, 500 keypoints, 75° incidence, 15 m range, ~20 bits at grazing view (BRISK-like invariance) and
    /// ~5 bits of image noise per observation.
    fn default() -> Self {
        Self {
            min_range_m: 0.2,
            max_range_m: 15.0,
            max_incidence_rad: 75f64.to_radians(),
            pixel_sigma_px: 0.7,
            detection_probability: 0.9,
            outlier_fraction: 0.03,
            max_keypoints: 500,
            viewpoint_flips_at_grazing: 20.0,
            noise_flip_probability: 0.02,
            occlusion_tolerance_m: 0.005,
        }
    }
}

/// One keypoint as the front end reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub pixel: Point2<f64>,
    pub descriptor: Descriptor,
    /// Ground-truth landmark id, `None` for an outlier. For scoring and the simulated
    /// tracker only; never hand it to an algorithm.
    pub truth_landmark: Option<u64>,
}

/// A camera over the landmark field.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionSensor {
    pub camera: Camera,
    pub params: VisionParams,
    /// Bounds of undistorted normalized coordinates the image can show (frustum).
    frustum: [f64; 4],
}

/// A landmark that passed the cheap geometric tests.
struct Candidate<'a> {
    landmark: &'a Landmark,
    pixel: Point2<f64>,
    range_m: f64,
    /// Unit direction from the landmark to the camera, world frame.
    to_camera: Vector3<f64>,
}

impl Default for VisionSensor {
    fn default() -> Self {
        Self::new(Camera::vi_sensor(), VisionParams::default())
    }
}

impl VisionSensor {
    pub fn new(camera: Camera, params: VisionParams) -> Self {
        let frustum = frustum_bounds(&camera);
        Self {
            camera,
            params,
            frustum,
        }
    }

    /// The keypoints of one frame seen from `world_from_camera` (camera x right, y down,
    /// z forward). Cost: O(cells) culling, O(landmarks in view) projections, and at most
    /// about `max_keypoints / detection_probability` ray casts.
    pub fn observe(
        &self,
        world_from_camera: &Isometry3<f64>,
        field: &LandmarkField,
        world: &World,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Observation> {
        self.observe_impl(world_from_camera, field, world, rng, true)
    }

    /// The same frame without frustum culling of grid cells: every landmark is tested.
    /// A reference for tests and benchmarks; the answer equals [`observe`](Self::observe).
    pub fn observe_without_culling(
        &self,
        world_from_camera: &Isometry3<f64>,
        field: &LandmarkField,
        world: &World,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Observation> {
        self.observe_impl(world_from_camera, field, world, rng, false)
    }

    fn observe_impl(
        &self,
        world_from_camera: &Isometry3<f64>,
        field: &LandmarkField,
        world: &World,
        rng: &mut ChaCha8Rng,
        cull: bool,
    ) -> Vec<Observation> {
        let mut candidates = self.candidates(world_from_camera, field, cull);
        candidates.sort_unstable_by(|a, b| {
            b.landmark
                .strength
                .total_cmp(&a.landmark.strength)
                .then(a.landmark.id.cmp(&b.landmark.id))
        });
        let p = &self.params;
        let origin: Point3<f64> = world_from_camera.translation.vector.into();
        let mut out = Vec::with_capacity(p.max_keypoints.min(candidates.len()) + 16);
        for c in &candidates {
            if out.len() >= p.max_keypoints {
                break;
            }
            if !rng.random_bool(p.detection_probability.clamp(0.0, 1.0))
                || !self.unoccluded(world, &origin, c)
            {
                continue;
            }
            let noise = Vector2::new(
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
            ) * p.pixel_sigma_px;
            let pixel = c.pixel + noise;
            if !self.camera.contains(&pixel) {
                continue;
            }
            out.push(Observation {
                pixel,
                descriptor: self.descriptor_seen(c.landmark, &c.to_camera, rng),
                truth_landmark: Some(c.landmark.id),
            });
        }
        self.add_outliers(&mut out, rng);
        out.shuffle(rng);
        out
    }

    /// Landmarks in range, in the image and facing the camera within the incidence limit.
    fn candidates<'a>(
        &self,
        world_from_camera: &Isometry3<f64>,
        field: &'a LandmarkField,
        cull: bool,
    ) -> Vec<Candidate<'a>> {
        let p = &self.params;
        let camera_from_world = world_from_camera.inverse();
        let center: Point3<f64> = world_from_camera.translation.vector.into();
        let cos_max = p.max_incidence_rad.cos();
        let grid = field.grid();
        let all = field.landmarks();
        let mut out = Vec::new();
        for cell in 0..grid.cell_count() {
            let range = grid.range(cell);
            if range.is_empty()
                || (cull && !self.cell_may_be_seen(&camera_from_world, &center, grid.bounds[cell]))
            {
                continue;
            }
            for l in &all[range] {
                let to_camera = center - l.position;
                let range_m = to_camera.norm();
                if range_m < p.min_range_m || range_m > p.max_range_m {
                    continue;
                }
                let to_camera = to_camera / range_m;
                if to_camera.dot(&l.normal) < cos_max {
                    continue;
                }
                let Some(pixel) = self.camera.project(&(camera_from_world * l.position)) else {
                    continue;
                };
                out.push(Candidate {
                    landmark: l,
                    pixel,
                    range_m,
                    to_camera,
                });
            }
        }
        out
    }

    /// False when the cell's box is beyond the range or entirely outside one side of the
    /// frustum.
    fn cell_may_be_seen(
        &self,
        camera_from_world: &Isometry3<f64>,
        center: &Point3<f64>,
        (lo, hi): (Point3<f64>, Point3<f64>),
    ) -> bool {
        let nearest = center.coords.sup(&lo.coords).inf(&hi.coords);
        if (nearest - center.coords).norm() > self.params.max_range_m {
            return false;
        }
        let [x0, x1, y0, y1] = self.frustum;
        let mut outside = [true; 5];
        for k in 0..8 {
            let corner = Point3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            let c = camera_from_world * corner;
            let inside = [
                c.z > 0.0,
                c.x >= x0 * c.z,
                c.x <= x1 * c.z,
                c.y >= y0 * c.z,
                c.y <= y1 * c.z,
            ];
            for (o, i) in outside.iter_mut().zip(inside) {
                *o &= !i;
            }
        }
        !outside.iter().any(|&o| o)
    }

    fn unoccluded(&self, world: &World, origin: &Point3<f64>, c: &Candidate) -> bool {
        let tol = self.params.occlusion_tolerance_m;
        world
            .cast_ray(origin, &(-c.to_camera), c.range_m + tol)
            .is_some_and(|hit| hit.distance_m >= c.range_m - tol)
    }

    /// The landmark's descriptor as seen along `to_camera` (module docs), plus image noise.
    fn descriptor_seen(
        &self,
        landmark: &Landmark,
        to_camera: &Vector3<f64>,
        rng: &mut ChaCha8Rng,
    ) -> Descriptor {
        let mut d =
            viewpoint_descriptor(landmark, to_camera, self.params.viewpoint_flips_at_grazing);
        let p = self.params.noise_flip_probability.clamp(0.0, 1.0);
        if p > 0.0
            && let Ok(binomial) = Binomial::new(DESCRIPTOR_BITS as u64, p)
        {
            for _ in 0..binomial.sample(rng) {
                d.flip(rng.random_range(0..DESCRIPTOR_BITS));
            }
        }
        d
    }

    fn add_outliers(&self, out: &mut Vec<Observation>, rng: &mut ChaCha8Rng) {
        let f = self.params.outlier_fraction.clamp(0.0, 0.9);
        let expected = out.len() as f64 * f / (1.0 - f);
        let count = expected.floor() as usize + usize::from(rng.random_bool(expected.fract()));
        let k = &self.camera.intrinsics;
        for _ in 0..count {
            out.push(Observation {
                pixel: Point2::new(
                    rng.random_range(0.0..f64::from(k.width_px)),
                    rng.random_range(0.0..f64::from(k.height_px)),
                ),
                descriptor: Descriptor::random(rng),
                truth_landmark: None,
            });
        }
    }
}

/// The descriptor of `landmark` seen along `to_camera` without image noise: the base
/// descriptor with the viewpoint flips of the module docs. Deterministic.
pub fn viewpoint_descriptor(
    landmark: &Landmark,
    to_camera: &Vector3<f64>,
    flips_at_grazing: f64,
) -> Descriptor {
    let mut d = landmark.descriptor;
    if flips_at_grazing <= 0.0 {
        return d;
    }
    let t2 = landmark.normal.cross(&landmark.tangent);
    let s = Vector2::new(to_camera.dot(&landmark.tangent), to_camera.dot(&t2));
    if s.norm_squared() < 1e-18 {
        return d;
    }
    // P(flip) = |s| / (π C) per bit, so C = 256 / (π · flips at |s| = 1); compare
    // (s / C)·aᵢ against a 16-bit uniform uᵢ, four thresholds per hash.
    let c_max = DESCRIPTOR_BITS as f64 / (std::f64::consts::PI * flips_at_grazing);
    let s = s / c_max;
    let directions = bit_directions();
    let mut state = landmark.id.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    for (w, word) in d.0.iter_mut().enumerate() {
        let mut mask = 0u64;
        for quarter in 0..16 {
            let hash = splitmix64(&mut state);
            for j in 0..4 {
                let bit = quarter * 4 + j;
                let u = ((hash >> (16 * j)) & 0xFFFF) as f64 * (1.0 / 65536.0);
                let a = &directions[w * 64 + bit];
                mask |= u64::from(s.x * a.x + s.y * a.y > u) << bit;
            }
        }
        *word ^= mask;
    }
    d
}

/// One fixed unit direction per descriptor bit, the same for every landmark (each
/// landmark's random tangent frame makes the patterns differ).
fn bit_directions() -> &'static [Vector2<f64>; DESCRIPTOR_BITS] {
    static DIRECTIONS: OnceLock<[Vector2<f64>; DESCRIPTOR_BITS]> = OnceLock::new();
    DIRECTIONS.get_or_init(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(0x7A4D_E11A);
        std::array::from_fn(|_| {
            let phi = rng.random_range(0.0..std::f64::consts::TAU);
            Vector2::new(phi.cos(), phi.sin())
        })
    })
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `[x_min, x_max, y_min, y_max]` of undistorted normalized coordinates over the image
/// border, widened by 2 %: every pixel's ray lies inside.
fn frustum_bounds(camera: &Camera) -> [f64; 4] {
    let k = &camera.intrinsics;
    let (w, h) = (f64::from(k.width_px), f64::from(k.height_px));
    let mut b = [f64::MAX, f64::MIN, f64::MAX, f64::MIN];
    let mut take = |u: f64, v: f64| {
        if let Some(x) = camera.normalized(&Point2::new(u, v)) {
            b = [b[0].min(x.x), b[1].max(x.x), b[2].min(x.y), b[3].max(x.y)];
        }
    };
    let steps = 64;
    for i in 0..=steps {
        let f = f64::from(i) / f64::from(steps);
        take(f * w, 0.0);
        take(f * w, h);
        take(0.0, f * h);
        take(w, f * h);
    }
    // Nothing projects beyond the lens' monotonic radius either.
    let r = camera.max_radius;
    let widen = |lo: f64, hi: f64| {
        let m = 0.02 * (hi - lo);
        ((lo - m).max(-r), (hi + m).min(r))
    };
    let (x0, x1) = widen(b[0], b[1]);
    let (y0, y1) = widen(b[2], b[3]);
    [x0, x1, y0, y1]
}

/// `body_from_camera` on the walker: front of the body, 5 cm above its origin, looking
/// forward and pitched 25° down so it sees the ground from about half a metre ahead to
/// above the horizon.
pub fn walker_camera_mount() -> Isometry3<f64> {
    // Columns: camera x = −body y, camera y = −body z, camera z = body x.
    let forward = nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    let forward =
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(forward));
    // A negative turn about camera x moves the optical axis towards +camera y = down.
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -25f64.to_radians());
    Isometry3::from_parts(Translation3::new(0.3, 0.0, 0.05), forward * tilt)
}

/// How the simulated front end keeps a track alive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// A keypoint that jumped further than this between frames loses its track (the
    /// tracker's search window).
    pub max_pixel_motion_px: f64,
    /// Chance per frame that a continuing track is lost anyway.
    pub break_probability: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            max_pixel_motion_px: 100.0,
            break_probability: 0.01,
        }
    }
}

/// Track ids for one camera's successive frames, as a KLT or descriptor front end would
/// assign them: a landmark seen in consecutive frames keeps its id; once lost and seen
/// again it gets a new one; an outlier always gets a fresh one.
#[derive(Debug, Clone)]
pub struct FeatureTracker {
    params: TrackerParams,
    /// Landmark id → (track id, last pixel) for the previous frame.
    previous: HashMap<u64, (u64, Point2<f64>)>,
    next_track: u64,
    rng: ChaCha8Rng,
}

impl FeatureTracker {
    pub fn new(params: TrackerParams, seed: u64) -> Self {
        Self {
            params,
            previous: HashMap::new(),
            next_track: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Numbers the next frame's observations.
    pub fn track(&mut self, observations: &[Observation]) -> Vec<vision::TrackedKeypoint> {
        let mut current = HashMap::with_capacity(observations.len());
        let out = observations
            .iter()
            .map(|o| {
                let kept = o.truth_landmark.and_then(|l| {
                    let &(track, last) = self.previous.get(&l)?;
                    let near = (o.pixel - last).norm() <= self.params.max_pixel_motion_px;
                    (near
                        && !self
                            .rng
                            .random_bool(self.params.break_probability.clamp(0.0, 1.0)))
                    .then_some(track)
                });
                let track_id = kept.unwrap_or_else(|| {
                    self.next_track += 1;
                    self.next_track - 1
                });
                if let Some(l) = o.truth_landmark {
                    current.insert(l, (track_id, o.pixel));
                }
                vision::TrackedKeypoint {
                    pixel: o.pixel,
                    descriptor: o.descriptor,
                    track_id,
                    inverse_depth: None,
                }
            })
            .collect();
        self.previous = current;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Scenario, drone_camera_mount};

    fn scaffold() -> (Scenario, World, LandmarkField) {
        let s = Scenario::builtin("scaffold", 0).expect("builtin");
        let w = World::new(&s).expect("world");
        let f = LandmarkField::generate(&w, &s, 7);
        (s, w, f)
    }

    fn ideal() -> VisionSensor {
        VisionSensor::new(
            Camera::vi_sensor(),
            VisionParams {
                pixel_sigma_px: 0.0,
                detection_probability: 1.0,
                outlier_fraction: 0.0,
                max_keypoints: usize::MAX,
                noise_flip_probability: 0.0,
                ..VisionParams::default()
            },
        )
    }

    fn drone_camera(x: f64, y: f64) -> Isometry3<f64> {
        Isometry3::translation(x, y, 3.5) * drone_camera_mount(0.0)
    }

    fn by_id(field: &LandmarkField) -> HashMap<u64, Landmark> {
        field.landmarks().iter().map(|l| (l.id, *l)).collect()
    }

    #[test]
    fn ideal_observations_project_visible_landmarks_exactly() {
        let (_, w, f) = scaffold();
        let sensor = ideal();
        let pose = drone_camera(4.5, 2.5);
        let obs = sensor.observe(&pose, &f, &w, &mut ChaCha8Rng::seed_from_u64(1));
        assert!(obs.len() > 1000, "{}", obs.len());
        let lm = by_id(&f);
        for o in &obs {
            let l = lm[&o.truth_landmark.expect("no outliers")];
            let px = sensor
                .camera
                .project(&(pose.inverse() * l.position))
                .expect("in image");
            assert!((px - o.pixel).norm() < 1e-9);
            let dir = (pose.translation.vector - l.position.coords).normalize();
            assert_eq!(
                o.descriptor,
                viewpoint_descriptor(&l, &dir, sensor.params.viewpoint_flips_at_grazing)
            );
        }
    }

    #[test]
    fn culling_gives_the_same_frames_as_testing_every_landmark() {
        let (_, w, f) = scaffold();
        let sensor = VisionSensor::default();
        let walker = Isometry3::translation(1.0, 4.0, 0.95) * walker_camera_mount();
        for pose in [drone_camera(1.0, 1.0), drone_camera(8.0, 4.0), walker] {
            let a = sensor.observe(&pose, &f, &w, &mut ChaCha8Rng::seed_from_u64(2));
            let b =
                sensor.observe_without_culling(&pose, &f, &w, &mut ChaCha8Rng::seed_from_u64(2));
            assert_eq!(a, b);
            assert!(!a.is_empty());
        }
    }

    #[test]
    fn a_landmark_behind_a_box_is_not_observed() {
        // A wall between the camera and a textured floor patch.
        let text = r#"
name = "occlusion"
[area]
x_m = [0.0, 10.0]
y_m = [-3.0, 3.0]
[floor]
texture = 0.0
[walker]
start_xy_m = [0.5, 0.0]
goal_xy_m = [9.0, 0.0]
[[solids]]
type = "box"
id = "wall"
center_xy_m = [3.0, 0.0]
size_m = [0.2, 4.0, 2.0]
texture = 0.0
[[solids]]
type = "box"
id = "target"
center_xy_m = [6.0, 0.0]
size_m = [1.0, 1.0, 0.3]
texture = 200.0
"#;
        let s = Scenario::from_toml_str(text, "test").expect("scenario");
        let w = World::new(&s).expect("world");
        let f = LandmarkField::generate(&w, &s, 3);
        assert!(f.len() > 100);
        let sensor = ideal();
        // Camera at 1 m height looking along +x: the 2 m wall hides the target.
        let look_x = walker_camera_mount().rotation;
        let low = Isometry3::from_parts(Translation3::new(0.5, 0.0, 1.0), look_x);
        let rng = &mut ChaCha8Rng::seed_from_u64(4);
        assert!(sensor.observe(&low, &f, &w, rng).is_empty());
        // Without the wall the same camera sees it.
        let mut open = s.clone();
        open.solids.retain(|x| x.id.as_deref() != Some("wall"));
        let w_open = World::new(&open).expect("world");
        assert!(sensor.observe(&low, &f, &w_open, rng).len() > 50);
    }

    #[test]
    fn oblique_surfaces_beyond_the_incidence_limit_are_not_observed() {
        let (_, w, f) = scaffold();
        let sensor = ideal();
        let lm = by_id(&f);
        let poses = [
            Isometry3::translation(1.0, 4.0, 0.95) * walker_camera_mount(),
            drone_camera(7.0, 1.0),
        ];
        let mut max_incidence: f64 = 0.0;
        for pose in poses {
            let obs = sensor.observe(&pose, &f, &w, &mut ChaCha8Rng::seed_from_u64(5));
            for o in obs {
                let l = lm[&o.truth_landmark.expect("no outliers")];
                let v = (pose.translation.vector - l.position.coords).normalize();
                max_incidence = max_incidence.max(v.dot(&l.normal).acos());
            }
        }
        assert!(
            max_incidence <= 75f64.to_radians() + 1e-9,
            "{}",
            max_incidence.to_degrees()
        );
        assert!(
            max_incidence > 60f64.to_radians(),
            "{}",
            max_incidence.to_degrees()
        );
    }

    #[test]
    fn bit_flips_grow_with_the_change_of_viewpoint() {
        // Over many random landmarks, the distance between the frontal view and a view at
        // angle θ grows with θ, and two nearby views stay close.
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut mean = [0.0; 5];
        let mut near = 0.0;
        let n = 400;
        let template = landmark_template();
        let angles = [0.0, 15.0, 30.0, 50.0, 75.0f64];
        for id in 0..n {
            let mut l = template;
            l.id = id;
            l.normal = Vector3::z();
            l.tangent = Vector3::x();
            l.descriptor = Descriptor::random(&mut rng);
            let azimuth: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let view = |deg: f64| {
                let t = deg.to_radians();
                Vector3::new(t.sin() * azimuth.cos(), t.sin() * azimuth.sin(), t.cos())
            };
            for (m, a) in mean.iter_mut().zip(angles) {
                *m += f64::from(viewpoint_descriptor(&l, &view(a), 40.0).hamming(&l.descriptor));
            }
            near += f64::from(
                viewpoint_descriptor(&l, &view(50.0), 40.0).hamming(&viewpoint_descriptor(
                    &l,
                    &view(53.0),
                    40.0,
                )),
            );
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        near /= n as f64;
        assert_eq!(mean[0], 0.0);
        for k in 1..mean.len() {
            assert!(mean[k] > mean[k - 1] + 2.0, "{mean:?}");
        }
        // Expected 256·sin θ / (π C) = 40·sin θ.
        for (m, a) in mean.iter().zip(angles) {
            let expected = 40.0 * a.to_radians().sin();
            assert!(
                (m - expected).abs() < 0.1 * expected + 0.5,
                "{m} vs {expected}"
            );
        }
        assert!(near < 0.15 * mean[3], "{near} vs {}", mean[3]);
    }

    fn landmark_template() -> Landmark {
        let s = Scenario::builtin("scaffold", 0).expect("builtin");
        let w = World::new(&s).expect("world");
        LandmarkField::generate(&w, &s, 0).landmarks()[0]
    }

    #[test]
    fn noise_outliers_and_budget_behave_as_configured() {
        let (_, w, f) = scaffold();
        let sensor = VisionSensor::default();
        let lm = by_id(&f);
        let pose = drone_camera(4.5, 2.5);
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (mut outliers, mut total, mut sq, mut n) = (0, 0, 0.0, 0);
        for _ in 0..20 {
            let obs = sensor.observe(&pose, &f, &w, &mut rng);
            total += obs.len();
            assert!(obs.len() <= 500 + 30);
            for o in &obs {
                match o.truth_landmark {
                    None => outliers += 1,
                    Some(id) => {
                        let px = sensor.camera.project(&(pose.inverse() * lm[&id].position));
                        sq += (px.expect("in image") - o.pixel).norm_squared();
                        n += 1;
                    }
                }
            }
        }
        let share = f64::from(outliers) / total as f64;
        assert!((0.015..0.045).contains(&share), "{share}");
        let sigma = (sq / (2.0 * f64::from(n))).sqrt();
        assert!((sigma - 0.7).abs() < 0.05, "{sigma}");
    }

    #[test]
    fn tracker_keeps_ids_across_consecutive_frames_and_renews_lost_ones() {
        let (_, w, f) = scaffold();
        let sensor = VisionSensor::default();
        let mut tracker = FeatureTracker::new(
            TrackerParams {
                break_probability: 0.0,
                ..TrackerParams::default()
            },
            1,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut track_of: HashMap<u64, u64> = HashMap::new();
        let mut seen_before: HashMap<u64, usize> = HashMap::new();
        let mut used_ids = std::collections::HashSet::new();
        for frame in 0..30 {
            let pose = drone_camera(2.0 + 0.04 * frame as f64, 2.5);
            let obs = sensor.observe(&pose, &f, &w, &mut rng);
            let tracked = tracker.track(&obs);
            let mut now = HashMap::new();
            let mut kept = 0;
            for (o, t) in obs.iter().zip(&tracked) {
                assert_eq!(o.pixel, t.pixel);
                let Some(l) = o.truth_landmark else {
                    assert!(used_ids.insert(t.track_id), "outlier reused an id");
                    continue;
                };
                match (seen_before.get(&l), track_of.get(&l)) {
                    (Some(&last), Some(&id)) if last + 1 == frame => {
                        assert_eq!(t.track_id, id);
                        kept += 1;
                    }
                    _ => assert!(used_ids.insert(t.track_id), "re-seen landmark reused an id"),
                }
                now.insert(l, t.track_id);
                seen_before.insert(l, frame);
            }
            track_of.extend(now);
            if frame > 0 {
                assert!(kept > 300, "{kept}");
            }
        }
    }

    #[test]
    fn both_robots_see_enough_keypoints_on_the_scaffold() {
        let (s, w, f) = scaffold();
        let sensor = VisionSensor::default();
        let flight = crate::DroneFlight::new(s.drone.as_ref().expect("plan"), 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let mut t = 0.0;
        while t < flight.duration_s() {
            let n = sensor
                .observe(&flight.camera_pose_at(t), &f, &w, &mut rng)
                .len();
            assert!(n > 300, "{n} keypoints at t = {t}");
            t += 2.0;
        }
        let [x, y] = s.walker.start_xy_m;
        let walker = Isometry3::translation(x, y, w.height_at(x, y) + 0.45) * walker_camera_mount();
        let n = sensor.observe(&walker, &f, &w, &mut rng).len();
        assert!(n > 100, "{n} keypoints from the walker's start");
    }

    #[test]
    fn the_walker_camera_looks_forward_and_down() {
        let axis = walker_camera_mount().rotation * Vector3::z();
        assert!(
            axis.x > 0.8 && axis.z < -0.3 && axis.y.abs() < 1e-12,
            "{axis}"
        );
        let right = walker_camera_mount().rotation * Vector3::x();
        assert!(right.y < -0.99, "{right}");
    }
}
