//! `map-server`: the team's map hub. Parses flags and runs [`map_server::run`];
//! `map-server bundle-adjust FILE.bal` runs its bundle adjuster on a BAL file instead.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use link::cli::TeamArgs;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Tandem map-server: fuses the team's terrain data and serves map batches",
    args_conflicts_with_subcommands = true
)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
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
    /// Serve the pruned landmark map (`off`: every landmark, a control).
    #[arg(long, value_enum, default_value_t = link::cli::OnOff::On)]
    prune: link::cli::OnOff,
    /// Seconds (of the clock) between terrain batches.
    #[arg(long, default_value_t = 1.0)]
    batch_period_s: f64,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Adjusts a BAL problem with the map-server's bundle adjuster and prints a JSON
    /// summary (`initial_rms_px`, `final_rms_px`, `iterations`, `seconds`); exit 2 when
    /// the file cannot be read or parsed.
    BundleAdjust {
        /// BAL file (`cameras points observations`, observations, cameras, points).
        file: PathBuf,
        /// Levenberg-Marquardt iterations at most.
        #[arg(long, default_value_t = bundle::SolverOptions::default().max_iterations)]
        max_iterations: usize,
        /// Threads for the Jacobians, the Schur complement and the point iterations.
        #[arg(long, default_value_t = bundle::SolverOptions::default().threads)]
        threads: usize,
    },
}

fn main() -> ExitCode {
    link::cli::init_logging();
    let args = Args::parse();
    if let Some(Command::BundleAdjust {
        file,
        max_iterations,
        threads,
    }) = &args.command
    {
        let options = bundle::SolverOptions {
            max_iterations: *max_iterations,
            threads: *threads,
            ..bundle::SolverOptions::default()
        };
        return bundle_adjust(file, &options);
    }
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
        backend: map_server::landmarks::BackendConfig {
            prune: (args.prune == link::cli::OnOff::On).then(Default::default),
            ..Default::default()
        },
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

fn bundle_adjust(file: &std::path::Path, options: &bundle::SolverOptions) -> ExitCode {
    match bundle::bal::adjust_file(file, options) {
        Ok(summary) => match serde_json::to_string(&summary) {
            Ok(json) => {
                println!("{json}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("map-server bundle-adjust: {e}");
                ExitCode::FAILURE
            }
        },
        Err(e) => {
            eprintln!("map-server bundle-adjust: {e}");
            ExitCode::from(2)
        }
    }
}
