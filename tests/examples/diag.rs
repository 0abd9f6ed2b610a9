use nalgebra::Point2;
use navigation::StateValidityChecker;
fn main() {
    let seed: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let scenario = sim::Scenario::builtin("scaffold", seed).unwrap();
    let robot = protocol::RobotId::new("drone1").unwrap();
    let mut drone = drone_agent::Drone::new(robot, &scenario, drone_agent::DroneConfig { seed, ..Default::default() }).unwrap();
    let mut team = map_server::fusion::TeamTerrain::new(scenario.map_geometry());
    let mut t = 0.0;
    while !drone.flight_done() {
        while let Some(f) = drone.next_frame(t) { team.ingest_depth(&f); }
        t += 0.2;
    }
    let batch = team.cut_batch(t).unwrap();
    let mut local = walker_agent::local_map::LocalTerrain::new(scenario.map_geometry(), terrain::TraversabilityParams::default(), 0.36);
    let g = scenario.map_geometry();
    local.apply_server_cells(&protocol::convert::cell_updates(&g, &batch.cells));
    let config = walker_agent::WalkerConfig::default();
    let body = walker_agent::body::SimulatedWalker::new(&scenario, &config).unwrap();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
    for k in 0..20 {
        let pts = body.scan_laser(k as f64 * 0.1, 0.1, &mut rng);
        let pose = body.map_from_body();
        let scan = terrain::RangeScan { map_from_sensor: pose * body.laser_mount(), points_in_sensor: &pts, noise: terrain::RangeNoiseModel::laser(), max_height_m: Some(pose.translation.z as f32) };
        local.fuse_laser(&scan);
    }
    let params = navigation::TraversabilityParams { footprint_radius_m: 0.28, ..Default::default() };
    let cost = navigation::TraversabilityCost::new(local.planning_layer(), params).unwrap();
    let tm = local.traversability();
    let mut route: Vec<Point2<f64>> = (0..=60).map(|k| Point2::new(1.0 + k as f64 * 0.1, 4.35)).collect();
    route.extend((0..=25).map(|k| Point2::new(6.95, 4.35 - k as f64 * 0.1)));
    route.extend((0..=10).map(|k| Point2::new(6.95 + 0.055 * k as f64, 1.85 - 0.105 * k as f64)));
    let start = Point2::new(1.0, 4.0); let goal = Point2::new(7.5, 0.8);
    println!("theta*: {:?}", navigation::shortest_feasible_path(&cost, start, goal).map(|p| p.length_m));
    for p in route {
        if cost.is_valid(p) { continue; }
        print!("invalid at ({:.2},{:.2}):", p.x, p.y);
        for c in g.cells_in_circle(p, 0.28) {
            let v = local.planning_layer()[c];
            if !(v > 0.05) && v.is_finite() || v.is_nan() {
                let q = g.center_of(c);
                print!(" [{:.2},{:.2} t={:.2} h={:?} s={:.1}deg r={:.3} st={:.3}]", q.x, q.y, v, local.elevation().height(c), tm.slope[c].to_degrees(), tm.roughness[c], tm.step[c]);
            }
        }
        println!();
    }
}
