//! Seeded synthetic localization problems for tests, benches and the `bench` binary: a
//! map of landmarks with random 256-bit descriptors on a ground plane and on boxes, and
//! camera frames looking down from 1–8 m whose keypoints are true observations (pixel
//! noise, descriptor bit flips, occlusion by the boxes, incidence limit) mixed with
//! outlier keypoints.
//!
//! World frame: x, y on the ground, z up; the ground is `z = 0` over `[0, area]²`.

use nalgebra::{
    Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::descriptor::DESCRIPTOR_BITS;
use crate::localize::{Keypoint, MapLandmark};
use crate::{Camera, Descriptor};

/// Smallest ground area side the generator accepts, metres.
pub const MIN_AREA_M: f64 = 2.0;

/// Shape of the generated scenes and frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneParams {
    /// Side of the square ground area, metres (at least [`MIN_AREA_M`]).
    pub area_m: f64,
    /// Axis-aligned boxes standing on the ground (their faces carry landmarks).
    pub boxes: usize,
    /// Camera height above the ground, metres.
    pub altitude_m: (f64, f64),
    /// Largest tilt of the optical axis away from straight down, radians.
    pub max_tilt_rad: f64,
    /// Standard deviation of the keypoint pixel noise.
    pub pixel_sigma_px: f64,
    /// Each true keypoint's descriptor has 0..=this many bits flipped (uniform).
    pub max_bit_flips: u32,
    /// Fraction of a frame's keypoints that observe no landmark (random descriptor).
    pub outlier_fraction: f64,
    /// Largest angle between a surface normal and the ray to the camera, radians.
    pub max_incidence_rad: f64,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            area_m: 12.0,
            boxes: 6,
            altitude_m: (1.0, 8.0),
            max_tilt_rad: 0.4,
            pixel_sigma_px: 0.5,
            max_bit_flips: 30,
            outlier_fraction: 0.3,
            max_incidence_rad: 75f64.to_radians(),
        }
    }
}

/// An axis-aligned box `min..max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Box3 {
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

impl Box3 {
    fn contains_xy(&self, p: &Point3<f64>) -> bool {
        p.x > self.min.x && p.x < self.max.x && p.y > self.min.y && p.y < self.max.y
    }

    /// True when the open segment `a → b` (shortened at `b` so a point on a face does not
    /// hide itself) passes through the box (slab method).
    fn blocks(&self, a: &Point3<f64>, b: &Point3<f64>) -> bool {
        let d = b - a;
        let (mut t0, mut t1) = (1e-6, 1.0 - 1e-6);
        for k in 0..3 {
            if d[k].abs() < 1e-15 {
                if a[k] <= self.min[k] || a[k] >= self.max[k] {
                    return false;
                }
                continue;
            }
            let (mut lo, mut hi) = ((self.min[k] - a[k]) / d[k], (self.max[k] - a[k]) / d[k]);
            if lo > hi {
                std::mem::swap(&mut lo, &mut hi);
            }
            t0 = f64::max(t0, lo);
            t1 = f64::min(t1, hi);
            if t0 >= t1 {
                return false;
            }
        }
        true
    }
}

/// A landmark map with the surfaces it lies on.
#[derive(Debug, Clone)]
pub struct Scene {
    pub landmarks: Vec<MapLandmark>,
    /// Outward surface normal of each landmark.
    pub normals: Vec<Vector3<f64>>,
    pub boxes: Vec<Box3>,
    pub params: SceneParams,
}

/// One camera frame of a [`Scene`].
#[derive(Debug, Clone)]
pub struct View {
    pub world_from_camera: Isometry3<f64>,
    pub keypoints: Vec<Keypoint>,
    /// The landmark id each keypoint truly observes; `None` for outliers.
    pub truth: Vec<Option<u64>>,
}

/// A map plus one frame and the truth pose.
#[derive(Debug, Clone)]
pub struct LocalizationProblem {
    pub camera: Camera,
    pub scene: Scene,
    pub view: View,
}

impl LocalizationProblem {
    /// Default scene on the VI-Sensor camera: `n_landmarks` landmarks, one frame of
    /// `n_keypoints` keypoints (fewer true ones when the view sees fewer landmarks).
    pub fn generate(seed: u64, n_landmarks: usize, n_keypoints: usize) -> Self {
        Self::generate_with(seed, n_landmarks, n_keypoints, &SceneParams::default())
    }

    /// As [`Self::generate`] with explicit scene parameters.
    pub fn generate_with(
        seed: u64,
        n_landmarks: usize,
        n_keypoints: usize,
        params: &SceneParams,
    ) -> Self {
        let camera = Camera::vi_sensor();
        let scene = Scene::generate(seed, n_landmarks, params);
        let view = scene.view(&camera, seed.wrapping_add(0x9e37_79b9), n_keypoints);
        Self {
            camera,
            scene,
            view,
        }
    }
}

impl Scene {
    /// Boxes, then landmarks spread over ground and box faces in proportion to area
    /// (none on ground covered by a box), with ids `0..n` and random descriptors.
    pub fn generate(seed: u64, n_landmarks: usize, params: &SceneParams) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = params.area_m.max(MIN_AREA_M);
        let boxes: Vec<Box3> = (0..params.boxes)
            .map(|_| {
                let size = Vector2::new(rng.random_range(0.5..2.0), rng.random_range(0.5..2.0))
                    .map(|s: f64| s.min(0.5 * a));
                let corner = Vector2::new(
                    rng.random_range(0.0..a - size.x),
                    rng.random_range(0.0..a - size.y),
                );
                Box3 {
                    min: Point3::new(corner.x, corner.y, 0.0),
                    max: Point3::new(
                        corner.x + size.x,
                        corner.y + size.y,
                        rng.random_range(0.3..1.5),
                    ),
                }
            })
            .collect();
        let faces = surfaces(&boxes, a);
        let total: f64 = faces.iter().map(|f| f.area()).sum();
        let mut landmarks = Vec::with_capacity(n_landmarks);
        let mut normals = Vec::with_capacity(n_landmarks);
        while landmarks.len() < n_landmarks {
            let mut pick = rng.random_range(0.0..total);
            let face = faces
                .iter()
                .find(|f| {
                    pick -= f.area();
                    pick < 0.0
                })
                .unwrap_or(&faces[0]);
            let p = face.sample(&mut rng);
            if face.normal.z > 0.5 && p.z == 0.0 && boxes.iter().any(|b| b.contains_xy(&p)) {
                continue;
            }
            landmarks.push(MapLandmark {
                id: landmarks.len() as u64,
                position: p,
                descriptor: Descriptor::random(&mut rng),
                position_sigma_m: 0.0,
            });
            normals.push(face.normal);
        }
        Self {
            landmarks,
            normals,
            boxes,
            params: *params,
        }
    }

    /// A frame from a random downward-looking pose: the visible landmarks (in the image,
    /// in front, not occluded by a box, within the incidence limit) observed with pixel
    /// noise and bit flips, filled with outlier keypoints up to `n_keypoints`, shuffled.
    pub fn view(&self, camera: &Camera, seed: u64, n_keypoints: usize) -> View {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let world_from_camera = self.random_pose(&mut rng);
        let n_true = ((1.0 - self.params.outlier_fraction) * n_keypoints as f64).round() as usize;
        let mut seen = self.visible(camera, &world_from_camera);
        seen.shuffle(&mut rng);
        seen.truncate(n_true);
        let noise = Normal::new(0.0, self.params.pixel_sigma_px.max(0.0)).ok();
        let mut pairs: Vec<(Keypoint, Option<u64>)> = Vec::with_capacity(n_keypoints);
        for (i, px) in seen {
            let offset = noise.map_or(Vector2::zeros(), |n| {
                Vector2::new(n.sample(&mut rng), n.sample(&mut rng))
            });
            let pixel = px + offset;
            if !camera.contains(&pixel) {
                continue;
            }
            let flips = rng.random_range(0..=self.params.max_bit_flips) as usize;
            let lm = &self.landmarks[i];
            pairs.push((
                Keypoint {
                    pixel,
                    descriptor: flip_bits(&lm.descriptor, flips, &mut rng),
                },
                Some(lm.id),
            ));
        }
        while pairs.len() < n_keypoints {
            let pixel = Point2::new(
                rng.random_range(0.0..f64::from(camera.intrinsics.width_px)),
                rng.random_range(0.0..f64::from(camera.intrinsics.height_px)),
            );
            pairs.push((
                Keypoint {
                    pixel,
                    descriptor: Descriptor::random(&mut rng),
                },
                None,
            ));
        }
        pairs.shuffle(&mut rng);
        let (keypoints, truth) = pairs.into_iter().unzip();
        View {
            world_from_camera,
            keypoints,
            truth,
        }
    }

    /// Camera above a random point of the central area, optical axis tilted from nadir.
    fn random_pose(&self, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
        let a = self.params.area_m.max(MIN_AREA_M);
        let (lo, hi) = self.params.altitude_m;
        let position = Vector3::new(
            rng.random_range(0.25 * a..0.75 * a),
            rng.random_range(0.25 * a..0.75 * a),
            rng.random_range(lo..hi.max(lo + 1e-9)),
        );
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        // Nadir camera: z forward = world down, x right = (cos yaw, sin yaw, 0).
        let x = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
        let z = -Vector3::z();
        let nadir = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, z.cross(&x), z]));
        let tilt_axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        )
        .try_normalize(1e-9)
        .unwrap_or(Vector3::x());
        let tilt = rng.random_range(0.0..self.params.max_tilt_rad.max(1e-12));
        let tilt_rot = UnitQuaternion::from_scaled_axis(tilt_axis * tilt);
        let rotation = UnitQuaternion::from_rotation_matrix(&nadir) * tilt_rot;
        Isometry3::from_parts(Translation3::from(position), rotation)
    }

    /// Landmark indices and exact pixels of what the camera sees.
    fn visible(
        &self,
        camera: &Camera,
        world_from_camera: &Isometry3<f64>,
    ) -> Vec<(usize, Point2<f64>)> {
        let cam_from_world = world_from_camera.inverse();
        let eye = Point3::from(world_from_camera.translation.vector);
        let cos_limit = self.params.max_incidence_rad.cos();
        self.landmarks
            .iter()
            .enumerate()
            .filter_map(|(i, lm)| {
                let px = camera.project(&(cam_from_world * lm.position))?;
                let to_eye = (eye - lm.position).normalize();
                if to_eye.dot(&self.normals[i]) < cos_limit {
                    return None;
                }
                let hidden = self.boxes.iter().any(|b| b.blocks(&eye, &lm.position));
                (!hidden).then_some((i, px))
            })
            .collect()
    }
}

/// A rectangle `origin + s·u + t·v`, `s, t ∈ [0, 1]`, with its outward normal.
struct Face {
    origin: Point3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
    normal: Vector3<f64>,
}

impl Face {
    fn area(&self) -> f64 {
        self.u.cross(&self.v).norm()
    }

    fn sample(&self, rng: &mut ChaCha8Rng) -> Point3<f64> {
        self.origin + self.u * rng.random_range(0.0..1.0) + self.v * rng.random_range(0.0..1.0)
    }
}

/// The ground and the top and four sides of every box.
fn surfaces(boxes: &[Box3], area: f64) -> Vec<Face> {
    let mut faces = vec![Face {
        origin: Point3::origin(),
        u: Vector3::x() * area,
        v: Vector3::y() * area,
        normal: Vector3::z(),
    }];
    for b in boxes {
        let e = b.max - b.min;
        let (ex, ey, ez) = (Vector3::x() * e.x, Vector3::y() * e.y, Vector3::z() * e.z);
        faces.push(Face {
            origin: Point3::new(b.min.x, b.min.y, b.max.z),
            u: ex,
            v: ey,
            normal: Vector3::z(),
        });
        faces.push(Face {
            origin: b.min,
            u: ex,
            v: ez,
            normal: -Vector3::y(),
        });
        faces.push(Face {
            origin: b.min + ey,
            u: ex,
            v: ez,
            normal: Vector3::y(),
        });
        faces.push(Face {
            origin: b.min,
            u: ey,
            v: ez,
            normal: -Vector3::x(),
        });
        faces.push(Face {
            origin: b.min + ex,
            u: ey,
            v: ez,
            normal: Vector3::x(),
        });
    }
    faces
}

/// `d` with `flips` distinct random bits inverted.
pub fn flip_bits(d: &Descriptor, flips: usize, rng: &mut impl Rng) -> Descriptor {
    let mut out = *d;
    let mut bits: [u16; DESCRIPTOR_BITS] = std::array::from_fn(|i| i as u16);
    for k in 0..flips.min(DESCRIPTOR_BITS) {
        let j = rng.random_range(k..DESCRIPTOR_BITS);
        bits.swap(k, j);
        out.flip(usize::from(bits[k]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_are_seeded_and_consistent_with_the_truth() {
        let a = LocalizationProblem::generate(1, 3000, 300);
        let b = LocalizationProblem::generate(1, 3000, 300);
        assert_eq!(a.view.keypoints, b.view.keypoints);
        assert_eq!(a.view.keypoints.len(), 300);
        let cam_from_world = a.view.world_from_camera.inverse();
        let mut true_count = 0;
        for (kp, t) in a.view.keypoints.iter().zip(&a.view.truth) {
            if let Some(id) = t {
                true_count += 1;
                let lm = &a.scene.landmarks[*id as usize];
                let px = a
                    .camera
                    .project(&(cam_from_world * lm.position))
                    .expect("visible");
                assert!((px - kp.pixel).norm() < 5.0);
                assert!(lm.descriptor.hamming(&kp.descriptor) <= a.scene.params.max_bit_flips);
            }
        }
        assert!(true_count > 50, "{true_count} true keypoints");
    }

    #[test]
    fn odd_parameters_do_not_panic() {
        let params = SceneParams {
            area_m: 0.0,
            boxes: 3,
            altitude_m: (2.0, 1.0),
            max_tilt_rad: 0.0,
            pixel_sigma_px: 0.0,
            max_bit_flips: 300,
            outlier_fraction: 1.5,
            ..SceneParams::default()
        };
        let p = LocalizationProblem::generate_with(2, 100, 50, &params);
        assert_eq!(p.view.keypoints.len(), 50);
        assert!(p.view.truth.iter().all(Option::is_none));
    }

    #[test]
    fn boxes_occlude_what_is_behind_them() {
        let b = Box3 {
            min: Point3::new(0.0, 0.0, 0.0),
            max: Point3::new(1.0, 1.0, 1.0),
        };
        assert!(b.blocks(&Point3::new(0.5, 0.5, 3.0), &Point3::new(0.5, 0.5, -1.0)));
        assert!(!b.blocks(&Point3::new(0.5, 0.5, 3.0), &Point3::new(0.5, 0.5, 1.0)));
        assert!(!b.blocks(&Point3::new(3.0, 3.0, 3.0), &Point3::new(2.0, 2.0, 0.0)));
    }
}
