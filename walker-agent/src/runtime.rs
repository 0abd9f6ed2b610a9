//! The walker-agent's loop: step the onboard [`Walker`] on the clock, feed it server
//! batches (caught up on by a [`link::BatchFeed`]), stream its laser cells back as patches and
//! publish its pose as droppable telemetry.
//!
//! The loop never waits on the network: fetches run on the feed's task and patches are
//! sent from a task of their own ([`PatchUplink`]); while a patch is still on its way the
//! next one is not cut, so the laser cells accumulate and go out together.

use std::time::{Duration, Instant};

use link::{
    Clock, FeedOptions, ReliableSender, SenderOptions, StreamKeys, StreamStats, TelemetryPublisher,
    follow_batches,
};
use protocol::{Keyframe, RobotId, StreamKind, TeamId, TerrainPatch, WalkerTelemetry};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tracing::{error, info, warn};
use zenoh::Session;

use crate::config::WalkerConfig;
use crate::walker::{Phase, Walker};

#[derive(Debug, Clone)]
pub struct WalkerRunConfig {
    pub team: TeamId,
    pub robot: RobotId,
    pub walker: WalkerConfig,
    /// How long a catch-up fetch may take before it is retried on the next event.
    pub fetch_timeout: Duration,
}

/// A finished run: the walker (for the report) and what its streams carried.
pub struct WalkerRun {
    pub walker: Walker,
    pub wall_time_s: f64,
    pub patches: link::StreamStats,
    pub keyframes: link::StreamStats,
    pub batches_fetched: u32,
}

/// Most walker steps between two looks at the network, so batches are applied promptly
/// when the walker runs behind the clock.
const MAX_STEPS_PER_TURN: usize = 50;

pub async fn run(
    config: WalkerRunConfig,
    scenario: &sim::Scenario,
    session: Session,
    clock: Clock,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<WalkerRun> {
    let started = Instant::now();
    let mut walker = Walker::new(config.walker.clone(), scenario)?;
    let mut feed = follow_batches(
        &session,
        &config.team,
        None,
        FeedOptions {
            fetch_timeout: config.fetch_timeout,
            ..FeedOptions::default()
        },
    )
    .await?;
    let keys = |stream| StreamKeys {
        team: config.team.clone(),
        robot: config.robot.clone(),
        stream,
    };
    let flush = Duration::from_secs(5);
    let patches = Uplink::<TerrainPatch>::open(
        &session,
        keys(StreamKind::TerrainPatch),
        "laser patch",
        flush,
    )
    .await?;
    let keyframes =
        Uplink::<Keyframe>::open(&session, keys(StreamKind::Keyframes), "keyframe", flush).await?;
    let telemetry = TelemetryPublisher::<WalkerTelemetry>::new(
        &session,
        protocol::keys::robot_stream(&config.team, &config.robot, StreamKind::Telemetry),
    )
    .await?;
    walker.start_clock_at(clock.now_secs());
    let (mut next_patch_s, mut next_telemetry_s, mut next_progress_s) = (0.0, 0.0, 0.0);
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
        if now >= next_patch_s && patches.has_room() {
            next_patch_s = now + config.walker.patch_period_s;
            if let Some(patch) = walker.laser_patch(&config.robot) {
                patches.send(patch).await;
            }
        }
        while keyframes.has_room()
            && let Some(keyframe) = walker.next_keyframe(&config.robot)
        {
            keyframes.send(keyframe).await;
        }
        if now >= next_telemetry_s {
            next_telemetry_s = now + 0.2;
            if let Some(message) = walker.telemetry(&config.robot)
                && let Err(e) = telemetry.publish(&message).await
            {
                warn!("telemetry not sent: {e}");
            }
        }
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
            Some(batch) = feed.recv() => walker.on_map_batch(&batch),
            _ = tokio::time::sleep(pause) => {}
        }
    }
    if let Some(patch) = walker.laser_patch(&config.robot) {
        patches.send(patch).await;
    }
    while let Some(keyframe) = walker.next_keyframe(&config.robot) {
        keyframes.send(keyframe).await;
    }
    if let Some(marker) = walker.final_keyframe(&config.robot) {
        keyframes.send(marker).await;
    }
    Ok(WalkerRun {
        wall_time_s: started.elapsed().as_secs_f64(),
        patches: patches.finish().await,
        keyframes: keyframes.finish().await,
        batches_fetched: feed.fetched(),
        walker,
    })
}

/// Sends one stream's messages from a task of its own, so the loop never waits on the
/// link: the walker hands a message over only when the uplink has room for it.
struct Uplink<T> {
    name: &'static str,
    queue: mpsc::Sender<T>,
    task: JoinHandle<StreamStats>,
}

impl<T> Uplink<T>
where
    T: protocol::Sequenced + protocol::WireMessage + Send + 'static,
{
    /// Declares the stream's reliable sender and starts its task.
    async fn open(
        session: &Session,
        keys: StreamKeys,
        name: &'static str,
        flush_timeout: Duration,
    ) -> anyhow::Result<Self> {
        let sender = ReliableSender::<T>::new(session, keys, SenderOptions::default()).await?;
        Ok(Self::spawn(name, sender, flush_timeout))
    }

    /// `flush_timeout`: how long the last messages may wait for acknowledgements.
    fn spawn(name: &'static str, sender: ReliableSender<T>, flush_timeout: Duration) -> Self {
        // One message in hand: the next is cut only once this one is with the sender.
        let (queue, mut messages) = mpsc::channel::<T>(1);
        let task = tokio::spawn(async move {
            while let Some(message) = messages.recv().await {
                if let Err(e) = sender.send(message).await {
                    error!("{name} not sent: {e}");
                }
            }
            sender.flush(flush_timeout).await;
            sender.stats()
        });
        Self { name, queue, task }
    }

    fn has_room(&self) -> bool {
        self.queue.capacity() > 0
    }

    /// Hands `message` over, waiting only if the previous one is still queued.
    async fn send(&self, message: T) {
        if self.queue.send(message).await.is_err() {
            error!("{} uplink stopped: message dropped", self.name);
        }
    }

    /// Sends what is queued, waits for acknowledgements, and returns what the stream
    /// carried.
    async fn finish(self) -> StreamStats {
        drop(self.queue);
        self.task.await.unwrap_or_else(|e| {
            error!("{} uplink failed: {e}", self.name);
            StreamStats::default()
        })
    }
}
