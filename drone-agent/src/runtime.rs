//! The drone-agent's loop: take the camera frames that are due on the clock and hand
//! their depth and keyframes to the streams' outboxes, which send them on tasks of their
//! own, so the flight never waits on the network. When a stream fills up (a slow or cut
//! link) new depth frames are thinned rather than anything held being dropped; keyframes
//! are never thinned. After the flight the drone waits, for a bounded time without
//! progress, until the server has acknowledged everything; whatever is left stays in the
//! outbox for the next start.

use std::path::PathBuf;
use std::time::Duration;

use link::{
    Clock, Outbox, ReliableSender, SendError, SenderOptions, StreamKeys, StreamStats, TeamSession,
};
use protocol::{DepthBatch, Keyframe, RobotId, StreamKind, TeamId};
use tokio::sync::watch;
use tracing::{error, info, warn};

use crate::drone::{Drone, DroneConfig, KeyframeTruth};

#[derive(Debug, Clone)]
pub struct DroneRunConfig {
    pub team: TeamId,
    pub robot: RobotId,
    pub drone: DroneConfig,
    /// Bulk send budget, bytes per second of wall time (`None`: the congestion window
    /// alone decides).
    pub pace_bytes_per_sec: Option<f64>,
    /// The outbox file (`None`: in memory, for a team run inside one process).
    pub outbox: Option<PathBuf>,
    /// How long the drone waits after its flight for acknowledgements that stopped
    /// coming (wall time without progress).
    pub wait_limit: Duration,
    /// The mission this flight belongs to (its clock's epoch, UNIX ms): a drone-agent
    /// restarted on the same outbox in the same mission takes the flight up where the
    /// clock says it is; in another mission it flies anew.
    pub mission_epoch_ms: u64,
}

/// What the drone did, for the mission report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DroneSummary {
    pub frames: u64,
    /// Depth frames not handed over because the stream was full (backpressure).
    pub frames_thinned: u64,
    pub depth: StreamStats,
    pub keyframes_stream: StreamStats,
    /// Everything this run handed over (and what the outbox held from before) was
    /// acknowledged.
    pub all_acknowledged: bool,
    pub flight_duration_s: f64,
    pub keyframes: u64,
    /// Keyframes or markers the full stream refused: data lost.
    pub handover_failures: u64,
    /// The longest a frame was taken after it was due, wall seconds (the loop's own
    /// jitter and the machine's load; the network never holds it).
    pub max_frame_lag_s: f64,
    /// The longest the flight loop spent handing one frame to its streams, wall seconds:
    /// what a link could ever hold it up by. It never waits on the network, so this stays
    /// far below a frame period on any link.
    pub max_network_wait_s: f64,
    /// True and odometry keyframe positions: scoring data for the harness, never sent.
    pub keyframe_truth: Vec<KeyframeTruth>,
}

impl DroneSummary {
    /// Messages given up (data lost) on either stream.
    pub fn given_up(&self) -> u64 {
        self.depth.given_up + self.keyframes_stream.given_up + self.handover_failures
    }

    /// The run succeeded: nothing given up and everything acknowledged.
    pub fn delivered(&self) -> bool {
        self.all_acknowledged && self.given_up() == 0
    }
}

/// The outbox's record of the mission its flight belongs to.
const MISSION_EPOCH: &str = "mission_epoch_ms";

/// Stream fill at which depth frames are thinned: above the first only every second frame
/// goes, above the next every fourth, then every eighth; at the bound none. Depth frames
/// at 5 Hz overlap so much that one in eight still covers the ground a 4 cm map needs.
const THIN_FILL: [f64; 3] = [0.5, 0.75, 0.9];
/// A backlog this old counts as a full stream: the link is slower than the camera, and
/// waiting longer only makes the map later.
const BACKLOG_TARGET: Duration = Duration::from_secs(30);

pub async fn run(
    config: DroneRunConfig,
    scenario: &sim::Scenario,
    team: TeamSession,
    clock: Clock,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<DroneSummary> {
    let mut drone = Drone::new(config.robot.clone(), scenario, config.drone)?;
    let outbox = match &config.outbox {
        Some(path) => Outbox::open(path)?,
        None => Outbox::in_memory()?,
    };
    let keys = |stream| StreamKeys {
        team: config.team.clone(),
        robot: config.robot.clone(),
        stream,
    };
    let options = SenderOptions {
        pace_bytes_per_sec: config.pace_bytes_per_sec,
        ..SenderOptions::default()
    };
    let depth = ReliableSender::<DepthBatch>::open(
        &team,
        keys(StreamKind::Depth),
        outbox.clone(),
        options.clone(),
    )
    .await?;
    let keyframes = ReliableSender::<Keyframe>::open(
        &team,
        keys(StreamKind::Keyframes),
        outbox.clone(),
        options,
    )
    .await?;
    let same_mission = {
        let outbox = outbox.clone();
        let epoch = config.mission_epoch_ms;
        tokio::task::spawn_blocking(move || {
            let before = outbox.meta(MISSION_EPOCH)?;
            outbox.set_meta(MISSION_EPOCH, epoch)?;
            Ok::<_, link::OutboxError>(before == Some(epoch))
        })
        .await??
    };
    let started_s = clock.now_secs();
    if same_mission && depth.handed_over_before() > 0 {
        drone.resume_at(started_s);
    } else {
        drone.number_keyframes_from(keyframes.handed_over_before());
    }
    info!(
        robot = config.robot.as_str(),
        duration_s = drone.flight_duration_s(),
        t_s = format!("{started_s:.1}"),
        outbox = config
            .outbox
            .as_ref()
            .map_or("(in memory)".into(), |p| p.display().to_string()),
        "drone taking off"
    );
    let mut flight = Flight::default();
    let mut progress_at = 0.0;
    while !drone.flight_done() {
        let now = clock.now_secs();
        while let Some(frame) = drone.next_frame(now) {
            flight.note_lag(clock.now_secs() - frame.depth.stamp_secs, &clock);
            let handing = std::time::Instant::now();
            if let Some(keyframe) = frame.keyframe {
                flight.hand_over(&keyframes, keyframe, "keyframe");
            }
            flight.offer_depth(&depth, frame.depth);
            flight.max_network_wait_s = flight
                .max_network_wait_s
                .max(handing.elapsed().as_secs_f64());
        }
        if now >= progress_at {
            progress_at = now + 10.0;
            info!(
                t_s = format!("{now:.1}"),
                frames = drone.frames_taken(),
                unacked = depth.unacked_count() + keyframes.unacked_count(),
                thinned = flight.thinned,
                window_kb = depth.stats().window_bytes >> 10,
                srtt_ms = depth.stats().srtt_ms,
                "drone flying"
            );
        }
        tokio::select! {
            _ = shutdown.changed() => break,
            _ = clock.sleep_until(now + drone.frame_period_s()) => {}
        }
    }
    if drone.flight_done() {
        flight.hand_over(&keyframes, drone.final_keyframe(), "final keyframe");
        flight.hand_over(&depth, drone.completion_marker(), "completion marker");
        info!(
            frames = drone.frames_taken(),
            thinned = flight.thinned,
            unacked = depth.unacked_count() + keyframes.unacked_count(),
            "flight complete; waiting for acknowledgements"
        );
    }
    let log_every = link::wait::DEFAULT_LOG_EVERY;
    let all_acknowledged = tokio::select! {
        drained = async {
            let depth = depth.drain(config.wait_limit, log_every).await;
            keyframes.drain(config.wait_limit, log_every).await.complete && depth.complete
        } => drained,
        _ = shutdown.changed() => depth.unacked_count() + keyframes.unacked_count() == 0,
    };
    let (depth, keyframes_stream) = (depth.close().await, keyframes.close().await);
    if all_acknowledged {
        info!("everything acknowledged");
    } else {
        error!(
            depth = depth.unacked,
            keyframes = keyframes_stream.unacked,
            "stopping with unacknowledged messages; they stay in the outbox for the next start"
        );
    }
    Ok(DroneSummary {
        frames: drone.frames_taken(),
        frames_thinned: flight.thinned,
        handover_failures: flight.handover_failures,
        depth,
        keyframes_stream,
        all_acknowledged,
        flight_duration_s: drone.flight_duration_s(),
        keyframes: drone.keyframes_taken(),
        max_frame_lag_s: flight.max_lag_s,
        max_network_wait_s: flight.max_network_wait_s,
        keyframe_truth: drone.keyframe_truth().to_vec(),
    })
}

/// The flight's bookkeeping of what it handed over.
#[derive(Default)]
struct Flight {
    thinned: u64,
    handover_failures: u64,
    /// Depth frames offered so far (the thinning counts by them).
    offered: u64,
    max_lag_s: f64,
    max_network_wait_s: f64,
    thinning_level: usize,
}

impl Flight {
    /// A frame taken `lag_clock_s` after it was due (clock seconds).
    fn note_lag(&mut self, lag_clock_s: f64, clock: &Clock) {
        let lag_s = clock.wall_duration(lag_clock_s.max(0.0)).as_secs_f64();
        self.max_lag_s = self.max_lag_s.max(lag_s);
    }

    /// Hands over a depth frame unless the stream is full enough to thin it.
    fn offer_depth(&mut self, depth: &ReliableSender<DepthBatch>, frame: DepthBatch) {
        self.offered += 1;
        let age = depth.backlog_age().as_secs_f64() / BACKLOG_TARGET.as_secs_f64();
        let fill = depth.fill().max(age.min(1.0));
        let level = THIN_FILL.iter().filter(|&&f| fill > f).count();
        if level != self.thinning_level {
            if level > self.thinning_level {
                warn!(
                    fill = format!("{fill:.2}"),
                    keep_one_in = 1 << level,
                    "depth stream filling up: thinning new frames"
                );
            } else {
                info!(
                    fill = format!("{fill:.2}"),
                    keep_one_in = 1 << level,
                    "depth stream draining: thinning less"
                );
            }
            self.thinning_level = level;
        }
        if !self.offered.is_multiple_of(1 << level) {
            self.thinned += 1;
            return;
        }
        match depth.try_send(frame) {
            Ok(_) => {}
            Err(SendError::Full { .. }) => self.thinned += 1,
            Err(SendError::Link(e)) => {
                self.handover_failures += 1;
                error!("depth frame not handed over, given up (data lost): {e}");
            }
        }
    }

    /// Hands over a message that must not be thinned; a full stream here means the
    /// outbox bound is far too small for the flight, which the log says.
    fn hand_over<M: protocol::WireMessage + protocol::Sequenced>(
        &mut self,
        stream: &ReliableSender<M>,
        message: M,
        what: &str,
    ) {
        if let Err(e) = stream.try_send(message) {
            self.handover_failures += 1;
            error!("{what} not handed over, given up (data lost): {e}");
        }
    }
}
