//! The `rubble` generator: random boxes, cylinders and rough patches from a seed, with a
//! guaranteed route from start to goal.
//!
//! Boxes and cylinders keep out of a corridor (a polyline start → random via point →
//! goal). Rough patches may cover it, so the layout is then checked with a flood fill over
//! the ground truth ([`TruthMap::is_connected`]); a layout that is not connected is
//! thrown away and the next sub-seed (ChaCha stream) is tried.

use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use terrain::grid::{GridGeometry, segment_distance_squared};

use crate::scenario::{Check, Generated, Rect, Scenario, ScenarioError, Solid, SolidShape};
use crate::truth::{TruthCriteria, TruthMap};
use crate::world::World;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeneratorKind {
    Rubble,
}

/// The `[generator]` section; ranges are `[min, max]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RubbleGenerator {
    pub kind: GeneratorKind,
    #[serde(default)]
    pub seed: u64,
    pub boxes: u32,
    pub box_size_m: [f64; 2],
    pub box_height_m: [f64; 2],
    pub cylinders: u32,
    pub cylinder_radius_m: [f64; 2],
    pub cylinder_height_m: [f64; 2],
    pub rough_patches: u32,
    pub rough_patch_size_m: [f64; 2],
    pub rough_amplitude_m: [f64; 2],
    pub texture: [f64; 2],
    pub corridor_width_m: f64,
    pub max_attempts: u32,
}

impl RubbleGenerator {
    pub(crate) fn checked(self, check: &Check<'_>) -> Result<RubbleGenerator, ScenarioError> {
        for (name, r) in [
            ("box_size_m", self.box_size_m),
            ("box_height_m", self.box_height_m),
            ("cylinder_radius_m", self.cylinder_radius_m),
            ("cylinder_height_m", self.cylinder_height_m),
            ("rough_patch_size_m", self.rough_patch_size_m),
            ("rough_amplitude_m", self.rough_amplitude_m),
        ] {
            let path = format!("generator.{name}");
            check.range(&path, r, false)?;
            check.positive(&path, r[0])?;
        }
        check.range("generator.texture", self.texture, false)?;
        if self.texture[0] < 0.0 {
            return Err(check.err(
                "generator.texture",
                format!("must not be negative, got {}", self.texture[0]),
            ));
        }
        check.positive("generator.corridor_width_m", self.corridor_width_m)?;
        if self.max_attempts == 0 {
            return Err(check.err("generator.max_attempts", "must be at least 1, got 0"));
        }
        Ok(self)
    }
}

/// Appends generated solids to `scenario` (after any written ones) and records the seed.
pub(crate) fn generate(
    scenario: &mut Scenario,
    generator: &RubbleGenerator,
    seed: u64,
) -> Result<(), ScenarioError> {
    let origin = scenario.origin.clone();
    let check = Check {
        origin: &origin,
        dir: std::path::Path::new(""),
    };
    let written = scenario.solids.len();
    let start = Point2::from(scenario.walker.start_xy_m);
    let goal = Point2::from(scenario.walker.goal_xy_m);
    let geometry = GridGeometry::covering(
        Point2::new(scenario.area.x_m[0], scenario.area.y_m[0]),
        Point2::new(scenario.area.x_m[1], scenario.area.y_m[1]),
        scenario.map_resolution_m,
    );
    for attempt in 1..=generator.max_attempts {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(u64::from(attempt));
        scenario.solids.truncate(written);
        scenario.solids.extend(layout(
            generator,
            &scenario.area,
            scenario.floor.height_m,
            [start, goal],
            &mut rng,
        ));
        let world = World::new(scenario).map_err(|e| check.err("generator", e.to_string()))?;
        let truth = TruthMap::new(&world, &geometry, TruthCriteria::default());
        if truth.is_connected(start, goal) {
            scenario.generated = Some(Generated {
                seed,
                attempts: attempt,
            });
            return Ok(());
        }
        tracing::debug!(
            seed,
            attempt,
            "rubble layout not connected, trying the next sub-seed"
        );
    }
    Err(check.err(
        "generator",
        format!(
            "no layout connecting start and goal in {} attempts with seed {seed}",
            generator.max_attempts
        ),
    ))
}

fn layout(
    g: &RubbleGenerator,
    area: &Rect,
    floor_m: f64,
    ends: [Point2<f64>; 2],
    rng: &mut ChaCha8Rng,
) -> Vec<Solid> {
    let [start, goal] = ends;
    let via = Point2::new(
        rng.random_range(lerp(area.x_m, 0.25)..=lerp(area.x_m, 0.75)),
        rng.random_range(lerp(area.y_m, 0.25)..=lerp(area.y_m, 0.75)),
    );
    let corridor = [start, via, goal];
    let half_width = 0.5 * g.corridor_width_m;
    let clear_of_corridor = |c: Point2<f64>, radius: f64| {
        corridor
            .windows(2)
            .all(|w| segment_distance_squared(c, w[0], w[1]).sqrt() > half_width + radius)
    };
    let mut solids = Vec::new();
    let texture = |rng: &mut ChaCha8Rng| rng.random_range(g.texture[0]..=g.texture[1]);
    let mut tries = 0;
    while solids.len() < g.boxes as usize && tries < 50 * g.boxes.max(1) {
        tries += 1;
        let size = [
            sample(rng, g.box_size_m),
            sample(rng, g.box_size_m),
            sample(rng, g.box_height_m),
        ];
        let c = random_point(rng, area);
        if clear_of_corridor(c, 0.5 * size[0].hypot(size[1])) {
            let yaw_rad = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let shape = SolidShape::Box {
                center_xy_m: [c.x, c.y],
                base_z_m: floor_m,
                size_m: size,
                yaw_rad,
            };
            solids.push(Solid {
                id: None,
                texture_per_m2: texture(rng),
                shape,
            });
        }
    }
    let boxes = solids.len();
    tries = 0;
    while solids.len() - boxes < g.cylinders as usize && tries < 50 * g.cylinders.max(1) {
        tries += 1;
        let (radius_m, height_m) = (
            sample(rng, g.cylinder_radius_m),
            sample(rng, g.cylinder_height_m),
        );
        let c = random_point(rng, area);
        if clear_of_corridor(c, radius_m) {
            let shape = SolidShape::Cylinder {
                center_xy_m: [c.x, c.y],
                base_z_m: floor_m,
                radius_m,
                height_m,
            };
            solids.push(Solid {
                id: None,
                texture_per_m2: texture(rng),
                shape,
            });
        }
    }
    for _ in 0..g.rough_patches {
        let (w, h) = (
            sample(rng, g.rough_patch_size_m),
            sample(rng, g.rough_patch_size_m),
        );
        let c = random_point(rng, area);
        let footprint = Rect {
            x_m: [
                (c.x - 0.5 * w).max(area.x_m[0]),
                (c.x + 0.5 * w).min(area.x_m[1]),
            ],
            y_m: [
                (c.y - 0.5 * h).max(area.y_m[0]),
                (c.y + 0.5 * h).min(area.y_m[1]),
            ],
        };
        let cell_m = 0.1;
        if footprint.size()[0] < cell_m || footprint.size()[1] < cell_m {
            continue;
        }
        let shape = SolidShape::RoughPatch {
            footprint,
            base_z_m: floor_m,
            amplitude_m: sample(rng, g.rough_amplitude_m),
            cell_m,
            seed: rng.random(),
        };
        solids.push(Solid {
            id: None,
            texture_per_m2: texture(rng),
            shape,
        });
    }
    solids
}

fn lerp(r: [f64; 2], t: f64) -> f64 {
    r[0] + t * (r[1] - r[0])
}

fn sample(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    rng.random_range(r[0]..=r[1])
}

fn random_point(rng: &mut ChaCha8Rng, area: &Rect) -> Point2<f64> {
    Point2::new(sample(rng, area.x_m), sample(rng, area.y_m))
}
