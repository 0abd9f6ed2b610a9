//! The referee: decides on ground truth whether the walker fell or collided.
//!
//! A FALL is a foot on terrain more than `step_limit_m` below the support (the median of
//! the four foot heights: stepping off an edge), or a body tilt over `max_tilt_rad`. A
//! COLLISION is the body box — the footprint `body_length_m × body_width_m`, from
//! `max(body_bottom_above_feet_m, step_limit_m)` to `body_top_above_feet_m` above the
//! feet, tilted with the body — overlapping a solid.

use nalgebra::{Isometry3, Point2, Vector3};
use parry3d_f64::shape::Cuboid;

use crate::walker::{BaseState, FOOT_XY_IN_BODY_M, NOMINAL_BODY_HEIGHT_M, terrain_pose};
use crate::world::World;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JudgeLimits {
    pub step_limit_m: f64,
    pub max_tilt_rad: f64,
    pub body_length_m: f64,
    pub body_width_m: f64,
    pub body_bottom_above_feet_m: f64,
    pub body_top_above_feet_m: f64,
}

impl Default for JudgeLimits {
    fn default() -> Self {
        Self {
            step_limit_m: 0.12,
            max_tilt_rad: 35f64.to_radians(),
            body_length_m: 0.6,
            body_width_m: 0.35,
            body_bottom_above_feet_m: 0.1,
            body_top_above_feet_m: 0.5,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IncidentKind {
    /// Foot `foot` (index into [`FOOT_XY_IN_BODY_M`]) stood `drop_m` below the support.
    SteppedOffEdge { foot: usize, drop_m: f64 },
    /// The terrain under the feet tilted the body by `tilt_rad`.
    Tipped { tilt_rad: f64 },
    /// The body box hit a solid.
    Collision,
}

impl IncidentKind {
    pub fn is_fall(&self) -> bool {
        !matches!(self, IncidentKind::Collision)
    }
}

/// What ended the walk, where and when.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Incident {
    pub kind: IncidentKind,
    pub at_s: f64,
    pub xy_m: [f64; 2],
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Judge {
    pub limits: JudgeLimits,
}

impl Judge {
    pub fn new(limits: JudgeLimits) -> Self {
        Self { limits }
    }

    /// The rule the base's pose breaks, if any. Cost: four height rays plus one box test.
    pub fn assess(&self, world: &World, state: &BaseState) -> Option<IncidentKind> {
        let l = &self.limits;
        let heights = foot_heights(world, state);
        let support = support_height(&heights);
        if let Some((foot, h)) = heights
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .filter(|(_, h)| support - **h > l.step_limit_m)
        {
            return Some(IncidentKind::SteppedOffEdge {
                foot,
                drop_m: support - h,
            });
        }
        let map_from_body = terrain_pose(state, &heights);
        let tilt_rad = (map_from_body.rotation * Vector3::z())
            .z
            .clamp(-1.0, 1.0)
            .acos();
        if tilt_rad > l.max_tilt_rad {
            return Some(IncidentKind::Tipped { tilt_rad });
        }
        let bottom = l.body_bottom_above_feet_m.max(l.step_limit_m);
        let half = Vector3::new(
            0.5 * l.body_length_m,
            0.5 * l.body_width_m,
            0.5 * (l.body_top_above_feet_m - bottom),
        );
        let center_z_in_body = 0.5 * (l.body_top_above_feet_m + bottom) - NOMINAL_BODY_HEIGHT_M;
        let map_from_box = map_from_body * Isometry3::translation(0.0, 0.0, center_z_in_body);
        world
            .intersects(&Cuboid::new(half), &map_from_box)
            .then_some(IncidentKind::Collision)
    }
}

/// Ground-truth terrain height under each foot.
pub(crate) fn foot_heights(world: &World, state: &BaseState) -> [f64; 4] {
    let (s, c) = state.yaw_rad.sin_cos();
    FOOT_XY_IN_BODY_M.map(|[fx, fy]| {
        let p = Point2::new(state.x_m + c * fx - s * fy, state.y_m + s * fx + c * fy);
        world.height_at(p.x, p.y)
    })
}

/// The height the body is carried at: the mean of the two middle foot heights.
pub(crate) fn support_height(heights: &[f64; 4]) -> f64 {
    let mut h = *heights;
    h.sort_by(f64::total_cmp);
    0.5 * (h[1] + h[2])
}
