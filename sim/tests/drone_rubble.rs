//! Drone trajectories from plans, and the rubble generator's guarantees.

use nalgebra::{Point2, Vector3};
use sim::scenario::{DronePlan, DroneRoute, Rect};
use sim::{DroneFlight, Scenario, TruthCriteria, TruthMap, World};
use terrain::grid::GridGeometry;

#[test]
fn lawnmower_flies_at_constant_speed_and_altitude() {
    let plan = DronePlan {
        altitude_m: 3.5,
        speed_mps: 1.0,
        yaw_rate_radps: 0.5,
        camera_pitch_rad: 0.0,
        route: DroneRoute::Lawnmower {
            area: Rect {
                x_m: [0.0, 8.0],
                y_m: [0.0, 4.0],
            },
            line_spacing_m: 2.0,
        },
    };
    let flight = DroneFlight::new(&plan, 0.2);
    // Three lines of 8 m, two 2 m connectors, four quarter turns of π/2 at 0.5 rad/s.
    let expected = 3.0 * 8.0 + 2.0 * 2.0 + 4.0 * std::f64::consts::FRAC_PI_2 / 0.5;
    assert!(
        (flight.duration_s() - expected).abs() < 1e-9,
        "{}",
        flight.duration_s()
    );
    let p0 = flight.pose_at(0.0);
    assert!((p0.translation.vector - Vector3::new(0.0, 0.0, 3.7)).norm() < 1e-12);
    let p = flight.pose_at(3.0);
    assert!((p.translation.vector - Vector3::new(3.0, 0.0, 3.7)).norm() < 1e-12);
    let end = flight.pose_at(flight.duration_s() + 5.0);
    assert!((end.translation.vector - Vector3::new(8.0, 4.0, 3.7)).norm() < 1e-9);
    // Speed never exceeds the plan's.
    let dt = 0.05;
    let mut t = 0.0;
    while t < flight.duration_s() {
        let v = (flight.pose_at(t + dt).translation.vector - flight.pose_at(t).translation.vector)
            .norm()
            / dt;
        assert!(v <= 1.0 + 1e-9);
        t += dt;
    }
    let track = flight.ground_track(0.5);
    assert_eq!(track.first().copied(), Some(Point2::new(0.0, 0.0)));
    assert!((track.last().copied().unwrap() - Point2::new(8.0, 4.0)).norm() < 1e-9);
    assert!(track.windows(2).all(|w| (w[1] - w[0]).norm() <= 0.5 + 1e-9));
    let cam = flight.camera_pose_at(1.0) * Vector3::z();
    assert!((cam + Vector3::z()).norm() < 1e-12, "camera looks down");
}

fn truth_for(s: &Scenario, resolution_m: f64) -> TruthMap {
    let w = World::new(s).expect("rubble world");
    let geo = GridGeometry::covering(
        Point2::new(s.area.x_m[0], s.area.y_m[0]),
        Point2::new(s.area.x_m[1], s.area.y_m[1]),
        resolution_m,
    );
    TruthMap::new(&w, &geo, TruthCriteria::default())
}

#[test]
fn rubble_is_connected_for_several_seeds() {
    for seed in [1, 2, 3] {
        let s = Scenario::builtin("rubble", seed).unwrap();
        // Checked on a coarser grid than the generator used.
        let truth = truth_for(&s, 0.05);
        assert!(
            truth.is_connected(
                Point2::from(s.walker.start_xy_m),
                Point2::from(s.walker.goal_xy_m)
            ),
            "seed {seed}"
        );
        // The field is not empty: a good share of cells is hazardous.
        let hazards = truth
            .geometry()
            .bounds()
            .iter()
            .filter(|c| truth.is_hazard(*c))
            .count();
        assert!(
            hazards > truth.geometry().cell_count() / 50,
            "seed {seed}: {hazards} hazard cells"
        );
    }
}

#[test]
fn rubble_is_deterministic_per_seed() {
    let a = Scenario::builtin("rubble", 42).unwrap();
    let b = Scenario::builtin("rubble", 42).unwrap();
    let c = Scenario::builtin("rubble", 43).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.solids, c.solids);
}

#[test]
fn simulator_types_can_be_shared_across_threads() {
    fn shareable<T: Send + Sync + Clone>() {}
    shareable::<World>();
    shareable::<Scenario>();
    shareable::<sim::DepthCamera>();
    shareable::<sim::RotatingLaser>();
    shareable::<sim::WalkingBase>();
    shareable::<DroneFlight>();
    shareable::<TruthMap>();
}

#[test]
fn coincident_waypoints_hover_at_the_first() {
    let plan = DronePlan {
        altitude_m: 2.0,
        speed_mps: 1.0,
        yaw_rate_radps: 0.5,
        camera_pitch_rad: 0.0,
        route: DroneRoute::Waypoints(vec![[3.0, 1.0], [3.0, 1.0]]),
    };
    let flight = DroneFlight::new(&plan, 0.0);
    assert_eq!(flight.duration_s(), 0.0);
    assert!((flight.pose_at(1.0).translation.vector - Vector3::new(3.0, 1.0, 2.0)).norm() < 1e-12);
}
