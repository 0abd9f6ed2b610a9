//! The ground-truth world: parry shapes for every solid, timed events, and the geometric
//! queries sensors and the judge need.
//!
//! Every solid becomes one or more convex parts (cuboid, convex polyhedron, cylinder) in
//! a parry [`Compound`], whose BVH makes a ray cost O(log parts). The floor is the plane
//! `z = floor.height_m` everywhere. Solids added by later events are built up front, so
//! [`World::advance_to`] only switches parts on or off and rebuilds the BVH.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::query::Ray;
use parry3d_f64::shape::{
    CompositeShapeRef, Compound, ConvexPolyhedron, Cuboid, Cylinder, Shape, SharedShape,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use terrain::grid::{Grid, GridGeometry};

use std::sync::Arc;

use crate::heightfield::HeightField;
use crate::scenario::{Direction, EventAction, Rect, Scenario, Solid, SolidShape};

/// Where a ray hit: distance along the unit direction, map-frame point and outward
/// normal, and the visual texture density of the surface (landmarks per m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    pub distance_m: f64,
    pub point: Point3<f64>,
    pub normal: Vector3<f64>,
    pub texture_density: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("solid {index} ({id}): cannot build its shape: {reason}")]
    Shape {
        index: usize,
        id: String,
        reason: String,
    },
}

#[derive(Clone)]
struct WorldSolid {
    solid: Solid,
    parts: Vec<(Isometry3<f64>, SharedShape)>,
    /// A heightfield solid's terrain (exact bilinear queries, outside the BVH).
    field: Option<Arc<HeightField>>,
    active: bool,
}

#[derive(Clone, Copy)]
enum Switch {
    On(usize),
    Off(usize),
}

/// The ground truth. Cheap to share read-only across threads; each program clones or
/// builds its own copy.
#[derive(Clone)]
pub struct World {
    area: Rect,
    floor_height_m: f64,
    floor_texture_per_m2: f64,
    solids: Vec<WorldSolid>,
    /// `(at_s, switch)` sorted by time.
    events: Vec<(f64, Switch)>,
    next_event: usize,
    /// For each part of `compound`, the index of its solid.
    part_solid: Vec<usize>,
    compound: Option<Compound>,
    /// The active heightfields with the index of their solid.
    fields: Vec<(usize, Arc<HeightField>)>,
}

impl World {
    /// Builds the world at time 0 (events with `at_s <= 0` are applied).
    /// Cost: O(parts · log parts) for the BVH.
    pub fn new(scenario: &Scenario) -> Result<World, WorldError> {
        let mut specs: Vec<Solid> = scenario.solids.clone();
        let initial = specs.len();
        let mut events = Vec::new();
        for e in &scenario.events {
            match &e.action {
                EventAction::Add(s) => {
                    events.push((e.at_s, Switch::On(specs.len())));
                    specs.push(s.clone());
                }
                EventAction::Remove(id) => {
                    // The latest solid with this id defined before the event (checked on load).
                    if let Some(i) = (0..specs.len())
                        .rev()
                        .find(|&i| specs[i].id.as_deref() == Some(id))
                    {
                        events.push((e.at_s, Switch::Off(i)));
                    }
                }
            }
        }
        let solids = specs
            .into_iter()
            .enumerate()
            .map(|(index, solid)| {
                let parts = solid_parts(&solid).map_err(|reason| WorldError::Shape {
                    index,
                    id: solid.id.clone().unwrap_or_else(|| "-".to_owned()),
                    reason,
                })?;
                let field = heightfield_of(&solid).map(Arc::new);
                Ok(WorldSolid {
                    solid,
                    parts,
                    field,
                    active: index < initial,
                })
            })
            .collect::<Result<Vec<_>, WorldError>>()?;
        let mut world = World {
            area: scenario.area,
            floor_height_m: scenario.floor.height_m,
            floor_texture_per_m2: scenario.floor.texture_per_m2,
            solids,
            events,
            next_event: 0,
            part_solid: Vec::new(),
            compound: None,
            fields: Vec::new(),
        };
        world.rebuild();
        world.advance_to(0.0);
        Ok(world)
    }

    /// Applies every event with `at_s <= t_s` not applied yet; returns true when the
    /// geometry changed. Time never runs back: an earlier `t_s` changes nothing.
    pub fn advance_to(&mut self, t_s: f64) -> bool {
        let mut changed = false;
        while let Some(&(at_s, switch)) = self.events.get(self.next_event) {
            if at_s > t_s {
                break;
            }
            match switch {
                Switch::On(i) => self.solids[i].active = true,
                Switch::Off(i) => self.solids[i].active = false,
            }
            self.next_event += 1;
            changed = true;
        }
        if changed {
            self.rebuild();
        }
        changed
    }

    fn rebuild(&mut self) {
        let mut shapes = Vec::new();
        self.part_solid.clear();
        self.fields.clear();
        for (i, s) in self.solids.iter().enumerate().filter(|(_, s)| s.active) {
            for part in &s.parts {
                shapes.push(part.clone());
                self.part_solid.push(i);
            }
            if let Some(field) = &s.field {
                self.fields.push((i, field.clone()));
            }
        }
        self.compound = (!shapes.is_empty()).then(|| Compound::new(shapes));
    }

    pub fn area(&self) -> &Rect {
        &self.area
    }

    pub fn floor_height_m(&self) -> f64 {
        self.floor_height_m
    }

    /// The solids present now.
    pub fn solids(&self) -> impl Iterator<Item = &Solid> {
        self.solids.iter().filter(|s| s.active).map(|s| &s.solid)
    }

    /// Number of convex parts in the BVH (rough patches contribute one per column).
    pub fn part_count(&self) -> usize {
        self.part_solid.len()
    }

    /// First hit of the ray `origin + t·dir_unit`, `0 <= t <= max_range_m`, on a solid or
    /// the floor (seen from above). A ray starting inside a solid hits at distance 0.
    /// `dir_unit` must be unit length. Cost: O(log parts).
    pub fn cast_ray(
        &self,
        origin: &Point3<f64>,
        dir_unit: &Vector3<f64>,
        max_range_m: f64,
    ) -> Option<RayHit> {
        let ray = Ray::new(*origin, *dir_unit);
        let floor = self.floor_hit(&ray, max_range_m);
        let limit = floor.as_ref().map_or(max_range_m, |h| h.distance_m);
        let solid = self.compound.as_ref().and_then(|c| {
            CompositeShapeRef(c)
                .cast_local_ray_and_get_normal(&ray, limit, true)
                .map(|(part, hit)| {
                    self.hit(
                        &ray,
                        self.part_solid[part as usize],
                        hit.time_of_impact,
                        hit.normal,
                    )
                })
        });
        self.closer_field_hit(&ray, solid.or(floor), max_range_m, false)
    }

    /// `best`, or a heightfield hit closer than it.
    fn closer_field_hit(
        &self,
        ray: &Ray,
        mut best: Option<RayHit>,
        max_range_m: f64,
        brute_force: bool,
    ) -> Option<RayHit> {
        for (i, field) in &self.fields {
            let limit = best.as_ref().map_or(max_range_m, |h| h.distance_m);
            let hit = if brute_force {
                field.cast_ray_brute_force(ray, limit)
            } else {
                field.cast_ray(ray, limit)
            };
            if let Some((t, normal)) = hit
                && best.as_ref().is_none_or(|b| t < b.distance_m)
            {
                best = Some(self.hit(ray, *i, t, normal));
            }
        }
        best
    }

    /// The same answer as [`cast_ray`](Self::cast_ray) by testing every part without the
    /// BVH: O(parts). A reference for tests and benchmarks.
    pub fn cast_ray_brute_force(
        &self,
        origin: &Point3<f64>,
        dir_unit: &Vector3<f64>,
        max_range_m: f64,
    ) -> Option<RayHit> {
        let ray = Ray::new(*origin, *dir_unit);
        let mut best = self.floor_hit(&ray, max_range_m);
        best = self.closer_field_hit(&ray, best, max_range_m, true);
        let Some(compound) = &self.compound else {
            return best;
        };
        for (k, (iso, shape)) in compound.shapes().iter().enumerate() {
            let limit = best.as_ref().map_or(max_range_m, |h| h.distance_m);
            if let Some(hit) = shape.cast_ray_and_get_normal(iso, &ray, limit, true)
                && best
                    .as_ref()
                    .is_none_or(|b| hit.time_of_impact < b.distance_m)
            {
                best = Some(self.hit(&ray, self.part_solid[k], hit.time_of_impact, hit.normal));
            }
        }
        best
    }

    fn hit(&self, ray: &Ray, solid: usize, t: f64, normal: Vector3<f64>) -> RayHit {
        RayHit {
            distance_m: t,
            point: ray.point_at(t),
            normal,
            texture_density: self.solids[solid].solid.texture_per_m2,
        }
    }

    fn floor_hit(&self, ray: &Ray, max_range_m: f64) -> Option<RayHit> {
        if ray.dir.z >= 0.0 || ray.origin.z < self.floor_height_m {
            return None;
        }
        let t = (self.floor_height_m - ray.origin.z) / ray.dir.z;
        (t <= max_range_m).then(|| RayHit {
            distance_m: t,
            point: ray.point_at(t),
            normal: Vector3::z(),
            texture_density: self.floor_texture_per_m2,
        })
    }

    /// Height of the top surface at (x, y): the highest solid there, else the floor.
    /// Cost: one vertical ray.
    ///
    /// ```
    /// let world = sim::World::new(&sim::Scenario::builtin("scaffold", 0)?)?;
    /// assert_eq!(world.height_at(1.0, 4.0), 0.5); // the deck
    /// assert_eq!(world.height_at(7.5, 0.8), 0.0); // the goal, on the floor
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn height_at(&self, x_m: f64, y_m: f64) -> f64 {
        let ground = self
            .fields
            .iter()
            .filter_map(|(_, f)| f.surface_z(x_m, y_m))
            .fold(self.floor_height_m, f64::max);
        let Some(compound) = &self.compound else {
            return ground;
        };
        let top_z = compound.local_aabb().maxs.z + 1.0;
        let range = top_z - self.floor_height_m;
        let ray = Ray::new(Point3::new(x_m, y_m, top_z), -Vector3::z());
        CompositeShapeRef(compound)
            .cast_local_ray(&ray, range, true)
            .map_or(ground, |(_, t)| (top_z - t).max(ground))
    }

    /// Exact top-surface height at every cell centre of `geometry`.
    pub fn ground_truth_heights(&self, geometry: &GridGeometry) -> Grid<f32> {
        let mut grid = Grid::filled(*geometry, f32::NAN);
        for c in geometry.bounds().iter() {
            let p = geometry.center_of(c);
            grid[c] = self.height_at(p.x, p.y) as f32;
        }
        grid
    }

    /// Whether `shape` placed at `map_from_shape` overlaps any solid (the floor excluded).
    pub fn intersects(&self, shape: &dyn Shape, map_from_shape: &Isometry3<f64>) -> bool {
        if self
            .fields
            .iter()
            .any(|(_, f)| f.intersects(shape, map_from_shape))
        {
            return true;
        }
        let Some(compound) = &self.compound else {
            return false;
        };
        let aabb: Aabb = shape.compute_aabb(map_from_shape);
        compound.bvh().intersect_aabb(&aabb).any(|k| {
            let (iso, part) = &compound.shapes()[k as usize];
            parry3d_f64::query::intersection_test(iso, part.as_ref(), map_from_shape, shape)
                .unwrap_or(false)
        })
    }
}

/// The terrain of a heightfield solid, `None` for other solids.
pub fn solid_heightfield(solid: &Solid) -> Option<HeightField> {
    heightfield_of(solid)
}

fn heightfield_of(solid: &Solid) -> Option<HeightField> {
    match &solid.shape {
        SolidShape::Heightfield {
            origin_xy_m,
            cell_m,
            scale_z,
            base_z_m,
            samples,
            ..
        } => Some(HeightField::new(
            samples,
            *origin_xy_m,
            *cell_m,
            *scale_z,
            *base_z_m,
        )),
        _ => None,
    }
}

/// Convex parts of a solid in the map frame (none for a heightfield, which is queried
/// exactly outside the BVH).
fn solid_parts(solid: &Solid) -> Result<Vec<(Isometry3<f64>, SharedShape)>, String> {
    match &solid.shape {
        SolidShape::Box {
            center_xy_m,
            base_z_m,
            size_m,
            yaw_rad,
        } => {
            let half = Vector3::new(size_m[0], size_m[1], size_m[2]) * 0.5;
            let iso = Isometry3::from_parts(
                Translation3::new(center_xy_m[0], center_xy_m[1], base_z_m + half.z),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), *yaw_rad),
            );
            Ok(vec![(iso, SharedShape::new(Cuboid::new(half)))])
        }
        SolidShape::Ramp {
            footprint,
            rise,
            base_z_m,
            low_z_m,
            high_z_m,
        } => ramp_part(footprint, *rise, *base_z_m, *low_z_m, *high_z_m).map(|p| vec![p]),
        SolidShape::Stairs {
            footprint,
            rise,
            base_z_m,
            steps,
            height_m,
        } => Ok(stairs_parts(footprint, *rise, *base_z_m, *steps, *height_m)),
        SolidShape::Cylinder {
            center_xy_m,
            base_z_m,
            radius_m,
            height_m,
        } => {
            // parry's cylinder axis is local y; turn it to z.
            let iso = Isometry3::from_parts(
                Translation3::new(center_xy_m[0], center_xy_m[1], base_z_m + 0.5 * height_m),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
            );
            Ok(vec![(
                iso,
                SharedShape::new(Cylinder::new(0.5 * height_m, *radius_m)),
            )])
        }
        SolidShape::RoughPatch {
            footprint,
            base_z_m,
            amplitude_m,
            cell_m,
            seed,
        } => Ok(rough_patch_columns(footprint, *amplitude_m, *cell_m, *seed)
            .into_iter()
            .filter(|c| c.2 > 1e-3)
            .map(|(x, y, h)| {
                let half = Vector3::new(0.5 * cell_m, 0.5 * cell_m, 0.5 * h);
                let iso = Isometry3::translation(x, y, base_z_m + half.z);
                (iso, SharedShape::new(Cuboid::new(half)))
            })
            .collect()),
        SolidShape::Heightfield { .. } => Ok(Vec::new()),
    }
}

/// Splits a footprint along the rise direction: `(start, length)` on the rise axis, and
/// a map point for rise coordinate `s` and cross coordinate `c`.
fn rise_frame(footprint: &Rect, rise: Direction) -> (f64, impl Fn(f64, f64) -> [f64; 2] + use<>) {
    let r = *footprint;
    let along_x = matches!(rise, Direction::PlusX | Direction::MinusX);
    let length = if along_x {
        r.x_m[1] - r.x_m[0]
    } else {
        r.y_m[1] - r.y_m[0]
    };
    // s in [0, length] from the low end; c in [0, 1] across.
    let map = move |s: f64, c: f64| -> [f64; 2] {
        let cross = |lo: f64, hi: f64| lo + c * (hi - lo);
        match rise {
            Direction::PlusX => [r.x_m[0] + s, cross(r.y_m[0], r.y_m[1])],
            Direction::MinusX => [r.x_m[1] - s, cross(r.y_m[0], r.y_m[1])],
            Direction::PlusY => [cross(r.x_m[0], r.x_m[1]), r.y_m[0] + s],
            Direction::MinusY => [cross(r.x_m[0], r.x_m[1]), r.y_m[1] - s],
        }
    };
    (length, map)
}

fn ramp_part(
    footprint: &Rect,
    rise: Direction,
    base_z_m: f64,
    low_z_m: f64,
    high_z_m: f64,
) -> Result<(Isometry3<f64>, SharedShape), String> {
    let (length, map) = rise_frame(footprint, rise);
    let mut corners = Vec::with_capacity(8);
    for (s, top) in [(0.0, low_z_m), (length, high_z_m)] {
        for c in [0.0, 1.0] {
            let [x, y] = map(s, c);
            corners.push(Point3::new(x, y, base_z_m));
            if top - base_z_m > 1e-9 {
                corners.push(Point3::new(x, y, top));
            }
        }
    }
    // Vertices relative to the centre keep the hull computation well conditioned.
    let center = corners.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / corners.len() as f64;
    let local: Vec<Point3<f64>> = corners.iter().map(|p| p - center).collect();
    let hull = ConvexPolyhedron::from_convex_hull(&local).ok_or("degenerate ramp hull")?;
    Ok((
        Isometry3::translation(center.x, center.y, center.z),
        SharedShape::new(hull),
    ))
}

fn stairs_parts(
    footprint: &Rect,
    rise: Direction,
    base_z_m: f64,
    steps: u32,
    height_m: f64,
) -> Vec<(Isometry3<f64>, SharedShape)> {
    let (length, map) = rise_frame(footprint, rise);
    let run = length / steps as f64;
    (0..steps)
        .map(|k| {
            // Step k covers the rise interval [k·run, length]: solid below every tread.
            let h = height_m * (k + 1) as f64 / steps as f64;
            let a = map(k as f64 * run, 0.0);
            let b = map(length, 1.0);
            let half = Vector3::new(
                (a[0] - b[0]).abs() * 0.5,
                (a[1] - b[1]).abs() * 0.5,
                h * 0.5,
            );
            let iso = Isometry3::translation(
                0.5 * (a[0] + b[0]),
                0.5 * (a[1] + b[1]),
                base_z_m + 0.5 * h,
            );
            (iso, SharedShape::new(Cuboid::new(half)))
        })
        .collect()
}

/// Column centres and heights `(x, y, h)` of a rough patch: a sum of Gaussian bumps from
/// `seed` (about two per m²), scaled so the highest column is `amplitude_m`.
pub(crate) fn rough_patch_columns(
    footprint: &Rect,
    amplitude_m: f64,
    cell_m: f64,
    seed: u64,
) -> Vec<(f64, f64, f64)> {
    let [w, h] = footprint.size();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bump_count = ((w * h * 2.0).ceil() as usize).max(1);
    let bumps: Vec<(f64, f64, f64, f64)> = (0..bump_count)
        .map(|_| {
            (
                rng.random_range(footprint.x_m[0]..=footprint.x_m[1]),
                rng.random_range(footprint.y_m[0]..=footprint.y_m[1]),
                rng.random_range(0.15..=0.4),
                rng.random_range(0.3..=1.0),
            )
        })
        .collect();
    let cols = (w / cell_m).floor() as usize;
    let rows = (h / cell_m).floor() as usize;
    let mut columns = Vec::with_capacity(cols * rows);
    for row in 0..rows {
        for col in 0..cols {
            let x = footprint.x_m[0] + (col as f64 + 0.5) * cell_m;
            let y = footprint.y_m[0] + (row as f64 + 0.5) * cell_m;
            let v: f64 = bumps
                .iter()
                .map(|(bx, by, sigma, peak)| {
                    peak * (-((x - bx).powi(2) + (y - by).powi(2)) / (2.0 * sigma * sigma)).exp()
                })
                .sum();
            columns.push((x, y, v));
        }
    }
    let max = columns.iter().map(|c| c.2).fold(0.0, f64::max);
    if max > 0.0 {
        for c in &mut columns {
            c.2 *= amplitude_m / max;
        }
    }
    columns
}

/// Axis-aligned bounds `(min, max)` of a solid in the map frame, merged from its parts;
/// `None` when its geometry is degenerate. What a scorer needs to watch a solid.
pub fn solid_bounds(solid: &Solid) -> Option<(Point3<f64>, Point3<f64>)> {
    if let Some(field) = heightfield_of(solid) {
        return Some(field.bounds());
    }
    solid_parts(solid)
        .ok()?
        .iter()
        .map(|(iso, shape)| shape.compute_aabb(iso))
        .reduce(|a, b| a.merged(&b))
        .map(|aabb| (aabb.mins, aabb.maxs))
}
