//! The drone-agent's loop: take the depth frames that are due on the clock and stream
//! them to the map-server over an acknowledged stream; end with a completion marker and
//! wait until the server has acknowledged everything.

use std::time::Duration;

use link::{Clock, ReliableSender, SenderOptions, StreamKeys};
use protocol::{DepthBatch, Keyframe, RobotId, StreamKind, TeamId};
use tokio::sync::watch;
use tracing::{info, warn};
use zenoh::Session;

use crate::drone::{Drone, DroneConfig, KeyframeTruth};

#[derive(Debug, Clone)]
pub struct DroneRunConfig {
    pub team: TeamId,
    pub robot: RobotId,
    pub drone: DroneConfig,
    /// Bulk send budget, bytes per second of wall time (`None`: as fast as Zenoh takes it).
    pub pace_bytes_per_sec: Option<f64>,
    /// How long to wait for the server's acknowledgements after the flight.
    pub flush_timeout: Duration,
}

/// What the drone did, for the mission report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct DroneSummary {
    pub frames: u64,
    pub messages: u64,
    pub bytes: u64,
    pub resends: u64,
    pub all_acknowledged: bool,
    pub flight_duration_s: f64,
    pub keyframes: u64,
    pub keyframe_messages: u64,
    pub keyframe_bytes: u64,
    pub keyframe_resends: u64,
    /// True and odometry keyframe positions: scoring data for the harness, never sent.
    pub keyframe_truth: Vec<KeyframeTruth>,
}

pub async fn run(
    config: DroneRunConfig,
    scenario: &sim::Scenario,
    session: Session,
    clock: Clock,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<DroneSummary> {
    let mut drone = Drone::new(config.robot.clone(), scenario, config.drone)?;
    let keys = |stream| StreamKeys {
        team: config.team.clone(),
        robot: config.robot.clone(),
        stream,
    };
    let options = SenderOptions {
        pace_bytes_per_sec: config.pace_bytes_per_sec,
        ..SenderOptions::default()
    };
    let sender =
        ReliableSender::<DepthBatch>::new(&session, keys(StreamKind::Depth), options.clone())
            .await?;
    let keyframes =
        ReliableSender::<Keyframe>::new(&session, keys(StreamKind::Keyframes), options).await?;
    info!(
        robot = config.robot.as_str(),
        duration_s = drone.flight_duration_s(),
        "drone taking off"
    );
    let mut progress_at = 0.0;
    while !drone.flight_done() {
        let now = clock.now_secs();
        while let Some(frame) = drone.next_frame(now) {
            if let Some(keyframe) = frame.keyframe {
                keyframes.send(keyframe).await?;
            }
            sender.send(frame.depth).await?;
        }
        if now >= progress_at {
            progress_at = now + 10.0;
            info!(
                t_s = format!("{now:.1}"),
                frames = drone.frames_taken(),
                unacked = sender.unacked_count(),
                "drone flying"
            );
        }
        tokio::select! {
            _ = shutdown.changed() => break,
            _ = clock.sleep_until(now + drone.frame_period_s()) => {}
        }
    }
    if drone.flight_done() {
        keyframes.send(drone.final_keyframe()).await?;
        sender.send(drone.completion_marker()).await?;
        info!(
            frames = drone.frames_taken(),
            "flight complete; waiting for acknowledgements"
        );
    }
    let all_acknowledged = tokio::select! {
        acked = async {
            let depth = sender.flush(config.flush_timeout).await;
            keyframes.flush(config.flush_timeout).await && depth
        } => acked,
        _ = shutdown.changed() => sender.unacked_count() + keyframes.unacked_count() == 0,
    };
    if !all_acknowledged {
        warn!(
            unacked = sender.unacked_count(),
            "stopping with unacknowledged depth batches"
        );
    }
    let stats = sender.stats();
    let keyframe_stats = keyframes.stats();
    Ok(DroneSummary {
        keyframes: drone.keyframes_taken(),
        keyframe_messages: keyframe_stats.messages,
        keyframe_bytes: keyframe_stats.bytes,
        keyframe_resends: keyframe_stats.resends,
        keyframe_truth: drone.keyframe_truth().to_vec(),
        frames: drone.frames_taken(),
        messages: stats.messages,
        bytes: stats.bytes,
        resends: stats.resends,
        all_acknowledged,
        flight_duration_s: drone.flight_duration_s(),
    })
}
