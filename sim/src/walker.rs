//! The walking base: an omnidirectional platform with velocity and acceleration limits
//! whose body follows the ground-truth terrain under its four feet. The [`Judge`] checks
//! every step; after a fall or collision the base stays put.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::judge::{Incident, Judge, foot_heights};
use crate::scenario::Scenario;
use crate::world::World;

/// Foot positions (x forward, y left) in the body frame, metres: FL, FR, RL, RR.
pub const FOOT_XY_IN_BODY_M: [[f64; 2]; 4] =
    [[0.25, 0.15], [0.25, -0.15], [-0.25, 0.15], [-0.25, -0.15]];

/// Height of the body origin above the mean foot height, metres.
pub const NOMINAL_BODY_HEIGHT_M: f64 = 0.45;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkerLimits {
    pub max_vx_mps: f64,
    pub max_vy_mps: f64,
    pub max_yaw_rate_radps: f64,
    pub max_accel_mps2: f64,
    pub max_yaw_accel_radps2: f64,
}

impl Default for WalkerLimits {
    fn default() -> Self {
        Self {
            max_vx_mps: 0.35,
            max_vy_mps: 0.2,
            max_yaw_rate_radps: 0.6,
            max_accel_mps2: 0.5,
            max_yaw_accel_radps2: 1.0,
        }
    }
}

/// A velocity command in the body frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocityCommand {
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_radps: f64,
}

/// Planar state: map-frame position and yaw, body-frame velocities.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseState {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_radps: f64,
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepOutcome {
    Moved,
    /// The step caused this incident; the base has stopped there.
    Incident(Incident),
    /// An earlier incident stopped the base; nothing moved.
    Stopped,
}

#[derive(Debug, Clone, PartialEq)]
pub struct WalkingBase {
    state: BaseState,
    limits: WalkerLimits,
    judge: Judge,
    map_from_body: Isometry3<f64>,
    time_s: f64,
    incident: Option<Incident>,
}

impl WalkingBase {
    /// A base at rest at `(x, y, yaw)`; a start pose that already breaks a rule stops it.
    pub fn new(
        world: &World,
        xy_m: [f64; 2],
        yaw_rad: f64,
        limits: WalkerLimits,
        judge: Judge,
    ) -> Self {
        let state = BaseState {
            x_m: xy_m[0],
            y_m: xy_m[1],
            yaw_rad,
            ..BaseState::default()
        };
        let mut base = Self {
            state,
            limits,
            judge,
            map_from_body: Isometry3::identity(),
            time_s: 0.0,
            incident: None,
        };
        base.settle(world);
        base
    }

    /// At the scenario's start with default limits and judge.
    pub fn from_scenario(world: &World, scenario: &Scenario) -> Self {
        let w = &scenario.walker;
        Self::new(
            world,
            w.start_xy_m,
            w.start_yaw_rad,
            WalkerLimits::default(),
            Judge::default(),
        )
    }

    /// Moves for `dt_s` towards `cmd` within the limits, then lets the judge look.
    /// Non-finite command components count as 0; `dt_s <= 0` changes nothing.
    pub fn step(&mut self, cmd: VelocityCommand, dt_s: f64, world: &World) -> StepOutcome {
        if self.incident.is_some() {
            return StepOutcome::Stopped;
        }
        if dt_s.is_nan() || dt_s <= 0.0 {
            return StepOutcome::Moved;
        }
        let l = &self.limits;
        let s = &mut self.state;
        let dv = l.max_accel_mps2 * dt_s;
        let target = |v: f64, max: f64| {
            if v.is_finite() {
                v.clamp(-max, max)
            } else {
                0.0
            }
        };
        s.vx_mps += (target(cmd.vx_mps, l.max_vx_mps) - s.vx_mps).clamp(-dv, dv);
        s.vy_mps += (target(cmd.vy_mps, l.max_vy_mps) - s.vy_mps).clamp(-dv, dv);
        let dw = l.max_yaw_accel_radps2 * dt_s;
        s.yaw_rate_radps +=
            (target(cmd.yaw_rate_radps, l.max_yaw_rate_radps) - s.yaw_rate_radps).clamp(-dw, dw);
        // Integrate at the mid-step heading.
        let mid_yaw = s.yaw_rad + 0.5 * s.yaw_rate_radps * dt_s;
        let (sin, cos) = mid_yaw.sin_cos();
        s.x_m += (cos * s.vx_mps - sin * s.vy_mps) * dt_s;
        s.y_m += (sin * s.vx_mps + cos * s.vy_mps) * dt_s;
        s.yaw_rad = wrap_pi(s.yaw_rad + s.yaw_rate_radps * dt_s);
        self.time_s += dt_s;
        match self.settle(world) {
            Some(incident) => StepOutcome::Incident(incident),
            None => StepOutcome::Moved,
        }
    }

    /// Puts the body on the terrain and records an incident if the judge finds one.
    fn settle(&mut self, world: &World) -> Option<Incident> {
        self.map_from_body = terrain_pose(&self.state, &foot_heights(world, &self.state));
        let kind = self.judge.assess(world, &self.state)?;
        let incident = Incident {
            kind,
            at_s: self.time_s,
            xy_m: [self.state.x_m, self.state.y_m],
        };
        tracing::info!(?incident, "walker incident");
        self.state.vx_mps = 0.0;
        self.state.vy_mps = 0.0;
        self.state.yaw_rate_radps = 0.0;
        self.incident = Some(incident);
        Some(incident)
    }

    pub fn state(&self) -> &BaseState {
        &self.state
    }

    /// Ground-truth `map_from_body`: roll and pitch from the plane through the feet.
    pub fn pose_3d(&self) -> Isometry3<f64> {
        self.map_from_body
    }

    pub fn incident(&self) -> Option<&Incident> {
        self.incident.as_ref()
    }

    /// Time walked so far (sum of step durations), seconds.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    pub fn limits(&self) -> &WalkerLimits {
        &self.limits
    }

    /// Where the feet stand, map frame: on the terrain below each nominal foot point.
    pub fn feet_in_map(&self, world: &World) -> [Point3<f64>; 4] {
        let (s, c) = self.state.yaw_rad.sin_cos();
        FOOT_XY_IN_BODY_M.map(|[fx, fy]| {
            let (x, y) = (
                self.state.x_m + c * fx - s * fy,
                self.state.y_m + s * fx + c * fy,
            );
            Point3::new(x, y, world.height_at(x, y))
        })
    }
}

/// `map_from_body` for a planar state and the terrain height under each foot: the body z
/// axis is the normal of the least-squares plane through the feet, x the heading
/// projected onto it, the origin `NOMINAL_BODY_HEIGHT_M` above the mean foot height.
pub(crate) fn terrain_pose(state: &BaseState, foot_heights: &[f64; 4]) -> Isometry3<f64> {
    let [fl, fr, rl, rr] = *foot_heights;
    let length = FOOT_XY_IN_BODY_M[0][0] - FOOT_XY_IN_BODY_M[2][0];
    let width = FOOT_XY_IN_BODY_M[0][1] - FOOT_XY_IN_BODY_M[1][1];
    // Plane z = a + b·u + c·v in the heading-aligned frame (u forward, v left).
    let b = 0.5 * ((fl + fr) - (rl + rr)) / length;
    let c = 0.5 * ((fl + rl) - (fr + rr)) / width;
    let mean = 0.25 * (fl + fr + rl + rr);
    let z_axis = Vector3::new(-b, -c, 1.0).normalize();
    let x_axis =
        (Vector3::new(1.0, 0.0, b) - z_axis * z_axis.dot(&Vector3::new(1.0, 0.0, b))).normalize();
    let y_axis = z_axis.cross(&x_axis);
    let tilt = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_axis, y_axis, z_axis]));
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), state.yaw_rad)
        * UnitQuaternion::from_rotation_matrix(&tilt);
    Isometry3::from_parts(
        Translation3::new(state.x_m, state.y_m, mean + NOMINAL_BODY_HEIGHT_M),
        rotation,
    )
}

fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}
