//! Ground truth of the scaffold against the design's layout; rays against analytic
//! intersections and against the brute-force reference.

use nalgebra::{Point2, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::{Scenario, TruthCriteria, TruthMap, World};
use terrain::grid::GridGeometry;

fn scaffold() -> (Scenario, World) {
    let s = Scenario::builtin("scaffold", 0).expect("bundled scaffold");
    let w = World::new(&s).expect("scaffold world");
    (s, w)
}

#[test]
fn scaffold_heights_match_the_design() {
    let (_, w) = scaffold();
    let cases = [
        ((1.0, 4.0), 0.5),   // deck, start
        ((0.5, 3.4), 0.5),   // deck corner
        ((4.0, 4.35), 0.5),  // walkway
        ((7.2, 4.7), 0.5),   // walkway end
        ((6.95, 2.9), 0.25), // ramp middle
        ((6.6, 1.95), 0.5 * 0.05 / 2.0),
        ((4.3, 2.0), 1.5),  // big obstacle
        ((7.5, 0.8), 0.0),  // goal on the floor
        ((4.0, 3.75), 0.0), // gap between obstacle and walkway
        ((7.0, 1.4), 0.0),  // obstacle not put down yet
        ((1.0, 5.2), 0.0),
    ];
    for ((x, y), expected) in cases {
        let h = w.height_at(x, y);
        assert!(
            (h - expected).abs() < 1e-9,
            "height at ({x}, {y}) = {h}, expected {expected}"
        );
    }
}

#[test]
fn event_puts_the_obstacle_down_on_time() {
    let (s, mut w) = scaffold();
    let at_s = s.events[0].at_s;
    assert!(!w.advance_to(at_s - 0.1));
    assert_eq!(w.height_at(7.0, 1.4), 0.0);
    assert!(w.advance_to(at_s));
    assert!((w.height_at(7.0, 1.4) - 0.4).abs() < 1e-9);
    assert!(
        !w.advance_to(at_s + 10.0),
        "an applied event is not applied again"
    );
    assert_eq!(w.solids().count(), 5);
}

#[test]
fn rays_hit_box_top_and_ramp_plane_exactly() {
    let (_, w) = scaffold();
    // Straight down onto the deck top.
    let hit = w
        .cast_ray(&Point3::new(1.0, 4.0, 3.0), &-Vector3::z(), 10.0)
        .unwrap();
    assert!((hit.distance_m - 2.5).abs() < 1e-6);
    assert!((hit.normal - Vector3::z()).norm() < 1e-6);
    assert_eq!(hit.texture_density, 60.0);
    // Oblique rays onto the ramp plane z = 0.25·(y − 1.9), x in [6.5, 7.4].
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = Vector3::new(0.0, -0.25, 1.0).normalize();
    for _ in 0..200 {
        let target = Point3::new(rng.random_range(6.6..7.3), rng.random_range(2.0..3.8), 0.0);
        let target = Point3::new(target.x, target.y, 0.25 * (target.y - 1.9));
        let origin = target
            + Vector3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                2.0,
            );
        let dir = (target - origin).normalize();
        // Analytic ray–plane intersection.
        let t = n.dot(&(target - origin)) / n.dot(&dir);
        let hit = w.cast_ray(&origin, &dir, 10.0).unwrap();
        assert!(
            (hit.distance_m - t).abs() < 1e-6,
            "{} vs {t}",
            hit.distance_m
        );
        assert!((hit.point - target).norm() < 1e-6);
        assert!((hit.normal - n).norm() < 1e-6);
    }
}

#[test]
fn rays_respect_range_and_floor() {
    let (_, w) = scaffold();
    let origin = Point3::new(8.5, 1.0, 2.0);
    assert!(w.cast_ray(&origin, &-Vector3::z(), 1.9).is_none());
    let hit = w.cast_ray(&origin, &-Vector3::z(), 2.1).unwrap();
    assert!((hit.distance_m - 2.0).abs() < 1e-12);
    assert!(w.cast_ray(&origin, &Vector3::z(), 100.0).is_none());
}

#[test]
fn bvh_rays_equal_brute_force() {
    let (_, w) = scaffold();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut hits = 0;
    for _ in 0..2000 {
        let origin = Point3::new(
            rng.random_range(-0.5..9.5),
            rng.random_range(-0.5..5.5),
            rng.random_range(0.2..4.0),
        );
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..0.3),
        )
        .normalize();
        let fast = w.cast_ray(&origin, &dir, 15.0);
        let brute = w.cast_ray_brute_force(&origin, &dir, 15.0);
        match (fast, brute) {
            (Some(a), Some(b)) => {
                assert!((a.distance_m - b.distance_m).abs() < 1e-9);
                assert_eq!(a.texture_density, b.texture_density);
                hits += 1;
            }
            (None, None) => {}
            (a, b) => panic!("bvh {a:?} vs brute force {b:?}"),
        }
    }
    assert!(hits > 1000);
}

#[test]
fn ground_truth_grid_matches_point_queries() {
    let (s, w) = scaffold();
    let geo = GridGeometry::covering(
        Point2::new(s.area.x_m[0], s.area.y_m[0]),
        Point2::new(s.area.x_m[1], s.area.y_m[1]),
        0.1,
    );
    let grid = w.ground_truth_heights(&geo);
    for c in geo.bounds().iter().step_by(37) {
        let p = geo.center_of(c);
        assert_eq!(grid[c], w.height_at(p.x, p.y) as f32);
    }
}

#[test]
fn scaffold_route_exists_and_clearance_reads_the_walkway() {
    let (s, w) = scaffold();
    let geo = GridGeometry::covering(
        Point2::new(s.area.x_m[0], s.area.y_m[0]),
        Point2::new(s.area.x_m[1], s.area.y_m[1]),
        s.map_resolution_m,
    );
    let truth = TruthMap::new(&w, &geo, TruthCriteria::default());
    let start = Point2::from(s.walker.start_xy_m);
    let goal = Point2::from(s.walker.goal_xy_m);
    assert!(truth.is_connected(start, goal));
    // Mid-walkway: the nearest hazard is an edge cell, 0.45 m minus about a cell away.
    let c = truth.clearance_m(Point2::new(4.0, 4.35));
    assert!((0.36..=0.46).contains(&c), "clearance {c}");
    // Blocked by a wider footprint than the walkway allows.
    let wide = TruthMap::new(
        &w,
        &geo,
        TruthCriteria {
            footprint_radius_m: 0.5,
            ..TruthCriteria::default()
        },
    );
    assert!(!wide.is_connected(start, goal));
}

#[test]
fn every_solid_type_has_its_analytic_heights() {
    let text = r#"
name = "shapes"
[area]
x_m = [0.0, 20.0]
y_m = [0.0, 10.0]
[floor]
height_m = 0.1
[walker]
start_xy_m = [0.5, 0.5]
goal_xy_m = [19.0, 9.0]
[[solids]]
type = "box"
center_xy_m = [2.0, 2.0]
size_m = [2.0, 0.4, 1.0]
yaw_rad = 1.5707963267948966
texture = 1.0
[[solids]]
type = "stairs"
footprint = { x_m = [5.0, 8.0], y_m = [1.0, 2.0] }
rise = "-x"
steps = 3
height_m = 0.6
texture = 1.0
[[solids]]
type = "cylinder"
center_xy_m = [12.0, 5.0]
radius_m = 0.5
height_m = 0.8
base_z_m = 0.2
texture = 1.0
[[solids]]
type = "ramp"
footprint = { x_m = [14.0, 18.0], y_m = [1.0, 2.0] }
rise = "-x"
low_z_m = 0.3
high_z_m = 0.7
texture = 1.0
[[solids]]
type = "rough_patch"
footprint = { x_m = [2.0, 4.0], y_m = [6.0, 8.0] }
amplitude_m = 0.2
seed = 4
texture = 1.0
"#;
    let w = World::new(&Scenario::from_toml_str(text, "shapes").unwrap()).unwrap();
    let h = |x, y| w.height_at(x, y);
    // Box turned by 90°: 0.4 along x, 2.0 along y, standing on the floor (0.1).
    assert!((h(2.0, 2.9) - 1.1).abs() < 1e-9 && (h(2.3, 2.0) - 0.1).abs() < 1e-9);
    // Stairs rising towards −x: steps of 0.2 m over 1 m runs.
    for (x, z) in [(7.5, 0.3), (6.5, 0.5), (5.5, 0.7), (8.2, 0.1)] {
        assert!(
            (h(x, 1.5) - z).abs() < 1e-9,
            "stairs at x {x}: {}",
            h(x, 1.5)
        );
    }
    // Cylinder: inside and just outside its radius.
    assert!((h(12.0, 5.45) - 1.0).abs() < 1e-9 && (h(12.0, 5.55) - 0.1).abs() < 1e-9);
    // Ramp rising towards −x from 0.3 at x = 18 to 0.7 at x = 14.
    assert!((h(16.0, 1.5) - 0.5).abs() < 1e-9);
    // Rough patch: bumps up to exactly the amplitude above the floor, nothing outside.
    let mut max = f64::MIN;
    for i in 0..40 {
        for j in 0..40 {
            max = max.max(h(
                2.0 + 0.05 * (f64::from(i) + 0.5),
                6.0 + 0.05 * (f64::from(j) + 0.5),
            ));
        }
    }
    assert!((max - 0.3).abs() < 1e-9, "rough patch top {max}");
    assert!((h(4.2, 7.0) - 0.1).abs() < 1e-9);
}
