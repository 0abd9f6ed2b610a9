//! The Zenoh side of a reliable stream's sender: a task of its own drives a
//! [`SenderCore`] with the robot's [`Outbox`], the current session's publisher, its
//! acknowledgement subscriber and its matching status. The robot hands messages over
//! with [`ReliableSender::try_send`], which never waits on the network.

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use protocol::{Ack, RobotId, Seq, Sequenced, StreamKind, WireMessage, decode, encode, split};
use tokio::sync::{mpsc, watch};
use tokio_util::task::AbortOnDropHandle;
use zenoh::bytes::ZBytes;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use super::sender_core::{CoreOptions, SenderCore};
use super::{StreamKeys, lock};
use crate::LinkError;
use crate::outbox::{Outbox, Unacked};
use crate::team_session::TeamSession;

/// Tuning of a [`ReliableSender`].
#[derive(Debug, Clone, PartialEq)]
pub struct SenderOptions {
    /// Largest chunk body in bytes.
    pub chunk_bytes: usize,
    pub core: CoreOptions,
    /// Most unacknowledged messages the stream holds; beyond, [`ReliableSender::try_send`]
    /// refuses new ones (backpressure: the robot thins what it produces).
    pub max_unacked: usize,
    /// Most unacknowledged encoded bytes the stream holds.
    pub max_unacked_bytes: usize,
    /// Optional send budget in bytes per second over sends and resends. The congestion
    /// window already adapts to the link; this caps the stream below it.
    pub pace_bytes_per_sec: Option<f64>,
    /// First sequence number of a stream the outbox has never seen; `None`: the wall
    /// time in microseconds, so a robot whose outbox was lost does not reuse seqs the
    /// server already holds.
    pub first_seq: Option<Seq>,
    /// How long acknowledged messages may wait to be removed from the outbox together.
    pub outbox_removal_period: Duration,
}

impl Default for SenderOptions {
    fn default() -> Self {
        Self {
            chunk_bytes: 32 << 10,
            core: CoreOptions::default(),
            max_unacked: 8192,
            max_unacked_bytes: 256 << 20,
            pace_bytes_per_sec: None,
            first_seq: None,
            outbox_removal_period: Duration::from_millis(200),
        }
    }
}

/// Traffic counters of a sender.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StreamStats {
    /// Messages handed to the stream (each counted once).
    pub messages: u64,
    /// Bytes of every frame put on the wire, resends included.
    pub bytes: u64,
    /// Encoded bytes of the messages handed to the stream, each counted once: what
    /// `bytes` would be on a link that never needed a resend.
    #[serde(default)]
    pub payload_bytes: u64,
    pub resends: u64,
    pub acked: u64,
    /// Messages the stream could not keep (the outbox failed): data lost.
    pub given_up: u64,
    /// Messages held but not acknowledged yet (in the outbox).
    pub unacked: u64,
    /// Messages the stream refused because it was at its bound (the producer thinned).
    pub refused: u64,
    /// Sessions reopened because this stream carried nothing.
    pub stalls: u64,
    /// The congestion window and the smoothed round trip, as last seen.
    pub window_bytes: u64,
    pub srtt_ms: u64,
}

/// Why [`ReliableSender::try_send`] did not take a message.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    #[error("the stream holds {messages} unacknowledged messages ({bytes} bytes), its bound")]
    Full { messages: usize, bytes: usize },
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// What [`ReliableSender::drain`] ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Drained {
    /// Every message handed over was acknowledged.
    pub complete: bool,
    /// Messages still waiting (they stay in the outbox for the next start).
    pub unacked: usize,
}

/// The encoded chunk envelopes of one message (cheap to clone).
type Frames = Arc<[ZBytes]>;

struct Shared {
    keys: StreamKeys,
    /// The outbox's sequence state when the stream opened.
    opened_at: crate::outbox::SequenceState,
    /// Messages and bytes held (handed over, not yet acknowledged).
    held_messages: AtomicUsize,
    held_bytes: AtomicUsize,
    next_seq: AtomicU64,
    /// When the oldest held message was committed (`None`: nothing held).
    oldest_held: Mutex<Option<Instant>>,
    stats: Mutex<StreamStats>,
    unacked: watch::Sender<usize>,
}

impl Shared {
    fn release(&self, bytes: usize) {
        self.held_messages.fetch_sub(1, Ordering::AcqRel);
        self.held_bytes.fetch_sub(bytes, Ordering::AcqRel);
        self.unacked
            .send_replace(self.held_messages.load(Ordering::Acquire));
    }
}

/// Sends one robot's stream reliably; see the [module docs](super).
pub struct ReliableSender<M> {
    shared: Arc<Shared>,
    options: SenderOptions,
    queue: mpsc::UnboundedSender<Command>,
    _task: AbortOnDropHandle<()>,
    _message: PhantomData<fn(M)>,
}

impl<M: WireMessage + Sequenced> ReliableSender<M> {
    /// Restores the stream's unacknowledged messages from `outbox` (they are sent again
    /// first) and starts the stream's task on the current tokio runtime.
    ///
    /// Errors: bad options, or the outbox cannot be read.
    pub async fn open(
        team: &TeamSession,
        keys: StreamKeys,
        outbox: Outbox,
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
        let stream = keys.stream;
        let fresh = options.first_seq.unwrap_or_else(wall_micros_seq);
        let (sequence, restored) = {
            let outbox = outbox.clone();
            tokio::task::spawn_blocking(move || {
                let sequence = outbox.sequence(stream, fresh)?;
                Ok::<_, crate::outbox::OutboxError>((sequence, outbox.unacked(stream)?))
            })
            .await
            .map_err(|e| LinkError::Blocking(e.to_string()))??
        };
        let restored_bytes: usize = restored.iter().map(|m| m.bytes.len()).sum();
        let restored_until = restored.iter().map(|m| m.seq).max();
        if !restored.is_empty() {
            tracing::info!(key = %keys.data_key(), messages = restored.len(), bytes = restored_bytes, outbox = outbox.name(), "resending what the outbox kept from the last run");
        }
        let shared = Arc::new(Shared {
            held_messages: AtomicUsize::new(restored.len()),
            held_bytes: AtomicUsize::new(restored_bytes),
            next_seq: AtomicU64::new(sequence.next.0),
            oldest_held: Mutex::new(None),
            stats: Mutex::new(StreamStats {
                unacked: restored.len() as u64,
                ..StreamStats::default()
            }),
            unacked: watch::Sender::new(restored.len()),
            opened_at: sequence,
            keys,
        });
        let (queue, queued) = mpsc::unbounded_channel();
        let mut driver = Driver {
            team: team.clone(),
            shared: shared.clone(),
            outbox,
            options: options.clone(),
            core: SenderCore::new(options.core, Instant::now()),
            frames: BTreeMap::new(),
            acked: Vec::new(),
            backlog_since: None,
            restored_until,
            receiver_present: false,
            pacer_next_free: Instant::now(),
        };
        driver.hold(restored);
        let task = AbortOnDropHandle::new(tokio::spawn(driver.run(queued)));
        Ok(Self {
            shared,
            options,
            queue,
            _task: task,
            _message: PhantomData,
        })
    }

    /// Stamps `message` with the stream's next sequence number and hands it to the
    /// stream's task, which commits it to the outbox and sends it. Never waits.
    ///
    /// Errors: the stream is at its bound ([`SendError::Full`]: thin what you produce),
    /// or the message belongs to another robot or does not encode.
    pub fn try_send(&self, mut message: M) -> Result<Seq, SendError> {
        let shared = &self.shared;
        if message.robot() != &shared.keys.robot {
            return Err(LinkError::WrongRobot {
                expected: shared.keys.robot.clone(),
                got: message.robot().clone(),
            }
            .into());
        }
        let (held, held_bytes) = (
            shared.held_messages.load(Ordering::Acquire),
            shared.held_bytes.load(Ordering::Acquire),
        );
        if held >= self.options.max_unacked || held_bytes >= self.options.max_unacked_bytes {
            lock(&shared.stats).refused += 1;
            return Err(SendError::Full {
                messages: held,
                bytes: held_bytes,
            });
        }
        let seq = Seq(shared.next_seq.fetch_add(1, Ordering::AcqRel));
        message.set_seq(seq);
        let bytes = encode(&message).map_err(LinkError::from)?;
        shared.held_messages.fetch_add(1, Ordering::AcqRel);
        shared.held_bytes.fetch_add(bytes.len(), Ordering::AcqRel);
        shared.unacked.send_replace(held + 1);
        {
            let mut stats = lock(&shared.stats);
            stats.messages += 1;
            stats.payload_bytes += bytes.len() as u64;
        }
        if self
            .queue
            .send(Command::Send(Unacked { seq, bytes }))
            .is_err()
        {
            return Err(LinkError::Blocking("the stream's task has stopped".into()).into());
        }
        Ok(seq)
    }

    /// Messages this stream was handed in earlier runs on the same outbox.
    pub fn handed_over_before(&self) -> u64 {
        let opened = self.shared.opened_at;
        opened.next.0.saturating_sub(opened.first.0)
    }

    /// Messages handed over but not yet acknowledged.
    pub fn unacked_count(&self) -> usize {
        self.shared.held_messages.load(Ordering::Acquire)
    }

    /// How long the oldest unacknowledged message has waited: on a link slower than
    /// what the robot produces, this grows; a producer thins by it before the bound.
    pub fn backlog_age(&self) -> Duration {
        lock(&self.shared.oldest_held).map_or(Duration::ZERO, |t| t.elapsed())
    }

    /// How full the stream is, 0 (empty) to 1 (at its bound, [`ReliableSender::try_send`]
    /// refuses): what a producer thins by.
    pub fn fill(&self) -> f64 {
        let messages = self.shared.held_messages.load(Ordering::Acquire) as f64
            / self.options.max_unacked as f64;
        let bytes = self.shared.held_bytes.load(Ordering::Acquire) as f64
            / self.options.max_unacked_bytes as f64;
        messages.max(bytes).min(1.0)
    }

    pub fn stats(&self) -> StreamStats {
        let mut stats = *lock(&self.shared.stats);
        stats.unacked = self.unacked_count() as u64;
        stats
    }

    pub fn keys(&self) -> &StreamKeys {
        &self.shared.keys
    }

    /// Stops the stream in order: messages handed over are committed to the outbox and
    /// acknowledged ones removed from it, so the next start resends exactly the rest.
    /// Returns the final counters.
    pub async fn close(self) -> StreamStats {
        let (done, closed) = tokio::sync::oneshot::channel();
        if self.queue.send(Command::Close(done)).is_ok() {
            // An error means the task ended first; its state is as final as it gets.
            let _ = closed.await;
        }
        self.stats()
    }

    /// Waits until every message handed over is acknowledged, logging what it waits for
    /// every `log_every`; gives up after `limit` without any acknowledgement (a slow
    /// link that still delivers is waited for). What is left stays in the outbox.
    pub async fn drain(&self, limit: Duration, log_every: Duration) -> Drained {
        let mut unacked = self.shared.unacked.subscribe();
        let mut last_progress = Instant::now();
        let mut last_count = *unacked.borrow_and_update();
        let mut next_log = Instant::now() + log_every;
        loop {
            if last_count == 0 {
                return Drained {
                    complete: true,
                    unacked: 0,
                };
            }
            let deadline = (last_progress + limit).min(next_log);
            tokio::select! {
                changed = unacked.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let now_count = *unacked.borrow_and_update();
                    if now_count < last_count {
                        last_progress = Instant::now();
                    }
                    last_count = now_count;
                }
                () = tokio::time::sleep_until(deadline.into()) => {
                    if last_progress.elapsed() >= limit {
                        break;
                    }
                    next_log = Instant::now() + log_every;
                    tracing::info!(key = %self.shared.keys.data_key(), unacked = last_count, silent_s = last_progress.elapsed().as_secs(), "waiting for acknowledgements");
                }
            }
        }
        let left = self.unacked_count();
        tracing::error!(key = %self.shared.keys.data_key(), unacked = left, limit_s = limit.as_secs(), "no acknowledgement within the wait limit: giving up waiting (the messages stay in the outbox)");
        Drained {
            complete: left == 0,
            unacked: left,
        }
    }
}

fn wall_micros_seq() -> Seq {
    let micros = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    Seq(u64::try_from(micros).unwrap_or(u64::MAX / 2))
}

/// What the robot asks of the stream's task.
enum Command {
    Send(Unacked),
    Close(tokio::sync::oneshot::Sender<()>),
}

/// What the stream's task hears.
enum Event {
    Ack(Seq),
    Receiver(bool),
    /// A put finished (`ok`), on the session of `generation`.
    Put {
        seq: Seq,
        ok: bool,
        generation: u64,
        at: Instant,
    },
}

/// The per-session Zenoh entities of a stream.
struct Declared {
    publisher: Arc<zenoh::pubsub::Publisher<'static>>,
    _acks: zenoh::pubsub::Subscriber<()>,
    _matching: zenoh::matching::MatchingListener<()>,
}

/// Events buffered between Zenoh's callbacks and the task; acks beyond are dropped
/// (the resend repairs them).
const EVENT_QUEUE: usize = 4096;
/// How often the task looks at the time when nothing else wakes it (stall checks).
const IDLE_TICK: Duration = Duration::from_secs(1);

/// A held message: its frames, its encoded size, and when it was committed.
struct Held {
    frames: Frames,
    bytes: usize,
    since: Instant,
}

/// A backlog at least this old that drains is reported (the stream caught up).
const BACKLOG_REPORT_AFTER: Duration = Duration::from_secs(2);

/// How [`Driver::serve`] ended.
enum Served {
    Replaced,
    /// Closed by [`ReliableSender::close`] (with whom to tell) or by the sender's drop.
    Closed(Option<tokio::sync::oneshot::Sender<()>>),
}

struct Driver {
    team: TeamSession,
    shared: Arc<Shared>,
    outbox: Outbox,
    options: SenderOptions,
    core: SenderCore,
    /// Frames of every held message.
    frames: BTreeMap<Seq, Held>,
    /// Acknowledged, not yet removed from the outbox.
    acked: Vec<Seq>,
    /// Since when the stream has held something unacknowledged without a break.
    backlog_since: Option<Instant>,
    /// The last seq the outbox kept from an earlier run, until all of those are
    /// acknowledged (a restart's catch-up, reported however quick it was).
    restored_until: Option<Seq>,
    /// The receiver as last reported (for logging its comings and goings).
    receiver_present: bool,
    pacer_next_free: Instant,
}

impl Driver {
    fn hold(&mut self, messages: Vec<Unacked>) {
        self.hold_messages(messages);
        self.note_backlog();
    }

    fn hold_messages(&mut self, messages: Vec<Unacked>) {
        for message in messages {
            match frames_of(message.seq, &message.bytes, self.options.chunk_bytes) {
                Ok(frames) => {
                    let wire: usize = frames.iter().map(ZBytes::len).sum();
                    self.core.push(message.seq, wire, Instant::now());
                    let held = Held {
                        frames,
                        bytes: message.bytes.len(),
                        since: Instant::now(),
                    };
                    if self.frames.is_empty() {
                        self.backlog_since = Some(held.since);
                    }
                    self.frames.insert(message.seq, held);
                }
                Err(e) => {
                    self.shared.release(message.bytes.len());
                    lock(&self.shared.stats).given_up += 1;
                    tracing::error!(key = %self.shared.keys.data_key(), seq = message.seq.0, "message cannot be framed, given up: {e}");
                }
            }
        }
    }

    async fn run(mut self, mut queued: mpsc::UnboundedReceiver<Command>) {
        let mut sessions = self.team.watch();
        let (events_tx, mut events) = mpsc::channel::<Event>(EVENT_QUEUE);
        let mut first = true;
        loop {
            let (session, generation) = sessions.borrow_and_update().clone();
            if !first {
                self.core.on_new_session(Instant::now());
            }
            first = false;
            let declared = match declare(&session, &self.shared.keys, &events_tx).await {
                Ok(declared) => declared,
                Err(e) => {
                    tracing::warn!(key = %self.shared.keys.data_key(), "declaring the stream failed, retrying: {e}");
                    tokio::select! {
                        () = tokio::time::sleep(Duration::from_secs(1)) => {}
                        _ = sessions.changed() => {}
                    }
                    continue;
                }
            };
            match self
                .serve(
                    &declared,
                    generation,
                    &mut queued,
                    &mut events,
                    &events_tx,
                    &mut sessions,
                )
                .await
            {
                Served::Replaced => {}
                Served::Closed(done) => {
                    self.commit_removals().await;
                    if let Some(done) = done {
                        let _ = done.send(());
                    }
                    return;
                }
            }
        }
    }

    /// Runs the stream on one session until it is replaced or the stream closes.
    async fn serve(
        &mut self,
        declared: &Declared,
        generation: u64,
        queued: &mut mpsc::UnboundedReceiver<Command>,
        events: &mut mpsc::Receiver<Event>,
        events_tx: &mpsc::Sender<Event>,
        sessions: &mut watch::Receiver<(Session, u64)>,
    ) -> Served {
        let mut next_removal = Instant::now() + self.options.outbox_removal_period;
        let mut next_poll = Instant::now() + IDLE_TICK;
        loop {
            self.transmit(declared, generation, events_tx);
            let wake = self
                .core
                .next_timeout()
                .into_iter()
                .chain([Instant::now() + IDLE_TICK])
                .chain((!self.acked.is_empty()).then_some(next_removal))
                .min()
                .unwrap_or_else(|| Instant::now() + IDLE_TICK);
            tokio::select! {
                command = queued.recv() => {
                    let mut group = Vec::new();
                    let mut close = None;
                    let mut next = command;
                    loop {
                        match next {
                            Some(Command::Send(message)) => group.push(message),
                            Some(Command::Close(done)) => close = Some(Some(done)),
                            None => close = Some(None),
                        }
                        if close.is_some() {
                            break;
                        }
                        match queued.try_recv() {
                            Ok(more) => next = Some(more),
                            Err(_) => break,
                        }
                    }
                    self.commit_and_hold(group).await;
                    if let Some(done) = close {
                        return Served::Closed(done);
                    }
                }
                Some(event) = events.recv() => self.on_event(event, generation),
                () = tokio::time::sleep_until(wake.into()) => {}
                changed = sessions.changed() => {
                    if changed.is_ok() {
                        return Served::Replaced;
                    }
                }
            }
            let now = Instant::now();
            if now >= next_poll {
                next_poll = now + IDLE_TICK;
                self.poll_receiver(declared).await;
            }
            self.core.on_timeout(now);
            if now >= next_removal {
                self.commit_removals().await;
                next_removal = now + self.options.outbox_removal_period;
            }
            if let Some(silent) = self.core.stalled(now) {
                self.core.restart_stall_clock(now);
                lock(&self.shared.stats).stalls += 1;
                self.team.report_stall(
                    generation,
                    format!(
                        "{}: {} messages unacknowledged, none acknowledged for {:.0} s while the receiver is there",
                        self.shared.keys.data_key(),
                        self.core.unacked(),
                        silent.as_secs_f64()
                    ),
                );
            }
        }
    }

    /// Publishes how old the oldest held message is, and says so when a backlog that
    /// built up (a partition, a slow link, a restart) has drained.
    fn note_backlog(&mut self) {
        let oldest = self.frames.values().next().map(|h| h.since);
        *lock(&self.shared.oldest_held) = oldest;
        if let Some(until) = self.restored_until
            && self.frames.keys().next().is_none_or(|&first| first > until)
        {
            self.restored_until = None;
            tracing::info!(key = %self.shared.keys.data_key(), "stream caught up: what the outbox kept from the last run is acknowledged");
        }
        if oldest.is_none()
            && let Some(since) = self.backlog_since.take()
        {
            let waited = since.elapsed();
            if waited >= BACKLOG_REPORT_AFTER {
                tracing::info!(key = %self.shared.keys.data_key(), backlog_s = format!("{:.1}", waited.as_secs_f64()), "stream caught up: everything acknowledged");
            }
        }
    }

    /// Reads the matching status again: the listener's reports and the first look can
    /// race, and a missed appearance would hold the stream for ever.
    async fn poll_receiver(&mut self, declared: &Declared) {
        match declared.publisher.matching_status().await {
            Ok(status) => self.on_event(Event::Receiver(status.matching()), u64::MAX),
            Err(e) => tracing::debug!("matching status unavailable: {e}"),
        }
    }

    fn on_event(&mut self, event: Event, generation: u64) {
        match event {
            Event::Ack(seq) => {
                if self.core.on_ack(seq, Instant::now()) {
                    if let Some(held) = self.frames.remove(&seq) {
                        self.shared.release(held.bytes);
                    }
                    self.note_backlog();
                    lock(&self.shared.stats).acked += 1;
                    self.acked.push(seq);
                }
            }
            Event::Receiver(present) => {
                if present != self.receiver_present {
                    self.receiver_present = present;
                    if present {
                        tracing::debug!(key = %self.shared.keys.data_key(), unacked = self.core.unacked(), "receiver present");
                    } else {
                        tracing::info!(key = %self.shared.keys.data_key(), unacked = self.core.unacked(), "receiver gone: holding what is unacknowledged");
                    }
                }
                self.core.on_receiver(present, Instant::now());
            }
            Event::Put {
                seq,
                ok,
                generation: of,
                at,
            } => {
                if of != generation {
                    return;
                }
                if ok {
                    self.core.on_sent(seq, at);
                } else {
                    self.core.on_send_failed(seq);
                }
            }
        }
    }

    /// Starts the put the core allows next, on the blocking pool (a `Block` put waits
    /// for queue space on the calling thread).
    fn transmit(&mut self, declared: &Declared, generation: u64, events: &mpsc::Sender<Event>) {
        let Some(seq) = self.core.poll_transmit() else {
            return;
        };
        let Some(Held { frames, .. }) = self.frames.get(&seq) else {
            self.core.on_send_failed(seq);
            return;
        };
        let frames = frames.clone();
        let wire: usize = frames.iter().map(ZBytes::len).sum();
        {
            let mut stats = lock(&self.shared.stats);
            stats.bytes += wire as u64;
            stats.resends = self.core.stats().resends;
            stats.window_bytes = self.core.window_bytes() as u64;
            stats.srtt_ms = self.core.srtt().map_or(0, |d| d.as_millis() as u64);
        }
        let start = self.pace(wire);
        let (publisher, events, key) = (
            declared.publisher.clone(),
            events.clone(),
            self.shared.keys.data_key(),
        );
        tokio::spawn(async move {
            if let Some(start) = start {
                tokio::time::sleep_until(start.into()).await;
            }
            let put = tokio::task::spawn_blocking(move || {
                frames
                    .iter()
                    .try_for_each(|frame| publisher.put(frame.clone()).wait())
            })
            .await;
            let ok = match put {
                Ok(Ok(())) => true,
                Ok(Err(e)) => {
                    tracing::debug!(key, seq = seq.0, "put failed, will resend: {e}");
                    false
                }
                Err(e) => {
                    tracing::warn!(key, seq = seq.0, "put task failed: {e}");
                    false
                }
            };
            let event = Event::Put {
                seq,
                ok,
                generation,
                at: Instant::now(),
            };
            // The stream's task is gone when this fails: nothing to report to.
            let _ = events.send(event).await;
        });
    }

    /// When the next `bytes` may start under the optional pace.
    fn pace(&mut self, bytes: usize) -> Option<Instant> {
        let rate = self.options.pace_bytes_per_sec?;
        let start = self.pacer_next_free.max(Instant::now());
        self.pacer_next_free = start + Duration::from_secs_f64(bytes as f64 / rate);
        Some(start)
    }

    /// Commits new messages to the outbox in one transaction, then sends them.
    async fn commit_and_hold(&mut self, group: Vec<Unacked>) {
        if group.is_empty() {
            return;
        }
        let stream = self.shared.keys.stream;
        let outbox = self.outbox.clone();
        let committed = tokio::task::spawn_blocking(move || {
            let result = outbox.append(stream, &group);
            (group, result)
        })
        .await;
        match committed {
            Ok((group, Ok(()))) => self.hold(group),
            Ok((group, Err(e))) => self.give_up(&group, &e.to_string()),
            Err(e) => {
                tracing::error!(key = %self.shared.keys.data_key(), "outbox task failed: {e}");
            }
        }
    }

    fn give_up(&mut self, group: &[Unacked], why: &str) {
        for message in group {
            self.shared.release(message.bytes.len());
        }
        lock(&self.shared.stats).given_up += group.len() as u64;
        tracing::error!(key = %self.shared.keys.data_key(), messages = group.len(), "the outbox could not keep these messages, given up (data lost): {why}");
    }

    async fn commit_removals(&mut self) {
        if self.acked.is_empty() {
            return;
        }
        let seqs = std::mem::take(&mut self.acked);
        let (stream, outbox) = (self.shared.keys.stream, self.outbox.clone());
        let removed = tokio::task::spawn_blocking(move || outbox.remove(stream, &seqs))
            .await
            .map_err(|e| e.to_string())
            .and_then(|r| r.map_err(|e| e.to_string()));
        if let Err(e) = removed {
            // They are sent again after a restart and the receiver acknowledges the
            // repeat without taking it twice.
            tracing::warn!(key = %self.shared.keys.data_key(), "acknowledged messages not removed from the outbox: {e}");
        }
    }
}

fn frames_of(seq: Seq, payload: &[u8], chunk_bytes: usize) -> Result<Frames, LinkError> {
    let frames = split(seq, payload, chunk_bytes)?
        .iter()
        .map(|chunk| encode(chunk).map(ZBytes::from))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(frames.into())
}

async fn declare(
    session: &Session,
    keys: &StreamKeys,
    events: &mpsc::Sender<Event>,
) -> Result<Declared, LinkError> {
    let publisher = session
        .declare_publisher(keys.data_key())
        .congestion_control(CongestionControl::Block)
        .priority(Priority::DataLow)
        .express(false)
        .await?;
    let (robot, stream, acks_tx) = (keys.robot.clone(), keys.stream, events.clone());
    let acks = session
        .declare_subscriber(keys.ack_key())
        .callback(move |sample: Sample| on_ack_sample(&sample, &robot, stream, &acks_tx))
        .await?;
    let matching_tx = events.clone();
    let matching = publisher
        .matching_listener()
        .callback(move |status: zenoh::matching::MatchingStatus| {
            let _ = matching_tx.try_send(Event::Receiver(status.matching()));
        })
        .await?;
    // The listener reports changes only, and a change may race this first look: a
    // receiver seen here is reported, an absent one is the core's default, and the
    // stream's task looks again every second (`Driver::poll_receiver`).
    if publisher.matching_status().await?.matching() {
        let _ = events.try_send(Event::Receiver(true));
    }
    Ok(Declared {
        publisher: Arc::new(publisher),
        _acks: acks,
        _matching: matching,
    })
}

fn on_ack_sample(
    sample: &Sample,
    robot: &RobotId,
    stream: StreamKind,
    events: &mpsc::Sender<Event>,
) {
    match decode::<Ack>(&sample.payload().to_bytes()) {
        Ok(ack) if &ack.robot == robot && ack.stream == stream => {
            // Full: the task is far behind; the resend of this message repairs it.
            let _ = events.try_send(Event::Ack(ack.seq));
        }
        Ok(ack) => {
            tracing::warn!(key = %sample.key_expr(), ?ack, "ack for another stream, dropped")
        }
        Err(e) => tracing::warn!(key = %sample.key_expr(), "invalid ack dropped: {e}"),
    }
}
