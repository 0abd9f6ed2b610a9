//! Whole missions in one process (three Zenoh sessions over loopback TCP), graded
//! against the simulator's ground truth.

use tandem::{MissionOptions, run_in_process};
use walker_agent::{MissionReport, Mode, PlannerKind};

async fn mission(scenario: &str, seed: u64, mode: Mode) -> MissionReport {
    let opts = MissionOptions {
        scenario: scenario.into(),
        seed,
        mode,
        ..Default::default()
    };
    run_in_process(&opts).await.expect("mission runs")
}

fn assert_succeeded(report: &MissionReport) {
    let summary = serde_json::to_string_pretty(report).unwrap_or_default();
    assert!(report.success, "mission failed:\n{summary}");
    assert_eq!(report.falls, 0);
    assert_eq!(report.collisions, 0);
    assert!(report.walker.final_distance_to_goal_m <= 0.3);
    let optimal = report
        .walker
        .optimal_length_m
        .expect("ground truth has a feasible path");
    assert!(
        report.walker.path_length_m >= optimal * 0.97,
        "walked shorter than the optimum: {summary}"
    );
    assert!(report.walker.min_clearance_m > 0.0);
}

fn kinds(report: &MissionReport) -> Vec<&str> {
    report.events.iter().map(|e| e.kind.as_str()).collect()
}

macro_rules! scaffold {
    ($name:ident, $seed:expr, $mode:expr) => {
        #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
        async fn $name() {
            let report = mission("scaffold", $seed, $mode).await;
            assert_succeeded(&report);
            let kinds = kinds(&report);
            assert!(kinds.contains(&"obstacle_added"), "{kinds:?}");
            assert!(kinds.contains(&"obstacle_first_seen"), "{kinds:?}");
            assert!(
                report.map.coverage > 0.5,
                "coverage {}",
                report.map.coverage
            );
            assert!(
                report.map.elevation_rmse_m < 0.15,
                "rmse {}",
                report.map.elevation_rmse_m
            );
        }
    };
}

scaffold!(scaffold_concurrent_seed_1, 1, Mode::Concurrent);
scaffold!(scaffold_concurrent_seed_2, 2, Mode::Concurrent);
scaffold!(scaffold_concurrent_seed_3, 3, Mode::Concurrent);
scaffold!(scaffold_concurrent_seed_4, 4, Mode::Concurrent);
scaffold!(scaffold_concurrent_seed_5, 5, Mode::Concurrent);
scaffold!(scaffold_sequential_seed_1, 1, Mode::Sequential);
scaffold!(scaffold_sequential_seed_2, 2, Mode::Sequential);
scaffold!(scaffold_sequential_seed_3, 3, Mode::Sequential);
scaffold!(scaffold_sequential_seed_4, 4, Mode::Sequential);
scaffold!(scaffold_sequential_seed_5, 5, Mode::Sequential);

macro_rules! rubble {
    ($name:ident, $seed:expr) => {
        #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
        async fn $name() {
            assert_succeeded(&mission("rubble", $seed, Mode::Concurrent).await);
        }
    };
}

rubble!(rubble_seed_1, 1);
rubble!(rubble_seed_2, 2);
rubble!(rubble_seed_3, 3);

/// Control: without its laser the walker never sees the obstacle put down on its route.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_the_walker_laser_the_added_obstacle_is_hit() {
    let opts = MissionOptions {
        walker_laser: false,
        mode: Mode::Sequential,
        ..Default::default()
    };
    let report = run_in_process(&opts).await.expect("mission runs");
    assert!(!report.success);
    assert!(
        report.collisions > 0,
        "{}",
        serde_json::to_string_pretty(&report).unwrap_or_default()
    );
    assert!(!kinds(&report).contains(&"obstacle_first_seen"));
}

/// Control: a planner that ignores the map walks off the deck.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_straight_line_across_the_scaffold_falls() {
    let opts = MissionOptions {
        planner: PlannerKind::StraightLine,
        ..Default::default()
    };
    let report = run_in_process(&opts).await.expect("mission runs");
    assert!(!report.success);
    assert!(report.falls + report.collisions > 0);
}

/// A peer spraying garbage on every Tandem key changes nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_every_key_leaves_the_mission_unaffected() {
    let opts = MissionOptions {
        garbage: true,
        seed: 2,
        ..Default::default()
    };
    assert_succeeded(&run_in_process(&opts).await.expect("mission runs"));
}
