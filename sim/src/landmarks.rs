//! Visual landmarks on the world's surfaces: the texture a feature detector would find.
//!
//! Every visible surface (floor, the tops and sides of boxes, ramps, stairs, cylinders and
//! rough-patch columns) gets landmarks scattered uniformly by area at its
//! `texture_per_m2`; textureless surfaces get none. Each landmark carries a surface normal
//! (for incidence limits and viewpoint-dependent descriptors), a tangent direction that
//! fixes its descriptor's appearance model, a random base descriptor and a detector
//! strength (which of several visible keypoints a detector with a budget keeps).
//! Points buried inside another solid (a box side against a neighbour, the floor under a
//! box) are dropped at generation.

use std::f64::consts::TAU;

use nalgebra::{Isometry3, Point3, Rotation2, Vector2, Vector3};
use parry3d_f64::shape::Ball;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vision::Descriptor;

use crate::heightfield::HeightField;
use crate::scenario::{Direction, Rect, Scenario, Solid, SolidShape};
use crate::world::{World, rough_patch_columns};

/// Generation limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandmarkParams {
    /// When the surfaces' expected count exceeds this, every density is scaled down by the
    /// same factor, so a large world keeps a bounded memory and per-frame cost.
    pub max_landmarks: usize,
}

impl Default for LandmarkParams {
    /// 30 000: scaffold (about 4 300) is untouched, a 30 × 30 m rubble field (about
    /// 45 000 at full density) is thinned.
    fn default() -> Self {
        Self {
            max_landmarks: 30_000,
        }
    }
}

/// One textured point of the ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landmark {
    pub id: u64,
    pub position: Point3<f64>,
    /// Outward unit normal of the surface it lies on.
    pub normal: Vector3<f64>,
    /// Unit vector in the surface plane; with `normal × tangent` the frame in which the
    /// viewing direction changes the descriptor.
    pub tangent: Vector3<f64>,
    /// The descriptor seen straight along the normal.
    pub descriptor: Descriptor,
    /// Detector response in (0, 1]: under a keypoint budget the strongest are kept.
    pub strength: f32,
    /// Index into [`LandmarkField::owners`]: the surface's solid (`None` = floor).
    owner: u32,
}

/// All landmarks of a world, with the owners (solid ids) they were generated for, kept
/// sorted by the cells of an xy grid so a sensor can cull whole cells by its frustum.
#[derive(Debug, Clone, Default)]
pub struct LandmarkField {
    landmarks: Vec<Landmark>,
    owners: Vec<Option<String>>,
    next_id: u64,
    density_scale: f64,
    grid: CellGrid,
    /// Landmark id → index into `landmarks`.
    by_id: std::collections::HashMap<u64, usize>,
}

/// Side of a culling cell, metres: a few hundred landmarks per cell at typical textures.
const CELL_M: f64 = 1.0;

/// Landmarks bucketed by xy cell: cell `k` holds `landmarks[start[k]..start[k + 1]]`,
/// all inside the box `bounds[k]`.
#[derive(Debug, Clone, Default)]
pub(crate) struct CellGrid {
    start: Vec<usize>,
    pub(crate) bounds: Vec<(Point3<f64>, Point3<f64>)>,
}

impl CellGrid {
    pub(crate) fn cell_count(&self) -> usize {
        self.bounds.len()
    }

    pub(crate) fn range(&self, cell: usize) -> std::ops::Range<usize> {
        self.start[cell]..self.start[cell + 1]
    }
}

/// A planar triangle or a curved patch with the density of its solid.
#[derive(Debug, Clone, Copy)]
enum Patch {
    Triangle {
        a: Point3<f64>,
        b: Point3<f64>,
        c: Point3<f64>,
        normal: Vector3<f64>,
    },
    Disc {
        center: Point3<f64>,
        radius_m: f64,
    },
    CylinderSide {
        base: Point3<f64>,
        radius_m: f64,
        height_m: f64,
    },
    /// One heightfield cell: corner heights `[z00, z10, z01, z11]` (x first) over the
    /// square of side `cell_m` at `origin`, bilinear in between.
    Bilinear {
        origin: [f64; 2],
        cell_m: f64,
        z: [f64; 4],
    },
}

impl Patch {
    fn area(&self) -> f64 {
        match *self {
            Patch::Triangle { a, b, c, .. } => 0.5 * (b - a).cross(&(c - a)).norm(),
            Patch::Disc { radius_m, .. } => std::f64::consts::PI * radius_m * radius_m,
            Patch::CylinderSide {
                radius_m, height_m, ..
            } => TAU * radius_m * height_m,
            // The quad through the four corners: exact for a planar cell, and the twist
            // of a walkable terrain cell changes it by far less than the cell's area.
            Patch::Bilinear { cell_m, z, .. } => {
                let d1 = Vector3::new(cell_m, cell_m, z[3] - z[0]);
                let d2 = Vector3::new(-cell_m, cell_m, z[2] - z[1]);
                0.5 * d1.cross(&d2).norm()
            }
        }
    }

    /// A uniformly distributed point and its outward normal.
    fn sample(&self, rng: &mut ChaCha8Rng) -> (Point3<f64>, Vector3<f64>) {
        match *self {
            Patch::Triangle { a, b, c, normal } => {
                let (mut u, mut v): (f64, f64) = (rng.random(), rng.random());
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                (a + (b - a) * u + (c - a) * v, normal)
            }
            Patch::Disc { center, radius_m } => {
                let r = radius_m * rng.random::<f64>().sqrt();
                let phi = rng.random_range(0.0..TAU);
                (
                    center + Vector3::new(r * phi.cos(), r * phi.sin(), 0.0),
                    Vector3::z(),
                )
            }
            Patch::CylinderSide {
                base,
                radius_m,
                height_m,
            } => {
                let phi = rng.random_range(0.0..TAU);
                let n = Vector3::new(phi.cos(), phi.sin(), 0.0);
                let z = rng.random_range(0.0..=height_m);
                (base + n * radius_m + Vector3::z() * z, n)
            }
            // Uniform in x, y (not in surface area: on walkable slopes the two differ by
            // a few per cent within a cell), on the bilinear surface itself so the point
            // is exposed.
            Patch::Bilinear { origin, cell_m, z } => {
                let (u, v): (f64, f64) = (rng.random(), rng.random());
                let (b, c, e) = (z[1] - z[0], z[2] - z[0], z[0] - z[1] - z[2] + z[3]);
                let height = z[0] + b * u + c * v + e * u * v;
                let normal =
                    Vector3::new(-(b + e * v) / cell_m, -(c + e * u) / cell_m, 1.0).normalize();
                (
                    Point3::new(origin[0] + u * cell_m, origin[1] + v * cell_m, height),
                    normal,
                )
            }
        }
    }
}

impl LandmarkField {
    /// Landmarks on the floor and on every solid present in `world` now, with the default
    /// [`LandmarkParams`]. Same seed, same field.
    pub fn generate(world: &World, scenario: &Scenario, seed: u64) -> LandmarkField {
        Self::generate_with(world, scenario, seed, LandmarkParams::default())
    }

    /// As [`generate`](Self::generate) with explicit limits. Cost: O(landmarks · log parts).
    pub fn generate_with(
        world: &World,
        scenario: &Scenario,
        seed: u64,
        params: LandmarkParams,
    ) -> LandmarkField {
        let mut sources: Vec<(Option<String>, f64, Vec<Patch>)> = vec![(
            None,
            scenario.floor.texture_per_m2,
            floor_patches(&scenario.area, scenario.floor.height_m),
        )];
        for solid in world.solids() {
            sources.push((solid.id.clone(), solid.texture_per_m2, solid_patches(solid)));
        }
        let expected: f64 = sources
            .iter()
            .map(|(_, density, patches)| density.max(0.0) * total_area(patches))
            .sum();
        let max = params.max_landmarks;
        let mut density_scale = (max as f64 / expected).min(1.0);
        let mut field = Self::scattered(world, &sources, density_scale, seed);
        // Buried points are dropped after scattering, so a thinned field can fall short of
        // the cap: scale up once by what is missing, then cut the excess at random.
        if density_scale < 1.0 && field.len() < max * 95 / 100 {
            density_scale = (density_scale * max as f64 / field.len().max(1) as f64).min(1.0);
            field = Self::scattered(world, &sources, density_scale, seed);
        }
        if field.len() > max {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED);
            let keep = rand::seq::index::sample(&mut rng, field.len(), max);
            let mut keep: Vec<usize> = keep.into_vec();
            keep.sort_unstable();
            field.landmarks = keep.iter().map(|&i| field.landmarks[i]).collect();
        }
        field.rebuild_grid();
        tracing::debug!(
            count = field.landmarks.len(),
            density_scale,
            "landmark field generated"
        );
        field
    }

    fn scattered(
        world: &World,
        sources: &[(Option<String>, f64, Vec<Patch>)],
        density_scale: f64,
        seed: u64,
    ) -> LandmarkField {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut field = LandmarkField {
            density_scale,
            ..LandmarkField::default()
        };
        for (owner, density, patches) in sources {
            let density = density * density_scale;
            field.scatter(world, owner.clone(), density, patches, &mut rng);
        }
        field
    }

    /// Adds landmarks for a solid that a scenario event put down; `world` must already
    /// contain it (after [`World::advance_to`]) so that buried points are dropped. Uses
    /// the same density scale as the initial field.
    pub fn add_solid(&mut self, solid: &Solid, world: &World, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let density = solid.texture_per_m2 * self.density_scale;
        self.scatter(
            world,
            solid.id.clone(),
            density,
            &solid_patches(solid),
            &mut rng,
        );
        self.rebuild_grid();
    }

    /// Drops the landmarks generated for the solid with this id (a removal event), so they
    /// do not hang in the air.
    pub fn remove_solid(&mut self, id: &str) {
        let owners = &self.owners;
        self.landmarks
            .retain(|l| owners[l.owner as usize].as_deref() != Some(id));
        self.rebuild_grid();
    }

    pub(crate) fn grid(&self) -> &CellGrid {
        &self.grid
    }

    /// Sorts the landmarks by cell and recomputes the cell ranges and bounds.
    fn rebuild_grid(&mut self) {
        let Some((lo, hi)) = bounds_of(self.landmarks.iter().map(|l| l.position)) else {
            self.grid = CellGrid::default();
            self.by_id.clear();
            return;
        };
        let columns = ((hi.x - lo.x) / CELL_M).floor() as usize + 1;
        let rows = ((hi.y - lo.y) / CELL_M).floor() as usize + 1;
        let cell_of = |p: &Point3<f64>| {
            let c = (((p.x - lo.x) / CELL_M) as usize).min(columns - 1);
            let r = (((p.y - lo.y) / CELL_M) as usize).min(rows - 1);
            r * columns + c
        };
        self.landmarks.sort_by_key(|l| (cell_of(&l.position), l.id));
        let mut start = vec![0; columns * rows + 1];
        for l in &self.landmarks {
            start[cell_of(&l.position) + 1] += 1;
        }
        for k in 1..start.len() {
            start[k] += start[k - 1];
        }
        let bounds = (0..columns * rows)
            .map(|k| {
                bounds_of(
                    self.landmarks[start[k]..start[k + 1]]
                        .iter()
                        .map(|l| l.position),
                )
                .unwrap_or((Point3::origin(), Point3::origin()))
            })
            .collect();
        self.grid = CellGrid { start, bounds };
        self.by_id = self
            .landmarks
            .iter()
            .enumerate()
            .map(|(i, l)| (l.id, i))
            .collect();
    }

    pub fn landmarks(&self) -> &[Landmark] {
        &self.landmarks
    }

    /// The landmark with this id (ground truth for scoring an observation or a map).
    pub fn get(&self, id: u64) -> Option<&Landmark> {
        self.by_id.get(&id).map(|&i| &self.landmarks[i])
    }

    pub fn len(&self) -> usize {
        self.landmarks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.landmarks.is_empty()
    }

    /// The factor (≤ 1) every texture density was multiplied by to respect the cap (a
    /// field still over the cap after burying is then thinned at random to it).
    pub fn density_scale(&self) -> f64 {
        self.density_scale
    }

    /// Id of the solid a landmark was generated on; `None` for the floor.
    pub fn owner_of(&self, landmark: &Landmark) -> Option<&str> {
        self.owners
            .get(landmark.owner as usize)
            .and_then(|o| o.as_deref())
    }

    fn scatter(
        &mut self,
        world: &World,
        owner: Option<String>,
        density: f64,
        patches: &[Patch],
        rng: &mut ChaCha8Rng,
    ) {
        if density <= 0.0 || !density.is_finite() {
            return;
        }
        let owner_index = self.owners.len() as u32;
        self.owners.push(owner);
        let probe = Ball::new(0.002);
        for patch in patches {
            let expected = patch.area() * density;
            // Stochastic rounding keeps the mean exact on many small patches.
            let count = expected.floor() as usize + usize::from(rng.random_bool(expected.fract()));
            for _ in 0..count {
                let (position, normal) = patch.sample(rng);
                let descriptor = Descriptor::random(rng);
                let strength = rng.random_range(f32::EPSILON..=1.0);
                let tangent = random_tangent(&normal, rng);
                if !exposed(world, &probe, &position, &normal) {
                    continue;
                }
                self.landmarks.push(Landmark {
                    id: self.next_id,
                    position,
                    normal,
                    tangent,
                    descriptor,
                    strength,
                    owner: owner_index,
                });
                self.next_id += 1;
            }
        }
    }
}

/// True when the point is on the world's surface with nothing covering it: just outside
/// along the normal is free space, and a short ray back along the normal lands on it.
fn exposed(world: &World, probe: &Ball, position: &Point3<f64>, normal: &Vector3<f64>) -> bool {
    let outside = position + normal * 0.006;
    if outside.z < world.floor_height_m()
        || world.intersects(
            probe,
            &Isometry3::translation(outside.x, outside.y, outside.z),
        )
    {
        return false;
    }
    let back_off = 0.02;
    world
        .cast_ray(&(position + normal * back_off), &(-normal), 2.0 * back_off)
        .is_some_and(|hit| (hit.distance_m - back_off).abs() < 1e-6)
}

fn bounds_of(points: impl Iterator<Item = Point3<f64>>) -> Option<(Point3<f64>, Point3<f64>)> {
    points.fold(None, |acc, p| {
        Some(match acc {
            None => (p, p),
            Some((lo, hi)) => (lo.inf(&p), hi.sup(&p)),
        })
    })
}

fn total_area(patches: &[Patch]) -> f64 {
    patches.iter().map(Patch::area).sum()
}

fn random_tangent(normal: &Vector3<f64>, rng: &mut ChaCha8Rng) -> Vector3<f64> {
    let helper = if normal.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let t1 = normal.cross(&helper).normalize();
    let t2 = normal.cross(&t1);
    let phi = rng.random_range(0.0..TAU);
    t1 * phi.cos() + t2 * phi.sin()
}

/// Two triangles of a planar quadrilateral `a b c d` (in order around it).
fn quad(
    a: Point3<f64>,
    b: Point3<f64>,
    c: Point3<f64>,
    d: Point3<f64>,
    normal: Vector3<f64>,
) -> [Patch; 2] {
    [
        Patch::Triangle { a, b, c, normal },
        Patch::Triangle {
            a,
            b: c,
            c: d,
            normal,
        },
    ]
}

fn floor_patches(area: &Rect, z: f64) -> Vec<Patch> {
    let p = |x: f64, y: f64| Point3::new(x, y, z);
    quad(
        p(area.x_m[0], area.y_m[0]),
        p(area.x_m[1], area.y_m[0]),
        p(area.x_m[1], area.y_m[1]),
        p(area.x_m[0], area.y_m[1]),
        Vector3::z(),
    )
    .to_vec()
}

/// The surface cells and the border walls of a heightfield.
fn heightfield_patches(field: &HeightField) -> Vec<Patch> {
    let cell_m = field.cell_m();
    let mut patches: Vec<Patch> = field
        .cells()
        .map(|(origin, z)| Patch::Bilinear { origin, cell_m, z })
        .collect();
    let (lo, hi) = field.bounds();
    let centre = Point3::new(0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y), 0.0);
    let base = field.base_z_m();
    for (a, b) in field.border() {
        if a.z - base < 1e-9 && b.z - base < 1e-9 {
            continue;
        }
        let mut normal = (b - a).cross(&Vector3::z()).normalize();
        if normal.dot(&(a - centre)) < 0.0 {
            normal = -normal;
        }
        let (a0, b0) = (Point3::new(a.x, a.y, base), Point3::new(b.x, b.y, base));
        patches.push(Patch::Triangle {
            a: a0,
            b: b0,
            c: b,
            normal,
        });
        patches.push(Patch::Triangle {
            a: a0,
            b,
            c: a,
            normal,
        });
    }
    patches
}

fn solid_patches(solid: &Solid) -> Vec<Patch> {
    match &solid.shape {
        SolidShape::Heightfield { .. } => crate::world::solid_heightfield(solid)
            .map(|f| heightfield_patches(&f))
            .unwrap_or_default(),
        SolidShape::Box {
            center_xy_m,
            base_z_m,
            size_m,
            yaw_rad,
        } => box_patches(
            Vector2::new(center_xy_m[0], center_xy_m[1]),
            *yaw_rad,
            Vector2::new(size_m[0], size_m[1]),
            *base_z_m,
            base_z_m + size_m[2],
        ),
        SolidShape::Ramp {
            footprint,
            rise,
            base_z_m,
            low_z_m,
            high_z_m,
        } => {
            let profile = [(0.0, *low_z_m), (1.0, *high_z_m)];
            prism_patches(footprint, *rise, *base_z_m, &[profile])
        }
        SolidShape::Stairs {
            footprint,
            rise,
            base_z_m,
            steps,
            height_m,
        } => {
            let n = (*steps).max(1);
            let treads: Vec<[(f64, f64); 2]> = (0..n)
                .map(|k| {
                    let h = base_z_m + height_m * f64::from(k + 1) / f64::from(n);
                    [
                        (f64::from(k) / f64::from(n), h),
                        (f64::from(k + 1) / f64::from(n), h),
                    ]
                })
                .collect();
            prism_patches(footprint, *rise, *base_z_m, &treads)
        }
        SolidShape::Cylinder {
            center_xy_m,
            base_z_m,
            radius_m,
            height_m,
        } => vec![
            Patch::Disc {
                center: Point3::new(center_xy_m[0], center_xy_m[1], base_z_m + height_m),
                radius_m: *radius_m,
            },
            Patch::CylinderSide {
                base: Point3::new(center_xy_m[0], center_xy_m[1], *base_z_m),
                radius_m: *radius_m,
                height_m: *height_m,
            },
        ],
        SolidShape::RoughPatch {
            footprint,
            base_z_m,
            amplitude_m,
            cell_m,
            seed,
        } => rough_patch_columns(footprint, *amplitude_m, *cell_m, *seed)
            .into_iter()
            .filter(|c| c.2 > 1e-3)
            .flat_map(|(x, y, h)| {
                box_patches(
                    Vector2::new(x, y),
                    0.0,
                    Vector2::new(*cell_m, *cell_m),
                    *base_z_m,
                    base_z_m + h,
                )
            })
            .collect(),
    }
}

/// Top and four sides of an upright box (the bottom is never seen).
fn box_patches(center: Vector2<f64>, yaw: f64, size: Vector2<f64>, z0: f64, z1: f64) -> Vec<Patch> {
    let rot = Rotation2::new(yaw);
    let corner = |sx: f64, sy: f64, z: f64| {
        let xy = center + rot * Vector2::new(sx * size.x, sy * size.y) * 0.5;
        Point3::new(xy.x, xy.y, z)
    };
    let n = |v: Vector2<f64>| {
        let r = rot * v;
        Vector3::new(r.x, r.y, 0.0)
    };
    let mut patches = Vec::with_capacity(10);
    patches.extend(quad(
        corner(-1.0, -1.0, z1),
        corner(1.0, -1.0, z1),
        corner(1.0, 1.0, z1),
        corner(-1.0, 1.0, z1),
        Vector3::z(),
    ));
    // Each side as (corner signs at its two ends, outward normal).
    let sides = [
        ((1.0, -1.0), (1.0, 1.0), n(Vector2::x())),
        ((1.0, 1.0), (-1.0, 1.0), n(Vector2::y())),
        ((-1.0, 1.0), (-1.0, -1.0), n(-Vector2::x())),
        ((-1.0, -1.0), (1.0, -1.0), n(-Vector2::y())),
    ];
    for ((ax, ay), (bx, by), normal) in sides {
        patches.extend(quad(
            corner(ax, ay, z0),
            corner(bx, by, z0),
            corner(bx, by, z1),
            corner(ax, ay, z1),
            normal,
        ));
    }
    patches
}

/// Surfaces of a solid over `footprint` whose top, along the rise direction, is a chain of
/// linear pieces `[(s0, z0), (s1, z1)]` (s in [0, 1] from the low end): ramps have one
/// sloped piece, stairs one flat piece per tread. Gives the tops, the risers and end
/// faces, and both side faces.
fn prism_patches(
    footprint: &Rect,
    rise: Direction,
    base_z: f64,
    pieces: &[[(f64, f64); 2]],
) -> Vec<Patch> {
    let r = *footprint;
    let (lo, hi) = match rise {
        Direction::PlusX | Direction::MinusX => ((r.x_m[0], r.x_m[1]), (r.y_m[0], r.y_m[1])),
        Direction::PlusY | Direction::MinusY => ((r.y_m[0], r.y_m[1]), (r.x_m[0], r.x_m[1])),
    };
    let (along, across) = (lo, hi);
    let length = along.1 - along.0;
    let forward = matches!(rise, Direction::PlusX | Direction::PlusY);
    let on_x = matches!(rise, Direction::PlusX | Direction::MinusX);
    // Map point at rise fraction s, cross fraction c and height z.
    let at = |s: f64, c: f64, z: f64| {
        let a = if forward {
            along.0 + s * length
        } else {
            along.1 - s * length
        };
        let b = across.0 + c * (across.1 - across.0);
        if on_x {
            Point3::new(a, b, z)
        } else {
            Point3::new(b, a, z)
        }
    };
    let rise_dir = (at(1.0, 0.0, 0.0) - at(0.0, 0.0, 0.0)).normalize();
    let cross_dir = (at(0.0, 1.0, 0.0) - at(0.0, 0.0, 0.0)).normalize();
    let mut patches = Vec::new();
    let mut previous_top = base_z;
    for (k, &[(s0, z0), (s1, z1)]) in pieces.iter().enumerate() {
        let slope = (z1 - z0) / ((s1 - s0) * length).max(1e-9);
        let top_normal = (Vector3::z() - rise_dir * slope).normalize();
        patches.extend(quad(
            at(s0, 0.0, z0),
            at(s1, 0.0, z1),
            at(s1, 1.0, z1),
            at(s0, 1.0, z0),
            top_normal,
        ));
        // The face at s0 looking back down the rise: from the previous top up to z0.
        if z0 > previous_top + 1e-9 {
            patches.extend(quad(
                at(s0, 0.0, previous_top),
                at(s0, 1.0, previous_top),
                at(s0, 1.0, z0),
                at(s0, 0.0, z0),
                -rise_dir,
            ));
        }
        previous_top = z1;
        for (c, normal) in [(0.0, -cross_dir), (1.0, cross_dir)] {
            patches.extend(quad(
                at(s0, c, base_z),
                at(s1, c, base_z),
                at(s1, c, z1),
                at(s0, c, z0),
                normal,
            ));
        }
        if k + 1 == pieces.len() && z1 > base_z + 1e-9 {
            patches.extend(quad(
                at(s1, 0.0, base_z),
                at(s1, 1.0, base_z),
                at(s1, 1.0, z1),
                at(s1, 0.0, z1),
                rise_dir,
            ));
        }
    }
    patches
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scaffold() -> (Scenario, World) {
        let s = Scenario::builtin("scaffold", 0).expect("builtin");
        let w = World::new(&s).expect("world");
        (s, w)
    }

    #[test]
    fn landmarks_lie_on_the_surface_they_claim() {
        let (s, w) = scaffold();
        let field = LandmarkField::generate(&w, &s, 1);
        assert!(field.len() > 2000, "{}", field.len());
        for l in field.landmarks() {
            // A ray towards the landmark from just outside along its normal hits it there.
            let origin = l.position + l.normal * 0.05;
            let hit = w
                .cast_ray(&origin, &(-l.normal), 0.1)
                .expect("surface below");
            assert!((hit.distance_m - 0.05).abs() < 1e-6, "{l:?} {hit:?}");
            assert!((hit.normal - l.normal).norm() < 1e-6, "{l:?} {hit:?}");
            assert!(l.tangent.dot(&l.normal).abs() < 1e-9);
        }
    }

    #[test]
    fn density_follows_texture_and_textureless_gets_none() {
        let (mut s, _) = scaffold();
        s.solids.iter_mut().for_each(|x| {
            if x.id.as_deref() == Some("big_obstacle") {
                x.texture_per_m2 = 0.0;
            }
        });
        let w = World::new(&s).expect("world");
        let field = LandmarkField::generate(&w, &s, 2);
        assert!(
            field
                .landmarks()
                .iter()
                .all(|l| field.owner_of(l) != Some("big_obstacle"))
        );
        // Deck: top 2 × 1.6, sides minus the walkway-covered part, at 60 per m².
        let deck = field
            .landmarks()
            .iter()
            .filter(|l| field.owner_of(l) == Some("deck") && l.normal.z > 0.5)
            .count() as f64;
        let expected = 3.2 * 60.0;
        assert!(
            (deck - expected).abs() < 4.0 * expected.sqrt(),
            "{deck} vs {expected}"
        );
    }

    #[test]
    fn buried_points_are_dropped() {
        let (s, w) = scaffold();
        let field = LandmarkField::generate(&w, &s, 3);
        // Nothing on the floor under the big obstacle, nothing on the deck face the
        // walkway covers.
        for l in field.landmarks() {
            let p = l.position;
            let under_big = (2.6..6.0).contains(&p.x) && (0.4..3.6).contains(&p.y) && p.z < 1e-9;
            assert!(!under_big, "{l:?}");
            let covered = (p.x - 2.3).abs() < 1e-9 && (3.9..4.8).contains(&p.y);
            assert!(!covered, "{l:?}");
        }
    }

    #[test]
    fn the_cap_thins_large_worlds_and_generation_repeats() {
        let s = Scenario::builtin("rubble", 0).expect("builtin");
        let w = World::new(&s).expect("world");
        let params = LandmarkParams {
            max_landmarks: 10_000,
        };
        let a = LandmarkField::generate_with(&w, &s, 5, params);
        assert!(a.density_scale() < 1.0);
        assert!(a.len() <= 10_000 && a.len() > 9_500, "{}", a.len());
        let b = LandmarkField::generate_with(&w, &s, 5, params);
        assert_eq!(a.landmarks(), b.landmarks());
        for l in a.landmarks().iter().step_by(97) {
            assert_eq!(a.get(l.id), Some(l));
        }
    }

    #[test]
    fn event_solids_can_be_added_and_removed() {
        let (s, mut w) = scaffold();
        let mut field = LandmarkField::generate(&w, &s, 4);
        let before = field.len();
        w.advance_to(100.0);
        let dropped = w
            .solids()
            .find(|x| x.id.as_deref() == Some("dropped_box"))
            .expect("event solid")
            .clone();
        field.add_solid(&dropped, &w, 9);
        let added = field.len() - before;
        // Top 0.16 m² and sides 0.64 m² at 80 per m².
        assert!((40..=90).contains(&added), "{added}");
        field.remove_solid("dropped_box");
        assert_eq!(field.len(), before);
    }
}
