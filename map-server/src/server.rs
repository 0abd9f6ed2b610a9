//! The map-server's loop: take depth batches, laser patches and keyframes off their
//! acknowledged streams, commit them to the database several at a time and only then
//! acknowledge them, fuse them, cut a map batch every period, persist and publish it, and
//! answer requests for batches and snapshots a walker missed. Keyframes go to the
//! landmark back end, whose rounds run in the loop; a batch carries what the latest round
//! changed.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use link::{
    BatchPublisher, BatchPublisherOptions, Clock, Received, ReceiverOptions, ReliableReceiver,
    StreamSelector, TeamSession, serve_batches,
};
use protocol::{DepthBatch, Keyframe, RobotId, StreamKind, TerrainPatch, WireMessage};
use tokio::sync::watch;
use tracing::{info, warn};
use zenoh::Session;

use crate::config::ServerConfig;
use crate::fusion::TeamTerrain;
use crate::landmarks::{MappingSummary, TeamLandmarks};
use crate::store::{BatchStore, Input, StoredInput};

/// What the server did, for the mission report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ServerSummary {
    pub depth_batches: u64,
    pub depth_bytes: u64,
    pub points_fused: u64,
    pub patches: u64,
    pub patch_bytes: u64,
    pub patches_rejected: u64,
    pub batches_published: u64,
    /// Encoded bytes of the batches cut (each published live once; fetches and
    /// snapshots come on top).
    pub batch_bytes: u64,
    pub rejected_inputs: u64,
    /// Inputs accepted before a restart that no stored batch covered, fused again at start.
    pub inputs_replayed: u64,
    /// Inputs accepted before and received again (resent): acknowledged, not taken twice.
    pub inputs_repeated: u64,
    /// Inputs committed to the database, and the transactions that committed them.
    pub inputs_committed: u64,
    pub commits: u64,
    /// Inputs found in the database at start (after a restart).
    pub inputs_restored: u64,
    /// Keyframes the landmark back end was rebuilt from at start (after a restart).
    pub keyframes_restored: u64,
    pub keyframe_bytes: u64,
    #[serde(skip_deserializing)]
    pub mapping: MappingSummary,
}

/// Inputs taken off the streams in one turn of the loop and committed together: one
/// transaction (one disk sync) for up to this many.
const MAX_INPUTS_PER_COMMIT: usize = 256;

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
    let mut done_drones: BTreeSet<RobotId> = BTreeSet::new();
    let mut summary = ServerSummary::default();
    let mut state = Team {
        store: &store,
        terrain: &mut terrain,
        landmarks: &mut landmarks,
        done_drones: &mut done_drones,
        summary: &mut summary,
        reanchor_due: false,
    };
    // A restart re-anchors once: frames that waited for their keyframe, and frames whose
    // keyframes the rebuilt back end moved, are fused where they belong now.
    state.reanchor_due = state.restore()?;
    let team = TeamSession::fixed(session.clone());
    let selector = |stream| StreamSelector {
        team: config.team.clone(),
        stream,
        robot: None,
    };
    let mut streams = Streams {
        depth: ReliableReceiver::new(
            &team,
            selector(StreamKind::Depth),
            ReceiverOptions::default(),
        )
        .await?,
        patches: ReliableReceiver::new(
            &team,
            selector(StreamKind::TerrainPatch),
            ReceiverOptions::default(),
        )
        .await?,
        keyframes: ReliableReceiver::new(
            &team,
            selector(StreamKind::Keyframes),
            ReceiverOptions::default(),
        )
        .await?,
    };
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
    let mut peers = PeerWatch::new();
    loop {
        let first = tokio::select! {
            _ = shutdown.changed() => break,
            Some(r) = streams.depth.recv() => Some(Arrived::Depth(r)),
            Some(r) = streams.patches.recv() => Some(Arrived::Patch(r)),
            Some(r) = streams.keyframes.recv() => Some(Arrived::Keyframe(r)),
            _ = ticker.tick() => None,
        };
        match first {
            Some(arrived) => {
                peers.input();
                let mut turn = vec![arrived];
                streams.drain_into(&mut turn, MAX_INPUTS_PER_COMMIT);
                state.commit_and_take(turn, &streams)?;
            }
            None => {
                peers.log();
                state.tick(&config, &clock, &publisher)?;
            }
        }
    }
    // Whatever the receivers delivered but this loop had not taken yet is committed (and
    // acknowledged) before exiting.
    let mut last = Vec::new();
    streams.drain_into(&mut last, usize::MAX);
    state.commit_and_take(last, &streams)?;
    let (d, p, k) = (
        streams.depth.stats(),
        streams.patches.stats(),
        streams.keyframes.stats(),
    );
    summary.depth_bytes = d.bytes;
    summary.patch_bytes = p.bytes;
    summary.keyframe_bytes = k.bytes;
    summary.rejected_inputs = d.rejected + p.rejected + k.rejected;
    summary.mapping = landmarks.summary().clone();
    Ok(summary)
}

/// The server's three input streams.
struct Streams {
    depth: ReliableReceiver<DepthBatch>,
    patches: ReliableReceiver<TerrainPatch>,
    keyframes: ReliableReceiver<Keyframe>,
}

impl Streams {
    /// Adds what the receivers already hold, up to `max` inputs in all.
    fn drain_into(&mut self, turn: &mut Vec<Arrived>, max: usize) {
        while turn.len() < max {
            let before = turn.len();
            turn.extend(self.depth.try_recv().map(Arrived::Depth));
            turn.extend(self.patches.try_recv().map(Arrived::Patch));
            turn.extend(self.keyframes.try_recv().map(Arrived::Keyframe));
            if turn.len() == before {
                break;
            }
        }
    }

    fn acknowledge(&self, arrived: &Arrived) {
        match arrived {
            Arrived::Depth(r) => self.depth.acknowledge(&r.robot, r.seq),
            Arrived::Patch(r) => self.patches.acknowledge(&r.robot, r.seq),
            Arrived::Keyframe(r) => self.keyframes.acknowledge(&r.robot, r.seq),
        }
    }
}

/// One input off a stream, not yet committed.
enum Arrived {
    Depth(Received<DepthBatch>),
    Patch(Received<TerrainPatch>),
    Keyframe(Received<Keyframe>),
}

impl Arrived {
    fn to_input(&self) -> anyhow::Result<Input> {
        fn input<M: WireMessage>(stream: StreamKind, r: &Received<M>) -> anyhow::Result<Input> {
            Ok(Input {
                stream,
                robot: r.robot.clone(),
                seq: r.seq,
                bytes: protocol::encode(&r.message).context("encoding a received input")?,
            })
        }
        match self {
            Arrived::Depth(r) => input(StreamKind::Depth, r),
            Arrived::Patch(r) => input(StreamKind::TerrainPatch, r),
            Arrived::Keyframe(r) => input(StreamKind::Keyframes, r),
        }
    }
}

/// Says every half minute while no robot input has come for that long, so a server that
/// nobody reaches says so instead of waiting in silence.
struct PeerWatch {
    last_input: Instant,
    next_log: Instant,
    any_input: bool,
}

impl PeerWatch {
    const QUIET: Duration = Duration::from_secs(30);

    fn new() -> Self {
        Self {
            last_input: Instant::now(),
            next_log: Instant::now() + Self::QUIET,
            any_input: false,
        }
    }

    fn input(&mut self) {
        self.last_input = Instant::now();
        self.any_input = true;
    }

    fn log(&mut self) {
        let now = Instant::now();
        if now < self.next_log || now.duration_since(self.last_input) < Self::QUIET {
            return;
        }
        self.next_log = now + Self::QUIET;
        if self.any_input {
            info!(
                silent_s = now.duration_since(self.last_input).as_secs(),
                "waiting for robots: no input lately"
            );
        } else {
            info!("waiting for robots: no input yet");
        }
    }
}

/// The server's state an input updates: committed first, then fused (a repeat is
/// counted and dropped).
struct Team<'a> {
    store: &'a BatchStore,
    terrain: &'a mut TeamTerrain,
    landmarks: &'a mut TeamLandmarks,
    done_drones: &'a mut BTreeSet<RobotId>,
    summary: &'a mut ServerSummary,
    reanchor_due: bool,
}

impl Team<'_> {
    /// Commits one turn's inputs in one transaction, acknowledges every one of them
    /// (repeats too: their ack was lost), and fuses the new ones.
    fn commit_and_take(&mut self, turn: Vec<Arrived>, streams: &Streams) -> anyhow::Result<()> {
        if turn.is_empty() {
            return Ok(());
        }
        let inputs = turn
            .iter()
            .map(Arrived::to_input)
            .collect::<anyhow::Result<Vec<_>>>()?;
        let fresh = self
            .store
            .accept_inputs(&inputs)
            .context("committing inputs")?;
        self.summary.commits += 1;
        self.summary.inputs_committed += fresh.iter().filter(|&&f| f).count() as u64;
        for (arrived, fresh) in turn.iter().zip(fresh) {
            streams.acknowledge(arrived);
            if !fresh {
                self.summary.inputs_repeated += 1;
                continue;
            }
            match arrived {
                Arrived::Depth(r) => self.fuse_depth(&r.message),
                Arrived::Patch(r) => self.fuse_patch(&r.message),
                Arrived::Keyframe(r) => self.landmarks.ingest(&r.message),
            }
        }
        Ok(())
    }

    /// A batch period: run the back end's round if due, re-anchor the elevation when it
    /// moved keyframes, and cut, persist and publish the next batch.
    fn tick(
        &mut self,
        config: &ServerConfig,
        clock: &Clock,
        publisher: &BatchPublisher,
    ) -> anyhow::Result<()> {
        let delta = tokio::task::block_in_place(|| self.landmarks.run_round());
        if delta.is_some() || std::mem::take(&mut self.reanchor_due) {
            let landmarks = &*self.landmarks;
            let moved = self.terrain.reanchor(|batch| landmarks.depth_pose(batch));
            info!(
                cells = moved,
                "elevation re-anchored to the adjusted keyframes"
            );
        }
        if self.done_drones.len() >= config.drones_expected
            && self.landmarks.has_adjusted(self.done_drones)
        {
            self.terrain.mark_complete();
        }
        let id = self.store.next_id();
        let covered = self.inputs_held();
        if let Some(batch) = self
            .terrain
            .cut_batch(id, clock.now_secs(), delta.unwrap_or_default())
        {
            let bytes = protocol::encode(&batch).map(|b| b.len()).unwrap_or(0);
            self.store
                .append(batch.clone(), covered)
                .context("persisting a map batch")?;
            self.summary.batches_published += 1;
            self.summary.batch_bytes += bytes as u64;
            info!(
                batch = batch.batch.0,
                cells = batch.cells.len(),
                landmarks = batch.landmarks.len(),
                complete = batch.complete,
                "map batch published"
            );
            publisher.publish(batch);
        }
        Ok(())
    }

    /// How many inputs the database holds now: what a batch cut now covers.
    fn inputs_held(&self) -> u64 {
        self.summary.inputs_restored + self.summary.inputs_committed
    }

    fn fuse_depth(&mut self, batch: &DepthBatch) {
        self.summary.depth_batches += 1;
        self.summary.points_fused += batch.points_in_sensor.len() as u64;
        self.terrain
            .ingest_depth(batch, self.landmarks.depth_pose(batch));
        self.note_flight_end(batch);
    }

    fn note_flight_end(&mut self, batch: &DepthBatch) {
        if batch.flight_complete && self.done_drones.insert(batch.robot.clone()) {
            info!(robot = batch.robot.as_str(), "drone finished its flight");
        }
    }

    fn fuse_patch(&mut self, patch: &TerrainPatch) {
        self.summary.patches += 1;
        if let Err(e) = self.terrain.ingest_patch(patch) {
            self.summary.patches_rejected += 1;
            warn!(robot = patch.robot.as_str(), "laser patch refused: {e}");
        }
    }

    /// Rebuilds the state of a server that ran before on this database: the served map
    /// from the stored batches, the landmark back end from every keyframe, the inputs
    /// the batches cover kept for re-anchoring, and the ones after them fused again.
    /// True when there was anything to restore.
    fn restore(&mut self) -> anyhow::Result<bool> {
        let batches = self.store.all();
        self.terrain.restore(&batches);
        let inputs = self.store.inputs().context("reading stored inputs")?;
        if batches.is_empty() && inputs.is_empty() {
            return Ok(false);
        }
        let covered = self
            .store
            .covered_inputs()
            .context("reading stored inputs")?;
        self.summary.keyframes_restored = restore_landmarks(&inputs, &batches, self.landmarks)?;
        for input in inputs.iter().filter(|i| i.stream != StreamKind::Keyframes) {
            self.restore_input(input, input.index >= covered)?;
        }
        self.summary.inputs_restored = inputs.len() as u64;
        info!(
            batches = batches.len(),
            inputs = inputs.len(),
            replayed = self.summary.inputs_replayed,
            keyframes = self.summary.keyframes_restored,
            "restored the map from the database"
        );
        Ok(true)
    }

    /// One stored depth frame or laser patch: fused again when no stored batch holds
    /// it (`replay`), else only kept for re-anchoring.
    fn restore_input(&mut self, input: &StoredInput, replay: bool) -> anyhow::Result<()> {
        match input.stream {
            StreamKind::Depth => {
                let batch: DepthBatch = input.decode().context("a stored depth batch")?;
                if replay {
                    self.fuse_depth(&batch);
                } else {
                    self.terrain.keep_fused_depth(&batch);
                    self.note_flight_end(&batch);
                }
            }
            StreamKind::TerrainPatch => {
                let patch: TerrainPatch = input.decode().context("a stored laser patch")?;
                if replay {
                    self.fuse_patch(&patch);
                } else if let Err(e) = self.terrain.keep_fused_patch(&patch) {
                    warn!("stored laser patch skipped: {e}");
                }
            }
            other => warn!(
                stream = other.as_str(),
                "stored input of an unexpected stream skipped"
            ),
        }
        if replay {
            self.summary.inputs_replayed += 1;
        }
        Ok(())
    }
}

/// Rebuilds the landmark back end after a restart from the stored keyframes among
/// `inputs` (see [`TeamLandmarks::restore`]), replacing what `batches` served; returns how
/// many keyframes there were.
pub fn restore_landmarks(
    inputs: &[StoredInput],
    batches: &[protocol::MapBatch],
    landmarks: &mut TeamLandmarks,
) -> anyhow::Result<u64> {
    let keyframes: Vec<Keyframe> = inputs
        .iter()
        .filter(|i| i.stream == StreamKind::Keyframes)
        .map(StoredInput::decode)
        .collect::<Result<_, _>>()
        .context("a stored keyframe")?;
    if !keyframes.is_empty() {
        landmarks.restore(&keyframes, &served_landmarks(batches));
    }
    Ok(keyframes.len() as u64)
}

/// The landmark ids a walker holds after applying `batches` in order.
fn served_landmarks(batches: &[protocol::MapBatch]) -> BTreeSet<u64> {
    let mut served = BTreeSet::new();
    for batch in batches {
        if batch.base.is_none() {
            served.clear();
        }
        for id in &batch.removed_landmarks {
            served.remove(id);
        }
        served.extend(batch.landmarks.iter().map(|l| l.id));
    }
    served
}
