//! `drone-agent`: one drone of the team. Parses flags and runs [`drone_agent::run`].

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use link::cli::TeamArgs;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Tandem drone agent: flies, senses depth and streams it to the map-server"
)]
struct Args {
    #[command(flatten)]
    team: TeamArgs,
    /// This robot's id (the second level of its keys).
    #[arg(long, default_value = "drone1")]
    robot: String,
    /// Scenario name (`scaffold`, `rubble`) or file.
    #[arg(long, default_value = "scaffold")]
    scenario: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Bulk send budget in bytes per second (unlimited when absent).
    #[arg(long)]
    pace_bytes_per_s: Option<f64>,
    /// The drone's pose: its drifting visual-inertial odometry, or the simulator's truth.
    #[arg(long, value_enum, default_value_t = link::cli::PoseSource::GroundTruth)]
    poses: link::cli::PoseSource,
}

fn main() -> ExitCode {
    link::cli::init_logging();
    let args = Args::parse();
    let scenario = sim::Scenario::resolve(&args.scenario, args.seed);
    link::cli::exit_status(scenario, |scenario| fly(args, &scenario))
}

#[tokio::main]
async fn fly(args: Args, scenario: &sim::Scenario) -> anyhow::Result<bool> {
    let config = drone_agent::DroneRunConfig {
        team: args.team.team_id()?,
        robot: protocol::RobotId::new(args.robot.clone())?,
        drone: drone_agent::DroneConfig {
            seed: args.seed,
            poses: args.poses,
            ..Default::default()
        },
        pace_bytes_per_sec: args.pace_bytes_per_s,
        flush_timeout: Duration::from_secs(120),
    };
    let clock = args.team.clock()?;
    let session = link::open_session(&args.team.link_config(link::Mode::Client)).await?;
    let (_stop, shutdown) = tokio::sync::watch::channel(false);
    let summary = drone_agent::run(config, scenario, session, clock, shutdown).await?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(summary.all_acknowledged)
}
