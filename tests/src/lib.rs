//! Runs a whole Tandem team on one machine: the map-server, a drone and a walker, each
//! with its own Zenoh session, connected over TCP on loopback, either as tasks of this
//! process or as three separate programs.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use link::{Clock, LinkConfig};
use protocol::{RobotId, TeamId};
pub mod faults;

use walker_agent::{MissionReport, Mode, PlannerKind, StreamSummary, WalkerConfig};

/// What to run.
#[derive(Debug, Clone)]
pub struct MissionOptions {
    pub scenario: String,
    pub seed: u64,
    pub mode: Mode,
    pub out: Option<PathBuf>,
    pub walker_laser: bool,
    pub planner: PlannerKind,
    /// Simulated seconds per wall second.
    pub rate: f64,
    /// A fourth session publishes garbage on every Tandem key during the run.
    pub garbage: bool,
}

impl Default for MissionOptions {
    fn default() -> Self {
        Self {
            scenario: "scaffold".into(),
            seed: 1,
            mode: Mode::Concurrent,
            out: None,
            walker_laser: true,
            planner: PlannerKind::RrtStar,
            rate: 20.0,
            garbage: false,
        }
    }
}

/// A mission that could not be run (as opposed to one that ran and failed).
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    #[error("{0}")]
    Scenario(#[from] sim::ScenarioError),
    #[error(transparent)]
    Run(#[from] anyhow::Error),
}

/// A free TCP port on loopback (bound and released; the OS does not hand it out again
/// at once).
pub fn free_port() -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}

fn walker_config(opts: &MissionOptions) -> WalkerConfig {
    let mut walker = WalkerConfig {
        mode: opts.mode,
        seed: opts.seed,
        laser_enabled: opts.walker_laser,
        ..Default::default()
    };
    walker.navigator.planner = opts.planner;
    walker
}

/// Runs the three components as tasks of this process, three sessions over loopback TCP.
pub async fn run_in_process(opts: &MissionOptions) -> Result<MissionReport, MissionError> {
    let scenario = sim::Scenario::resolve(&opts.scenario, opts.seed)?;
    let team = TeamId::new("mission").context("team id")?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let clock = Clock::scaled(SystemTime::now(), opts.rate).context("clock")?;
    let server_session = link::open_session(&LinkConfig::router(endpoint.clone()))
        .await
        .context("server session")?;
    let drone_session = link::open_session(&LinkConfig::client(endpoint.clone()))
        .await
        .context("drone session")?;
    let walker_session = link::open_session(&LinkConfig::client(endpoint.clone()))
        .await
        .context("walker session")?;
    let (stop, shutdown) = tokio::sync::watch::channel(false);
    if opts.garbage {
        let session = link::open_session(&LinkConfig::client(endpoint))
            .await
            .context("garbage session")?;
        tokio::spawn(faults::spray_garbage(
            session,
            team.clone(),
            opts.seed,
            shutdown.clone(),
        ));
    }

    let server_config = map_server::ServerConfig {
        team: team.clone(),
        geometry: scenario.map_geometry(),
        batch_period_s: 1.0,
        drones_expected: 1,
        database: None,
    };
    let server = tokio::spawn(map_server::run(
        server_config,
        server_session,
        clock,
        shutdown.clone(),
    ));
    let drone_config = drone_agent::DroneRunConfig {
        team: team.clone(),
        robot: RobotId::new("drone1").context("robot id")?,
        drone: drone_agent::DroneConfig {
            seed: opts.seed,
            ..Default::default()
        },
        pace_bytes_per_sec: None,
        flush_timeout: Duration::from_secs(60),
    };
    let drone_scenario = scenario.clone();
    let drone_shutdown = shutdown.clone();
    let drone = tokio::spawn(async move {
        drone_agent::run(
            drone_config,
            &drone_scenario,
            drone_session,
            clock,
            drone_shutdown,
        )
        .await
    });
    let walker_config = walker_agent::WalkerRunConfig {
        team,
        robot: RobotId::new("walker1").context("robot id")?,
        walker: walker_config(opts),
        fetch_timeout: Duration::from_secs(5),
    };
    let walker_scenario = scenario.clone();
    let mut walker = tokio::spawn(async move {
        walker_agent::run(
            walker_config,
            &walker_scenario,
            walker_session,
            clock,
            shutdown,
        )
        .await
    });
    let (mut server, mut drone) = (server, drone);
    let mut drone_summary = None;
    // The walker ends the mission; a server or drone that fails first ends it too.
    let run = loop {
        tokio::select! {
            walked = &mut walker => break walked.context("walker task")??,
            served = &mut server => {
                let _ = stop.send(true);
                served.context("server task")??;
                return Err(anyhow::anyhow!("the map-server stopped before the walker finished").into());
            }
            flown = &mut drone, if drone_summary.is_none() => drone_summary = Some(flown.context("drone task")??),
        }
    };
    let _ = stop.send(true);
    let server = server.await.context("server task")??;
    let drone = match drone_summary {
        Some(summary) => summary,
        None => drone.await.context("drone task")??,
    };
    let network = [
        (
            "drone/depth".to_string(),
            StreamSummary {
                messages: drone.messages,
                bytes: drone.bytes,
                resends: drone.resends,
            },
        ),
        (
            "server/terrain_batch".to_string(),
            StreamSummary {
                messages: server.batches_published,
                bytes: 0,
                resends: 0,
            },
        ),
    ];
    Ok(walker_agent::finish(
        &run,
        &scenario,
        network,
        opts.out.as_deref(),
    )?)
}

/// The three programs of a team, started as separate processes.
pub struct TeamProcesses {
    pub server: Child,
    pub drone: Child,
    pub walker: Child,
}

/// Starts `map-server`, `drone-agent` and `walker-agent` from `bin_dir`, sharing one
/// simulated epoch, and waits for the walker; the other two are then stopped.
pub fn run_as_processes(opts: &MissionOptions, bin_dir: &Path) -> anyhow::Result<ExitStatus> {
    let port = free_port()?;
    let epoch = SystemTime::now().duration_since(UNIX_EPOCH)?.as_secs_f64();
    let common = |cmd: &mut Command| {
        cmd.args([
            "--team",
            "mission",
            "--rate",
            &opts.rate.to_string(),
            "--epoch-unix-s",
            &epoch.to_string(),
        ])
        .args([
            "--scenario",
            &opts.scenario,
            "--seed",
            &opts.seed.to_string(),
        ]);
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut server = Command::new(bin_dir.join("map-server"));
    common(&mut server);
    server.args(["--listen", &endpoint]);
    let mut drone = Command::new(bin_dir.join("drone-agent"));
    common(&mut drone);
    drone.args(["--connect", &endpoint]);
    let mut walker = Command::new(bin_dir.join("walker-agent"));
    common(&mut walker);
    walker.args(["--connect", &endpoint, "--mode", opts.mode.as_str()]);
    walker.args([
        "--walker-laser",
        if opts.walker_laser { "on" } else { "off" },
    ]);
    walker.args([
        "--planner",
        match opts.planner {
            PlannerKind::RrtStar => "rrt-star",
            PlannerKind::StraightLine => "straight-line",
        },
    ]);
    if let Some(out) = &opts.out {
        walker.arg("--out").arg(out);
    }
    let mut team = TeamProcesses {
        server: server.spawn().context("starting map-server")?,
        drone: drone.spawn().context("starting drone-agent")?,
        walker: walker.spawn().context("starting walker-agent")?,
    };
    let status = team.walker.wait().context("waiting for walker-agent")?;
    for child in [&mut team.drone, &mut team.server] {
        let _ = child.kill();
        let _ = child.wait();
    }
    Ok(status)
}
