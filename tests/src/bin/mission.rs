//! `mission`: runs a whole team (map-server, drone, walker) on this machine and writes
//! the report. Exit status 0 when the mission succeeded, 1 when it failed, 2 on bad
//! arguments or a bad scenario.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use link::cli::OnOff;
use tandem::{MissionError, MissionOptions};
use walker_agent::{Mode, PlannerKind, PoseSource};

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Run a Tandem mission: map-server, drone and walker over Zenoh on loopback"
)]
struct Args {
    /// Scenario name (`scaffold`, `rubble`) or path to a scenario file.
    #[arg(long, default_value = "scaffold")]
    scenario: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, value_enum, default_value_t = Mode::Concurrent)]
    mode: Mode,
    /// Directory for report.json and the pictures.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// `off` is a control: the obstacle put down mid-mission goes unseen.
    #[arg(long = "walker-laser", value_enum, default_value_t = OnOff::On)]
    walker_laser: OnOff,
    /// `straight-line` is a control that ignores the map.
    #[arg(long, value_enum, default_value_t = PlannerKind::RrtStar)]
    planner: PlannerKind,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 20.0)]
    rate: f64,
    /// Run the three components as separate processes instead of tasks of this one.
    #[arg(long)]
    processes: bool,
    /// The walker's pose: `estimated` (EKF + visual localization, no prior) or the
    /// simulator's `ground-truth`.
    #[arg(long, value_enum, default_value_t = PoseSource::GroundTruth)]
    poses: PoseSource,
    /// `off` is a control: map poses after the first are not fused (IMU and legs alone).
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    localization: OnOff,
    /// `off` is a control: the map-server serves every landmark.
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    prune: OnOff,
    /// `on`: the walker sends keyframes of its own once localized, merged into the
    /// drone's map; `off`: the walker only consumes the map.
    #[arg(long = "walker-keyframes", value_enum, default_value_t = OnOff::On)]
    walker_keyframes: OnOff,
}

fn main() -> ExitCode {
    link::cli::init_logging();
    let args = Args::parse();
    let opts = MissionOptions {
        scenario: args.scenario,
        seed: args.seed,
        mode: args.mode,
        out: Some(args.out.clone()),
        walker_laser: args.walker_laser == OnOff::On,
        planner: args.planner,
        rate: args.rate,
        garbage: false,
        poses: args.poses,
        localization: args.localization == OnOff::On,
        prune: args.prune == OnOff::On,
        walker_keyframes: args.walker_keyframes == OnOff::On,
    };
    if args.processes {
        return run_processes(&opts);
    }
    match run(&opts) {
        Ok(report) => {
            println!(
                "{} in {:.1} s simulated ({:.1} s wall): path {:.2} m, falls {}, collisions {}; report in {}",
                if report.success { "SUCCESS" } else { "FAILED" },
                report.sim_time_s,
                report.wall_time_s,
                report.walker.path_length_m,
                report.falls,
                report.collisions,
                args.out.join("report.json").display()
            );
            if report.success {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(MissionError::Scenario(e)) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
        Err(MissionError::Run(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[tokio::main]
async fn run(opts: &MissionOptions) -> Result<walker_agent::MissionReport, MissionError> {
    tandem::run_in_process(opts).await
}

fn run_processes(opts: &MissionOptions) -> ExitCode {
    if let Err(e) = sim::Scenario::resolve(&opts.scenario, opts.seed) {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    let bin_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(PathBuf::from))
        .unwrap_or_default();
    match tandem::run_as_processes(opts, &bin_dir) {
        Ok(status) => ExitCode::from(status.code().map_or(1, |c| c.clamp(0, 255) as u8)),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
