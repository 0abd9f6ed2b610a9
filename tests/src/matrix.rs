//! The fault matrix: one scaffold mission per row, the map-server, drone-agent and
//! walker-agent each in its own network namespace ([`NetLab`]), with a fault injected
//! from outside: random loss and partitions with nftables, a bandwidth limit with tbf,
//! added latency through [`crate::proxy`] (the kernel here has no netem), and SIGKILLs.
//!
//! Every row is judged the same way: the mission succeeded, each robot's every stream
//! input is in the server's database exactly once (the sequence numbers a robot's
//! outbox ever gave equal, as a set, those the database accepted), no robot gave anything
//! up, and no outbox still holds anything (a row whose drone is stopped once the walker
//! is done: everything undelivered still in the drone's outbox). Each row reports the
//! time from the fault's end (heal, restart) until the team had caught up: the first
//! "stream caught up" or batch catch-up a robot logged after it.
//!
//! `cargo run --release --bin faults -- --out faults.json` runs the rows as a table; the
//! `faults` test binary runs one test per row. Both need root.

use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use anyhow::Context;
use map_server::store::BatchStore;
use protocol::{RobotId, Seq, StreamKind};
use serde::Serialize;

use crate::netns::NetLab;
use crate::{MissionOptions, Program, Role, program_args, unix_now_s};
use walker_agent::{MissionReport, Mode};

/// The server's port in the lab.
const SERVER_PORT: u16 = 7447;
/// The proxy's port inside the walker's namespace (latency row).
const PROXY_PORT: u16 = 7448;
/// Longest a walker may take, in wall seconds, before the row gives up on it.
const WALKER_TIMEOUT: Duration = Duration::from_secs(420);
/// After the walker: the drone's flight and its last acknowledgements.
const DRONE_TIMEOUT: Duration = Duration::from_secs(300);
/// The wait limit the programs get (their own default is 300 s).
const WAIT_LIMIT_S: &str = "240";

/// One row of the matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Row {
    /// 30 % random loss both ways on every robot link for the whole mission.
    Loss30,
    /// 50 % loss on the walker's link for 30 s mid-walk.
    WalkerLoss50For30s,
    /// The drone cut off for 60 s during its flight.
    DronePartition60s,
    /// The walker cut off for 60 s mid-walk.
    WalkerPartition60s,
    /// The drone's link limited to 1 Mbit/s (tbf), no pacing flag.
    Drone1Mbit,
    /// The map-server killed (SIGKILL) and restarted on its database three times.
    ServerKilled3x,
    /// The drone-agent killed mid-flight and started again on its outbox.
    DroneRestart,
    /// The walker-agent killed mid-walk and started again on its outbox.
    WalkerRestart,
    /// 200 ms ± 100 ms added to the walker's link, both ways.
    WalkerLatency200ms,
    /// The drone's link limited to 256 kbit/s (tbf): a map that stays thin for long.
    /// Not a row of the matrix; the safety test runs it over several seeds.
    Drone256kbit,
}

impl Row {
    pub const ALL: [Row; 9] = [
        Row::Loss30,
        Row::WalkerLoss50For30s,
        Row::DronePartition60s,
        Row::WalkerPartition60s,
        Row::Drone1Mbit,
        Row::ServerKilled3x,
        Row::DroneRestart,
        Row::WalkerRestart,
        Row::WalkerLatency200ms,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Row::Loss30 => "loss_30",
            Row::WalkerLoss50For30s => "walker_loss_50_for_30s",
            Row::DronePartition60s => "drone_partition_60s",
            Row::WalkerPartition60s => "walker_partition_60s",
            Row::Drone1Mbit => "drone_1mbit",
            Row::ServerKilled3x => "server_killed_3x",
            Row::DroneRestart => "drone_restart",
            Row::WalkerRestart => "walker_restart",
            Row::WalkerLatency200ms => "walker_latency_200ms",
            Row::Drone256kbit => "drone_256kbit",
        }
    }
}

/// What the matrix runs on.
#[derive(Debug, Clone)]
pub struct MatrixConfig {
    /// Where `map-server`, `drone-agent`, `walker-agent` and `fault-proxy` are.
    pub bins: PathBuf,
    pub seed: u64,
    /// Simulated seconds per wall second (low, so a loaded machine changes nothing).
    pub rate: f64,
}

/// Inputs of one robot stream: how many its outbox ever numbered and what the database
/// holds of them.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct StreamAccount {
    pub stream: String,
    pub sent: u64,
    pub in_database: u64,
    /// The database holds exactly the seqs the robot gave, each once.
    pub exactly_once: bool,
    /// Still in the robot's outbox at the end.
    pub left_in_outbox: u64,
    /// Every seq the robot gave is in the database or still in its outbox, and the
    /// database holds nothing else: what a mission cut short must still show.
    pub nothing_lost: bool,
}

impl StreamAccount {
    /// The stream's verdict: in the database exactly once with nothing left in the
    /// outbox, or, for a robot stopped before it could deliver, nothing lost.
    pub fn accounted(&self, stopped_early: bool) -> bool {
        if stopped_early {
            self.nothing_lost
        } else {
            self.exactly_once && self.left_in_outbox == 0
        }
    }
}

/// One row's figures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RowResult {
    pub row: String,
    /// The drone was stopped once the walker was done (its link cannot carry a flight in
    /// a test's time): what it had not delivered must still be in its outbox.
    pub drone_stopped_early: bool,
    pub success: bool,
    pub walker_exit: Option<i32>,
    pub drone_exit: Option<i32>,
    pub outcome: String,
    pub falls: u32,
    pub collisions: u32,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub path_length_m: f64,
    pub streams: Vec<StreamAccount>,
    pub given_up: u64,
    /// From the fault's end (heal or restart) to the first catch-up a robot logged.
    pub heal_to_caught_up_s: Option<f64>,
    pub drone_bytes: u64,
    /// The drone's messages' own bytes, each once (what a link with no resend carries).
    pub drone_payload_bytes: u64,
    pub drone_resends: u64,
    pub drone_frames: u64,
    /// The frames a whole flight has at the camera's 5 Hz.
    pub drone_frames_of_flight: u64,
    pub drone_frames_thinned: u64,
    pub drone_max_frame_lag_s: f64,
    pub walker_max_loop_lag_s: f64,
    /// The longest either robot's loop spent handing data to the network, wall seconds.
    pub max_network_wait_s: f64,
    pub packets_dropped: u64,
    pub session_reopens: usize,
    pub notes: String,
}

impl RowResult {
    /// Every stream's seqs in the database or still in the robot's outbox, none doubled.
    pub fn nothing_lost(&self) -> bool {
        self.streams.iter().all(|s| s.nothing_lost)
    }

    /// The row's verdict: what every row must show (module docs); a drone stopped early
    /// must have lost nothing, its undelivered inputs kept in its outbox.
    pub fn passed(&self) -> bool {
        let exited = self.drone_stopped_early || self.drone_exit == Some(0);
        let accounted = self
            .streams
            .iter()
            .all(|s| s.accounted(self.drone_stopped_early));
        self.success && self.walker_exit == Some(0) && exited && accounted && self.given_up == 0
    }
}

/// The programs of one mission across a lab, with their files.
struct Mission {
    lab: NetLab,
    opts: MissionOptions,
    epoch: f64,
    endpoint: String,
    dir: tempfile::TempDir,
    bins: PathBuf,
}

impl Mission {
    fn new(config: &MatrixConfig) -> anyhow::Result<Self> {
        let lab = NetLab::new(&["server", "drone", "walker"])?;
        let dir = tempfile::tempdir().context("temp dir")?;
        let endpoint = format!("tcp/{}:{SERVER_PORT}", lab.addr("server")?);
        let opts = MissionOptions {
            seed: config.seed,
            mode: Mode::Concurrent,
            rate: config.rate,
            out: Some(dir.path().join("out")),
            ..Default::default()
        };
        Ok(Self {
            lab,
            opts,
            epoch: unix_now_s()?,
            endpoint,
            dir,
            bins: config.bins.clone(),
        })
    }

    fn db(&self) -> PathBuf {
        self.dir.path().join("map.redb")
    }

    fn outbox(&self, robot: &str) -> PathBuf {
        self.dir.path().join(format!("{robot}.outbox.redb"))
    }

    fn start(&self, role: Role, endpoint: &str) -> anyhow::Result<Program> {
        let mut cmd = self
            .lab
            .command(role.name(), &self.bins.join(role.binary()))?;
        cmd.args(program_args(role, &self.opts, self.epoch, endpoint))
            .args(["--wait-limit-s", WAIT_LIMIT_S]);
        match role {
            Role::Server => {
                cmd.arg("--db").arg(self.db());
            }
            Role::Drone => {
                cmd.arg("--outbox").arg(self.outbox("drone1"));
            }
            Role::Walker => {
                cmd.arg("--outbox").arg(self.outbox("walker1"));
            }
        }
        Program::spawn(role.name(), &mut cmd)
    }
}

/// The team's three programs, restartable.
struct Team {
    server: Program,
    drone: Program,
    walker: Program,
    /// Earlier runs of programs that were killed (their logs still count).
    killed: Vec<Program>,
    walker_endpoint: String,
}

impl Team {
    fn start(mission: &Mission, walker_endpoint: String) -> anyhow::Result<Self> {
        Ok(Self {
            server: mission.start(Role::Server, &mission.endpoint)?,
            drone: mission.start(Role::Drone, &mission.endpoint)?,
            walker: mission.start(Role::Walker, &walker_endpoint)?,
            killed: Vec::new(),
            walker_endpoint,
        })
    }

    /// SIGKILLs `role` and starts it again after `down`; returns when it restarted.
    fn crash_and_restart(
        &mut self,
        mission: &Mission,
        role: Role,
        down: Duration,
    ) -> anyhow::Result<Instant> {
        let endpoint = match role {
            Role::Walker => self.walker_endpoint.clone(),
            _ => mission.endpoint.clone(),
        };
        let slot = match role {
            Role::Server => &mut self.server,
            Role::Drone => &mut self.drone,
            Role::Walker => &mut self.walker,
        };
        slot.kill();
        std::thread::sleep(down);
        let fresh = mission.start(role, &endpoint)?;
        self.killed.push(std::mem::replace(slot, fresh));
        Ok(Instant::now())
    }

    fn programs(&self) -> impl Iterator<Item = &Program> {
        [&self.server, &self.drone, &self.walker]
            .into_iter()
            .chain(self.killed.iter())
    }
}

/// Runs one row; `Err` only when the row could not be run at all (no root, a program
/// missing), never for a mission that failed.
pub fn run_row(row: Row, config: &MatrixConfig) -> anyhow::Result<RowResult> {
    let started = Instant::now();
    let mission = Mission::new(config)?;
    let lab = &mission.lab;
    let _proxy = match row {
        Row::WalkerLatency200ms => Some(start_proxy(&mission, config.seed)?),
        _ => None,
    };
    let walker_endpoint = match row {
        Row::WalkerLatency200ms => format!("tcp/127.0.0.1:{PROXY_PORT}"),
        _ => mission.endpoint.clone(),
    };
    match row {
        Row::Loss30 => {
            lab.set_loss("drone", 30)?;
            lab.set_loss("walker", 30)?;
        }
        Row::Drone1Mbit => lab.limit_rate("drone", "1mbit")?,
        Row::Drone256kbit => lab.limit_rate("drone", "256kbit")?,
        _ => {}
    }
    let mut team = Team::start(&mission, walker_endpoint)?;
    let walker_started = |team: &mut Team| {
        team.walker
            .wait_for_log("walker_started", Duration::from_secs(120))
    };
    let mut notes = String::new();
    let healed: Option<Instant> = match row {
        Row::Loss30 | Row::Drone1Mbit | Row::Drone256kbit | Row::WalkerLatency200ms => None,
        Row::WalkerLoss50For30s => {
            walker_started(&mut team)?;
            std::thread::sleep(Duration::from_secs(3));
            lab.set_loss("walker", 50)?;
            std::thread::sleep(Duration::from_secs(30));
            lab.heal("walker")?;
            Some(Instant::now())
        }
        Row::DronePartition60s => {
            team.drone
                .wait_for_log("drone taking off", Duration::from_secs(60))?;
            std::thread::sleep(Duration::from_secs(4));
            lab.partition("drone")?;
            std::thread::sleep(Duration::from_secs(60));
            lab.heal("drone")?;
            Some(Instant::now())
        }
        Row::WalkerPartition60s => {
            walker_started(&mut team)?;
            std::thread::sleep(Duration::from_secs(3));
            lab.partition("walker")?;
            std::thread::sleep(Duration::from_secs(60));
            lab.heal("walker")?;
            Some(Instant::now())
        }
        Row::ServerKilled3x => {
            walker_started(&mut team)?;
            let mut restarted = Instant::now();
            for _ in 0..3 {
                std::thread::sleep(Duration::from_secs(6));
                restarted =
                    team.crash_and_restart(&mission, Role::Server, Duration::from_secs(2))?;
            }
            Some(restarted)
        }
        Row::DroneRestart => {
            team.drone
                .wait_for_log("drone taking off", Duration::from_secs(60))?;
            std::thread::sleep(Duration::from_secs(12));
            Some(team.crash_and_restart(&mission, Role::Drone, Duration::from_secs(3))?)
        }
        Row::WalkerRestart => {
            walker_started(&mut team)?;
            std::thread::sleep(Duration::from_secs(5));
            let restarted =
                team.crash_and_restart(&mission, Role::Walker, Duration::from_secs(3))?;
            notes
                .push_str("the restarted walker starts its walk again from the scenario's start; ");
            Some(restarted)
        }
    };
    finish(row, &mission, team, healed, started, notes)
}

fn start_proxy(mission: &Mission, seed: u64) -> anyhow::Result<Program> {
    let server = mission.lab.addr("server")?;
    let mut cmd = mission
        .lab
        .command("walker", &mission.bins.join("fault-proxy"))?;
    cmd.args([
        "--listen",
        &format!("127.0.0.1:{PROXY_PORT}"),
        "--upstream",
        &format!("{server}:{SERVER_PORT}"),
        "--delay-ms",
        "200",
        "--jitter-ms",
        "100",
        "--seed",
        &seed.to_string(),
    ]);
    let proxy = Program::spawn("proxy", &mut cmd)?;
    std::thread::sleep(Duration::from_millis(300));
    Ok(proxy)
}

/// Waits for the walker, then the drone, stops the server and reads what the programs
/// and the files say.
fn finish(
    row: Row,
    mission: &Mission,
    mut team: Team,
    healed: Option<Instant>,
    started: Instant,
    notes: String,
) -> anyhow::Result<RowResult> {
    let walker = team.walker.wait_timeout(WALKER_TIMEOUT).ok();
    let out = mission.opts.out.as_deref().context("out dir")?;
    let report: MissionReport = std::fs::read(out.join("report.json"))
        .ok()
        .and_then(|bytes| serde_json::from_slice(&bytes).ok())
        .unwrap_or_default();
    let drone_stopped_early = row == Row::Drone256kbit;
    if drone_stopped_early {
        // Its link cannot carry a flight's depth in any test's time: once the walker is
        // done the drone is stopped, keeping what is unacknowledged in its outbox.
        team.drone.interrupt()?;
    }
    let drone = team.drone.wait_timeout(DRONE_TIMEOUT).ok();
    let drone_summary: Option<drone_agent::DroneSummary> = team.drone.summary().ok();
    // Read once the robots are done: a rule that stays for the whole mission counts on.
    let packets_dropped = ["drone", "walker"]
        .iter()
        .map(|r| mission.lab.fault_drops(r).map(|d| d.packets).unwrap_or(0))
        .sum();
    team.server.interrupt()?;
    team.server.wait_timeout(Duration::from_secs(30))?;
    let streams = account(mission)?;
    let caught_up = healed.and_then(|healed| {
        team.programs()
            .filter(|p| p.name() != "server")
            .filter_map(|p| {
                p.first_log_after(
                    &[
                        "stream caught up",
                        "caught up on missed batches",
                        "map snapshot fetched",
                    ],
                    healed,
                )
            })
            .min()
            .map(|t| t.saturating_duration_since(healed).as_secs_f64())
    });
    let session_reopens = team
        .programs()
        .map(|p| p.log_count("reopening the Zenoh session"))
        .sum();
    let walker_given_up: u64 = report.network.values().map(|s| s.given_up).sum();
    let d = drone_summary.unwrap_or_default();
    Ok(RowResult {
        row: row.name().to_owned(),
        drone_stopped_early,
        success: report.success,
        walker_exit: walker.and_then(|s| s.code()),
        drone_exit: drone.and_then(|s: ExitStatus| s.code()),
        outcome: report.outcome.clone(),
        falls: report.falls,
        collisions: report.collisions,
        sim_time_s: report.sim_time_s,
        wall_time_s: started.elapsed().as_secs_f64(),
        path_length_m: report.walker.path_length_m,
        streams,
        given_up: walker_given_up + d.given_up(),
        heal_to_caught_up_s: caught_up,
        drone_bytes: d.depth.bytes + d.keyframes_stream.bytes,
        drone_payload_bytes: d.depth.payload_bytes + d.keyframes_stream.payload_bytes,
        drone_resends: d.depth.resends + d.keyframes_stream.resends,
        drone_frames: d.frames,
        drone_frames_of_flight: (d.flight_duration_s
            / drone_agent::DroneConfig::default().frame_period_s)
            .floor() as u64
            + 1,
        drone_frames_thinned: d.frames_thinned,
        drone_max_frame_lag_s: d.max_frame_lag_s,
        walker_max_loop_lag_s: report.walker.max_loop_lag_s,
        max_network_wait_s: d.max_network_wait_s.max(report.walker.max_network_wait_s),
        packets_dropped,
        session_reopens,
        notes,
    })
}

/// Each robot stream's account: what its outbox numbered against what the database
/// accepted.
fn account(mission: &Mission) -> anyhow::Result<Vec<StreamAccount>> {
    let store = BatchStore::open(&mission.db()).context("the server's database")?;
    let mut accounts = Vec::new();
    for (robot, streams) in [
        ("drone1", [StreamKind::Depth, StreamKind::Keyframes]),
        ("walker1", [StreamKind::TerrainPatch, StreamKind::Keyframes]),
    ] {
        let outbox = link::Outbox::open(&mission.outbox(robot))
            .with_context(|| format!("{robot}'s outbox"))?;
        let id = RobotId::new(robot)?;
        for stream in streams {
            accounts.push(stream_account(&store, &outbox, &id, stream)?);
        }
    }
    Ok(accounts)
}

fn stream_account(
    store: &BatchStore,
    outbox: &link::Outbox,
    robot: &RobotId,
    stream: StreamKind,
) -> anyhow::Result<StreamAccount> {
    // A stream the robot never opened has nothing to account for.
    let sequence = outbox.sequence(stream, Seq(0))?;
    let given: Vec<Seq> = (sequence.first.0..sequence.next.0).map(Seq).collect();
    let accepted = store.accepted_seqs(stream, robot)?;
    let waiting: std::collections::BTreeSet<Seq> = outbox
        .unacked(stream)?
        .iter()
        .map(|message| message.seq)
        .collect();
    let accepted_set: std::collections::BTreeSet<Seq> = accepted.iter().copied().collect();
    let nothing_lost = accepted_set.len() == accepted.len()
        && accepted_set
            .iter()
            .all(|seq| given.binary_search(seq).is_ok())
        && given
            .iter()
            .all(|seq| accepted_set.contains(seq) || waiting.contains(seq));
    Ok(StreamAccount {
        stream: format!("{robot}/{stream}"),
        sent: given.len() as u64,
        in_database: accepted.len() as u64,
        exactly_once: accepted == given,
        left_in_outbox: waiting.len() as u64,
        nothing_lost,
    })
}

/// The matrix as a table for a terminal.
pub fn table(results: &[RowResult]) -> String {
    let mut out = String::from(
        "| row | verdict | outcome | sim s | wall s | inputs sent / in db (exactly once) | given up | heal → caught up s | drone MB (resends) | thinned | max lag drone/walker s | max network wait ms | reopens |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let inputs: Vec<String> = r
            .streams
            .iter()
            .filter(|s| s.sent > 0 || s.in_database > 0)
            .map(|s| {
                let marker = if s.accounted(r.drone_stopped_early) {
                    ""
                } else {
                    " ✗"
                };
                format!("{} {}/{}{}", s.stream, s.sent, s.in_database, marker)
            })
            .collect();
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.0} | {} | {} | {} | {:.1} ({}) | {} | {:.2}/{:.2} | {:.1} | {} |\n",
            r.row,
            if r.passed() { "pass" } else { "FAIL" },
            r.outcome,
            r.sim_time_s,
            r.wall_time_s,
            inputs.join(", "),
            r.given_up,
            r.heal_to_caught_up_s
                .map_or_else(|| "—".to_owned(), |s| format!("{s:.1}")),
            r.drone_bytes as f64 / 1e6,
            r.drone_resends,
            r.drone_frames_thinned,
            r.drone_max_frame_lag_s,
            r.walker_max_loop_lag_s,
            r.max_network_wait_s * 1e3,
            r.session_reopens,
        ));
    }
    out
}

/// The directory of the workspace's binaries beside a test or program executable
/// (`target/<profile>/`), checked to hold what the matrix starts.
pub fn bin_dir_of(exe: &Path) -> anyhow::Result<PathBuf> {
    let dir = exe
        .parent()
        .map(|p| {
            if p.ends_with("deps") {
                p.parent().unwrap_or(p)
            } else {
                p
            }
        })
        .context("executable directory")?
        .to_path_buf();
    for program in ["map-server", "drone-agent", "walker-agent", "fault-proxy"] {
        anyhow::ensure!(
            dir.join(program).exists(),
            "{} missing: run `cargo build --release --workspace` first",
            dir.join(program).display()
        );
    }
    Ok(dir)
}
