//! An acknowledged, chunked stream on top of Zenoh for data that must arrive.
//!
//! # Scheme
//!
//! - **Sequence numbers.** A [`ReliableSender`] stamps every message with the next
//!   [`Seq`] of its stream (via [`Sequenced::set_seq`]). The first seq defaults to the
//!   wall time in microseconds, so a restarted sender continues above its previous run
//!   and is not mistaken for duplicates.
//! - **Frames.** The encoded message is [`protocol::split`] into chunks (32 KiB by
//!   default); each chunk is one Zenoh put on `tandem/<team>/<robot>/<stream>` with
//!   `CongestionControl::Block`, `Priority::DataLow`, not express. Publisher
//!   reliability is left at Zenoh's default (`Reliable`), which only selects the link.
//! - **Selective acks.** For every message it accepts, the receiver publishes
//!   [`Ack`]`{ robot, stream, seq }` on `<data key>/ack` (`Priority::Data`, express, so
//!   acks do not queue behind bulk; `Drop`, as a lost ack is repaired). For a duplicate it acknowledges again (on the
//!   duplicate's chunk 0), which repairs a lost ack. An ack means "handed to the
//!   application's channel".
//! - **Resends.** The sender keeps every unacknowledged message (bounded by count and
//!   bytes; over the bound the oldest is dropped with an ERROR log: data loss) and
//!   resends it `ack_timeout` after the last send, doubling up to `max_backoff`. When a
//!   matching subscriber appears (receiver started late, restarted, or the link came
//!   back) everything unacknowledged is resent at once.
//! - **Exactly once.** The receiver remembers delivered `(robot, seq)` pairs in a window
//!   per robot (65 536 by default, far above the sender's unacked bound) and drops
//!   repeats, so receiving the same data twice changes nothing. The window lives in
//!   memory: after a receiver restart, messages delivered but not yet acknowledged may
//!   be delivered again, and a persisting consumer dedups by `(robot, seq)` itself.
//! - **Never trust the wire.** Garbage on the data or ack key is logged (WARN, with the
//!   reason) and dropped; the stream carries on.

use crate::LinkError;
use crate::blocking::off_workers;
use protocol::{
    Ack, Chunk, ChunkOutcome, Reassembler, ReassemblerLimits, RobotId, Seq, Sequenced, StreamKind,
    TeamId, WireMessage, decode, encode, keys, split,
};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::marker::PhantomData;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, Weak};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::{Notify, mpsc, watch};
use tokio_util::task::AbortOnDropHandle;
use zenoh::bytes::ZBytes;
use zenoh::matching::{MatchingListener, MatchingStatus};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// Shortest wait of the resend loop, to bound its wake-up rate.
const MIN_RESEND_TICK: Duration = Duration::from_millis(5);

pub(crate) fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The keys of one robot's stream, on the sending side.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamKeys {
    pub team: TeamId,
    pub robot: RobotId,
    pub stream: StreamKind,
}

impl StreamKeys {
    pub fn data_key(&self) -> String {
        keys::robot_stream(&self.team, &self.robot, self.stream)
    }

    pub fn ack_key(&self) -> String {
        keys::ack(&self.team, &self.robot, self.stream)
    }
}

/// Which robots' stream a receiver listens to: one robot, or every robot (`None`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamSelector {
    pub team: TeamId,
    pub stream: StreamKind,
    pub robot: Option<RobotId>,
}

impl StreamSelector {
    pub fn key(&self) -> String {
        match &self.robot {
            Some(robot) => keys::robot_stream(&self.team, robot, self.stream),
            None => keys::robot_stream_all(&self.team, self.stream),
        }
    }
}

/// Tuning of a [`ReliableSender`].
#[derive(Debug, Clone, PartialEq)]
pub struct SenderOptions {
    /// Largest chunk body in bytes.
    pub chunk_bytes: usize,
    /// Wait for an ack before the first resend.
    pub ack_timeout: Duration,
    /// Cap of the doubling resend interval.
    pub max_backoff: Duration,
    /// Most unacknowledged messages kept; beyond, the oldest is dropped (ERROR log).
    pub max_unacked: usize,
    /// Most unacknowledged encoded bytes kept; beyond, the oldest is dropped.
    pub max_unacked_bytes: usize,
    /// Optional send budget in bytes per second over sends and resends, so a slow
    /// link is not flooded. `None`: as fast as Zenoh takes it.
    pub pace_bytes_per_sec: Option<f64>,
    /// First sequence number; `None`: wall time in microseconds.
    pub first_seq: Option<Seq>,
}

impl Default for SenderOptions {
    fn default() -> Self {
        Self {
            chunk_bytes: 32 << 10,
            ack_timeout: Duration::from_millis(1000),
            max_backoff: Duration::from_secs(8),
            max_unacked: 1024,
            max_unacked_bytes: 512 << 20,
            pace_bytes_per_sec: None,
            first_seq: None,
        }
    }
}

/// Traffic counters of a sender. `bytes` counts every frame put on the wire, resends
/// included.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    pub messages: u64,
    pub bytes: u64,
    pub resends: u64,
    pub acked: u64,
    /// Unacknowledged messages given up because the bound was hit (data lost).
    pub dropped: u64,
}

/// The encoded chunk envelopes of one message, ready to put (cheap to clone).
type Frames = Arc<[ZBytes]>;

struct Pending {
    frames: Frames,
    bytes: usize,
    attempts: u32,
    due: Instant,
}

struct SenderState {
    next_seq: Seq,
    pending: BTreeMap<Seq, Pending>,
    pending_bytes: usize,
    stats: StreamStats,
}

/// Token bucket over bytes: each frame gets a start time `len / rate` after the
/// previous one's.
struct Pacer {
    bytes_per_sec: Option<f64>,
    next_free: Instant,
}

impl Pacer {
    fn reserve(&mut self, bytes: usize, now: Instant) -> Option<Instant> {
        let rate = self.bytes_per_sec?;
        let start = self.next_free.max(now);
        self.next_free = start + Duration::from_secs_f64(bytes as f64 / rate);
        Some(start)
    }
}

struct SenderShared {
    keys: StreamKeys,
    options: SenderOptions,
    publisher: Publisher<'static>,
    state: Mutex<SenderState>,
    pacer: Mutex<Pacer>,
    unacked: watch::Sender<usize>,
    wake: Notify,
}

impl SenderShared {
    fn track(&self, seq: Seq, frames: Frames, bytes: usize) {
        let mut state = lock(&self.state);
        let due = Instant::now() + self.options.ack_timeout;
        state.pending.insert(
            seq,
            Pending {
                frames,
                bytes,
                attempts: 0,
                due,
            },
        );
        state.pending_bytes += bytes;
        while state.pending.len() > 1
            && (state.pending.len() > self.options.max_unacked
                || state.pending_bytes > self.options.max_unacked_bytes)
        {
            if let Some((lost, pending)) = state.pending.pop_first() {
                state.pending_bytes -= pending.bytes;
                state.stats.dropped += 1;
                tracing::error!(key = %self.keys.data_key(), seq = lost.0, "unacknowledged bound hit: message dropped, data lost");
            }
        }
        self.unacked.send_replace(state.pending.len());
    }

    fn acknowledge(&self, seq: Seq) {
        let mut state = lock(&self.state);
        if let Some(pending) = state.pending.remove(&seq) {
            state.pending_bytes -= pending.bytes;
            state.stats.acked += 1;
            self.unacked.send_replace(state.pending.len());
        }
    }

    async fn publish(self: &Arc<Self>, frames: &[ZBytes]) -> Result<(), LinkError> {
        for frame in frames {
            let start = lock(&self.pacer).reserve(frame.len(), Instant::now());
            if let Some(start) = start {
                tokio::time::sleep_until(start.into()).await;
            }
            let (shared, frame) = (self.clone(), frame.clone());
            off_workers(move || shared.publisher.put(frame).wait()).await?;
        }
        Ok(())
    }

    fn backoff(&self, attempts: u32) -> Duration {
        let factor = 2u32.saturating_pow(attempts.saturating_sub(1).min(16));
        self.options
            .ack_timeout
            .saturating_mul(factor)
            .min(self.options.max_backoff)
    }

    /// Marks due messages as resent now and returns them, with the next due time.
    fn take_due(&self, now: Instant) -> (Vec<(Seq, Frames)>, Option<Instant>) {
        let mut state = lock(&self.state);
        let mut due = Vec::new();
        let mut next = None::<Instant>;
        for (&seq, pending) in state.pending.iter_mut() {
            if pending.due <= now {
                pending.attempts += 1;
                pending.due = now + self.backoff(pending.attempts);
                due.push((seq, pending.frames.clone()));
            }
            next = Some(next.map_or(pending.due, |n| n.min(pending.due)));
        }
        (due, next)
    }

    fn resend_all_now(&self) {
        let now = Instant::now();
        let mut state = lock(&self.state);
        for pending in state.pending.values_mut() {
            pending.due = now;
        }
        if !state.pending.is_empty() {
            tracing::info!(key = %self.keys.data_key(), unacked = state.pending.len(), "receiver appeared: resending unacknowledged messages");
        }
        drop(state);
        self.wake.notify_one();
    }

    async fn resend_loop(self: Arc<Self>) {
        loop {
            let now = Instant::now();
            let (due, next) = self.take_due(now);
            for (seq, frames) in due {
                match self.publish(&frames).await {
                    Ok(()) => {
                        let mut state = lock(&self.state);
                        state.stats.resends += 1;
                        state.stats.bytes += frames.iter().map(|f| f.len() as u64).sum::<u64>();
                        tracing::debug!(key = %self.keys.data_key(), seq = seq.0, "resent");
                    }
                    Err(e) => {
                        tracing::warn!(key = %self.keys.data_key(), seq = seq.0, "resend failed, will retry: {e}")
                    }
                }
            }
            let wait = next
                .map_or(self.options.ack_timeout, |t| {
                    t.saturating_duration_since(Instant::now())
                })
                .clamp(MIN_RESEND_TICK, self.options.ack_timeout);
            tokio::select! {
                () = tokio::time::sleep(wait) => {}
                () = self.wake.notified() => {}
            }
        }
    }
}

/// Sends messages of one robot's stream reliably; see the [module docs](self).
pub struct ReliableSender<M> {
    shared: Arc<SenderShared>,
    _resend_task: AbortOnDropHandle<()>,
    _acks: Subscriber<()>,
    _matching: MatchingListener<()>,
    _message: PhantomData<fn(M)>,
}

impl<M: WireMessage + Sequenced> ReliableSender<M> {
    /// Declares the publisher on the data key, subscribes to the ack key and starts the
    /// resend task (on the current tokio runtime).
    ///
    /// Errors: bad options (zero chunk size, non-positive pace) or a Zenoh failure.
    pub async fn new(
        session: &Session,
        keys: StreamKeys,
        options: SenderOptions,
    ) -> Result<Self, LinkError> {
        if options.chunk_bytes == 0 || options.max_unacked == 0 {
            return Err(LinkError::Config(
                "chunk_bytes and max_unacked must be > 0".into(),
            ));
        }
        if options
            .pace_bytes_per_sec
            .is_some_and(|r| !(r.is_finite() && r > 0.0))
        {
            return Err(LinkError::Config(
                "pace_bytes_per_sec must be finite and > 0".into(),
            ));
        }
        let publisher = session
            .declare_publisher(keys.data_key())
            .congestion_control(CongestionControl::Block)
            .priority(Priority::DataLow)
            .express(false)
            .await?;
        let first_seq = options.first_seq.unwrap_or_else(wall_micros_seq);
        let shared = Arc::new(SenderShared {
            state: Mutex::new(SenderState {
                next_seq: first_seq,
                pending: BTreeMap::new(),
                pending_bytes: 0,
                stats: StreamStats::default(),
            }),
            pacer: Mutex::new(Pacer {
                bytes_per_sec: options.pace_bytes_per_sec,
                next_free: Instant::now(),
            }),
            unacked: watch::Sender::new(0),
            wake: Notify::new(),
            keys,
            options,
            publisher,
        });
        let acks = session
            .declare_subscriber(shared.keys.ack_key())
            .callback(ack_handler(Arc::downgrade(&shared)))
            .await?;
        let weak = Arc::downgrade(&shared);
        let matching = shared
            .publisher
            .matching_listener()
            .callback(move |status: MatchingStatus| {
                if let Some(shared) = weak.upgrade().filter(|_| status.matching()) {
                    shared.resend_all_now();
                }
            })
            .await?;
        let resend_task = AbortOnDropHandle::new(tokio::spawn(shared.clone().resend_loop()));
        Ok(Self {
            shared,
            _resend_task: resend_task,
            _acks: acks,
            _matching: matching,
            _message: PhantomData,
        })
    }

    /// Stamps `message` with the next sequence number, publishes it (chunked) and keeps
    /// it until acknowledged. Waits while Zenoh blocks (congestion) or pacing holds it.
    ///
    /// Errors: the message belongs to another robot, fails validation or is too large,
    /// or Zenoh refused the put (the message is still kept and resent).
    pub async fn send(&self, mut message: M) -> Result<Seq, LinkError> {
        let keys = &self.shared.keys;
        if message.robot() != &keys.robot {
            return Err(LinkError::WrongRobot {
                expected: keys.robot.clone(),
                got: message.robot().clone(),
            });
        }
        let seq = {
            let mut state = lock(&self.shared.state);
            let seq = state.next_seq;
            state.next_seq = seq.next();
            seq
        };
        message.set_seq(seq);
        let payload = encode(&message)?;
        let frames = split(seq, &payload, self.shared.options.chunk_bytes)?
            .iter()
            .map(|chunk| encode(chunk).map(ZBytes::from))
            .collect::<Result<Vec<_>, _>>()?;
        let bytes: usize = frames.iter().map(ZBytes::len).sum();
        let frames: Frames = frames.into();
        self.shared.track(seq, frames.clone(), bytes);
        {
            let mut state = lock(&self.shared.state);
            state.stats.messages += 1;
            state.stats.bytes += bytes as u64;
        }
        self.shared.publish(&frames).await?;
        Ok(seq)
    }

    /// Messages sent but not yet acknowledged.
    pub fn unacked_count(&self) -> usize {
        *self.shared.unacked.borrow()
    }

    pub fn stats(&self) -> StreamStats {
        lock(&self.shared.state).stats
    }

    /// Waits until every sent message is acknowledged; false if `timeout` passed first.
    pub async fn flush(&self, timeout: Duration) -> bool {
        let mut unacked = self.shared.unacked.subscribe();
        matches!(
            tokio::time::timeout(timeout, unacked.wait_for(|n| *n == 0)).await,
            Ok(Ok(_))
        )
    }

    pub fn keys(&self) -> &StreamKeys {
        &self.shared.keys
    }
}

fn wall_micros_seq() -> Seq {
    let micros = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    Seq(u64::try_from(micros).unwrap_or(u64::MAX / 2))
}

fn ack_handler(shared: Weak<SenderShared>) -> impl Fn(Sample) + Send + Sync + 'static {
    move |sample: Sample| {
        let Some(shared) = shared.upgrade() else {
            return;
        };
        match decode::<Ack>(&sample.payload().to_bytes()) {
            Ok(ack) if ack.robot == shared.keys.robot && ack.stream == shared.keys.stream => {
                shared.acknowledge(ack.seq);
            }
            Ok(ack) => {
                tracing::warn!(key = %sample.key_expr(), ?ack, "ack for another stream, dropped")
            }
            Err(e) => tracing::warn!(key = %sample.key_expr(), "invalid ack dropped: {e}"),
        }
    }
}

/// Tuning of a [`ReliableReceiver`].
#[derive(Debug, Clone, PartialEq)]
pub struct ReceiverOptions {
    /// Raw samples queued between Zenoh's callback and the decoding task; when full,
    /// samples are dropped (WARN) and later resent by the sender.
    pub queue_samples: usize,
    /// Decoded messages queued for [`ReliableReceiver::recv`]; when full, intake waits.
    pub deliver_capacity: usize,
    /// Delivered sequence numbers remembered per robot for deduplication.
    pub dedup_window: usize,
    /// Most robots tracked; samples from further robots are dropped (WARN).
    pub max_robots: usize,
    pub reassembly: ReassemblerLimits,
}

impl Default for ReceiverOptions {
    fn default() -> Self {
        Self {
            queue_samples: 2048,
            deliver_capacity: 64,
            dedup_window: 1 << 16,
            max_robots: 64,
            reassembly: ReassemblerLimits::default(),
        }
    }
}

/// Counters of a receiver.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReceiverStats {
    /// Messages delivered (each once).
    pub messages: u64,
    /// Encoded bytes of delivered messages.
    pub bytes: u64,
    /// Chunks of already-delivered messages that arrived again.
    pub duplicates: u64,
    /// Samples or messages refused (garbage, invalid, inconsistent).
    pub rejected: u64,
    /// Raw samples dropped because the intake queue was full.
    pub overflows: u64,
}

/// A message delivered exactly once.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<M> {
    pub robot: RobotId,
    pub seq: Seq,
    pub message: M,
}

/// Receives one stream from one robot or all robots of a team; see the
/// [module docs](self).
pub struct ReliableReceiver<M> {
    delivered: mpsc::Receiver<Received<M>>,
    stats: Arc<Mutex<ReceiverStats>>,
    _intake_task: AbortOnDropHandle<()>,
    _subscriber: Subscriber<()>,
}

impl<M: WireMessage + Sequenced + Send + 'static> ReliableReceiver<M> {
    /// Subscribes to `selector`'s key and starts the intake task.
    pub async fn new(
        session: &Session,
        selector: StreamSelector,
        options: ReceiverOptions,
    ) -> Result<Self, LinkError> {
        let (raw_tx, raw_rx) = mpsc::channel::<(String, Vec<u8>)>(options.queue_samples.max(1));
        let (deliver_tx, delivered) = mpsc::channel(options.deliver_capacity.max(1));
        let stats = Arc::new(Mutex::new(ReceiverStats::default()));
        let callback_stats = stats.clone();
        let subscriber = session
            .declare_subscriber(selector.key())
            .callback(move |sample: Sample| {
                let item = (
                    sample.key_expr().as_str().to_owned(),
                    sample.payload().to_bytes().into_owned(),
                );
                if raw_tx.try_send(item).is_err() {
                    let overflows = {
                        let mut stats = lock(&callback_stats);
                        stats.overflows += 1;
                        stats.overflows
                    };
                    if overflows.is_power_of_two() {
                        tracing::warn!(
                            overflows,
                            "reliable receiver queue full: sample dropped, sender will resend"
                        );
                    }
                }
            })
            .await?;
        let intake = Intake {
            session: session.clone(),
            reassembler: Reassembler::new(options.reassembly),
            seen: HashMap::new(),
            deliver: deliver_tx,
            stats: stats.clone(),
            options,
            selector,
            _message: PhantomData,
        };
        let intake_task = AbortOnDropHandle::new(tokio::spawn(intake.run(raw_rx)));
        Ok(Self {
            delivered,
            stats,
            _intake_task: intake_task,
            _subscriber: subscriber,
        })
    }

    /// The next message not delivered before; `None` once the receiver is shut down.
    pub async fn recv(&mut self) -> Option<Received<M>> {
        self.delivered.recv().await
    }

    /// A message already delivered (and acknowledged), without waiting: what a receiver
    /// drains on shutdown so that nothing it acknowledged is lost.
    pub fn try_recv(&mut self) -> Option<Received<M>> {
        self.delivered.try_recv().ok()
    }

    pub fn stats(&self) -> ReceiverStats {
        *lock(&self.stats)
    }
}

/// Delivered sequence numbers of one robot: everything below `floor`, plus `recent`.
struct SeenWindow {
    floor: u64,
    recent: BTreeSet<u64>,
}

impl SeenWindow {
    fn contains(&self, seq: Seq) -> bool {
        seq.0 < self.floor || self.recent.contains(&seq.0)
    }

    fn insert(&mut self, seq: Seq, capacity: usize) {
        self.recent.insert(seq.0);
        while self.recent.len() > capacity.max(1) {
            if let Some(oldest) = self.recent.pop_first() {
                self.floor = self.floor.max(oldest.saturating_add(1));
            }
        }
    }
}

struct Intake<M> {
    session: Session,
    selector: StreamSelector,
    options: ReceiverOptions,
    reassembler: Reassembler<RobotId>,
    seen: HashMap<RobotId, SeenWindow>,
    deliver: mpsc::Sender<Received<M>>,
    stats: Arc<Mutex<ReceiverStats>>,
    _message: PhantomData<fn() -> M>,
}

impl<M: WireMessage + Sequenced> Intake<M> {
    async fn run(mut self, mut raw: mpsc::Receiver<(String, Vec<u8>)>) {
        while let Some((key, bytes)) = raw.recv().await {
            if !self.handle(&key, &bytes).await {
                tracing::debug!(key = %self.selector.key(), "receiver dropped: intake stops");
                return;
            }
        }
    }

    fn reject(&self, key: &str, reason: &dyn std::fmt::Display) {
        lock(&self.stats).rejected += 1;
        tracing::warn!(key, "dropped invalid data: {reason}");
    }

    /// Handles one sample; false when the application is gone.
    async fn handle(&mut self, key: &str, bytes: &[u8]) -> bool {
        let Some(robot) = keys::parse_robot_stream(key)
            .filter(|(team, _, stream)| {
                *team == self.selector.team && *stream == self.selector.stream
            })
            .map(|(_, robot, _)| robot)
        else {
            self.reject(key, &"unexpected key");
            return true;
        };
        let chunk = match decode::<Chunk>(bytes) {
            Ok(chunk) => chunk,
            Err(e) => {
                self.reject(key, &e);
                return true;
            }
        };
        let seq = chunk.stream_seq;
        if self.seen.get(&robot).is_some_and(|w| w.contains(seq)) {
            lock(&self.stats).duplicates += 1;
            if chunk.index == 0 {
                self.ack(&robot, seq).await;
            }
            return true;
        }
        let payload = match self
            .reassembler
            .accept(robot.clone(), chunk, Instant::now())
        {
            Ok(ChunkOutcome::Complete(payload)) => payload,
            Ok(ChunkOutcome::Pending | ChunkOutcome::Duplicate) => return true,
            Err(e) => {
                self.reject(key, &e);
                return true;
            }
        };
        let message = match decode::<M>(&payload) {
            Ok(message) if message.robot() == &robot && message.seq() == seq => message,
            Ok(_) => {
                self.reject(key, &"message robot or seq differs from its stream");
                return true;
            }
            Err(e) => {
                self.reject(key, &e);
                return true;
            }
        };
        if !self.mark_seen(&robot, seq) {
            self.reject(key, &"too many robots on this stream");
            return true;
        }
        {
            let mut stats = lock(&self.stats);
            stats.messages += 1;
            stats.bytes += payload.len() as u64;
        }
        if self
            .deliver
            .send(Received {
                robot: robot.clone(),
                seq,
                message,
            })
            .await
            .is_err()
        {
            return false;
        }
        self.ack(&robot, seq).await;
        true
    }

    fn mark_seen(&mut self, robot: &RobotId, seq: Seq) -> bool {
        if !self.seen.contains_key(robot) && self.seen.len() >= self.options.max_robots {
            return false;
        }
        self.seen
            .entry(robot.clone())
            .or_insert_with(|| SeenWindow {
                floor: 0,
                recent: BTreeSet::new(),
            })
            .insert(seq, self.options.dedup_window);
        true
    }

    async fn ack(&self, robot: &RobotId, seq: Seq) {
        let stream = self.selector.stream;
        let ack = Ack {
            robot: robot.clone(),
            stream,
            seq,
        };
        let result = match encode(&ack) {
            Ok(bytes) => self
                .session
                .put(keys::ack(&self.selector.team, robot, stream), bytes)
                // A lost ack is repaired by the resend; blocking here would let one
                // partitioned robot hold up the acks of all the others.
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::Data)
                .express(true)
                .await
                .map_err(LinkError::from),
            Err(e) => Err(e.into()),
        };
        if let Err(e) = result {
            tracing::warn!(%robot, seq = seq.0, "ack not sent (sender will resend): {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seen_window_slides() {
        let mut window = SeenWindow {
            floor: 0,
            recent: BTreeSet::new(),
        };
        for seq in [5, 3, 9] {
            window.insert(Seq(seq), 2);
        }
        // 3 fell out of the window: everything up to it counts as seen.
        assert!(window.contains(Seq(3)) && window.contains(Seq(2)));
        assert!(window.contains(Seq(5)) && window.contains(Seq(9)));
        assert!(!window.contains(Seq(6)) && !window.contains(Seq(10)));
    }

    #[test]
    fn pacer_spaces_frames_by_rate() {
        let now = Instant::now();
        let mut pacer = Pacer {
            bytes_per_sec: Some(1000.0),
            next_free: now,
        };
        assert_eq!(pacer.reserve(500, now), Some(now));
        assert_eq!(
            pacer.reserve(500, now),
            Some(now + Duration::from_millis(500))
        );
        assert_eq!(
            pacer.reserve(1, now + Duration::from_secs(5)),
            Some(now + Duration::from_secs(5))
        );
        let mut unpaced = Pacer {
            bytes_per_sec: None,
            next_free: now,
        };
        assert_eq!(unpaced.reserve(1 << 20, now), None);
    }
}
