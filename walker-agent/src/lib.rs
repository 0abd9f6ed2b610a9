//! The walker agent: applies the team's terrain batches, maps with its own laser, reads
//! the map as traversability, plans with RRT*, walks the path and reports how it went.
//!
//! Data path: server batches and laser scans → [`local_map::LocalTerrain`] (elevation +
//! traversability, changed area only) → [`navigator::Navigator`] (RRT*, replanning, 90°
//! trimming) → `navigation::PathFollower` (odometry frame) → the walking base.
//! [`walker::Walker`] is that loop in simulated time with no networking;
//! [`runtime::run`] drives it on a clock over Zenoh; [`finish`] grades the run.

pub mod body;
pub mod config;
pub mod estimator;
pub mod local_map;
pub mod navigator;
pub mod output;
pub mod pose;
pub mod pose_score;
pub mod recorder;
pub mod report;
pub mod runtime;
pub mod scoring;
pub mod walker;

use std::path::Path;

pub use config::{Mode, PoseSource, WalkerConfig};
pub use navigator::PlannerKind;
pub use report::{MissionReport, StreamSummary};
pub use runtime::{WalkerRun, WalkerRunConfig, run};

/// Grades a finished run, adds what the walker's streams carried, and writes the report
/// and pictures to `out` when given. `network` holds other components' streams (the
/// in-process mission knows them; a lone walker-agent does not).
pub fn finish(
    run: &WalkerRun,
    scenario: &sim::Scenario,
    network: impl IntoIterator<Item = (String, StreamSummary)>,
    mapping: Option<report::MappingReport>,
    out: Option<&Path>,
) -> anyhow::Result<MissionReport> {
    let walker = &run.walker;
    let truth = scoring::GroundTruth::of(
        walker.world(),
        scenario.map_geometry(),
        &walker.config().traversability,
    );
    let mut report = walker.report(scenario, &truth, run.wall_time_s);
    report.mapping = mapping;
    report.walker.batches_fetched = run.batches_fetched;
    report.walker.max_loop_lag_s = run.max_loop_lag_s;
    report.walker.max_network_wait_s = run.max_network_wait_s;
    let mut patches = StreamSummary::of(&run.patches);
    patches.given_up += run.handover_failures;
    report
        .network
        .insert("walker/terrain_patch".into(), patches);
    report
        .network
        .insert("walker/keyframes".into(), StreamSummary::of(&run.keyframes));
    report.network.extend(network);
    let given_up: u64 = report.network.values().map(|s| s.given_up).sum();
    if given_up > 0 {
        tracing::error!(given_up, "messages were given up: the run fails");
        report.success = false;
    }
    if let Some(out) = out {
        let drone_trajectory = scenario
            .drone
            .as_ref()
            .map(|plan| sim::DroneFlight::new(plan, scenario.floor.height_m).ground_track(0.5))
            .unwrap_or_default()
            .into_iter()
            .map(|p| [p.x, p.y])
            .collect();
        output::write(out, &report, &walker.artifacts(&truth, drone_trajectory))?;
    }
    Ok(report)
}
