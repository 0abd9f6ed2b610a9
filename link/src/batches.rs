//! Map batches: publishing, re-fetching by id, and catching up on the walker.
//!
//! The server publishes each [`MapBatch`] as chunks on
//! `tandem/<team>/server/map_batch` (`Block`, `DataLow`) followed by a small express
//! [`BatchAnnounce`] on `tandem/<team>/server/batch_announce`, which it repeats
//! periodically. Batches are not acknowledged: a walker that misses one (late start,
//! partition, dropped chunk) notices a gap in the `base` chain or a newer announced id
//! and fetches what it lacks from the queryable on `tandem/<team>/server/batches/*`
//! ([`serve_batches`], [`fetch_batch`]); [`BatchFollower`] does that bookkeeping.

use crate::LinkError;
use crate::blocking::off_workers;
use crate::reliable::lock;
use protocol::keys::{self, BatchQuery};
use protocol::{
    BatchAnnounce, BatchId, Chunk, ChunkOutcome, MapBatch, Reassembler, ReassemblerLimits, Seq,
    StreamKind, TeamId, decode, encode, split,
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
}

/// An in-memory [`BatchStore`] (for tests and for servers that persist elsewhere).
#[derive(Default)]
pub struct MemoryBatchStore {
    batches: RwLock<BTreeMap<BatchId, MapBatch>>,
}

impl MemoryBatchStore {
    pub fn insert(&self, batch: MapBatch) {
        self.batches
            .write()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .insert(batch.batch, batch);
    }
}

impl BatchStore for MemoryBatchStore {
    fn batch(&self, id: BatchId) -> Result<Option<MapBatch>, StoreError> {
        Ok(self
            .batches
            .read()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .get(&id)
            .cloned())
    }

    fn latest(&self) -> Result<Option<BatchId>, StoreError> {
        Ok(self
            .batches
            .read()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .keys()
            .next_back()
            .copied())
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

/// Answers `tandem/<team>/server/batches/<id>` and `.../latest` from `store`: the batch
/// as chunk replies, or an error reply `not_found`.
pub async fn serve_batches(
    session: &Session,
    team: &TeamId,
    store: Arc<dyn BatchStore>,
) -> Result<BatchServer, LinkError> {
    let queryable = session
        .declare_queryable(keys::batches_queryable(team))
        .with(FifoChannel::new(QUERY_QUEUE))
        .await?;
    let task = tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            // Each answer on its own task: a reply blocked towards a partitioned walker
            // must not hold up the others.
            let store = store.clone();
            tokio::spawn(async move {
                if let Err(e) = answer(&query, store.as_ref()).await {
                    tracing::warn!(selector = %query.selector(), "batch query not answered: {e}");
                }
            });
        }
    });
    Ok(BatchServer {
        _task: AbortOnDropHandle::new(task),
    })
}

async fn answer(query: &Query, store: &dyn BatchStore) -> Result<(), LinkError> {
    let Some(what) = keys::parse_batch_query(query.key_expr().as_str()) else {
        query.reply_err("bad batch query").await?;
        return Ok(());
    };
    let id = match what {
        BatchQuery::Id(id) => Some(id),
        BatchQuery::Latest => store
            .latest()
            .map_err(|e| LinkError::Remote(e.to_string()))?,
    };
    let batch = match id {
        Some(id) => store
            .batch(id)
            .map_err(|e| LinkError::Remote(e.to_string()))?,
        None => None,
    };
    let query = query.clone();
    let Some(batch) = batch else {
        return off_workers(move || query.reply_err(NOT_FOUND).wait()).await;
    };
    let frames = batch_frames(&batch)?;
    off_workers(move || {
        frames
            .into_iter()
            .try_for_each(|frame| query.reply(query.key_expr().clone(), frame).wait())
    })
    .await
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
        let Some(latest) = *lock(&latest) else {
            continue;
        };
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
    Announce(BatchId),
}

/// Live batches and announcements, decoded and validated (invalid data is logged and
/// dropped).
pub struct BatchSubscriber {
    events: mpsc::Receiver<BatchEvent>,
    _intake_task: AbortOnDropHandle<()>,
    _batches: Subscriber<()>,
    _announces: Subscriber<()>,
}

impl BatchSubscriber {
    pub async fn recv(&mut self) -> Option<BatchEvent> {
        self.events.recv().await
    }
}

/// Subscribes to a team's batches and announcements. `queue` bounds the samples held
/// between Zenoh and the decoder; a dropped sample is repaired by [`BatchFollower`].
pub async fn subscribe_batches(
    session: &Session,
    team: &TeamId,
    queue: usize,
) -> Result<BatchSubscriber, LinkError> {
    let (raw_tx, mut raw_rx) = mpsc::channel::<Vec<u8>>(queue.max(1));
    let (event_tx, events) = mpsc::channel(queue.max(1));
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
    let intake_task = AbortOnDropHandle::new(tokio::spawn(async move {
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
    }));
    Ok(BatchSubscriber {
        events,
        _intake_task: intake_task,
        _batches: batches,
        _announces: announces,
    })
}

/// Fetched batches a follower keeps for a catch-up that failed part way; beyond this the
/// oldest are dropped (and fetched again if still needed).
const MAX_KEPT_FETCHES: usize = 256;

/// Walker-side bookkeeping: which batch was applied last, and which batches to apply
/// next, fetching missed ones so they come in chain order.
///
/// A batch is applied when its `base` is at or before the applied one (`None`: a full
/// batch since the empty map). Otherwise the missing bases are fetched until the chain
/// reaches what was applied. Re-applying the cells of an older base is harmless: a later
/// batch carries the newer values. What a failed catch-up fetched is kept, so a long
/// chain over a poor link is fetched once, not from its start on every retry.
pub struct BatchFollower {
    session: Session,
    team: TeamId,
    applied: Option<BatchId>,
    fetch_timeout: Duration,
    kept: BTreeMap<BatchId, MapBatch>,
    fetched: u32,
}

impl BatchFollower {
    /// `applied`: the last batch already applied (for example restored from disk).
    pub fn new(
        session: Session,
        team: TeamId,
        applied: Option<BatchId>,
        fetch_timeout: Duration,
    ) -> Self {
        Self {
            session,
            team,
            applied,
            fetch_timeout,
            kept: BTreeMap::new(),
            fetched: 0,
        }
    }

    pub fn applied(&self) -> Option<BatchId> {
        self.applied
    }

    /// Batches fetched from the server so far (not heard live).
    pub fn fetched(&self) -> u32 {
        self.fetched
    }

    /// A live batch arrived: the batches to apply now, oldest first (empty if it is
    /// not new). On error nothing is marked applied; the next event retries.
    pub async fn on_batch(&mut self, batch: MapBatch) -> Result<Vec<MapBatch>, LinkError> {
        if self.is_applied(batch.batch) {
            return Ok(Vec::new());
        }
        self.catch_up(batch).await
    }

    /// The server announced `latest`: fetches and returns what is missing, oldest first.
    pub async fn on_announce(&mut self, latest: BatchId) -> Result<Vec<MapBatch>, LinkError> {
        if self.is_applied(latest) {
            return Ok(Vec::new());
        }
        let newest = self.fetch(latest).await?;
        self.catch_up(newest).await
    }

    /// Dispatches a [`BatchEvent`].
    pub async fn on_event(&mut self, event: BatchEvent) -> Result<Vec<MapBatch>, LinkError> {
        match event {
            BatchEvent::Batch(batch) => self.on_batch(batch).await,
            BatchEvent::Announce(latest) => self.on_announce(latest).await,
        }
    }

    /// Whether batch `id` is at or before the one applied last.
    pub fn is_applied(&self, id: BatchId) -> bool {
        self.applied.is_some_and(|applied| id <= applied)
    }

    async fn fetch(&mut self, id: BatchId) -> Result<MapBatch, LinkError> {
        if let Some(batch) = self.kept.remove(&id) {
            return Ok(batch);
        }
        let batch = fetch_batch(&self.session, &self.team, id, self.fetch_timeout)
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
}

impl Default for FeedOptions {
    fn default() -> Self {
        Self {
            fetch_timeout: Duration::from_secs(5),
            announce_grace: Duration::from_millis(500),
            queue: 4096,
        }
    }
}

/// Batches in chain order, live or fetched, from a task of their own: whoever consumes
/// them never waits on the network. Dropping it stops the task.
pub struct BatchFeed {
    ready: mpsc::Receiver<MapBatch>,
    fetched: Arc<std::sync::atomic::AtomicU32>,
    _task: AbortOnDropHandle<()>,
}

impl BatchFeed {
    /// The next batch to apply; `None` once the feed has stopped.
    pub async fn recv(&mut self) -> Option<MapBatch> {
        self.ready.recv().await
    }

    /// Batches fetched from the server so far (not heard live).
    pub fn fetched(&self) -> u32 {
        self.fetched.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// Follows a team's batches from `applied` on (see [`BatchFollower`]).
pub async fn follow_batches(
    session: &Session,
    team: &TeamId,
    applied: Option<BatchId>,
    options: FeedOptions,
) -> Result<BatchFeed, LinkError> {
    let events = subscribe_batches(session, team, options.queue).await?;
    let follower = BatchFollower::new(
        session.clone(),
        team.clone(),
        applied,
        options.fetch_timeout,
    );
    let (ready_tx, ready) = mpsc::channel(options.queue.max(1));
    let fetched = Arc::new(std::sync::atomic::AtomicU32::new(0));
    let task = AbortOnDropHandle::new(tokio::spawn(feed_loop(
        events,
        follower,
        ready_tx,
        fetched.clone(),
        options.announce_grace,
    )));
    Ok(BatchFeed {
        ready,
        fetched,
        _task: task,
    })
}

/// What the feed does next.
enum FeedStep {
    Event(BatchEvent),
    /// An announced id did not arrive live within the grace: fetch it.
    FetchAnnounced(BatchId),
}

async fn feed_loop(
    mut events: BatchSubscriber,
    mut follower: BatchFollower,
    ready: mpsc::Sender<MapBatch>,
    fetched: Arc<std::sync::atomic::AtomicU32>,
    grace: Duration,
) {
    // The newest announced id not yet applied, and when to stop waiting for it live (the
    // first deadline stands, so steady announcements cannot postpone the fetch).
    let mut awaited: Option<(BatchId, tokio::time::Instant)> = None;
    loop {
        let step = match awaited {
            Some((id, due)) => tokio::select! {
                event = events.recv() => event.map(FeedStep::Event),
                () = tokio::time::sleep_until(due) => Some(FeedStep::FetchAnnounced(id)),
            },
            None => events.recv().await.map(FeedStep::Event),
        };
        let result = match step {
            None => return,
            Some(FeedStep::Event(BatchEvent::Announce(id))) => {
                if !follower.is_applied(id) {
                    let due =
                        awaited.map_or_else(|| tokio::time::Instant::now() + grace, |(_, due)| due);
                    awaited = Some((awaited.map_or(id, |(a, _)| a.max(id)), due));
                }
                continue;
            }
            Some(FeedStep::Event(BatchEvent::Batch(batch))) => follower.on_batch(batch).await,
            Some(FeedStep::FetchAnnounced(id)) => {
                awaited = None;
                follower.on_announce(id).await
            }
        };
        fetched.store(follower.fetched(), std::sync::atomic::Ordering::Relaxed);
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
