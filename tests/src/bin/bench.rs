//! `bench`: times the hot paths against a reference run in the same process and writes
//! every figure by name as JSON (`--out bench.json`). Medians of repeated runs; numbers
//! move with machine load, ratios much less.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion};
use navigation::{PlannerStatus, RrtStar, RrtStarConfig, Termination, TraversabilityCost};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use terrain::{ElevationMap, RangeNoiseModel, RangeScan, TraversabilityMap, TraversabilityParams};

#[derive(Debug, Parser)]
#[command(about = "Tandem hot-path benchmarks, written as JSON")]
struct Args {
    #[arg(long, default_value = "bench.json")]
    out: PathBuf,
    /// Skip the in-process mission (the slowest figure).
    #[arg(long)]
    no_mission: bool,
    /// Skip the RRT* comparison with OMPL (it also runs without OMPL, ours only).
    #[arg(long)]
    no_ompl: bool,
    /// Seeds per map in the OMPL comparison.
    #[arg(long, default_value_t = 5)]
    ompl_seeds: u64,
}

/// Median wall time of `runs` calls, seconds.
fn median_s(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn fusion(figures: &mut BTreeMap<String, f64>, geometry: terrain::GridGeometry) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let points: Vec<[f32; 3]> = (0..200_000)
        .map(|_| {
            [
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(2.5..3.5),
            ]
        })
        .collect();
    let pose = Isometry3::from_parts(
        Translation3::new(4.5, 2.5, 3.5),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    );
    let scan = RangeScan {
        map_from_sensor: pose,
        points_in_sensor: &points,
        noise: RangeNoiseModel::stereo_depth(),
        max_height_m: None,
        sensor_tilt_variance_rad2: 0.0,
        sensor_height_variance_m2: 0.0,
    };
    let fast = median_s(9, || {
        ElevationMap::new(geometry).fuse_scan(&scan);
    });
    let reference = median_s(3, || {
        terrain::reference::fuse_scan_reference(&mut ElevationMap::new(geometry), &scan);
    });
    figures.insert("fusion_points_per_s".into(), points.len() as f64 / fast);
    figures.insert(
        "fusion_reference_points_per_s".into(),
        points.len() as f64 / reference,
    );
    figures.insert("fusion_speedup_vs_reference".into(), reference / fast);
}

fn traversability(
    figures: &mut BTreeMap<String, f64>,
    elevation: &ElevationMap,
) -> TraversabilityMap {
    let params = TraversabilityParams::default();
    let full = median_s(21, || {
        TraversabilityMap::compute(elevation, &params);
    });
    let reference = median_s(3, || {
        terrain::reference::traversability_reference(elevation, &params);
    });
    let mut map = TraversabilityMap::compute(elevation, &params);
    let g = elevation.geometry();
    let patch = g.rect_covering(Point2::new(4.0, 4.0), Point2::new(4.5, 4.5));
    let incremental = median_s(101, || map.update(elevation, patch));
    figures.insert("traversability_full_ms".into(), full * 1e3);
    figures.insert("traversability_reference_ms".into(), reference * 1e3);
    figures.insert(
        "traversability_speedup_vs_reference".into(),
        reference / full,
    );
    figures.insert(
        "traversability_incremental_0_5m_patch_us".into(),
        incremental * 1e6,
    );
    map
}

fn planning(
    figures: &mut BTreeMap<String, f64>,
    traversability: &TraversabilityMap,
) -> anyhow::Result<()> {
    let params = navigation::TraversabilityParams {
        footprint_radius_m: 0.28,
        ..Default::default()
    };
    let cost = TraversabilityCost::new(&traversability.traversability, params)?;
    let (start, goal) = (Point2::new(1.0, 4.0), Point2::new(7.5, 0.8));
    let t = Instant::now();
    let optimum = navigation::grid_optimal_path(&cost, &cost, cost.geometry(), start, goal)
        .context("grid optimum on scaffold")?;
    figures.insert("grid_optimum_ms".into(), t.elapsed().as_secs_f64() * 1e3);
    let (mut first, mut within) = (Vec::new(), Vec::new());
    for seed in 1..=11 {
        let planner = RrtStar::new(
            &cost,
            &cost,
            cost.sampling_bounds(),
            RrtStarConfig {
                seed,
                ..Default::default()
            },
        )?;
        let t = Instant::now();
        let plan = planner.plan(
            start,
            goal,
            &Termination::iterations(200_000).or_first_solution(),
        );
        if plan.status == PlannerStatus::ExactSolution {
            first.push(t.elapsed().as_secs_f64());
        }
        let t = Instant::now();
        let plan = planner.plan(
            start,
            goal,
            &Termination::iterations(200_000).or_cost_within(optimum.cost, 0.05),
        );
        if plan.status == PlannerStatus::ExactSolution && plan.cost.0 <= optimum.cost.0 * 1.05 {
            within.push(t.elapsed().as_secs_f64());
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    figures.insert(
        "rrt_star_first_solution_ms".into(),
        median(&mut first) * 1e3,
    );
    figures.insert(
        "rrt_star_within_5pct_of_grid_optimum_ms".into(),
        median(&mut within) * 1e3,
    );
    Ok(())
}

/// Ground-truth traversability of a bundled world and its walker task.
fn world_traversability(
    name: &str,
    seed: u64,
) -> anyhow::Result<(terrain::Grid<f32>, Point2<f64>, Point2<f64>)> {
    let scenario = sim::Scenario::builtin(name, seed)?;
    let world = sim::World::new(&scenario)?;
    let geometry = scenario.map_geometry();
    let elevation =
        ElevationMap::from_heights(geometry, world.ground_truth_heights(&geometry), 1e-4)?;
    let map = TraversabilityMap::compute(&elevation, &TraversabilityParams::default());
    let ([sx, sy], [gx, gy]) = (scenario.walker.start_xy_m, scenario.walker.goal_xy_m);
    Ok((map.traversability, Point2::new(sx, sy), Point2::new(gx, gy)))
}

/// Our RRT* against OMPL's RRT* and Informed RRT* on the same grids, footprint check and
/// objective (`navigation::ompl_peer`, the figures of `cargo bench --bench ompl`): median
/// time to the first solution and cost at 100 ms per map, and our ratios.
fn rrt_star_vs_ompl(figures: &mut BTreeMap<String, f64>, seeds: u64) -> anyhow::Result<()> {
    use navigation::ompl_peer::{self, CompareOptions, OmplPeer, PeerProblem};
    let dir = std::env::temp_dir().join("tandem-ompl-peer");
    let peer = OmplPeer::build(&dir);
    if let Err(e) = &peer {
        println!("OMPL comparison: ours only ({e})");
    }
    let params = navigation::TraversabilityParams {
        footprint_radius_m: 0.28,
        ..Default::default()
    };
    let options = CompareOptions {
        seeds: (0..seeds).collect(),
        ..Default::default()
    };
    let (scaffold, s_start, s_goal) = world_traversability("scaffold", 1)?;
    let (rubble, r_start, r_goal) = world_traversability("rubble", 1)?;
    let field = ompl_peer::obstacle_field(10.0, 0.05, 40, 3);
    let maps = [
        ("scaffold", &scaffold, s_start, s_goal),
        ("rubble", &rubble, r_start, r_goal),
        (
            "field",
            &field,
            Point2::new(0.6, 0.6),
            Point2::new(9.4, 9.4),
        ),
    ];
    for (name, grid, start, goal) in maps {
        let problem = PeerProblem {
            traversability: grid,
            params,
            start,
            goal,
            max_step_m: options.rrt.max_step_m,
            goal_bias: options.rrt.goal_bias,
        };
        let comparison = ompl_peer::compare(name, &problem, peer.as_ref(), &dir, &options)?;
        print!("{}", comparison.table());
        for summary in comparison.summaries() {
            let key = match summary.planner.as_str() {
                "ours RRT*" => "rrt_star",
                "OMPL RRT*" => "ompl_rrt_star",
                "OMPL InformedRRT*" => "ompl_informed_rrt_star",
                "OMPL RRT* r-nearest" => "ompl_rrt_star_r_nearest",
                "OMPL InformedRRT* r-nearest" => "ompl_informed_rrt_star_r_nearest",
                _ => continue,
            };
            // A median without a solution is +inf, which JSON cannot hold: the solved
            // fraction says it instead.
            let finite = |v: f64| v.is_finite().then_some(v);
            if let Some(ms) = finite(summary.first_solution_ms.median) {
                figures.insert(format!("{key}_{name}_first_solution_ms"), ms);
            }
            if let Some(cost) = finite(summary.budget_cost.median) {
                figures.insert(format!("{key}_{name}_cost_at_100ms"), cost);
            }
            figures.insert(
                format!("{key}_{name}_solved_at_100ms_fraction"),
                summary.budget_cost.count as f64 / summary.budget_cost.of as f64,
            );
        }
        // Ratios only where both medians exist (OMPL's k-nearest planners have no rubble
        // solution at 100 ms).
        let ours = comparison.summary("ours RRT*").context("our row")?;
        let mut ratio = |key: String, ours: f64, theirs: f64| {
            if ours.is_finite() && theirs.is_finite() {
                figures.insert(key, ours / theirs);
            }
        };
        for (label, key) in [
            ("OMPL RRT*", "ompl_rrt_star"),
            ("OMPL RRT* r-nearest", "ompl_rrt_star_r_nearest"),
        ] {
            if let Some(rrt) = comparison.summary(label) {
                ratio(
                    format!("rrt_star_{name}_first_solution_vs_{key}"),
                    ours.first_solution_ms.median,
                    rrt.first_solution_ms.median,
                );
            }
        }
        for (label, key) in [
            ("OMPL InformedRRT*", "ompl_informed_rrt_star"),
            (
                "OMPL InformedRRT* r-nearest",
                "ompl_informed_rrt_star_r_nearest",
            ),
        ] {
            if let Some(informed) = comparison.summary(label) {
                ratio(
                    format!("rrt_star_{name}_cost_at_100ms_vs_{key}"),
                    ours.budget_cost.median,
                    informed.budget_cost.median,
                );
            }
        }
    }
    Ok(())
}

fn ray_casting(
    figures: &mut BTreeMap<String, f64>,
    scenario: &sim::Scenario,
) -> anyhow::Result<()> {
    let world = sim::World::new(scenario)?;
    let plan = scenario
        .drone
        .as_ref()
        .context("scaffold has a flight plan")?;
    let flight = sim::DroneFlight::new(plan, scenario.floor.height_m);
    let camera = sim::DepthCamera::default();
    let rays = f64::from(camera.config.camera.width_px / camera.config.pixel_stride)
        * f64::from(camera.config.camera.height_px / camera.config.pixel_stride);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pose = flight.camera_pose_at(10.0);
    let frame = median_s(21, || {
        camera.capture(&world, &pose, &mut rng);
    });
    let origin = pose.translation.vector.into();
    let dirs: Vec<_> = (0..2000)
        .map(|k| {
            let a = k as f64 * 0.003;
            nalgebra::Vector3::new(a.cos() * 0.5, a.sin() * 0.5, -1.0).normalize()
        })
        .collect();
    let bvh = median_s(11, || {
        for d in &dirs {
            world.cast_ray(&origin, d, 20.0);
        }
    });
    let brute = median_s(5, || {
        for d in &dirs {
            world.cast_ray_brute_force(&origin, d, 20.0);
        }
    });
    figures.insert("depth_frame_rays_per_s".into(), rays / frame);
    figures.insert("ray_cast_rays_per_s".into(), dirs.len() as f64 / bvh);
    figures.insert("ray_cast_speedup_vs_brute_force".into(), brute / bvh);
    Ok(())
}

/// One no-prior localization query (index look-up of every keypoint, RANSAC P3P,
/// refinement) against a 10,000-landmark map, against brute-force descriptor matching.
fn localization(figures: &mut BTreeMap<String, f64>) -> anyhow::Result<()> {
    let problem = vision::synthetic::LocalizationProblem::generate(7, 10_000, 400);
    let localizer = vision::Localizer::new(problem.scene.landmarks.clone());
    let params = vision::LocalizationParams::default();
    let views: Vec<_> = (0..50)
        .map(|i| problem.scene.view(&problem.camera, 100 + i, 400))
        .collect();
    let mut times: Vec<f64> = Vec::new();
    let mut localized = 0;
    for _ in 0..3 {
        for view in &views {
            let t = Instant::now();
            localized += usize::from(
                localizer
                    .localize(&problem.camera, &view.keypoints, &params)
                    .is_ok(),
            );
            times.push(t.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    figures.insert(
        "localization_query_median_ms".into(),
        times[times.len() / 2] * 1e3,
    );
    figures.insert(
        "localization_success_fraction".into(),
        localized as f64 / times.len() as f64,
    );
    let descriptors: Vec<vision::Descriptor> = problem
        .scene
        .landmarks
        .iter()
        .map(|l| l.descriptor)
        .collect();
    let brute = median_s(3, || {
        for k in &views[0].keypoints {
            std::hint::black_box(vision::index::brute_force_nearest_two(
                &descriptors,
                &k.descriptor,
                params.max_hamming,
            ));
        }
    });
    figures.insert("localization_brute_force_matching_ms".into(), brute * 1e3);
    Ok(())
}

/// The map-server's bundle adjuster on KITTI 00 (BAL): time to 0.33 px, one thread, on
/// the file as given; then from a hard start (seed 2 of rotations up to 1°, centres and
/// points up to 0.5 m, 18.7 px) against Ceres' `bundle_adjuster` on the identical file in
/// this run, on 1 and 2 threads: time to Ceres' single-thread final cost (100 iterations)
/// within 0.1 % and time to 0.33 px, each the faster of two runs, and ours over Ceres'.
fn bundle_adjustment(figures: &mut BTreeMap<String, f64>) -> anyhow::Result<()> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ba/kitti00_left_bal.txt");
    let mut bal =
        bundle::bal::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut problem = bal.to_problem()?;
    let options = bundle::SolverOptions {
        stop_at_rms_px: Some(0.33),
        ..Default::default()
    };
    let summary = problem.solve(&options);
    figures.insert("ba_kitti_initial_rms_px".into(), summary.initial_rms_px);
    figures.insert("ba_kitti_final_rms_px".into(), summary.final_rms_px);
    figures.insert("ba_kitti_seconds_to_0_33_px".into(), summary.seconds);

    bal.perturb_bounded(&bundle::bal::BoundedPerturbation {
        max_rotation_deg: 1.0,
        max_translation_m: 0.5,
        max_point_m: 0.5,
        seed: 2,
    });
    let hard_path = std::env::temp_dir().join("tandem-bench-kitti00-seed2.bal");
    bal.write(&hard_path)?;
    let bal = bundle::bal::read(&hard_path)?;
    let ours = |threads: usize, stop_at_cost: Option<f64>, stop_at_rms_px: Option<f64>| {
        let options = bundle::SolverOptions {
            function_tolerance: 1e-16,
            gradient_tolerance: 1e-16,
            stop_at_cost,
            stop_at_rms_px,
            threads,
            ..Default::default()
        };
        bal.to_problem().map(|mut p| p.solve(&options))
    };
    figures.insert(
        "ba_kitti_hard_initial_rms_px".into(),
        bal.to_problem()?.rms_px(),
    );
    let ceres = match bundle::ceres::find_or_build() {
        Ok(binary) => binary,
        Err(e) => {
            println!("ba: {e}; no Ceres figures");
            return Ok(());
        }
    };
    let reference = bundle::ceres::run(&ceres, &hard_path, 1, 100)?;
    let target_cost = reference.final_cost * 1.001;
    let pixel_cost = 0.5 * 0.33 * 0.33 * bal.observations.len() as f64;
    figures.insert(
        "ba_kitti_hard_ceres_final_cost".into(),
        reference.final_cost,
    );
    for threads in [1, 2] {
        let suffix = if threads == 1 { "" } else { "_2_threads" };
        let mut runs = vec![bundle::ceres::run(&ceres, &hard_path, threads, 100)?];
        if threads == 1 {
            runs.push(reference.clone());
        }
        let ceres_to = |cost: f64| {
            runs.iter()
                .filter_map(|r| r.first_at_most(cost).map(|(_, s)| s))
                .reduce(f64::min)
        };
        let ours_to = |cost: Option<f64>, px: Option<f64>| -> anyhow::Result<Option<f64>> {
            let mut best: Option<f64> = None;
            for _ in 0..2 {
                let s = ours(threads, cost, px)?;
                let reached = matches!(
                    s.termination,
                    bundle::Termination::TargetCost | bundle::Termination::TargetRms
                );
                if reached {
                    best = Some(best.map_or(s.seconds, |b| b.min(s.seconds)));
                }
            }
            Ok(best)
        };
        let pairs = [
            (
                "to_ceres_cost",
                ours_to(Some(target_cost), None)?,
                ceres_to(target_cost),
            ),
            (
                "to_0_33_px",
                ours_to(None, Some(0.33))?,
                ceres_to(pixel_cost),
            ),
        ];
        for (what, ours_s, ceres_s) in pairs {
            if let Some(o) = ours_s {
                figures.insert(format!("ba_kitti_hard_ours_s_{what}{suffix}"), o);
            }
            if let Some(c) = ceres_s {
                figures.insert(format!("ba_kitti_hard_ceres_s_{what}{suffix}"), c);
            }
            if let (Some(o), Some(c)) = (ours_s, ceres_s) {
                figures.insert(
                    format!("ba_kitti_hard_ours_over_ceres_{what}{suffix}"),
                    o / c,
                );
            }
        }
    }
    Ok(())
}

/// One EKF step: an IMU sample and a four-foot kinematics update.
fn ekf_step(figures: &mut BTreeMap<String, f64>) {
    use estimation::synthetic::{SyntheticConfig, generate};
    let run = generate(&SyntheticConfig {
        duration_s: 5.0,
        duty: 1.0,
        ..SyntheticConfig::default()
    });
    let t = &run.truth[0];
    let start = estimation::NominalState {
        position: t.imu_position,
        velocity: t.imu_velocity,
        orientation: t.imu_orientation,
        accel_bias: nalgebra::Vector3::zeros(),
        gyro_bias: nalgebra::Vector3::zeros(),
        footholds: [nalgebra::Vector3::zeros(); 4],
    };
    let params = estimation::EkfParams {
        body_from_imu: run.config.body_from_imu,
        ..Default::default()
    };
    let steps = run.imu.len().min(run.kinematics.len());
    let seconds = median_s(5, || {
        let mut ekf = estimation::LeggedEkf::new(params.clone(), start, Default::default(), 0.0);
        for k in 1..steps {
            let _ = ekf.add_imu(&run.imu[k]);
            let _ = std::hint::black_box(ekf.update_kinematics(&run.kinematics[k]));
        }
    });
    figures.insert("ekf_step_us".into(), seconds * 1e6 / (steps - 1) as f64);
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let scenario = sim::Scenario::builtin("scaffold", 1)?;
    let world = sim::World::new(&scenario)?;
    let geometry = scenario.map_geometry();
    let elevation =
        ElevationMap::from_heights(geometry, world.ground_truth_heights(&geometry), 1e-4)?;
    let mut figures = BTreeMap::new();
    fusion(&mut figures, geometry);
    let traversability = traversability(&mut figures, &elevation);
    planning(&mut figures, &traversability)?;
    if !args.no_ompl {
        rrt_star_vs_ompl(&mut figures, args.ompl_seeds)?;
    }
    ray_casting(&mut figures, &scenario)?;
    localization(&mut figures)?;
    bundle_adjustment(&mut figures)?;
    ekf_step(&mut figures);
    if !args.no_mission {
        let opts = tandem::MissionOptions {
            rate: 1000.0,
            ..Default::default()
        };
        let report = tandem::run_in_process(&opts).await?;
        figures.insert(
            "mission_real_time_factor".into(),
            report.sim_time_s / report.wall_time_s,
        );
        figures.insert(
            "mission_success".into(),
            f64::from(u8::from(report.success)),
        );
    }
    let json = serde_json::to_string_pretty(&figures)?;
    std::fs::write(&args.out, &json).with_context(|| format!("writing {}", args.out.display()))?;
    println!("{json}");
    Ok(())
}
