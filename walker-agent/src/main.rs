//! `walker-agent`: one walking robot of the team. Parses flags and runs
//! [`walker_agent::run`]; with `--out` it writes the mission report and pictures and exits
//! with the mission's status (0 success, 1 failure, 2 bad arguments or scenario).
//! `walker-agent replay-legged DIR` instead replays a recorded quadruped log through the
//! walker's EKF and prints the summary as JSON (0 on success, 2 on unreadable input).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use link::cli::{OnOff, OutboxArgs, TeamArgs};
use walker_agent::{Mode, PlannerKind, PoseSource, WalkerConfig};

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Tandem walker agent: maps with its laser, plans with RRT* and walks",
    args_conflicts_with_subcommands = true
)]
struct Args {
    /// Without a subcommand the agent runs a mission.
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    team: TeamArgs,
    #[command(flatten)]
    outbox: OutboxArgs,
    #[arg(long, default_value = "walker1")]
    robot: String,
    /// Scenario name (`scaffold`, `rubble`) or file.
    #[arg(long, default_value = "scaffold")]
    scenario: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, value_enum, default_value_t = Mode::Concurrent)]
    mode: Mode,
    /// Where to write report.json and the pictures.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Switch the walker's laser off (a control: the obstacle put down mid-mission is then unseen).
    #[arg(long = "walker-laser", value_enum, default_value_t = OnOff::On)]
    walker_laser: OnOff,
    #[arg(long, value_enum, default_value_t = PlannerKind::RrtStar)]
    planner: PlannerKind,
    /// Where the pose comes from: the onboard estimator or the simulator's truth.
    #[arg(long, value_enum, default_value_t = PoseSource::GroundTruth)]
    poses: PoseSource,
    /// Fuse map poses after the first (off: a control, IMU and legs alone).
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    localization: OnOff,
    /// Send keyframes of its own once localized, for the server to merge into the map.
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    keyframes: OnOff,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Replay `staircase_{imu,contacts}.csv` from DIR through the legged EKF and print
    /// JSON (`final_position_m`, `path_length_m`, ...).
    ReplayLegged { dir: PathBuf },
}

fn main() -> ExitCode {
    link::cli::init_logging();
    let args = Args::parse();
    if let Some(Command::ReplayLegged { dir }) = &args.command {
        return replay_legged(dir);
    }
    let scenario = sim::Scenario::resolve(&args.scenario, args.seed);
    link::cli::exit_status(scenario, |scenario| walk(args, &scenario))
}

fn replay_legged(dir: &std::path::Path) -> ExitCode {
    let printed = estimation::replay_dir(dir)
        .map_err(anyhow::Error::from)
        .and_then(|summary| Ok(serde_json::to_string(&summary)?));
    match printed {
        Ok(json) => {
            println!("{json}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("replay-legged: {e}");
            ExitCode::from(2)
        }
    }
}

#[tokio::main]
async fn walk(args: Args, scenario: &sim::Scenario) -> anyhow::Result<bool> {
    let mut walker = WalkerConfig {
        mode: args.mode,
        seed: args.seed,
        laser_enabled: args.walker_laser == OnOff::On,
        poses: args.poses,
        ..Default::default()
    };
    walker.navigator.planner = args.planner;
    walker.estimator.localization_enabled = args.localization == OnOff::On;
    walker.estimator.keyframes =
        (args.keyframes == OnOff::On).then(vision::keyframes::KeyframePolicy::ground);
    let config = walker_agent::WalkerRunConfig {
        team: args.team.team_id()?,
        robot: protocol::RobotId::new(args.robot.clone())?,
        walker,
        fetch_timeout: Duration::from_secs(5),
        outbox: Some(args.outbox.path(&args.team.team, &args.robot)),
        wait_limit: args.team.wait_limit()?,
    };
    let clock = args.team.clock()?;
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
    let run = walker_agent::run(config, scenario, team, clock, shutdown).await?;
    let report = walker_agent::finish(&run, scenario, [], None, args.out.as_deref())?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(report.success && run.all_acknowledged)
}
