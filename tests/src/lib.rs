//! Runs a whole Tandem team on one machine: the map-server, a drone and a walker, each
//! with its own Zenoh session, connected over TCP on loopback, either as tasks of this
//! process or as three separate programs.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use link::{Clock, LinkConfig};
use protocol::{RobotId, TeamId};
pub mod faults;
pub mod matrix;
pub mod netns;
pub mod proxy;

use walker_agent::{MissionReport, Mode, PlannerKind, PoseSource, StreamSummary, WalkerConfig};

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
    pub poses: PoseSource,
    /// The walker fuses map poses after its first localization.
    pub localization: bool,
    /// The map-server serves the pruned landmark map.
    pub prune: bool,
    /// The walker sends keyframes of its own once localized.
    pub walker_keyframes: bool,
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
            poses: PoseSource::GroundTruth,
            localization: true,
            prune: true,
            walker_keyframes: true,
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
        poses: opts.poses,
        ..Default::default()
    };
    walker.navigator.planner = opts.planner;
    walker.estimator.localization_enabled = opts.localization;
    walker.estimator.keyframes = opts
        .walker_keyframes
        .then(vision::keyframes::KeyframePolicy::ground);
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
    let drone_session = link::TeamSession::open(
        &LinkConfig::client(endpoint.clone()),
        Duration::from_secs(60),
    )
    .await
    .context("drone session")?;
    let walker_session = link::TeamSession::open(
        &LinkConfig::client(endpoint.clone()),
        Duration::from_secs(60),
    )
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
        backend: map_server::landmarks::BackendConfig {
            prune: opts
                .prune
                .then(|| map_server::landmarks::BackendConfig::default().prune)
                .flatten(),
            ..Default::default()
        },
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
            poses: opts.poses,
            ..Default::default()
        },
        pace_bytes_per_sec: None,
        outbox: None,
        wait_limit: Duration::from_secs(60),
        mission_epoch_ms: clock.epoch_unix_ms(),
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
        outbox: None,
        wait_limit: Duration::from_secs(300),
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
    let network = team_streams(&drone, &server);
    let mapping = grade_mapping(&server.mapping, &drone.keyframe_truth);
    Ok(walker_agent::finish(
        &run,
        &scenario,
        network,
        Some(mapping),
        opts.out.as_deref(),
    )?)
}

/// The drone's and the server's streams, for the report (the walker adds its own).
pub fn team_streams(
    drone: &drone_agent::DroneSummary,
    server: &map_server::ServerSummary,
) -> Vec<(String, StreamSummary)> {
    let mut depth = StreamSummary::of(&drone.depth);
    depth.thinned = drone.frames_thinned;
    depth.given_up += drone.handover_failures;
    vec![
        ("drone/depth".to_string(), depth),
        (
            "drone/keyframes".to_string(),
            StreamSummary::of(&drone.keyframes_stream),
        ),
        (
            "server/map_batch".to_string(),
            StreamSummary {
                messages: server.batches_published,
                bytes: server.batch_bytes,
                ..StreamSummary::default()
            },
        ),
    ]
}

/// One of a team's programs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Server,
    Drone,
    Walker,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Server, Role::Drone, Role::Walker];

    /// The program's file name in the target directory.
    pub fn binary(self) -> &'static str {
        match self {
            Role::Server => "map-server",
            Role::Drone => "drone-agent",
            Role::Walker => "walker-agent",
        }
    }

    /// A short name (`server`, `drone`, `walker`), e.g. for log prefixes and namespaces.
    pub fn name(self) -> &'static str {
        match self {
            Role::Server => "server",
            Role::Drone => "drone",
            Role::Walker => "walker",
        }
    }
}

/// The flags of `role` for the mission `opts` on simulated time starting at
/// `epoch_unix_s`: the server listens on `endpoint`, the robots connect to it.
pub fn program_args(
    role: Role,
    opts: &MissionOptions,
    epoch_unix_s: f64,
    endpoint: &str,
) -> Vec<String> {
    let mut args: Vec<String> = [
        "--team",
        "mission",
        "--rate",
        &opts.rate.to_string(),
        "--epoch-unix-s",
        &epoch_unix_s.to_string(),
        "--scenario",
        &opts.scenario,
        "--seed",
        &opts.seed.to_string(),
        if role == Role::Server {
            "--listen"
        } else {
            "--connect"
        },
        endpoint,
    ]
    .map(String::from)
    .into();
    if role == Role::Drone {
        args.extend(["--poses", opts.poses.as_str()].map(String::from));
    }
    if role == Role::Server && !opts.prune {
        args.extend(["--prune", "off"].map(String::from));
    }
    if role == Role::Walker {
        let planner = match opts.planner {
            PlannerKind::RrtStar => "rrt-star",
            PlannerKind::StraightLine => "straight-line",
        };
        let on_off = |on: bool| if on { "on" } else { "off" };
        args.extend(
            [
                "--mode",
                opts.mode.as_str(),
                "--walker-laser",
                on_off(opts.walker_laser),
                "--planner",
                planner,
                "--poses",
                opts.poses.as_str(),
                "--localization",
                on_off(opts.localization),
                "--keyframes",
                on_off(opts.walker_keyframes),
            ]
            .map(String::from),
        );
        if let Some(out) = &opts.out {
            args.push("--out".into());
            args.push(out.display().to_string());
        }
    }
    args
}

/// Now as UNIX seconds, the epoch of a team's shared simulated time.
pub fn unix_now_s() -> anyhow::Result<f64> {
    Ok(SystemTime::now().duration_since(UNIX_EPOCH)?.as_secs_f64())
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
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let epoch = unix_now_s()?;
    let start = |role: Role| {
        Command::new(bin_dir.join(role.binary()))
            .args(program_args(role, opts, epoch, &endpoint))
            .spawn()
            .with_context(|| format!("starting {}", role.binary()))
    };
    let mut team = TeamProcesses {
        server: start(Role::Server)?,
        drone: start(Role::Drone)?,
        walker: start(Role::Walker)?,
    };
    let status = team.walker.wait().context("waiting for walker-agent")?;
    for child in [&mut team.drone, &mut team.server] {
        let _ = child.kill();
        let _ = child.wait();
    }
    Ok(status)
}

/// A program started by a test: its stderr is echoed line by line with a prefix (so a
/// failing test shows every program's log) and kept for [`Program::wait_for_log`]; its
/// stdout (the summary JSON the programs print) is kept. Killed when dropped.
pub struct Program {
    name: String,
    child: Child,
    /// Each stderr line with when it arrived.
    log: Arc<Mutex<Vec<(Instant, String)>>>,
    stdout: Arc<Mutex<String>>,
    pumps: Vec<std::thread::JoinHandle<()>>,
}

impl Program {
    /// Spawns `cmd` with piped output; `name` prefixes its log lines.
    pub fn spawn(name: &str, cmd: &mut Command) -> anyhow::Result<Self> {
        let mut child = cmd
            .env("NO_COLOR", "1")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        let log = Arc::new(Mutex::new(Vec::new()));
        let stdout = Arc::new(Mutex::new(String::new()));
        let mut pumps = Vec::new();
        if let Some(err) = child.stderr.take() {
            let (log, prefix) = (log.clone(), name.to_owned());
            pumps.push(std::thread::spawn(move || {
                for line in BufReader::new(err).lines().map_while(Result::ok) {
                    eprintln!("[{prefix}] {line}");
                    lock(&log).push((Instant::now(), line));
                }
            }));
        }
        if let Some(out) = child.stdout.take() {
            let stdout = stdout.clone();
            pumps.push(std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
                    let mut text = lock(&stdout);
                    text.push_str(&line);
                    text.push('\n');
                }
            }));
        }
        Ok(Self {
            name: name.to_owned(),
            child,
            log,
            stdout,
            pumps,
        })
    }

    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Waits until a log line contains `needle`; an error after `timeout` or when the
    /// program exits first.
    pub fn wait_for_log(&mut self, needle: &str, timeout: Duration) -> anyhow::Result<()> {
        let deadline = Instant::now() + timeout;
        loop {
            if lock(&self.log).iter().any(|(_, l)| l.contains(needle)) {
                return Ok(());
            }
            if let Some(status) = self.child.try_wait()? {
                anyhow::bail!("{} exited ({status}) before logging `{needle}`", self.name);
            }
            if Instant::now() >= deadline {
                anyhow::bail!("{} did not log `{needle}` within {timeout:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Log lines so far that contain `needle`.
    pub fn log_count(&self, needle: &str) -> usize {
        lock(&self.log)
            .iter()
            .filter(|(_, l)| l.contains(needle))
            .count()
    }

    /// When the first line containing any of `needles` arrived at or after `after`.
    pub fn first_log_after(&self, needles: &[&str], after: Instant) -> Option<Instant> {
        lock(&self.log)
            .iter()
            .find(|(t, l)| *t >= after && needles.iter().any(|n| l.contains(n)))
            .map(|(t, _)| *t)
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Waits for the program to exit; an error (and the program killed) after `timeout`.
    pub fn wait_timeout(&mut self, timeout: Duration) -> anyhow::Result<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait()? {
                self.join_pumps();
                return Ok(status);
            }
            if Instant::now() >= deadline {
                self.kill();
                anyhow::bail!("{} still running after {timeout:?}: killed", self.name);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGKILL, as a crash would end it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.join_pumps();
    }

    /// SIGINT, the programs' orderly stop (the map-server then prints its summary).
    pub fn interrupt(&self) -> anyhow::Result<()> {
        let status = Command::new("kill")
            .args(["-INT", &self.id().to_string()])
            .status()
            .context("running kill")?;
        anyhow::ensure!(status.success(), "kill -INT {} failed", self.id());
        Ok(())
    }

    fn join_pumps(&mut self) {
        for pump in self.pumps.drain(..) {
            let _ = pump.join();
        }
    }

    /// The last JSON line the program printed on stdout, parsed (after it exited).
    pub fn summary<T: serde::de::DeserializeOwned>(&self) -> anyhow::Result<T> {
        let text = lock(&self.stdout).clone();
        let line = text
            .lines()
            .rev()
            .find(|l| l.trim_start().starts_with('{'))
            .with_context(|| format!("{} printed no summary", self.name))?;
        serde_json::from_str(line).with_context(|| format!("{}'s summary: {line}", self.name))
    }
}

impl Drop for Program {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            self.kill();
        }
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Grades the map-server's landmark back end against the drone's true keyframe poses:
/// absolute trajectory error of the keyframe positions before bundle adjustment (the
/// drone's odometry) and after it. The map frame is the drone's odometry frame, which
/// starts at the drone's true take-off pose, so no alignment is needed.
pub fn grade_mapping(
    server: &map_server::landmarks::MappingSummary,
    truth: &[drone_agent::drone::KeyframeTruth],
) -> walker_agent::report::MappingReport {
    let rms = |pairs: &mut dyn Iterator<Item = ([f64; 3], [f64; 3])>| {
        let (mut sum, mut n) = (0.0, 0usize);
        for (a, b) in pairs {
            sum += (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>();
            n += 1;
        }
        (n > 0).then(|| (sum / n as f64).sqrt())
    };
    let by_index: std::collections::HashMap<u64, &drone_agent::drone::KeyframeTruth> =
        truth.iter().map(|k| (k.index, k)).collect();
    let before = rms(&mut truth
        .iter()
        .map(|k| (k.odom_from_camera_xyz_m, k.world_from_camera_xyz_m)));
    let after = rms(&mut server
        .keyframe_positions
        .iter()
        .filter(|(robot, _, _)| robot == "drone1")
        .filter_map(|(_, index, p)| by_index.get(index).map(|k| (*p, k.world_from_camera_xyz_m))));
    walker_agent::report::MappingReport {
        drone_ate_before_ba_m: before,
        drone_ate_after_ba_m: after,
        landmarks_before_prune: server.landmarks_before_prune,
        landmarks_served: server.landmarks_served,
        ba_final_rms_px: server.ba_final_rms_px,
        merge_inliers: server
            .merge_inliers
            .iter()
            .map(|(_, n)| *n as u64)
            .collect(),
    }
}
