//! Scenario parsing: the bundled files load, and malformed files fail naming file + field.

use sim::scenario::{DroneRoute, EventAction, SolidShape};
use sim::{Scenario, ScenarioError};

const MINIMAL: &str = r#"
name = "t"
[area]
x_m = [0.0, 10.0]
y_m = [0.0, 5.0]
[walker]
start_xy_m = [1.0, 1.0]
goal_xy_m = [9.0, 4.0]
"#;

fn invalid(text: &str) -> (String, String, String) {
    match Scenario::from_toml_str(text, "scenarios/x.toml") {
        Err(ScenarioError::Invalid {
            origin,
            path,
            message,
        }) => (origin, path, message),
        other => panic!("expected an Invalid error, got {other:?}"),
    }
}

fn with_solid(solid: &str) -> String {
    format!("{MINIMAL}\n[[solids]]\n{solid}\n")
}

#[test]
fn scaffold_parses_with_the_design_layout() {
    let s = Scenario::builtin("scaffold", 7).unwrap();
    assert_eq!(s.name, "scaffold");
    assert_eq!(s.walker.start_xy_m, [1.0, 4.0]);
    assert_eq!(s.walker.goal_xy_m, [7.5, 0.8]);
    assert_eq!(s.map_resolution_m, 0.04);
    assert_eq!(s.solids.len(), 4);
    let ids: Vec<_> = s.solids.iter().filter_map(|s| s.id.as_deref()).collect();
    assert_eq!(ids, ["deck", "walkway", "ramp", "big_obstacle"]);
    assert_eq!(s.events.len(), 1);
    assert!((10.0..=20.0).contains(&s.events[0].at_s));
    let EventAction::Add(added) = &s.events[0].action else {
        panic!("expected an add event")
    };
    let SolidShape::Box {
        center_xy_m,
        size_m,
        ..
    } = added.shape
    else {
        panic!("expected a box")
    };
    assert!((center_xy_m[0] - 7.0).abs() < 0.2 && (center_xy_m[1] - 1.4).abs() < 0.2);
    assert!(size_m.iter().all(|v| (v - 0.4).abs() < 1e-12));
    let drone = s.drone.as_ref().unwrap();
    assert!((3.0..=4.0).contains(&drone.altitude_m));
    assert!(matches!(drone.route, DroneRoute::Lawnmower { .. }));
    assert!(s.generated.is_none());
}

#[test]
fn rubble_parses_and_generates() {
    let s = Scenario::builtin("rubble", 1).unwrap();
    assert_eq!(s.area.size(), [30.0, 30.0]);
    assert!(s.solids.len() > 50, "{} solids", s.solids.len());
    assert_eq!(s.generated.unwrap().seed, 1);
}

#[test]
fn resolve_takes_builtins_and_paths() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mini.toml");
    std::fs::write(&path, MINIMAL).unwrap();
    let s = Scenario::resolve(path.to_str().unwrap(), 0).unwrap();
    assert_eq!(s.name, "t");
    assert_eq!(Scenario::resolve("scaffold", 0).unwrap().name, "scaffold");
    assert!(matches!(
        Scenario::resolve("nope", 0),
        Err(ScenarioError::UnknownBuiltin { .. })
    ));
}

#[test]
fn load_error_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(
        &path,
        with_solid(
            "type = \"box\"\ncenter_xy_m = [2.0, 2.0]\nsize_m = [1.0, -1.0, 1.0]\ntexture = 1.0",
        ),
    )
    .unwrap();
    let e = Scenario::load(&path).unwrap_err().to_string();
    assert_eq!(
        e,
        format!(
            "{}: solids[0].size_m: must be positive, got -1",
            path.display()
        )
    );
}

#[test]
fn semantic_errors_name_file_and_field() {
    let cases: Vec<(String, &str, &str)> = vec![
        (
            with_solid(
                "type = \"box\"\ncenter_xy_m = [2.0, 2.0]\nsize_m = [1.0, 1.0, 0.0]\ntexture = 1.0",
            ),
            "solids[0].size_m",
            "must be positive",
        ),
        (
            MINIMAL.replace("start_xy_m = [1.0, 1.0]", "start_xy_m = [11.0, 1.0]"),
            "walker.start_xy_m",
            "outside the area",
        ),
        (
            MINIMAL.replace("goal_xy_m = [9.0, 4.0]", "goal_xy_m = [9.0, nan]"),
            "walker.goal_xy_m",
            "finite",
        ),
        (
            MINIMAL.replace("x_m = [0.0, 10.0]", "x_m = [10.0, 0.0]"),
            "area.x_m",
            "min < max",
        ),
        (
            with_solid(
                "type = \"cylinder\"\ncenter_xy_m = [2.0, 2.0]\nheight_m = 1.0\ntexture = 1.0",
            ),
            "solids[0].radius_m",
            "required",
        ),
        (
            with_solid(
                "type = \"box\"\ncenter_xy_m = [2.0, 2.0]\nsize_m = [1.0, 1.0, 1.0]\nradius_m = 1.0\ntexture = 1.0",
            ),
            "solids[0].radius_m",
            "not a field of a Box",
        ),
        (
            with_solid(
                "type = \"ramp\"\nfootprint = { x_m = [1.0, 2.0], y_m = [1.0, 3.0] }\nrise = \"+y\"\nlow_z_m = 0.5\nhigh_z_m = 0.2\ntexture = 1.0",
            ),
            "solids[0].high_z_m",
            "must be above low_z_m",
        ),
        (
            format!("{MINIMAL}\n[[events]]\nat_s = 3.0\nremove = \"ghost\"\n"),
            "events[0].remove",
            "no solid with id `ghost`",
        ),
        (
            format!("{MINIMAL}\n[[events]]\nat_s = 3.0\n"),
            "events[0]",
            "exactly one of `add` or `remove`",
        ),
        (
            format!(
                "{MINIMAL}\n[drone]\naltitude_m = -3.0\nspeed_mps = 1.0\nwaypoints_xy_m = [[1.0, 1.0], [2.0, 2.0]]\n"
            ),
            "drone.altitude_m",
            "must be positive",
        ),
        (
            with_solid(
                "type = \"stairs\"\nfootprint = { x_m = [1.0, 2.0], y_m = [1.0, 3.0] }\nrise = \"-x\"\nsteps = 0\nheight_m = 0.5\ntexture = 1.0",
            ),
            "solids[0].steps",
            "at least 1",
        ),
    ];
    for (text, path, needle) in cases {
        let (origin, got_path, message) = invalid(&text);
        assert_eq!(origin, "scenarios/x.toml");
        assert_eq!(got_path, path, "message: {message}");
        assert!(
            message.contains(needle),
            "{got_path}: {message} lacks {needle:?}"
        );
    }
}

#[test]
fn parse_errors_name_the_field_path() {
    let cases: Vec<(String, &str, &str)> = vec![
        (
            with_solid(
                "type = \"box\"\ncenter_xy_m = [2.0, 2.0]\nsize_m = [1.0, \"a\", 1.0]\ntexture = 1.0",
            ),
            "solids[0].size_m[1]",
            "invalid type",
        ),
        (
            with_solid("type = \"pyramid\"\ntexture = 1.0"),
            "solids[0].type",
            "unknown variant",
        ),
        (
            with_solid("type = \"box\"\ncolour = 3\ntexture = 1.0"),
            "solids[0].colour",
            "unknown field `colour`",
        ),
        (
            MINIMAL.replace("[walker]", "[walker]\nspeed = 1.0"),
            "walker.speed",
            "unknown field `speed`",
        ),
        (
            MINIMAL.replace("goal_xy_m = [9.0, 4.0]", ""),
            "walker",
            "missing field `goal_xy_m`",
        ),
        ("name = \"t\"\n[area\n".to_owned(), "line 2", ""),
    ];
    for (text, path, needle) in cases {
        let (origin, got_path, message) = invalid(&text);
        assert_eq!(origin, "scenarios/x.toml");
        assert_eq!(got_path, path, "message: {message}");
        assert!(
            message.contains(needle),
            "{got_path}: {message} lacks {needle:?}"
        );
    }
}

#[test]
fn display_reads_file_field_problem() {
    let text = with_solid(
        "type = \"cylinder\"\ncenter_xy_m = [2.0, 2.0]\nradius_m = 0.5\nheight_m = -2.0\ntexture = 1.0",
    );
    let e = Scenario::from_toml_str(&text, "scenarios/x.toml").unwrap_err();
    assert_eq!(
        e.to_string(),
        "scenarios/x.toml: solids[0].height_m: must be positive, got -2"
    );
}

#[test]
fn the_documented_example_parses() {
    let doc = include_str!("../SCENARIO.md");
    let start = doc.find("```toml\n").expect("a toml example") + "```toml\n".len();
    let end = start + doc[start..].find("```").expect("closed example");
    let s = Scenario::from_toml_str(&doc[start..end], "SCENARIO.md").unwrap();
    assert_eq!(s.name, "ramp_demo");
    assert!(matches!(s.events[0].action, EventAction::Remove(ref id) if id == "ramp"));
    let w = sim::World::new(&s).unwrap();
    assert!((w.height_at(3.0, 2.0) - 0.15).abs() < 1e-9, "ramp middle");
}
