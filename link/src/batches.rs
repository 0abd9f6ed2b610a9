//! Map batches: publishing, re-fetching by id, snapshots, and catching up on the walker.
//!
//! The server publishes each [`MapBatch`] as chunks on
//! `tandem/<team>/server/map_batch` (`Block`, `DataLow`) and announces the newest id
//! every second on `tandem/<team>/server/batch_announce` (small, express). Batches are not
//! acknowledged: a walker that misses one (late start, partition, dropped chunk) notices a
//! gap in the `base` chain or a newer announced id and fetches what it lacks from the
//! queryable on `tandem/<team>/server/batches/*` ([`serve_batches`], [`fetch_batch`]). A
//! walker that starts late, restarts, or is many batches behind fetches one snapshot
//! instead ([`fetch_snapshot`]: the whole served map as one batch with no base, at the id
//! it is current to) and follows the live batches from there. [`BatchFollower`] does that
//! bookkeeping; [`follow_batches`] runs it on a task of its own, and reports a stalled
//! session when the server's announcements stop.

use crate::LinkError;
use crate::blocking::off_workers;
use crate::reliable::lock;
use crate::team_session::TeamSession;
use protocol::keys::{self, BatchQuery};
use protocol::{
    BatchAnnounce, BatchId, CellWire, Chunk, ChunkOutcome, GridGeometryWire, LandmarkWire,
    MapBatch, Reassembler, ReassemblerLimits, RobotId, Seq, StreamKind, TeamId,
    TrajectoryCorrection, decode, encode, split,
};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tokio_util::task::AbortOnDropHandle;
use zenoh::bytes::ZBytes;
use zenoh::handlers::FifoChannel;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{ConsolidationMode, Query};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// Error-reply payload meaning "no such batch".
const NOT_FOUND: &str = "not_found";
/// Replies buffered per fetch (a batch of 28 MiB in 32 KiB chunks is ~900).
const FETCH_REPLY_QUEUE: usize = 2048;
/// Queries buffered by the batch server.
const QUERY_QUEUE: usize = 64;
/// Chunk size of batch publications and replies.
const BATCH_CHUNK_BYTES: usize = 32 << 10;

/// A failure of the store behind [`serve_batches`] (for example the database).
pub type StoreError = Box<dyn std::error::Error + Send + Sync>;

/// Where the server keeps published batches.
pub trait BatchStore: Send + Sync + 'static {
    /// The batch with `id`, `None` if there is none.
    fn batch(&self, id: BatchId) -> Result<Option<MapBatch>, StoreError>;
    /// The newest batch id, `None` before the first batch.
    fn latest(&self) -> Result<Option<BatchId>, StoreError>;
    /// The whole served map as one batch (see [`ServedMap::snapshot`]); `None` before
    /// the first batch.
    fn snapshot(&self) -> Result<Option<MapBatch>, StoreError>;
}

/// What a walker holds after applying every batch in chain order, kept up to date batch
/// by batch, so that it can be served as one snapshot.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServedMap {
    latest: Option<BatchId>,
    stamp_secs: f64,
    geometry: Option<GridGeometryWire>,
    /// Height and variance per cell of `geometry`, NaN where nothing was served.
    cells: Vec<(f32, f32)>,
    landmarks: BTreeMap<u64, LandmarkWire>,
    corrections: BTreeMap<RobotId, TrajectoryCorrection>,
    complete: bool,
}

impl ServedMap {
    /// Applies the next batch of the chain. A batch without a base starts over (it is
    /// the whole map since the empty one), as does one on another grid.
    pub fn apply(&mut self, batch: &MapBatch) {
        let cell_count = batch.geometry.cols as usize * batch.geometry.rows as usize;
        if batch.base.is_none() || self.geometry != Some(batch.geometry) {
            self.cells = vec![(f32::NAN, f32::NAN); cell_count];
            self.landmarks.clear();
            self.corrections.clear();
            self.complete = false;
            self.geometry = Some(batch.geometry);
        }
        for cell in &batch.cells {
            if let Some(slot) = self.cells.get_mut(cell.index as usize) {
                *slot = (cell.height_m, cell.variance_m2);
            }
        }
        for id in &batch.removed_landmarks {
            self.landmarks.remove(id);
        }
        for landmark in &batch.landmarks {
            self.landmarks.insert(landmark.id, *landmark);
        }
        for correction in &batch.corrections {
            self.corrections
                .insert(correction.robot.clone(), correction.clone());
        }
        self.complete |= batch.complete;
        self.stamp_secs = batch.stamp_secs;
        self.latest = Some(batch.batch);
    }

    /// The newest batch applied.
    pub fn latest(&self) -> Option<BatchId> {
        self.latest
    }

    /// Everything served so far as one batch: the newest id, no base (a walker applies it
    /// whatever it holds), every served cell, landmark and correction.
    pub fn snapshot(&self) -> Option<MapBatch> {
        Some(MapBatch {
            batch: self.latest?,
            base: None,
            stamp_secs: self.stamp_secs,
            geometry: self.geometry?,
            cells: self
                .cells
                .iter()
                .enumerate()
                .filter(|(_, (h, _))| !h.is_nan())
                .map(|(index, &(height_m, variance_m2))| CellWire {
                    index: index as u32,
                    height_m,
                    variance_m2,
                })
                .collect(),
            complete: self.complete,
            landmarks: self.landmarks.values().copied().collect(),
            removed_landmarks: Vec::new(),
            corrections: self.corrections.values().cloned().collect(),
        })
    }
}

/// An in-memory [`BatchStore`] (for tests and for servers that persist elsewhere).
#[derive(Default)]
pub struct MemoryBatchStore {
    batches: RwLock<BTreeMap<BatchId, MapBatch>>,
}

impl MemoryBatchStore {
    pub fn insert(&self, batch: MapBatch) {
        self.write().insert(batch.batch, batch);
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, BTreeMap<BatchId, MapBatch>> {
        self.batches
            .read()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, BTreeMap<BatchId, MapBatch>> {
        self.batches
            .write()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl BatchStore for MemoryBatchStore {
    fn batch(&self, id: BatchId) -> Result<Option<MapBatch>, StoreError> {
        Ok(self.read().get(&id).cloned())
    }

    fn latest(&self) -> Result<Option<BatchId>, StoreError> {
        Ok(self.read().keys().next_back().copied())
    }

    /// Folds the chain that ends at the newest batch.
    fn snapshot(&self) -> Result<Option<MapBatch>, StoreError> {
        let batches = self.read();
        let mut chain = Vec::new();
        let mut next = batches.keys().next_back().copied();
        while let Some(batch) = next.and_then(|id| batches.get(&id)) {
            chain.push(batch);
            next = batch.base;
        }
        let mut served = ServedMap::default();
        for batch in chain.into_iter().rev() {
            served.apply(batch);
        }
        Ok(served.snapshot())
    }
}

fn batch_frames(batch: &MapBatch) -> Result<Vec<ZBytes>, LinkError> {
    let payload = encode(batch)?;
    split(Seq(batch.batch.0), &payload, BATCH_CHUNK_BYTES)?
        .iter()
        .map(|chunk| encode(chunk).map(ZBytes::from).map_err(LinkError::from))
        .collect()
}

/// The running batch queryable; dropping it stops answering.
pub struct BatchServer {
    _task: AbortOnDropHandle<()>,
}

/// Queries answered at once; more wait in the queryable's queue (and beyond it are
/// dropped by Zenoh), so a burst of queries costs a bounded number of tasks.
const ANSWER_WORKERS: usize = 4;

/// Answers `tandem/<team>/server/batches/<id>`, `.../latest` and `.../snapshot` from
/// `store`: the batch as chunk replies, or an error reply `not_found`. A few workers
/// answer side by side, so a reply blocked towards a partitioned walker does not hold up
/// the others.
pub async fn serve_batches(
    session: &Session,
    team: &TeamId,
    store: Arc<dyn BatchStore>,
) -> Result<BatchServer, LinkError> {
    let queryable = Arc::new(
        session
            .declare_queryable(keys::batches_queryable(team))
            .with(FifoChannel::new(QUERY_QUEUE))
            .await?,
    );
    let snapshots = Arc::new(Mutex::new(None::<(BatchId, Arc<Vec<ZBytes>>)>));
    let task = tokio::spawn(async move {
        let workers = (0..ANSWER_WORKERS).map(|_| {
            let (queryable, store, snapshots) =
                (queryable.clone(), store.clone(), snapshots.clone());
            tokio::spawn(async move {
                while let Ok(query) = queryable.recv_async().await {
                    if let Err(e) = answer(&query, store.as_ref(), &snapshots).await {
                        tracing::warn!(selector = %query.selector(), "batch query not answered: {e}");
                    }
                }
            })
        });
        let workers: Vec<_> = workers.map(AbortOnDropHandle::new).collect();
        for worker in workers {
            let _ = worker.await;
        }
    });
    Ok(BatchServer {
        _task: AbortOnDropHandle::new(task),
    })
}

type SnapshotCache = Mutex<Option<(BatchId, Arc<Vec<ZBytes>>)>>;

async fn answer(
    query: &Query,
    store: &dyn BatchStore,
    snapshots: &SnapshotCache,
) -> Result<(), LinkError> {
    let remote = |e: StoreError| LinkError::Remote(e.to_string());
    let Some(what) = keys::parse_batch_query(query.key_expr().as_str()) else {
        query.reply_err("bad batch query").await?;
        return Ok(());
    };
    let id = match what {
        BatchQuery::Id(id) => Some(id),
        BatchQuery::Latest => store.latest().map_err(remote)?,
        BatchQuery::Snapshot => None,
    };
    let frames = match (what, id) {
        (BatchQuery::Snapshot, _) => snapshot_frames(store, snapshots)?,
        (_, Some(id)) => match store.batch(id).map_err(remote)? {
            Some(batch) => Some(Arc::new(batch_frames(&batch)?)),
            None => None,
        },
        (_, None) => None,
    };
    let query = query.clone();
    let Some(frames) = frames else {
        return off_workers(move || query.reply_err(NOT_FOUND).wait()).await;
    };
    off_workers(move || {
        frames
            .iter()
            .try_for_each(|frame| query.reply(query.key_expr().clone(), frame.clone()).wait())
    })
    .await
}

/// The snapshot's frames, built once per newest batch id and shared by every walker
/// that asks for it until the next batch.
fn snapshot_frames(
    store: &dyn BatchStore,
    cache: &SnapshotCache,
) -> Result<Option<Arc<Vec<ZBytes>>>, LinkError> {
    let latest = store
        .latest()
        .map_err(|e| LinkError::Remote(e.to_string()))?;
    if let Some((id, frames)) = lock(cache).as_ref()
        && Some(*id) == latest
    {
        return Ok(Some(frames.clone()));
    }
    let Some(snapshot) = store
        .snapshot()
        .map_err(|e| LinkError::Remote(e.to_string()))?
    else {
        return Ok(None);
    };
    let frames = Arc::new(batch_frames(&snapshot)?);
    *lock(cache) = Some((snapshot.batch, frames.clone()));
    Ok(Some(frames))
}

/// Fetches batch `id`. `Ok(None)`: the server has no such batch.
///
/// Errors: [`LinkError::NoReply`] if no server answered within `timeout`,
/// [`LinkError::IncompleteReply`] if the reply was cut short or inconsistent.
pub async fn fetch_batch(
    session: &Session,
    team: &TeamId,
    id: BatchId,
    timeout: Duration,
) -> Result<Option<MapBatch>, LinkError> {
    let started = Instant::now();
    let batch = fetch(session, team, BatchQuery::Id(id), timeout).await;
    tracing::debug!(
        id = id.0,
        ok = batch.is_ok(),
        elapsed_ms = started.elapsed().as_millis() as u64,
        "batch fetched"
    );
    match batch? {
        Some(b) if b.batch != id => Err(LinkError::IncompleteReply),
        other => Ok(other),
    }
}

/// Fetches the whole served map as one batch; `Ok(None)` before the first batch.
pub async fn fetch_snapshot(
    session: &Session,
    team: &TeamId,
    timeout: Duration,
) -> Result<Option<MapBatch>, LinkError> {
    let snapshot = fetch(session, team, BatchQuery::Snapshot, timeout).await?;
    if let Some(s) = &snapshot {
        tracing::info!(
            batch = s.batch.0,
            cells = s.cells.len(),
            landmarks = s.landmarks.len(),
            "map snapshot fetched"
        );
    }
    Ok(snapshot)
}

/// Fetches the newest batch; `Ok(None)` before the first one.
pub async fn fetch_latest_batch(
    session: &Session,
    team: &TeamId,
    timeout: Duration,
) -> Result<Option<MapBatch>, LinkError> {
    fetch(session, team, BatchQuery::Latest, timeout).await
}

async fn fetch(
    session: &Session,
    team: &TeamId,
    query: BatchQuery,
    timeout: Duration,
) -> Result<Option<MapBatch>, LinkError> {
    let (session, selector) = (session.clone(), keys::batch_query(team, query));
    let replies = off_workers(move || {
        session
            .get(selector)
            .congestion_control(CongestionControl::Block)
            .priority(Priority::DataLow)
            // All chunk replies share one key; any consolidation would keep only one.
            .consolidation(ConsolidationMode::None)
            .timeout(timeout)
            .with(FifoChannel::new(FETCH_REPLY_QUEUE))
            .wait()
    })
    .await?;
    let mut reassembler = Reassembler::<()>::new(ReassemblerLimits {
        max_in_flight: 1,
        ..ReassemblerLimits::default()
    });
    let mut answered = false;
    while let Ok(reply) = replies.recv_async().await {
        answered = true;
        let sample = match reply.result() {
            Ok(sample) => sample,
            Err(err) if err.payload().to_bytes().as_ref() == NOT_FOUND.as_bytes() => {
                return Ok(None);
            }
            Err(err) => {
                return Err(LinkError::Remote(
                    String::from_utf8_lossy(&err.payload().to_bytes()).into_owned(),
                ));
            }
        };
        let chunk = decode::<Chunk>(&sample.payload().to_bytes())?;
        if let ChunkOutcome::Complete(payload) = reassembler.accept((), chunk, Instant::now())? {
            return Ok(Some(decode::<MapBatch>(&payload)?));
        }
    }
    Err(if answered {
        LinkError::IncompleteReply
    } else {
        LinkError::NoReply
    })
}

/// Tuning of a [`BatchPublisher`].
#[derive(Debug, Clone, PartialEq)]
pub struct BatchPublisherOptions {
    /// The latest id is announced again this often, so walkers notice what they missed.
    pub announce_period: Duration,
}

impl Default for BatchPublisherOptions {
    fn default() -> Self {
        Self {
            announce_period: Duration::from_secs(1),
        }
    }
}

/// Batches waiting for live publication; when a congested link holds more back, the
/// newest are announced only and walkers fetch them.
const LIVE_QUEUE: usize = 4;

/// Publishes new batches and announces the latest id, on tasks of its own: a walker
/// whose link is congested or cut slows only the live copy, never the caller.
pub struct BatchPublisher {
    live: mpsc::Sender<MapBatch>,
    latest: Arc<Mutex<Option<BatchId>>>,
    _publish_task: AbortOnDropHandle<()>,
    _announce_task: AbortOnDropHandle<()>,
}

impl BatchPublisher {
    pub async fn new(
        session: &Session,
        team: &TeamId,
        options: BatchPublisherOptions,
    ) -> Result<Self, LinkError> {
        let batches = session
            .declare_publisher(keys::server_stream(team, StreamKind::MapBatch))
            .congestion_control(CongestionControl::Block)
            .priority(Priority::DataLow)
            .await?;
        let announce = session
            .declare_publisher(keys::server_stream(team, StreamKind::BatchAnnounce))
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::Data)
            .express(true)
            .await?;
        let latest = Arc::new(Mutex::new(None));
        let (live, queue) = mpsc::channel(LIVE_QUEUE);
        let publish_task = AbortOnDropHandle::new(tokio::spawn(publish_loop(
            Arc::new(batches),
            queue,
            latest.clone(),
        )));
        let announce_task = AbortOnDropHandle::new(tokio::spawn(announce_loop(
            announce,
            latest.clone(),
            options.announce_period,
        )));
        Ok(Self {
            live,
            latest,
            _publish_task: publish_task,
            _announce_task: announce_task,
        })
    }

    /// Queues `batch` for live publication (chunked, blocking under congestion) and
    /// returns at once. Store the batch (for [`serve_batches`]) before publishing it.
    ///
    /// Its id is announced once its chunks are out, so a walker does not fetch what is
    /// still on its way; when the live queue is full it is announced now instead.
    pub fn publish(&self, batch: MapBatch) {
        let id = batch.batch;
        if let Err(mpsc::error::TrySendError::Full(_)) = self.live.try_send(batch) {
            tracing::debug!(
                batch = id.0,
                "live publication skipped behind a congested link; announced for fetching"
            );
            raise_latest(&self.latest, id);
        }
    }
}

fn raise_latest(latest: &Mutex<Option<BatchId>>, id: BatchId) {
    let mut latest = lock(latest);
    *latest = Some(latest.map_or(id, |l| l.max(id)));
}

async fn publish_loop(
    batches: Arc<Publisher<'static>>,
    mut queue: mpsc::Receiver<MapBatch>,
    latest: Arc<Mutex<Option<BatchId>>>,
) {
    while let Some(batch) = queue.recv().await {
        let result = match batch_frames(&batch) {
            Ok(frames) => publish_frames(&batches, frames).await,
            Err(e) => Err(e),
        };
        if let Err(e) = result {
            tracing::warn!(
                batch = batch.batch.0,
                "live batch publication failed (walkers fetch it): {e}"
            );
        }
        raise_latest(&latest, batch.batch);
    }
}

async fn publish_frames(
    batches: &Arc<Publisher<'static>>,
    frames: Vec<ZBytes>,
) -> Result<(), LinkError> {
    let batches = batches.clone();
    off_workers(move || {
        frames
            .into_iter()
            .try_for_each(|frame| batches.put(frame).wait())
    })
    .await
}

async fn announce_loop(
    announce: Publisher<'static>,
    latest: Arc<Mutex<Option<BatchId>>>,
    period: Duration,
) {
    let mut ticker = tokio::time::interval(period.max(Duration::from_millis(10)));
    loop {
        ticker.tick().await;
        // Announced before the first batch too: a walker hears the server is there.
        let latest = *lock(&latest);
        let result = match encode(&BatchAnnounce { latest }) {
            Ok(bytes) => announce.put(bytes).await.map_err(LinkError::from),
            Err(e) => Err(e.into()),
        };
        if let Err(e) = result {
            tracing::warn!("batch announce failed: {e}");
        }
    }
}

/// What a walker hears from the server.
#[derive(Debug, Clone, PartialEq)]
pub enum BatchEvent {
    Batch(MapBatch),
    /// The newest batch id (`None`: the server has published none yet).
    Announce(Option<BatchId>),
}

/// Live batches and announcements, decoded and validated (invalid data is logged and
/// dropped), on whichever session the team uses now.
pub struct BatchSubscriber {
    events: mpsc::Receiver<BatchEvent>,
    _task: AbortOnDropHandle<()>,
}

impl BatchSubscriber {
    pub async fn recv(&mut self) -> Option<BatchEvent> {
        self.events.recv().await
    }
}

/// Subscribes to a team's batches and announcements, and again on every session that
/// replaces the current one. `queue` bounds the samples held between Zenoh and the
/// decoder; a dropped sample is repaired by [`BatchFollower`].
pub async fn subscribe_batches(
    team: &TeamSession,
    team_id: &TeamId,
    queue: usize,
) -> Result<BatchSubscriber, LinkError> {
    let (raw_tx, raw_rx) = mpsc::channel::<Vec<u8>>(queue.max(1));
    let (event_tx, events) = mpsc::channel(queue.max(1));
    let mut sessions = team.watch();
    let session = sessions.borrow_and_update().0.clone();
    let mut subscribers = declare_batch_subscribers(&session, team_id, &raw_tx, &event_tx).await?;
    let team_id = team_id.clone();
    let task = AbortOnDropHandle::new(tokio::spawn(async move {
        let intake = AbortOnDropHandle::new(tokio::spawn(batch_intake(raw_rx, event_tx.clone())));
        while sessions.changed().await.is_ok() {
            let session = sessions.borrow_and_update().0.clone();
            match declare_batch_subscribers(&session, &team_id, &raw_tx, &event_tx).await {
                Ok(new) => subscribers = new,
                Err(e) => tracing::warn!("subscribing to batches on the new session failed: {e}"),
            }
        }
        drop((subscribers, intake));
    }));
    Ok(BatchSubscriber {
        events,
        _task: task,
    })
}

async fn declare_batch_subscribers(
    session: &Session,
    team: &TeamId,
    raw_tx: &mpsc::Sender<Vec<u8>>,
    event_tx: &mpsc::Sender<BatchEvent>,
) -> Result<[Subscriber<()>; 2], LinkError> {
    let raw_tx = raw_tx.clone();
    let batches = session
        .declare_subscriber(keys::server_stream(team, StreamKind::MapBatch))
        .callback(move |sample: Sample| {
            if raw_tx
                .try_send(sample.payload().to_bytes().into_owned())
                .is_err()
            {
                tracing::warn!("batch chunk dropped: queue full (will be re-fetched)");
            }
        })
        .await?;
    let announce_tx = event_tx.clone();
    let announces = session
        .declare_subscriber(keys::server_stream(team, StreamKind::BatchAnnounce))
        .callback(move |sample: Sample| {
            match decode::<BatchAnnounce>(&sample.payload().to_bytes()) {
                Ok(a) => {
                    // A full queue means the consumer is behind; the next announce repeats it.
                    let _ = announce_tx.try_send(BatchEvent::Announce(a.latest));
                }
                Err(e) => tracing::warn!("invalid batch announce dropped: {e}"),
            }
        })
        .await?;
    Ok([batches, announces])
}

async fn batch_intake(mut raw_rx: mpsc::Receiver<Vec<u8>>, event_tx: mpsc::Sender<BatchEvent>) {
    let mut reassembler = Reassembler::<()>::new(ReassemblerLimits::default());
    while let Some(bytes) = raw_rx.recv().await {
        let outcome = decode::<Chunk>(&bytes)
            .map_err(LinkError::from)
            .and_then(|chunk| Ok(reassembler.accept((), chunk, Instant::now())?));
        let batch = match outcome {
            Ok(ChunkOutcome::Complete(payload)) => decode::<MapBatch>(&payload),
            Ok(_) => continue,
            Err(e) => {
                tracing::warn!("invalid batch chunk dropped: {e}");
                continue;
            }
        };
        match batch {
            Ok(batch) => {
                if event_tx.send(BatchEvent::Batch(batch)).await.is_err() {
                    return;
                }
            }
            Err(e) => tracing::warn!("invalid terrain batch dropped: {e}"),
        }
    }
}

/// Fetched batches a follower keeps for a catch-up that failed part way; beyond this the
/// oldest are dropped (and fetched again if still needed).
const MAX_KEPT_FETCHES: usize = 256;

/// Walker-side bookkeeping: which batch was applied last, and which batches to apply
/// next, fetching missed ones so they come in chain order.
///
/// A batch is applied when its `base` is at or before the applied one (`None`: a full
/// batch since the empty map). Otherwise the missing bases are fetched until the chain
/// reaches what was applied, or, when nothing was applied yet or more than
/// `snapshot_after` batches are missing, one snapshot is fetched instead. Re-applying the
/// cells of an older base is harmless: a later batch carries the newer values. What a
/// failed catch-up fetched is kept, so a long chain over a poor link is fetched once, not
/// from its start on every retry.
pub struct BatchFollower {
    team: TeamSession,
    team_id: TeamId,
    applied: Option<BatchId>,
    fetch_timeout: Duration,
    snapshot_after: u64,
    kept: BTreeMap<BatchId, MapBatch>,
    fetched: u32,
}

impl BatchFollower {
    /// `applied`: the last batch already applied (for example restored from disk).
    pub fn new(
        team: TeamSession,
        team_id: TeamId,
        applied: Option<BatchId>,
        options: &FeedOptions,
    ) -> Self {
        Self {
            team,
            team_id,
            applied,
            fetch_timeout: options.fetch_timeout,
            snapshot_after: options.snapshot_after_missed,
            kept: BTreeMap::new(),
            fetched: 0,
        }
    }

    pub fn applied(&self) -> Option<BatchId> {
        self.applied
    }

    /// Batches and snapshots fetched from the server so far (not heard live).
    pub fn fetched(&self) -> u32 {
        self.fetched
    }

    /// A live batch arrived: the batches to apply now, oldest first (empty if it is
    /// not new). On error nothing is marked applied; the next event retries.
    pub async fn on_batch(&mut self, batch: MapBatch) -> Result<Vec<MapBatch>, LinkError> {
        if self.is_applied(batch.batch) {
            return Ok(Vec::new());
        }
        let mut applied = Vec::new();
        if batch.base.is_some() && self.wants_snapshot(batch.batch) {
            applied.extend(self.snapshot().await?);
            if self.is_applied(batch.batch) {
                return Ok(applied);
            }
        }
        applied.extend(self.catch_up(batch).await?);
        Ok(applied)
    }

    /// The server announced `latest`: fetches and returns what is missing, oldest first.
    pub async fn on_announce(&mut self, latest: BatchId) -> Result<Vec<MapBatch>, LinkError> {
        if self.is_applied(latest) {
            return Ok(Vec::new());
        }
        let mut applied = Vec::new();
        if self.wants_snapshot(latest) {
            applied.extend(self.snapshot().await?);
            if self.is_applied(latest) {
                return Ok(applied);
            }
        }
        let newest = self.fetch(latest).await?;
        applied.extend(self.catch_up(newest).await?);
        Ok(applied)
    }

    /// Dispatches a [`BatchEvent`].
    pub async fn on_event(&mut self, event: BatchEvent) -> Result<Vec<MapBatch>, LinkError> {
        match event {
            BatchEvent::Batch(batch) => self.on_batch(batch).await,
            BatchEvent::Announce(Some(latest)) => self.on_announce(latest).await,
            BatchEvent::Announce(None) => Ok(Vec::new()),
        }
    }

    /// Whether batch `id` is at or before the one applied last.
    pub fn is_applied(&self, id: BatchId) -> bool {
        self.applied.is_some_and(|applied| id <= applied)
    }

    fn wants_snapshot(&self, newest: BatchId) -> bool {
        self.applied
            .is_none_or(|applied| newest.0.saturating_sub(applied.0) > self.snapshot_after)
    }

    /// Fetches the snapshot; applies it unless it is older than what was applied.
    async fn snapshot(&mut self) -> Result<Option<MapBatch>, LinkError> {
        let (session, _) = self.team.current();
        let Some(snapshot) = fetch_snapshot(&session, &self.team_id, self.fetch_timeout).await?
        else {
            return Ok(None);
        };
        self.fetched += 1;
        if self.is_applied(snapshot.batch) {
            return Ok(None);
        }
        self.applied = Some(snapshot.batch);
        self.kept = self.kept.split_off(&BatchId(snapshot.batch.0 + 1));
        Ok(Some(snapshot))
    }

    async fn fetch(&mut self, id: BatchId) -> Result<MapBatch, LinkError> {
        if let Some(batch) = self.kept.remove(&id) {
            return Ok(batch);
        }
        let (session, _) = self.team.current();
        let batch = fetch_batch(&session, &self.team_id, id, self.fetch_timeout)
            .await?
            .ok_or(LinkError::MissingBatch(id))?;
        self.fetched += 1;
        Ok(batch)
    }

    async fn catch_up(&mut self, newest: MapBatch) -> Result<Vec<MapBatch>, LinkError> {
        let mut chain = vec![newest];
        // Terminates: validation guarantees base < batch, so ids strictly decrease.
        while let Some(base) = chain
            .last()
            .and_then(|b| b.base)
            .filter(|&b| !self.is_applied(b))
        {
            match self.fetch(base).await {
                Ok(older) => chain.push(older),
                Err(e) => {
                    self.keep(chain);
                    return Err(e);
                }
            }
        }
        chain.reverse();
        if chain.len() > 1 {
            tracing::info!(from = ?self.applied, to = ?chain.last().map(|b| b.batch), chained = chain.len() - 1, "caught up on missed batches");
        }
        self.applied = chain.last().map(|b| b.batch);
        if let Some(applied) = self.applied {
            self.kept = self.kept.split_off(&BatchId(applied.0 + 1));
        }
        Ok(chain)
    }

    fn keep(&mut self, chain: Vec<MapBatch>) {
        self.kept.extend(chain.into_iter().map(|b| (b.batch, b)));
        while self.kept.len() > MAX_KEPT_FETCHES {
            self.kept.pop_first();
        }
    }
}

/// Tuning of [`follow_batches`].
#[derive(Debug, Clone, PartialEq)]
pub struct FeedOptions {
    /// How long one fetch may take before the catch-up is retried on the next event.
    pub fetch_timeout: Duration,
    /// How long an announced id may take to arrive live before it is fetched: the
    /// express announce overtakes the batch's own chunks.
    pub announce_grace: Duration,
    /// Samples held between Zenoh and the follower.
    pub queue: usize,
    /// More missing batches than this are replaced by one snapshot.
    pub snapshot_after_missed: u64,
    /// Silence of the server (it announces every second) after which the session is
    /// reported stalled.
    pub silence_limit: Duration,
}

impl Default for FeedOptions {
    fn default() -> Self {
        Self {
            fetch_timeout: Duration::from_secs(5),
            announce_grace: Duration::from_millis(500),
            queue: 4096,
            snapshot_after_missed: 8,
            silence_limit: Duration::from_secs(15),
        }
    }
}

/// Batches in chain order, live or fetched, from a task of their own: whoever consumes
/// them never waits on the network. Dropping it stops the task.
pub struct BatchFeed {
    ready: mpsc::Receiver<MapBatch>,
    status: Arc<FeedStatus>,
    _task: AbortOnDropHandle<()>,
}

/// What the feed has seen, for progress logs and the report.
#[derive(Debug, Default)]
struct FeedStatus {
    fetched: std::sync::atomic::AtomicU32,
    /// Announcements heard (any id, or none yet).
    announces: std::sync::atomic::AtomicU64,
    /// The newest id the server announced, +1 (0: none).
    announced: std::sync::atomic::AtomicU64,
}

impl BatchFeed {
    /// The next batch to apply; `None` once the feed has stopped.
    pub async fn recv(&mut self) -> Option<MapBatch> {
        self.ready.recv().await
    }

    /// Batches and snapshots fetched from the server so far (not heard live).
    pub fn fetched(&self) -> u32 {
        self.status
            .fetched
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Whether the server has been heard at all (its announcements).
    pub fn server_heard(&self) -> bool {
        self.status
            .announces
            .load(std::sync::atomic::Ordering::Relaxed)
            > 0
    }

    /// The newest batch id the server announced.
    pub fn announced(&self) -> Option<BatchId> {
        let raw = self
            .status
            .announced
            .load(std::sync::atomic::Ordering::Relaxed);
        raw.checked_sub(1).map(BatchId)
    }
}

/// Follows a team's batches from `applied` on (see [`BatchFollower`]).
pub async fn follow_batches(
    team: &TeamSession,
    team_id: &TeamId,
    applied: Option<BatchId>,
    options: FeedOptions,
) -> Result<BatchFeed, LinkError> {
    let events = subscribe_batches(team, team_id, options.queue).await?;
    let follower = BatchFollower::new(team.clone(), team_id.clone(), applied, &options);
    let (ready_tx, ready) = mpsc::channel(options.queue.max(1));
    let status = Arc::new(FeedStatus::default());
    let task = AbortOnDropHandle::new(tokio::spawn(feed_loop(
        events,
        follower,
        ready_tx,
        status.clone(),
        options,
    )));
    Ok(BatchFeed {
        ready,
        status,
        _task: task,
    })
}

/// What the feed does next.
enum FeedStep {
    Event(BatchEvent),
    /// An announced id did not arrive live within the grace: fetch it.
    FetchAnnounced(BatchId),
    /// Time to look at how long the server has been silent.
    Tick,
}

async fn feed_loop(
    mut events: BatchSubscriber,
    mut follower: BatchFollower,
    ready: mpsc::Sender<MapBatch>,
    status: Arc<FeedStatus>,
    options: FeedOptions,
) {
    use std::sync::atomic::Ordering::Relaxed;
    // The newest announced id not yet applied, and when to stop waiting for it live (the
    // first deadline stands, so steady announcements cannot postpone the fetch).
    let mut awaited: Option<(BatchId, tokio::time::Instant)> = None;
    let mut last_heard = tokio::time::Instant::now();
    loop {
        let tick = tokio::time::sleep(Duration::from_secs(1));
        let step = match awaited {
            Some((id, due)) => tokio::select! {
                event = events.recv() => event.map(FeedStep::Event),
                () = tokio::time::sleep_until(due) => Some(FeedStep::FetchAnnounced(id)),
                () = tick => Some(FeedStep::Tick),
            },
            None => tokio::select! {
                event = events.recv() => event.map(FeedStep::Event),
                () = tick => Some(FeedStep::Tick),
            },
        };
        let result = match step {
            None => return,
            Some(FeedStep::Tick) => {
                let silent = last_heard.elapsed();
                if silent > options.silence_limit {
                    last_heard = tokio::time::Instant::now();
                    let (_, generation) = follower.team.current();
                    follower.team.report_stall(
                        generation,
                        format!(
                            "no batch announcement from the map-server for {:.0} s",
                            silent.as_secs_f64()
                        ),
                    );
                }
                continue;
            }
            Some(FeedStep::Event(BatchEvent::Announce(id))) => {
                last_heard = tokio::time::Instant::now();
                status.announces.fetch_add(1, Relaxed);
                let Some(id) = id else { continue };
                status.announced.fetch_max(id.0 + 1, Relaxed);
                if !follower.is_applied(id) {
                    let due = awaited.map_or_else(
                        || tokio::time::Instant::now() + options.announce_grace,
                        |(_, due)| due,
                    );
                    awaited = Some((awaited.map_or(id, |(a, _)| a.max(id)), due));
                }
                continue;
            }
            Some(FeedStep::Event(BatchEvent::Batch(batch))) => {
                last_heard = tokio::time::Instant::now();
                follower.on_batch(batch).await
            }
            Some(FeedStep::FetchAnnounced(id)) => {
                awaited = None;
                follower.on_announce(id).await
            }
        };
        status.fetched.store(follower.fetched(), Relaxed);
        if awaited.is_some_and(|(id, _)| follower.is_applied(id)) {
            awaited = None;
        }
        match result {
            Ok(batches) => {
                for batch in batches {
                    if ready.send(batch).await.is_err() {
                        return;
                    }
                }
            }
            Err(e) => tracing::warn!("batch catch-up failed (retrying on the next announce): {e}"),
        }
    }
}
