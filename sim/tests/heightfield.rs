//! Heightfield solids: height files read with errors that name the file and line, the
//! bundled `crater` world against bilinear interpolation of the raw DEM computed here,
//! rays against the brute-force reference and against the surface, and the judge's
//! overlap test against points known to be above or below the surface.

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d_f64::shape::{Ball, Cuboid};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::landmarks::LandmarkField;
use sim::scenario::SolidShape;
use sim::{BaseState, Judge, Scenario, ScenarioError, World};

fn volcano_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/terrain/volcano.csv")
}

/// The DEM as R wrote it, parsed here without the crate: header line, row names.
fn raw_volcano() -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(volcano_path()).expect("shared volcano.csv");
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            l.split(',')
                .skip(1)
                .map(|v| v.trim().parse::<f64>().expect("number"))
                .collect()
        })
        .collect()
}

fn crater() -> (Scenario, World) {
    let s = Scenario::builtin("crater", 0).expect("bundled crater");
    let w = World::new(&s).expect("crater world");
    (s, w)
}

/// The crater's `(cell_m, scale_z, base_z_m)` as its file gives them.
fn crater_scale(s: &Scenario) -> (f64, f64, f64) {
    match &s.solids[0].shape {
        SolidShape::Heightfield {
            origin_xy_m,
            cell_m,
            scale_z,
            base_z_m,
            ..
        } => {
            assert_eq!(*origin_xy_m, [0.0, 0.0]);
            (*cell_m, *scale_z, *base_z_m)
        }
        other => panic!("{other:?}"),
    }
}

/// The crater's surface by hand: z = b + k·h, bilinear over cells of side c.
fn expected_height(dem: &[Vec<f64>], (c, k, b): (f64, f64, f64), x: f64, y: f64) -> f64 {
    let (gx, gy) = (x / c, y / c);
    let (j, i) = (
        (gx.floor() as usize).min(dem[0].len() - 2),
        (gy.floor() as usize).min(dem.len() - 2),
    );
    let (u, v) = (gx - j as f64, gy - i as f64);
    let h = dem[i][j] * (1.0 - u) * (1.0 - v)
        + dem[i][j + 1] * u * (1.0 - v)
        + dem[i + 1][j] * (1.0 - u) * v
        + dem[i + 1][j + 1] * u * v;
    b + k * h
}

#[test]
fn the_crater_world_is_the_bilinear_dem() {
    let dem = raw_volcano();
    assert_eq!((dem.len(), dem[0].len()), (87, 61));
    let (s, w) = crater();
    let scale = crater_scale(&s);
    let (c, k, b) = scale;
    let (width, depth) = (60.0 * c, 86.0 * c);
    assert_eq!((s.area.x_m, s.area.y_m), ([0.0, width], [0.0, depth]));
    // The lowest height (94) on the floor.
    assert!((b + k * 94.0).abs() < 1e-9);
    // Samples exactly, and bilinear in between.
    assert!((w.height_at(0.0, 0.0) - (b + k * dem[0][0])).abs() < 1e-12);
    assert!((w.height_at(width, 0.0) - (b + k * dem[0][60])).abs() < 1e-12);
    assert!((w.height_at(0.0, depth) - (b + k * dem[86][0])).abs() < 1e-12);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..2000 {
        let (x, y) = (rng.random_range(0.0..24.0), rng.random_range(0.0..34.4));
        let want = expected_height(&dem, scale, x, y);
        assert!((w.height_at(x, y) - want).abs() < 1e-9, "({x}, {y})");
        // A vertical ray from above lands on the same surface.
        let hit = w
            .cast_ray(&Point3::new(x, y, 10.0), &-Vector3::z(), 20.0)
            .expect("hits the terrain");
        assert!((hit.point.z - want).abs() < 1e-9, "({x}, {y})");
        assert_eq!(hit.texture_density, 30.0);
    }
    let max = dem.iter().flatten().copied().fold(f64::MIN, f64::max);
    assert_eq!(max, 195.0, "R's volcano");
}

#[test]
fn oblique_rays_agree_with_the_brute_force_reference_and_land_on_the_surface() {
    let (_, w) = crater();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut hits = 0;
    let started = Instant::now();
    for _ in 0..3000 {
        let origin = Point3::new(
            rng.random_range(-2.0..26.0),
            rng.random_range(-2.0..36.0),
            rng.random_range(0.3..6.0),
        );
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..0.3),
        )
        .normalize();
        let fast = w.cast_ray(&origin, &dir, 25.0);
        let brute = w.cast_ray_brute_force(&origin, &dir, 25.0);
        match (fast, brute) {
            (Some(a), Some(b)) => {
                assert!(
                    (a.distance_m - b.distance_m).abs() < 1e-9,
                    "{origin} {dir}: {a:?} {b:?}"
                );
                hits += 1;
                if a.distance_m == 0.0 {
                    // Only a ray starting inside the terrain hits at once.
                    assert!(
                        origin.z <= w.height_at(origin.x, origin.y) + 1e-9,
                        "{origin}"
                    );
                    continue;
                }
                let p = a.point;
                let ground = w.height_at(p.x, p.y);
                if a.normal.z > 0.0 {
                    assert!((p.z - ground).abs() < 1e-7, "{p} vs {ground}");
                }
                // Nothing of the terrain lies between the origin and the hit.
                for k in 1..20 {
                    let q = origin + dir * (a.distance_m * k as f64 / 20.0);
                    assert!(q.z >= w.height_at(q.x, q.y) - 1e-9, "{origin} {dir} at {k}");
                }
            }
            (None, None) => {}
            (a, b) => panic!("{origin} {dir}: {a:?} vs {b:?}"),
        }
    }
    assert!(hits > 1500, "{hits}");
    println!(
        "3000 oblique rays, fast and brute force: {:?}",
        started.elapsed()
    );
}

#[test]
fn the_judge_sees_the_terrain_as_solid() {
    let (_, w) = crater();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let ball = Ball::new(0.01);
    for _ in 0..2000 {
        let (x, y) = (rng.random_range(0.5..23.5), rng.random_range(0.5..33.9));
        let z = w.height_at(x, y);
        let at = |dz: f64| Isometry3::translation(x, y, z + dz);
        assert!(w.intersects(&ball, &at(-0.005)), "({x}, {y}) touching");
        assert!(w.intersects(&ball, &at(-0.5)), "({x}, {y}) buried");
        // 5 cm above the surface clears it wherever the surface stays within 4 cm of
        // the point over the ball's footprint (every walkable place of this world).
        assert!(!w.intersects(&ball, &at(0.05)), "({x}, {y}) above");
    }
    // A box lying flat straddling the surface collides; the walker standing there
    // does not.
    let judge = Judge::default();
    let started = Instant::now();
    let mut assessed = 0;
    for _ in 0..2000 {
        let state = BaseState {
            x_m: rng.random_range(2.0..22.0),
            y_m: rng.random_range(2.0..32.4),
            yaw_rad: rng.random_range(-3.0..3.0),
            ..BaseState::default()
        };
        let z = w.height_at(state.x_m, state.y_m);
        let slab = Cuboid::new(Vector3::new(0.3, 0.2, 0.05));
        assert!(w.intersects(&slab, &Isometry3::translation(state.x_m, state.y_m, z)));
        if let Some(incident) = judge.assess(&w, &state) {
            assert!(incident.is_fall(), "{incident:?} at {state:?}");
        }
        assessed += 1;
    }
    println!("{assessed} judge assessments: {:?}", started.elapsed());
}

#[test]
fn landmarks_cover_the_terrain_and_are_exposed() {
    let (s, w) = crater();
    let started = Instant::now();
    let field = LandmarkField::generate(&w, &s, 1);
    println!("{} landmarks in {:?}", field.len(), started.elapsed());
    assert!(field.len() > 15_000, "{}", field.len());
    let mut on_terrain = 0;
    for l in field.landmarks() {
        let ground = w.height_at(l.position.x, l.position.y);
        if field.owner_of(l) == Some("volcano") && l.normal.z > 0.5 {
            assert!((l.position.z - ground).abs() < 1e-9, "{l:?}");
            on_terrain += 1;
        }
    }
    assert!(
        on_terrain > field.len() * 9 / 10,
        "{on_terrain} of {}",
        field.len()
    );
}

fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, text).expect("write");
    p
}

fn scenario_with(file: &str) -> String {
    format!(
        r#"name = "hf"
[area]
x_m = [0.0, 4.0]
y_m = [0.0, 4.0]
[walker]
start_xy_m = [0.5, 0.5]
goal_xy_m = [3.5, 3.5]
[[solids]]
type = "heightfield"
file = "{file}"
origin_xy_m = [0.0, 0.0]
cell_m = 1.0
scale_z = 0.1
texture = 10.0
"#
    )
}

#[test]
fn bad_height_files_are_errors_naming_the_file_and_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let cases = [
        (
            "ragged.csv",
            "1,2,3\n4,5,6\n7,8\n",
            "ragged.csv:3: 2 heights, the first row (line 1) has 3",
        ),
        (
            "nan.csv",
            "\"\",\"a\",\"b\"\n\"1\",1,2\n\"2\",3,x\n",
            "nan.csv:3: column 3: `x` is not a finite number",
        ),
        (
            "inf.csv",
            "1,2\n3,inf\n",
            "inf.csv:2: column 2: `inf` is not a finite number",
        ),
        (
            "one.csv",
            "1,2,3\n",
            "one.csv: needs at least 2 rows and 2 columns of heights, got 1 × 3",
        ),
        (
            "low.csv",
            "1,2\n3,-4\n",
            "low.csv:2: height 2 of row 2 gives a surface at -0.4 m, below base_z_m 0 m",
        ),
    ];
    for (name, text, want) in cases {
        write(&dir, name, text);
        let toml = write(&dir, "s.toml", &scenario_with(name));
        let err = Scenario::load(&toml).expect_err(name);
        assert!(matches!(err, ScenarioError::Dem { .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains("solids[0].file"), "{msg}");
        assert!(msg.ends_with(want), "{msg}\n  want the end: {want}");
    }
    let toml = write(&dir, "s.toml", &scenario_with("missing.csv"));
    let msg = Scenario::load(&toml).expect_err("missing").to_string();
    assert!(msg.contains("missing.csv: cannot read"), "{msg}");
    // A good file relative to the scenario's directory; R's header and row names skipped.
    write(&dir, "ok.csv", "\"\",\"V1\",\"V2\"\n\"1\",1,2\n\"2\",3,5\n");
    let toml = write(&dir, "s.toml", &scenario_with("ok.csv"));
    let s = Scenario::load(&toml).expect("good file");
    let w = World::new(&s).expect("world");
    assert!((w.height_at(0.5, 0.5) - 0.1 * (1.0 + 2.0 + 3.0 + 5.0) / 4.0).abs() < 1e-12);
    assert!((w.height_at(1.0, 1.0) - 0.5).abs() < 1e-12);
    assert_eq!(w.height_at(3.0, 3.0), 0.0, "the floor beyond the samples");
}
