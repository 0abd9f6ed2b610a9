//! Range sensor models over the ground truth: the drone's semi-dense depth camera and the
//! walker's rotating laser. Each takes the ground-truth sensor pose and a seeded rng, so a
//! run is repeatable; neither output carries ground truth beyond the noisy points.
//!
//! Frames: body x forward, y left, z up; camera x right, y down, z forward (optical
//! axis); laser x forward (spin axis), the fan plane containing x.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::world::World;

/// Range noise with a standard deviation `sigma0_m + quadratic_per_m · range²`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeNoise {
    pub sigma0_m: f64,
    pub quadratic_per_m: f64,
}

impl RangeNoise {
    pub fn sigma_m(&self, range_m: f64) -> f64 {
        self.sigma0_m + self.quadratic_per_m * range_m * range_m
    }

    fn perturb(&self, range_m: f64, rng: &mut ChaCha8Rng) -> f64 {
        let n: f64 = StandardNormal.sample(rng);
        range_m + self.sigma_m(range_m) * n
    }
}

/// Undistorted pinhole intrinsics (pixels). Depth frames come from a rectified pipeline,
/// so the depth model needs no distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    pub width_px: u32,
    pub height_px: u32,
    pub focal_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl PinholeCamera {
    /// Square pixels, centred principal point, `diagonal_fov_rad` across the diagonal.
    pub fn from_diagonal_fov(width_px: u32, height_px: u32, diagonal_fov_rad: f64) -> Self {
        let half_diag = 0.5 * f64::from(width_px).hypot(f64::from(height_px));
        Self {
            width_px,
            height_px,
            focal_px: half_diag / (0.5 * diagonal_fov_rad).tan(),
            cx_px: 0.5 * f64::from(width_px),
            cy_px: 0.5 * f64::from(height_px),
        }
    }

    /// The VI-Sensor camera of the paper: 752 × 480, 120° diagonal.
    pub fn vi_sensor() -> Self {
        Self::from_diagonal_fov(752, 480, 120f64.to_radians())
    }

    /// Unit viewing ray of pixel (u, v) in the camera frame.
    pub fn ray_in_camera(&self, u_px: f64, v_px: f64) -> Vector3<f64> {
        Vector3::new(
            (u_px - self.cx_px) / self.focal_px,
            (v_px - self.cy_px) / self.focal_px,
            1.0,
        )
        .normalize()
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthCameraConfig {
    pub camera: PinholeCamera,
    /// Sample every `pixel_stride`-th pixel in u and v.
    pub pixel_stride: u32,
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Texture density (landmarks per m²) at which half the pixels get a depth; the keep
    /// probability is `1 − 2^(−density / this)`, 0 on textureless surfaces.
    pub half_keep_texture_per_m2: f64,
    /// Pixels seeing a surface more obliquely than this get no depth.
    pub max_incidence_rad: f64,
    pub noise: RangeNoise,
}

impl Default for DepthCameraConfig {
    fn default() -> Self {
        Self {
            camera: PinholeCamera::vi_sensor(),
            pixel_stride: 8,
            min_range_m: 0.3,
            max_range_m: 20.0,
            half_keep_texture_per_m2: 20.0,
            max_incidence_rad: 80f64.to_radians(),
            // Semi-dense motion stereo with a baseline adapted to the scene distance:
            // about 1.6 cm at the scaffold flight's 3.5 m, 4 cm at 6 m.
            noise: RangeNoise {
                sigma0_m: 0.004,
                quadratic_per_m: 0.001,
            },
        }
    }
}

/// Semi-dense depth: the points of one frame in the camera frame (x right, y down,
/// z forward), metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DepthFrame {
    pub points_in_camera: Vec<[f32; 3]>,
}

/// Motion-stereo depth as the drone's semi-dense pipeline delivers it: only pixels with
/// usable texture, range noise along the viewing ray growing quadratically with range.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthCamera {
    pub config: DepthCameraConfig,
}

impl Default for DepthCamera {
    /// The VI-Sensor camera with [`DepthCameraConfig::default`].
    fn default() -> Self {
        Self::new(DepthCameraConfig::default())
    }
}

impl DepthCamera {
    pub fn new(config: DepthCameraConfig) -> Self {
        Self { config }
    }

    /// Probability that a pixel on a surface of this texture density gets a depth.
    pub fn keep_probability(&self, texture_per_m2: f64) -> f64 {
        1.0 - (-texture_per_m2 / self.config.half_keep_texture_per_m2 * std::f64::consts::LN_2)
            .exp()
    }

    /// One frame seen from `map_from_camera`. Cost: one ray per sampled pixel
    /// (94 × 60 at stride 8).
    pub fn capture(
        &self,
        world: &World,
        map_from_camera: &Isometry3<f64>,
        rng: &mut ChaCha8Rng,
    ) -> DepthFrame {
        let c = &self.config;
        let stride = c.pixel_stride.max(1) as usize;
        let origin = map_from_camera.translation.vector.into();
        let cos_max_incidence = c.max_incidence_rad.cos();
        let mut points_in_camera = Vec::new();
        for v in (stride / 2..c.camera.height_px as usize).step_by(stride) {
            for u in (stride / 2..c.camera.width_px as usize).step_by(stride) {
                let ray_in_camera = c.camera.ray_in_camera(u as f64 + 0.5, v as f64 + 0.5);
                let ray_in_map = map_from_camera.rotation * ray_in_camera;
                let Some(hit) = world.cast_ray(&origin, &ray_in_map, c.max_range_m) else {
                    continue;
                };
                if hit.distance_m < c.min_range_m
                    || -hit.normal.dot(&ray_in_map) < cos_max_incidence
                {
                    continue;
                }
                if !rng.random_bool(self.keep_probability(hit.texture_density).clamp(0.0, 1.0)) {
                    continue;
                }
                let range_m = c.noise.perturb(hit.distance_m, rng);
                let p = ray_in_camera * range_m;
                points_in_camera.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        DepthFrame { points_in_camera }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotatingLaserConfig {
    /// Beams per scan line, spread evenly over `fan_fov_rad` around the spin axis.
    pub beams_per_line: u32,
    pub fan_fov_rad: f64,
    pub lines_per_s: f64,
    /// Rotation rate of the fan plane about the laser x axis.
    pub spin_rate_radps: f64,
    pub min_range_m: f64,
    pub max_range_m: f64,
    pub sigma_m: f64,
}

impl Default for RotatingLaserConfig {
    /// A Hokuyo-like 270° fan at 0.5°, 40 lines/s, spinning at half a turn per second:
    /// about 2 160 beams per 0.1 s, of which 1–2 k hit something within 10 m.
    fn default() -> Self {
        Self {
            beams_per_line: 541,
            fan_fov_rad: 270f64.to_radians(),
            lines_per_s: 40.0,
            spin_rate_radps: PI,
            min_range_m: 0.1,
            max_range_m: 10.0,
            sigma_m: 0.01,
        }
    }
}

/// Points of a scan in the laser frame, metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LaserScan {
    pub points_in_laser: Vec<[f32; 3]>,
}

/// A 2-D line scanner whose fan plane spins about its forward (x) axis.
#[derive(Debug, Clone, PartialEq)]
pub struct RotatingLaser {
    pub config: RotatingLaserConfig,
}

impl Default for RotatingLaser {
    fn default() -> Self {
        Self::new(RotatingLaserConfig::default())
    }
}

impl RotatingLaser {
    pub fn new(config: RotatingLaserConfig) -> Self {
        Self { config }
    }

    /// The lines acquired in `[t_start_s, t_start_s + duration_s)` from one pose (the
    /// motion within a 0.1 s scan is negligible at walking speed). The spin phase follows
    /// from the time. Returns in range hits only; misses and hits closer than
    /// `min_range_m` give no point.
    pub fn scan(
        &self,
        world: &World,
        map_from_laser: &Isometry3<f64>,
        t_start_s: f64,
        duration_s: f64,
        rng: &mut ChaCha8Rng,
    ) -> LaserScan {
        let c = &self.config;
        let origin = map_from_laser.translation.vector.into();
        let first = (t_start_s * c.lines_per_s).ceil() as i64;
        let last = ((t_start_s + duration_s) * c.lines_per_s).ceil() as i64;
        let mut points_in_laser = Vec::new();
        for line in first..last {
            let phase_rad = c.spin_rate_radps * line as f64 / c.lines_per_s;
            let across = Vector3::new(0.0, phase_rad.cos(), phase_rad.sin());
            for k in 0..c.beams_per_line {
                let alpha =
                    c.fan_fov_rad * (f64::from(k) / f64::from(c.beams_per_line.max(2) - 1) - 0.5);
                let dir_in_laser = Vector3::x() * alpha.cos() + across * alpha.sin();
                let dir_in_map = map_from_laser.rotation * dir_in_laser;
                let Some(hit) = world.cast_ray(&origin, &dir_in_map, c.max_range_m) else {
                    continue;
                };
                if hit.distance_m < c.min_range_m {
                    continue;
                }
                let n: f64 = StandardNormal.sample(rng);
                let p = dir_in_laser * (hit.distance_m + c.sigma_m * n);
                points_in_laser.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        LaserScan { points_in_laser }
    }
}

/// `body_from_laser` on the walker: front of the body, 0.3 m above the body origin,
/// pitched 30° down.
pub fn walker_laser_mount() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.3, 0.0, 0.3),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 30f64.to_radians()),
    )
}

/// `body_from_camera` on the drone: looking straight down with the image top towards
/// the body's front, tilted forward by `pitch_forward_rad`.
pub fn drone_camera_mount(pitch_forward_rad: f64) -> Isometry3<f64> {
    // Columns: camera x = −body y, camera y = −body x, camera z = −body z.
    let down = nalgebra::Matrix3::new(0.0, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
    let down =
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(down));
    // A positive turn about camera x moves the optical axis towards −camera y = body +x.
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch_forward_rad);
    Isometry3::from_parts(Translation3::new(0.0, 0.0, -0.05), down * tilt)
}
