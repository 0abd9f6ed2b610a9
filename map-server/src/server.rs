//! The map-server's loop: take depth batches and laser patches off their acknowledged
//! streams, fuse them, cut a terrain batch every period, persist and publish it, and
//! answer requests for batches a walker missed. Keyframes go to the landmark back end,
//! whose rounds run in the loop; a batch carries what the latest round changed.

use std::collections::BTreeSet;
use std::sync::Arc;

use anyhow::Context;
use link::{
    BatchPublisher, BatchPublisherOptions, Clock, ReceiverOptions, ReliableReceiver,
    StreamSelector, serve_batches,
};
use protocol::{DepthBatch, Keyframe, RobotId, StreamKind, TerrainPatch};
use tokio::sync::watch;
use tracing::{info, warn};
use zenoh::Session;

use crate::config::ServerConfig;
use crate::fusion::TeamTerrain;
use crate::landmarks::{MappingSummary, TeamLandmarks};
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
    /// Inputs accepted before a restart but not yet in a batch, fused again at start.
    pub inputs_replayed: u64,
    /// Inputs accepted before a restart and received again (resent): not fused twice.
    pub inputs_repeated: u64,
    /// Keyframes the landmark back end was rebuilt from at start (after a restart).
    pub keyframes_restored: u64,
    pub keyframe_bytes: u64,
    pub mapping: MappingSummary,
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
    let mut landmarks = TeamLandmarks::new(config.backend);
    terrain.restore(&store.all());
    let mut done_drones: BTreeSet<RobotId> = BTreeSet::new();
    let mut summary = ServerSummary {
        keyframes_restored: restore_landmarks(&store, &mut landmarks)?,
        ..ServerSummary::default()
    };
    replay_pending(
        &store,
        &mut terrain,
        &mut landmarks,
        &mut done_drones,
        &mut summary,
    )?;
    if !store.is_empty() || summary.inputs_replayed > 0 {
        info!(
            batches = store.len(),
            inputs = summary.inputs_replayed,
            keyframes = summary.keyframes_restored,
            "restored the map from the database"
        );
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
    let mut keyframes = ReliableReceiver::<Keyframe>::new(
        &session,
        selector(StreamKind::Keyframes),
        ReceiverOptions::default(),
    )
    .await?;
    let _queryable = serve_batches(&session, &config.team, store.clone()).await?;
    let publisher =
        BatchPublisher::new(&session, &config.team, BatchPublisherOptions::default()).await?;
    let mut ticker = tokio::time::interval(clock.wall_duration(config.batch_period_s));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    info!(
        team = config.team.as_str(),
        cells = config.geometry.cell_count(),
        "map-server running"
    );
    let mut team = Team {
        store: &store,
        terrain: &mut terrain,
        landmarks: &mut landmarks,
        done_drones: &mut done_drones,
        summary: &mut summary,
    };
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            Some(received) = depth.recv() => team.depth(&received.message)?,
            Some(received) = patches.recv() => team.patch(&received.message)?,
            Some(received) = keyframes.recv() => team.keyframe(&received.message)?,
            _ = ticker.tick() => {
                let delta = tokio::task::block_in_place(|| team.landmarks.run_round());
                if delta.is_some() {
                    let landmarks = &*team.landmarks;
                    let moved = team.terrain.reanchor(|batch| landmarks.depth_pose(batch));
                    info!(cells = moved, "elevation re-anchored to the adjusted keyframes");
                }
                if team.done_drones.len() >= config.drones_expected
                    && team.landmarks.has_adjusted(team.done_drones)
                {
                    team.terrain.mark_complete();
                }
                if let Some(batch) = team.terrain.cut_batch(clock.now_secs(), delta.unwrap_or_default()) {
                    store.append(batch.clone()).context("persisting a terrain batch")?;
                    team.summary.batches_published += 1;
                    info!(batch = batch.batch.0, cells = batch.cells.len(), landmarks = batch.landmarks.len(), complete = batch.complete, "map batch published");
                    publisher.publish(batch);
                }
            }
        }
    }
    // Whatever the receivers acknowledged but this loop had not taken yet is persisted
    // before exiting: an acknowledged input must not be lost to a clean shutdown.
    while let Some(received) = depth.try_recv() {
        team.depth(&received.message)?;
    }
    while let Some(received) = patches.try_recv() {
        team.patch(&received.message)?;
    }
    while let Some(received) = keyframes.try_recv() {
        team.keyframe(&received.message)?;
    }
    let (d, p, k) = (depth.stats(), patches.stats(), keyframes.stats());
    summary.depth_bytes = d.bytes;
    summary.patch_bytes = p.bytes;
    summary.keyframe_bytes = k.bytes;
    summary.rejected_inputs = d.rejected + p.rejected + k.rejected;
    summary.mapping = landmarks.summary().clone();
    Ok(summary)
}

/// The server's state an input updates: persisted first, then fused (a repeat is
/// counted and dropped).
struct Team<'a> {
    store: &'a BatchStore,
    terrain: &'a mut TeamTerrain,
    landmarks: &'a mut TeamLandmarks,
    done_drones: &'a mut BTreeSet<RobotId>,
    summary: &'a mut ServerSummary,
}

impl Team<'_> {
    fn depth(&mut self, batch: &DepthBatch) -> anyhow::Result<()> {
        if self
            .store
            .accept_input(StreamKind::Depth, batch)
            .context("persisting a depth batch")?
        {
            fuse_depth(
                self.terrain,
                self.landmarks,
                self.done_drones,
                batch,
                self.summary,
            );
        } else {
            self.summary.inputs_repeated += 1;
        }
        Ok(())
    }

    fn patch(&mut self, patch: &TerrainPatch) -> anyhow::Result<()> {
        if self
            .store
            .accept_input(StreamKind::TerrainPatch, patch)
            .context("persisting a laser patch")?
        {
            fuse_patch(self.terrain, patch, self.summary);
        } else {
            self.summary.inputs_repeated += 1;
        }
        Ok(())
    }

    fn keyframe(&mut self, keyframe: &Keyframe) -> anyhow::Result<()> {
        if self
            .store
            .accept_input(StreamKind::Keyframes, keyframe)
            .context("persisting a keyframe")?
        {
            self.landmarks.ingest(keyframe);
        } else {
            self.summary.inputs_repeated += 1;
        }
        Ok(())
    }
}

fn fuse_depth(
    terrain: &mut TeamTerrain,
    landmarks: &TeamLandmarks,
    done_drones: &mut BTreeSet<RobotId>,
    batch: &DepthBatch,
    summary: &mut ServerSummary,
) {
    summary.depth_batches += 1;
    summary.points_fused += batch.points_in_sensor.len() as u64;
    terrain.ingest_depth(batch, landmarks.depth_pose(batch));
    if batch.flight_complete && done_drones.insert(batch.robot.clone()) {
        info!(robot = batch.robot.as_str(), "drone finished its flight");
    }
}

fn fuse_patch(terrain: &mut TeamTerrain, patch: &TerrainPatch, summary: &mut ServerSummary) {
    summary.patches += 1;
    if let Err(e) = terrain.ingest_patch(patch) {
        summary.patches_rejected += 1;
        warn!(robot = patch.robot.as_str(), "laser patch refused: {e}");
    }
}

/// Rebuilds the landmark back end from every keyframe stored before a restart (see
/// [`TeamLandmarks::restore`]); returns how many there were.
pub fn restore_landmarks(store: &BatchStore, landmarks: &mut TeamLandmarks) -> anyhow::Result<u64> {
    let keyframes: Vec<Keyframe> = store
        .keyframes()
        .context("reading stored keyframes")?
        .iter()
        .map(|input| input.decode())
        .collect::<Result<_, _>>()
        .context("a stored keyframe")?;
    if !keyframes.is_empty() {
        landmarks.restore(&keyframes, &served_landmarks(&store.all()));
    }
    Ok(keyframes.len() as u64)
}

/// The landmark ids a walker holds after applying `batches` in order.
fn served_landmarks(batches: &[protocol::MapBatch]) -> BTreeSet<u64> {
    let mut served = BTreeSet::new();
    for batch in batches {
        for id in &batch.removed_landmarks {
            served.remove(id);
        }
        served.extend(batch.landmarks.iter().map(|l| l.id));
    }
    served
}

/// Fuses the inputs accepted before a restart that no stored batch covers yet, so what
/// was accepted is not lost with the process.
fn replay_pending(
    store: &BatchStore,
    terrain: &mut TeamTerrain,
    landmarks: &mut TeamLandmarks,
    done_drones: &mut BTreeSet<RobotId>,
    summary: &mut ServerSummary,
) -> anyhow::Result<()> {
    for input in store.pending_inputs().context("reading pending inputs")? {
        match input.stream {
            StreamKind::Depth => {
                let batch: DepthBatch = input.decode().context("a stored depth batch")?;
                fuse_depth(terrain, landmarks, done_drones, &batch, summary);
            }
            StreamKind::Keyframes => {
                let keyframe: Keyframe = input.decode().context("a stored keyframe")?;
                landmarks.ingest(&keyframe);
            }
            StreamKind::TerrainPatch => {
                let patch: TerrainPatch = input.decode().context("a stored laser patch")?;
                fuse_patch(terrain, &patch, summary);
            }
            other => warn!(
                stream = other.as_str(),
                "stored input of an unexpected stream skipped"
            ),
        }
        summary.inputs_replayed += 1;
    }
    Ok(())
}
