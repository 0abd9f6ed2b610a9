//! Kernel-level faults on real programs: the map-server, drone-agent and walker-agent each
//! in its own network namespace ([`tandem::netns::NetLab`]), talking over TCP through a
//! bridge, with random loss and partitions from nftables, a tbf bandwidth limit, and the
//! map-server killed and restarted on its database. The verdicts are the mission's
//! (ground truth: goal reached, no fall, no collision) and an invariant on the data: every
//! message a robot sent is recorded exactly once in the server's database. Simulated time
//! runs slower than usual (`--rate`) so that a loaded machine changes nothing.
//!
//! Needs root (network namespaces); run with `--no-capture` to see the figures printed.

use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use map_server::store::BatchStore;
use protocol::{RobotId, StreamKind};
use tandem::netns::NetLab;
use tandem::{MissionOptions, Program, Role, program_args, unix_now_s};
use walker_agent::{MissionReport, Mode};

const SERVER_PORT: u16 = 7447;
/// Longest a walker may take, in wall seconds, before the test gives up on it.
const WALKER_TIMEOUT: Duration = Duration::from_secs(150);
/// After the walker: the drone's flight and its last acknowledgements.
const DRONE_TIMEOUT: Duration = Duration::from_secs(130);

/// The directory holding the workspace's binaries (beside this test's `deps/`).
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target profile directory")
        .to_path_buf();
    for role in Role::ALL {
        assert!(
            dir.join(role.binary()).exists(),
            "{} missing: run `cargo build --release --workspace` first",
            dir.join(role.binary()).display()
        );
    }
    dir
}

/// One mission across a lab: its options, shared epoch, database and output directory.
struct Mission {
    lab: NetLab,
    opts: MissionOptions,
    epoch: f64,
    endpoint: String,
    dir: tempfile::TempDir,
    bins: PathBuf,
}

impl Mission {
    fn new(rate: f64) -> Self {
        let lab = NetLab::new(&["server", "drone", "walker"]).unwrap_or_else(|e| panic!("{e}"));
        let dir = tempfile::tempdir().expect("temp dir");
        let endpoint = format!("tcp/{}:{SERVER_PORT}", lab.addr("server").expect("server"));
        let opts = MissionOptions {
            seed: 2,
            mode: Mode::Concurrent,
            rate,
            out: Some(dir.path().join("out")),
            ..Default::default()
        };
        Self {
            lab,
            opts,
            epoch: unix_now_s().expect("clock"),
            endpoint,
            dir,
            bins: bin_dir(),
        }
    }

    fn db(&self) -> PathBuf {
        self.dir.path().join("map.redb")
    }

    fn start(&self, role: Role, extra: &[&str]) -> Program {
        let mut cmd = self
            .lab
            .command(role.name(), &self.bins.join(role.binary()))
            .expect("lab node");
        cmd.args(program_args(role, &self.opts, self.epoch, &self.endpoint))
            .args(extra);
        if role == Role::Server {
            cmd.arg("--db").arg(self.db());
        }
        Program::spawn(role.name(), &mut cmd).expect("program starts")
    }

    fn start_team(&self, drone_extra: &[&str]) -> Team {
        Team {
            server: self.start(Role::Server, &[]),
            drone: self.start(Role::Drone, drone_extra),
            walker: self.start(Role::Walker, &[]),
        }
    }
}

struct Team {
    server: Program,
    drone: Program,
    walker: Program,
}

/// How a mission ended, and what its programs and database say about the data.
struct Outcome {
    /// `None`: the walker did not end within [`WALKER_TIMEOUT`] and was killed.
    walker: Option<ExitStatus>,
    report: MissionReport,
    drone: ExitStatus,
    drone_summary: serde_json::Value,
    server_summary: serde_json::Value,
    depth_accepted: usize,
    patches_accepted: usize,
    /// Zenoh transports the programs tore down (logged by zenoh on either side).
    transport_closes: usize,
}

impl Outcome {
    /// A stream of the walker's report (zero when the walker wrote no report).
    fn stream(&self, name: &str) -> walker_agent::StreamSummary {
        self.report.network.get(name).copied().unwrap_or_default()
    }

    fn drone_u64(&self, field: &str) -> u64 {
        self.drone_summary[field]
            .as_u64()
            .unwrap_or_else(|| panic!("drone summary lacks {field}: {}", self.drone_summary))
    }

    /// The verdict every fault test shares: the mission succeeded, the drone had all its
    /// data acknowledged, and the database holds every message each robot sent, once.
    fn assert_whole(&self) {
        assert!(
            self.walker.is_some_and(|s| s.success()) && self.report.success,
            "walker exited {:?}: {:?}",
            self.walker,
            self.report
        );
        assert!(
            self.drone.success(),
            "drone exited {}: {}",
            self.drone,
            self.drone_summary
        );
        assert_eq!(
            self.depth_accepted as u64,
            self.drone_u64("messages"),
            "depth batches in the database vs sent by the drone"
        );
        assert_eq!(
            self.patches_accepted as u64,
            self.stream("walker/terrain_patch").messages,
            "laser patches in the database vs sent by the walker"
        );
    }
}

/// Waits for the walker, then the drone, then stops the server and reads its database.
fn finish(mission: &Mission, mut team: Team) -> Outcome {
    let walker = match team.walker.wait_timeout(WALKER_TIMEOUT) {
        Ok(status) => Some(status),
        Err(e) => {
            eprintln!("{e:#}");
            None
        }
    };
    let out = mission.opts.out.as_deref().expect("out dir");
    // A walker killed on timeout leaves no report; one it wrote must parse.
    let report: MissionReport = std::fs::read(out.join("report.json"))
        .map(|bytes| serde_json::from_slice(&bytes).expect("report.json parses"))
        .unwrap_or_default();
    let drone = team.drone.wait_timeout(DRONE_TIMEOUT).expect("drone ends");
    let drone_summary = team.drone.summary().expect("drone summary");
    team.server.interrupt().expect("server interrupted");
    team.server
        .wait_timeout(Duration::from_secs(30))
        .expect("server stops");
    let server_summary = team.server.summary().expect("server summary");
    let (depth_accepted, patches_accepted) = accepted(&mission.db());
    let transport_closes = [&team.server, &team.drone, &team.walker]
        .iter()
        .map(|p| p.log_count("Closing transport") + p.log_count("expired after"))
        .sum();
    Outcome {
        walker,
        report,
        drone,
        drone_summary,
        server_summary,
        depth_accepted,
        patches_accepted,
        transport_closes,
    }
}

fn accepted(db: &Path) -> (usize, usize) {
    let store = BatchStore::open(db).expect("database opens");
    let seqs = |stream, robot: &str| {
        store
            .accepted_seqs(stream, &RobotId::new(robot).expect("robot id"))
            .expect("accepted inputs")
            .len()
    };
    (
        seqs(StreamKind::Depth, "drone1"),
        seqs(StreamKind::TerrainPatch, "walker1"),
    )
}

fn print_figures(test: &str, outcome: &Outcome, extra: &str) {
    let patches = outcome.stream("walker/terrain_patch");
    eprintln!(
        "FIGURES {test}: success {} sim {:.1} s wall {:.1} s path {:.2} m | drone: {} msgs {} bytes {} resends | \
         walker patches: {} msgs {} resends | batches received {} fetched {} | stopped stale {:.1} s | \
         drone exit {} | accepted in the database: {} depth, {} patches | transports closed {} | server: {} | {extra}",
        outcome.report.success,
        outcome.report.sim_time_s,
        outcome.report.wall_time_s,
        outcome.report.walker.path_length_m,
        outcome.drone_u64("messages"),
        outcome.drone_u64("bytes"),
        outcome.drone_u64("resends"),
        patches.messages,
        patches.resends,
        outcome.report.walker.batches_received,
        outcome.report.walker.batches_fetched,
        outcome.report.walker.stopped_for_stale_map_s,
        outcome.drone,
        outcome.depth_accepted,
        outcome.patches_accepted,
        outcome.transport_closes,
        short_server_summary(&outcome.server_summary),
    );
}

#[test]
fn random_loss_on_both_robot_links() {
    let started = Instant::now();
    let mission = Mission::new(2.0);
    for robot in ["drone", "walker"] {
        mission.lab.set_loss(robot, 10).expect("loss rule");
    }
    let team = mission.start_team(&[]);
    let outcome = finish(&mission, team);
    let lab = &mission.lab;
    let drops = (
        lab.fault_drops("drone").unwrap(),
        lab.fault_drops("walker").unwrap(),
    );
    let retrans = (
        lab.tcp_counter("drone", "RetransSegs").unwrap(),
        lab.tcp_counter("walker", "RetransSegs").unwrap(),
        lab.tcp_counter("server", "RetransSegs").unwrap(),
    );
    print_figures(
        "loss",
        &outcome,
        &format!(
            "dropped packets drone {} walker {}; TCP retransmitted segments drone {} walker {} server {}; {:.0} s",
            drops.0.packets,
            drops.1.packets,
            retrans.0,
            retrans.1,
            retrans.2,
            started.elapsed().as_secs_f64()
        ),
    );
    outcome.assert_whole();
    // The faults were real and were recovered from: packets dropped on both links, and
    // the kernel resent segments (which side resends depends on what the drops hit).
    assert!(drops.0.packets > 0 && drops.1.packets > 0, "{drops:?}");
    assert!(retrans.0 + retrans.1 + retrans.2 > 0, "{retrans:?}");
}

#[test]
fn walker_partitioned_mid_mission() {
    let started = Instant::now();
    let mission = Mission::new(2.0);
    let mut team = mission.start_team(&[]);
    team.walker
        .wait_for_log("walker_started", Duration::from_secs(60))
        .expect("walker starts");
    std::thread::sleep(Duration::from_secs(3));
    mission.lab.partition("walker").expect("partition");
    let cut_at = Instant::now();
    std::thread::sleep(Duration::from_secs(8));
    let dropped = mission.lab.fault_drops("walker").expect("counters");
    mission.lab.heal("walker").expect("heal");
    let healed_after = cut_at.elapsed();
    let outcome = finish(&mission, team);
    print_figures(
        "partition",
        &outcome,
        &format!(
            "walker cut off {:.1} s wall, {} packets dropped; events {:?}; {:.0} s",
            healed_after.as_secs_f64(),
            dropped.packets,
            outcome
                .report
                .events
                .iter()
                .map(|e| format!("{:.1}:{}", e.t_s, e.kind))
                .collect::<Vec<_>>(),
            started.elapsed().as_secs_f64()
        ),
    );
    assert!(dropped.packets > 0, "the partition dropped nothing");
    outcome.assert_whole();
    // Shorter than the lease, the dropout is ridden out on the open session: a transport
    // closed on one side and reopened from the other can carry nothing (zenoh #1886).
    assert_eq!(
        outcome.transport_closes, 0,
        "the partition closed a transport"
    );
}

#[test]
fn drone_link_limited_by_tbf() {
    let started = Instant::now();
    let mission = Mission::new(2.0);
    mission.lab.limit_rate("drone", "2mbit").expect("tbf");
    // Paced below the link (250 kB/s): unpaced, frames wait in queues past the ack
    // timeout and are resent into the same bottleneck (2.5x the bytes in one run).
    let team = mission.start_team(&["--pace-bytes-per-s", "200000"]);
    let outcome = finish(&mission, team);
    print_figures(
        "bandwidth",
        &outcome,
        &format!(
            "tbf 2mbit on the drone; {:.0} s",
            started.elapsed().as_secs_f64()
        ),
    );
    outcome.assert_whole();
}

#[test]
fn map_server_killed_and_restarted_on_its_database() {
    let started = Instant::now();
    let mission = Mission::new(2.0);
    let mut team = mission.start_team(&[]);
    team.walker
        .wait_for_log("walker_started", Duration::from_secs(60))
        .expect("walker starts");
    std::thread::sleep(Duration::from_secs(3));
    team.server.kill();
    let before = accepted(&mission.db());
    std::thread::sleep(Duration::from_secs(2));
    team.server = mission.start(Role::Server, &[]);
    let outcome = finish(&mission, team);
    print_figures(
        "crash",
        &outcome,
        &format!(
            "accepted before the kill: {} depth, {} patches; {:.0} s",
            before.0,
            before.1,
            started.elapsed().as_secs_f64()
        ),
    );
    assert!(before.0 > 0, "the server was killed before it had any data");
    outcome.assert_whole();
}

/// The server's counters without the (long) mapping section.
fn short_server_summary(summary: &serde_json::Value) -> String {
    let mut summary = summary.clone();
    if let Some(fields) = summary.as_object_mut() {
        fields.remove("mapping");
    }
    summary.to_string()
}
