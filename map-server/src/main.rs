//! `map-server`: the team's map hub. Parses flags and runs [`map_server::run`].

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use link::cli::TeamArgs;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Tandem map-server: fuses the team's terrain data and serves map batches"
)]
struct Args {
    #[command(flatten)]
    team: TeamArgs,
    /// Scenario name (`scaffold`, `rubble`) or file: gives the mission area and resolution.
    #[arg(long, default_value = "scaffold")]
    scenario: String,
    /// Seed of generated scenarios.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Embedded database for published batches (a restart resumes from it).
    #[arg(long)]
    db: Option<PathBuf>,
    /// Drones that must finish their flight before the map counts as complete.
    #[arg(long, default_value_t = 1)]
    drones: usize,
    /// Seconds (of the clock) between terrain batches.
    #[arg(long, default_value_t = 1.0)]
    batch_period_s: f64,
}

fn main() -> ExitCode {
    link::cli::init_logging();
    let args = Args::parse();
    let scenario = sim::Scenario::resolve(&args.scenario, args.seed);
    link::cli::exit_status(scenario, |scenario| serve(args, &scenario))
}

#[tokio::main]
async fn serve(args: Args, scenario: &sim::Scenario) -> anyhow::Result<bool> {
    let config = map_server::ServerConfig {
        team: args.team.team_id()?,
        geometry: scenario.map_geometry(),
        batch_period_s: args.batch_period_s,
        drones_expected: args.drones,
        database: args.db,
    };
    let clock = args.team.clock()?;
    let session = link::open_session(&args.team.link_config(link::Mode::Router)).await?;
    let (stop, shutdown) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            let _ = stop.send(true);
        }
    });
    let summary = map_server::run(config, session, clock, shutdown).await?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(true)
}
