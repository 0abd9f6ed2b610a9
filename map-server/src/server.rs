//! The map-server's loop: take depth batches and laser patches off their acknowledged
//! streams, fuse them, cut a terrain batch every period, persist and publish it, and
//! answer requests for batches a walker missed.

use std::collections::BTreeSet;
use std::sync::Arc;

use anyhow::Context;
use link::{
    BatchPublisher, BatchPublisherOptions, Clock, ReceiverOptions, ReliableReceiver,
    StreamSelector, serve_batches,
};
use protocol::{DepthBatch, RobotId, StreamKind, TerrainPatch};
use tokio::sync::watch;
use tracing::{info, warn};
use zenoh::Session;

use crate::config::ServerConfig;
use crate::fusion::TeamTerrain;
use crate::store::BatchStore;

/// What the server did, for the mission report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ServerSummary {
    pub depth_batches: u64,
    pub depth_bytes: u64,
    pub points_fused: u64,
    pub patches: u64,
    pub patch_bytes: u64,
    pub patches_rejected: u64,
    pub batches_published: u64,
    pub rejected_inputs: u64,
}

/// Runs until `shutdown` turns true; returns what it did.
pub async fn run(
    config: ServerConfig,
    session: Session,
    clock: Clock,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<ServerSummary> {
    let store = Arc::new(match &config.database {
        Some(path) => {
            BatchStore::open(path).with_context(|| format!("opening {}", path.display()))?
        }
        None => BatchStore::in_memory(),
    });
    let mut terrain = TeamTerrain::new(config.geometry);
    terrain.restore(&store.all());
    if !store.is_empty() {
        info!(batches = store.len(), "restored the map from the database");
    }
    let selector = |stream| StreamSelector {
        team: config.team.clone(),
        stream,
        robot: None,
    };
    let mut depth = ReliableReceiver::<DepthBatch>::new(
        &session,
        selector(StreamKind::Depth),
        ReceiverOptions::default(),
    )
    .await?;
    let mut patches = ReliableReceiver::<TerrainPatch>::new(
        &session,
        selector(StreamKind::TerrainPatch),
        ReceiverOptions::default(),
    )
    .await?;
    let _queryable = serve_batches(&session, &config.team, store.clone()).await?;
    let publisher =
        BatchPublisher::new(&session, &config.team, BatchPublisherOptions::default()).await?;
    let mut ticker = tokio::time::interval(clock.wall_duration(config.batch_period_s));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut done_drones: BTreeSet<RobotId> = BTreeSet::new();
    let mut summary = ServerSummary::default();
    info!(
        team = config.team.as_str(),
        cells = config.geometry.cell_count(),
        "map-server running"
    );
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            Some(received) = depth.recv() => {
                let batch = received.message;
                summary.depth_batches += 1;
                summary.points_fused += batch.points_in_sensor.len() as u64;
                terrain.ingest_depth(&batch);
                if batch.flight_complete && done_drones.insert(batch.robot.clone()) {
                    info!(robot = batch.robot.as_str(), "drone finished its flight");
                    if done_drones.len() >= config.drones_expected {
                        terrain.mark_complete();
                    }
                }
            }
            Some(received) = patches.recv() => {
                summary.patches += 1;
                if let Err(e) = terrain.ingest_patch(&received.message) {
                    summary.patches_rejected += 1;
                    warn!(robot = received.robot.as_str(), "laser patch refused: {e}");
                }
            }
            _ = ticker.tick() => {
                if let Some(batch) = terrain.cut_batch(clock.now_secs()) {
                    store.append(batch.clone()).context("persisting a terrain batch")?;
                    publisher.publish(&batch).await?;
                    summary.batches_published += 1;
                    info!(batch = batch.batch.0, cells = batch.cells.len(), complete = batch.complete, "terrain batch published");
                }
            }
        }
    }
    let (d, p) = (depth.stats(), patches.stats());
    summary.depth_bytes = d.bytes;
    summary.patch_bytes = p.bytes;
    summary.rejected_inputs = d.rejected + p.rejected;
    Ok(summary)
}
