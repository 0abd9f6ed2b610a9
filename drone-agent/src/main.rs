//! `drone-agent`: one drone of the team. Parses flags and runs [`drone_agent::run`].

use std::process::ExitCode;

use clap::Parser;
use link::cli::{OutboxArgs, TeamArgs};

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Tandem drone agent: flies, senses depth and streams it to the map-server"
)]
struct Args {
    #[command(flatten)]
    team: TeamArgs,
    #[command(flatten)]
    outbox: OutboxArgs,
    /// This robot's id (the second level of its keys).
    #[arg(long, default_value = "drone1")]
    robot: String,
    /// Scenario name (`scaffold`, `rubble`) or file.
    #[arg(long, default_value = "scaffold")]
    scenario: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Bulk send budget in bytes per second (when absent the congestion window alone
    /// adapts the rate to the link).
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
        outbox: Some(args.outbox.path(&args.team.team, &args.robot)),
        wait_limit: args.team.wait_limit()?,
        mission_epoch_ms: 0,
    };
    let clock = args.team.clock()?;
    let config = drone_agent::DroneRunConfig {
        mission_epoch_ms: clock.epoch_unix_ms(),
        ..config
    };
    let team = link::TeamSession::open(
        &args.team.link_config(link::Mode::Client),
        args.team.wait_limit()?,
    )
    .await?;
    let (stop, shutdown) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            let _ = stop.send(true);
        }
    });
    let summary = drone_agent::run(config, scenario, team, clock, shutdown).await?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(summary.delivered())
}
