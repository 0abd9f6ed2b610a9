//! The drone's ground-truth flight along its plan: constant speed along straight legs at
//! constant altitude, turning in place at each corner to face the next leg.

use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};

use crate::scenario::{DronePlan, DroneRoute};
use crate::sensors::drone_camera_mount;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Leg {
    Fly {
        from: Point2<f64>,
        to: Point2<f64>,
        yaw_rad: f64,
        duration_s: f64,
    },
    Turn {
        at: Point2<f64>,
        from_yaw_rad: f64,
        delta_rad: f64,
        duration_s: f64,
    },
}

impl Leg {
    fn duration_s(&self) -> f64 {
        match self {
            Leg::Fly { duration_s, .. } | Leg::Turn { duration_s, .. } => *duration_s,
        }
    }

    /// Position and yaw `t_s` into the leg.
    fn at(&self, t_s: f64) -> (Point2<f64>, f64) {
        let f = if self.duration_s() > 0.0 {
            (t_s / self.duration_s()).clamp(0.0, 1.0)
        } else {
            1.0
        };
        match *self {
            Leg::Fly {
                from, to, yaw_rad, ..
            } => (from + (to - from) * f, yaw_rad),
            Leg::Turn {
                at,
                from_yaw_rad,
                delta_rad,
                ..
            } => (at, from_yaw_rad + delta_rad * f),
        }
    }
}

/// A flight plan turned into a trajectory. Time 0 is at the first waypoint, already
/// at altitude and facing the first leg.
#[derive(Debug, Clone, PartialEq)]
pub struct DroneFlight {
    start: Point2<f64>,
    legs: Vec<Leg>,
    altitude_z_m: f64,
    camera_pitch_rad: f64,
    duration_s: f64,
}

impl DroneFlight {
    /// `floor_height_m` is the map height the plan's altitude is measured from.
    pub fn new(plan: &DronePlan, floor_height_m: f64) -> Self {
        let waypoints = waypoints(&plan.route);
        let mut legs = Vec::new();
        let mut yaw_prev: Option<f64> = None;
        for w in waypoints.windows(2) {
            let d = w[1] - w[0];
            if d.norm() < 1e-9 {
                continue;
            }
            let yaw_rad = d.y.atan2(d.x);
            if let Some(prev) = yaw_prev {
                let delta_rad = wrap_pi(yaw_rad - prev);
                let duration_s = delta_rad.abs() / plan.yaw_rate_radps;
                legs.push(Leg::Turn {
                    at: w[0],
                    from_yaw_rad: prev,
                    delta_rad,
                    duration_s,
                });
            }
            legs.push(Leg::Fly {
                from: w[0],
                to: w[1],
                yaw_rad,
                duration_s: d.norm() / plan.speed_mps,
            });
            yaw_prev = Some(yaw_rad);
        }
        let duration_s = legs.iter().map(Leg::duration_s).sum();
        Self {
            start: waypoints.first().copied().unwrap_or_else(Point2::origin),
            legs,
            altitude_z_m: floor_height_m + plan.altitude_m,
            camera_pitch_rad: plan.camera_pitch_rad,
            duration_s,
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Ground-truth `map_from_body` at `t_s`, clamped to `[0, duration_s]`; level flight
    /// (roll = pitch = 0), x forward along the leg.
    pub fn pose_at(&self, t_s: f64) -> Isometry3<f64> {
        let mut t = t_s.clamp(0.0, self.duration_s);
        let mut state = (self.start, 0.0);
        for leg in &self.legs {
            state = leg.at(t);
            if t <= leg.duration_s() {
                break;
            }
            t -= leg.duration_s();
        }
        let (p, yaw_rad) = state;
        Isometry3::from_parts(
            Translation3::new(p.x, p.y, self.altitude_z_m),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
        )
    }

    /// Ground-truth (x, y) every `spacing_s` from 0 to the end, for drawing the flight.
    /// `spacing_s <= 0` or NaN gives just the start and end points.
    pub fn ground_track(&self, spacing_s: f64) -> Vec<Point2<f64>> {
        let xy = |t: f64| {
            let p = self.pose_at(t).translation.vector;
            Point2::new(p.x, p.y)
        };
        let steps = if spacing_s > 0.0 {
            (self.duration_s / spacing_s).ceil() as usize
        } else {
            1
        };
        let steps = steps.max(1);
        (0..=steps)
            .map(|k| xy(self.duration_s * k as f64 / steps as f64))
            .collect()
    }

    /// `body_from_camera` of the plan's camera tilt (a calibration the drone knows).
    pub fn body_from_camera(&self) -> Isometry3<f64> {
        drone_camera_mount(self.camera_pitch_rad)
    }

    /// Ground-truth `map_from_camera` at `t_s` with the plan's camera tilt.
    pub fn camera_pose_at(&self, t_s: f64) -> Isometry3<f64> {
        self.pose_at(t_s) * drone_camera_mount(self.camera_pitch_rad)
    }
}

fn wrap_pi(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI
}

/// The route's corner points; a lawnmower runs lines along x, evenly spaced in y at most
/// `line_spacing_m` apart, first line at `y_min`, alternating direction.
fn waypoints(route: &DroneRoute) -> Vec<Point2<f64>> {
    match route {
        DroneRoute::Waypoints(w) => w.iter().map(|p| Point2::new(p[0], p[1])).collect(),
        DroneRoute::Lawnmower {
            area,
            line_spacing_m,
        } => {
            let span = area.y_m[1] - area.y_m[0];
            let lines = (span / line_spacing_m).ceil().max(1.0) as usize + 1;
            let spacing = span / (lines - 1) as f64;
            (0..lines)
                .flat_map(|i| {
                    let y = area.y_m[0] + spacing * i as f64;
                    let (a, b) = if i % 2 == 0 {
                        (area.x_m[0], area.x_m[1])
                    } else {
                        (area.x_m[1], area.x_m[0])
                    };
                    [Point2::new(a, y), Point2::new(b, y)]
                })
                .collect()
        }
    }
}
