//! The walker-agent's loop: step the onboard [`Walker`] on the clock, feed it server
//! batches (catching up on missed ones), stream its laser cells back as patches and
//! publish its pose as droppable telemetry.

use std::time::{Duration, Instant};

use link::{
    BatchFollower, Clock, ReliableSender, SenderOptions, StreamKeys, TelemetryPublisher,
    subscribe_batches,
};
use protocol::{RobotId, StreamKind, TeamId, TerrainPatch, WalkerTelemetry};
use tokio::sync::watch;
use tracing::{info, warn};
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
    let mut batches = subscribe_batches(&session, &config.team, 4096).await?;
    let mut follower = BatchFollower::new(
        session.clone(),
        config.team.clone(),
        None,
        config.fetch_timeout,
    );
    let keys = StreamKeys {
        team: config.team.clone(),
        robot: config.robot.clone(),
        stream: StreamKind::TerrainPatch,
    };
    let patches =
        ReliableSender::<TerrainPatch>::new(&session, keys, SenderOptions::default()).await?;
    let telemetry = TelemetryPublisher::<WalkerTelemetry>::new(
        &session,
        protocol::keys::robot_stream(&config.team, &config.robot, StreamKind::Telemetry),
    )
    .await?;
    walker.start_clock_at(clock.now_secs());
    let (mut next_patch_s, mut next_telemetry_s, mut next_progress_s) = (0.0, 0.0, 0.0);
    let mut batches_fetched = 0u32;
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
        if now >= next_patch_s {
            next_patch_s = now + config.walker.patch_period_s;
            if let Some(patch) = walker.laser_patch(&config.robot) {
                patches.send(patch).await?;
            }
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
            Some(event) = batches.recv() => {
                let live = u32::from(matches!(event, link::BatchEvent::Batch(_)));
                match follower.on_event(event).await {
                    Ok(ready) => {
                        batches_fetched += (ready.len() as u32).saturating_sub(live);
                        for batch in &ready {
                            walker.on_map_batch(batch);
                        }
                    }
                    Err(e) => warn!("terrain batch catch-up failed (retrying on the next announce): {e}"),
                }
            }
            _ = tokio::time::sleep(pause) => {}
        }
    }
    if let Some(patch) = walker.laser_patch(&config.robot) {
        patches.send(patch).await?;
    }
    patches.flush(Duration::from_secs(5)).await;
    Ok(WalkerRun {
        wall_time_s: started.elapsed().as_secs_f64(),
        patches: patches.stats(),
        batches_fetched,
        walker,
    })
}
