//! The walker-agent's loop: step the onboard [`Walker`] on the clock, feed it server
//! batches (caught up on by a [`link::BatchFeed`] on a task of its own), hand its laser
//! cells and keyframes to the outbox's streams, and publish its pose as droppable
//! telemetry.
//!
//! The loop never waits on the network: fetches run on the feed's task, the streams send
//! from tasks of their own, and a laser patch is cut only while few are on their way, so
//! on a slow or cut link the cells accumulate and go out together. Before it starts the
//! walker says every few seconds what it waits for, and gives up after the wait limit
//! (wall time without a batch) with the mission failed and the reason in the report.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use link::wait::{BoundedWait, DEFAULT_LOG_EVERY};
use link::{
    Clock, FeedOptions, Outbox, ReliableSender, SenderOptions, StreamKeys, StreamStats,
    TeamSession, TelemetryPublisher, follow_batches,
};
use protocol::{Keyframe, RobotId, StreamKind, TeamId, TerrainPatch, WalkerTelemetry};
use tokio::sync::watch;
use tracing::{error, info, warn};

use crate::config::WalkerConfig;
use crate::walker::{Phase, Walker};

#[derive(Debug, Clone)]
pub struct WalkerRunConfig {
    pub team: TeamId,
    pub robot: RobotId,
    pub walker: WalkerConfig,
    /// How long a catch-up fetch may take before it is retried on the next event.
    pub fetch_timeout: Duration,
    /// The outbox file (`None`: in memory, for a team run inside one process).
    pub outbox: Option<PathBuf>,
    /// Longest wall time without progress for any wait: the map and first localization
    /// before the start, acknowledgements at the end.
    pub wait_limit: Duration,
}

/// A finished run: the walker (for the report) and what its streams carried.
pub struct WalkerRun {
    pub walker: Walker,
    pub wall_time_s: f64,
    pub patches: StreamStats,
    pub keyframes: StreamStats,
    pub batches_fetched: u32,
    /// The longest the control loop fell behind the clock while walking, wall seconds.
    pub max_loop_lag_s: f64,
    /// The longest the loop spent in one turn's network hand-offs (patches, keyframes,
    /// telemetry), wall seconds.
    pub max_network_wait_s: f64,
    /// Sessions reopened because the link carried nothing.
    pub session_reopens: u64,
    /// Every message of the walker's streams was acknowledged.
    pub all_acknowledged: bool,
    /// Messages a stream refused to take: data lost.
    pub handover_failures: u64,
}

impl WalkerRun {
    /// Messages given up (data lost) on the walker's streams.
    pub fn given_up(&self) -> u64 {
        self.patches.given_up + self.keyframes.given_up + self.handover_failures
    }
}

/// Most walker steps between two looks at the network, so batches are applied promptly
/// when the walker runs behind the clock.
const MAX_STEPS_PER_TURN: usize = 50;
/// A laser patch is cut only while fewer than this many are unacknowledged: on a slow or
/// cut link the cells gather into fewer, larger patches instead of many small ones.
const PATCHES_IN_FLIGHT: usize = 2;

pub async fn run(
    config: WalkerRunConfig,
    scenario: &sim::Scenario,
    team: TeamSession,
    clock: Clock,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<WalkerRun> {
    let started = Instant::now();
    let mut walker = Walker::new(config.walker.clone(), scenario)?;
    let mut feed = follow_batches(
        &team,
        &config.team,
        None,
        FeedOptions {
            fetch_timeout: config.fetch_timeout,
            ..FeedOptions::default()
        },
    )
    .await?;
    let outbox = match &config.outbox {
        Some(path) => Outbox::open(path)?,
        None => Outbox::in_memory()?,
    };
    let keys = |stream| StreamKeys {
        team: config.team.clone(),
        robot: config.robot.clone(),
        stream,
    };
    let patches = ReliableSender::<TerrainPatch>::open(
        &team,
        keys(StreamKind::TerrainPatch),
        outbox.clone(),
        SenderOptions::default(),
    )
    .await?;
    let keyframes = ReliableSender::<Keyframe>::open(
        &team,
        keys(StreamKind::Keyframes),
        outbox,
        SenderOptions::default(),
    )
    .await?;
    let telemetry = TelemetryPublisher::<WalkerTelemetry>::new(
        &team,
        protocol::keys::robot_stream(&config.team, &config.robot, StreamKind::Telemetry),
    );
    walker.start_clock_at(clock.now_secs());
    let (mut next_patch_s, mut next_telemetry_s, mut next_progress_s) = (0.0, 0.0, 0.0);
    let mut start_wait = BoundedWait::new(
        "what the walker needs to start",
        config.wait_limit,
        DEFAULT_LOG_EVERY,
    );
    let mut max_lag_s: f64 = 0.0;
    let mut max_network_wait_s: f64 = 0.0;
    let mut failures = 0u64;
    info!(
        robot = config.robot.as_str(),
        mode = config.walker.mode.as_str(),
        "walker ready"
    );
    while !matches!(walker.phase(), Phase::Finished(_)) {
        let target_s = clock.now_secs();
        for _ in 0..MAX_STEPS_PER_TURN {
            if walker.now_s() >= target_s || matches!(walker.phase(), Phase::Finished(_)) {
                break;
            }
            walker.step();
        }
        let now = walker.now_s();
        if walker.phase() != Phase::WaitingForMap {
            let lag = clock.wall_duration((clock.now_secs() - now).max(0.0));
            max_lag_s = max_lag_s.max(lag.as_secs_f64());
        } else if let Some(what) = walker.waiting_for() {
            let heard = feed.server_heard();
            if let Err(expired) = start_wait.check(|| {
                format!(
                    "{what} ({})",
                    if heard {
                        "the map-server is there"
                    } else {
                        "the map-server has not been heard yet"
                    }
                )
            }) {
                walker.give_up_starting(format!("{expired}: {what}"));
            }
        }
        let handing = Instant::now();
        if now >= next_patch_s && patches.unacked_count() < PATCHES_IN_FLIGHT {
            next_patch_s = now + config.walker.patch_period_s;
            if let Some(patch) = walker.laser_patch(&config.robot) {
                failures += hand_over(&patches, patch, "laser patch");
            }
        }
        while keyframes.fill() < 1.0
            && let Some(keyframe) = walker.next_keyframe(&config.robot)
        {
            failures += hand_over(&keyframes, keyframe, "keyframe");
        }
        if now >= next_telemetry_s {
            next_telemetry_s = now + 0.2;
            if let Some(message) = walker.telemetry(&config.robot)
                && let Err(e) = telemetry.publish(&message).await
            {
                warn!("telemetry not sent: {e}");
            }
        }
        max_network_wait_s = max_network_wait_s.max(handing.elapsed().as_secs_f64());
        if now >= next_progress_s {
            next_progress_s = now + 10.0;
            walker.log_progress();
        }
        let pause = clock
            .wall_duration((walker.now_s() - clock.now_secs()).max(0.0))
            .min(Duration::from_millis(20));
        tokio::select! {
            biased;
            _ = shutdown.changed() => break,
            Some(batch) = feed.recv() => {
                walker.on_map_batch(&batch);
                start_wait.progress();
            }
            _ = tokio::time::sleep(pause) => {}
        }
    }
    if let Some(patch) = walker.laser_patch(&config.robot) {
        failures += hand_over(&patches, patch, "laser patch");
    }
    while let Some(keyframe) = walker.next_keyframe(&config.robot) {
        failures += hand_over(&keyframes, keyframe, "keyframe");
    }
    if let Some(marker) = walker.final_keyframe(&config.robot) {
        failures += hand_over(&keyframes, marker, "final keyframe");
    }
    let all_acknowledged = tokio::select! {
        drained = async {
            let patches = patches.drain(config.wait_limit, DEFAULT_LOG_EVERY).await;
            keyframes.drain(config.wait_limit, DEFAULT_LOG_EVERY).await.complete && patches.complete
        } => drained,
        _ = shutdown.changed() => patches.unacked_count() + keyframes.unacked_count() == 0,
    };
    let (patches, keyframes) = (patches.close().await, keyframes.close().await);
    if !all_acknowledged {
        error!(
            patches = patches.unacked,
            keyframes = keyframes.unacked,
            "stopping with unacknowledged messages; they stay in the outbox for the next start"
        );
    }
    Ok(WalkerRun {
        wall_time_s: started.elapsed().as_secs_f64(),
        patches,
        keyframes,
        batches_fetched: feed.fetched(),
        max_loop_lag_s: max_lag_s,
        max_network_wait_s,
        session_reopens: team.reopens(),
        all_acknowledged,
        handover_failures: failures,
        walker,
    })
}

/// Hands a message to its stream; 1 when the stream refused it (data lost), else 0. The
/// loop cuts messages only while the stream has room, so a refusal means the outbox
/// bound is far too small for the mission, which the log says.
fn hand_over<M: protocol::WireMessage + protocol::Sequenced>(
    stream: &ReliableSender<M>,
    message: M,
    what: &str,
) -> u64 {
    match stream.try_send(message) {
        Ok(_) => 0,
        Err(e) => {
            error!("{what} not handed over, given up (data lost): {e}");
            1
        }
    }
}
