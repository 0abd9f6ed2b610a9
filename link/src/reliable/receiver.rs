//! The receiving side of a reliable stream: reassembles chunks, delivers each message
//! once, and acknowledges it when the application says it is durable.

use std::collections::{BTreeMap, HashMap};
use std::marker::PhantomData;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use protocol::{
    Ack, Chunk, ChunkOutcome, Reassembler, ReassemblerLimits, RobotId, Seq, Sequenced, WireMessage,
    decode, encode, keys,
};
use tokio::sync::{mpsc, watch};
use tokio_util::task::AbortOnDropHandle;
use zenoh::Session;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

use super::{StreamSelector, lock};
use crate::LinkError;
use crate::team_session::TeamSession;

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

/// A message delivered exactly once; acknowledge it with
/// [`ReliableReceiver::acknowledge`] once it is durable.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<M> {
    pub robot: RobotId,
    pub seq: Seq,
    pub message: M,
}

/// Receives one stream from one robot or all robots of a team; see the
/// [module docs](super).
pub struct ReliableReceiver<M> {
    delivered: mpsc::Receiver<Received<M>>,
    commits: mpsc::UnboundedSender<(RobotId, Seq)>,
    stats: Arc<Mutex<ReceiverStats>>,
    _task: AbortOnDropHandle<()>,
}

impl<M: WireMessage + Sequenced + Send + 'static> ReliableReceiver<M> {
    /// Subscribes to `selector`'s key on `team`'s current session (and on every session
    /// that replaces it) and starts the intake task.
    pub async fn new(
        team: &TeamSession,
        selector: StreamSelector,
        options: ReceiverOptions,
    ) -> Result<Self, LinkError> {
        let (deliver_tx, delivered) = mpsc::channel(options.deliver_capacity.max(1));
        let (commits, committed) = mpsc::unbounded_channel();
        let stats = Arc::new(Mutex::new(ReceiverStats::default()));
        let (raw_tx, raw) = mpsc::channel::<(String, Vec<u8>)>(options.queue_samples.max(1));
        let sessions = team.watch();
        let (session, _) = sessions.borrow().clone();
        let subscriber = subscribe(&session, &selector, &raw_tx, &stats).await?;
        let intake = Intake {
            subscriber: Some(subscriber),
            reassembler: Reassembler::new(options.reassembly),
            seen: HashMap::new(),
            deliver: deliver_tx,
            stats: stats.clone(),
            options,
            selector,
            _message: PhantomData,
        };
        let task = AbortOnDropHandle::new(tokio::spawn(intake.run(
            IntakeInputs {
                raw,
                raw_tx,
                committed,
            },
            sessions,
        )));
        Ok(Self {
            delivered,
            commits,
            stats,
            _task: task,
        })
    }

    /// The next message not delivered before; `None` once the receiver is shut down.
    pub async fn recv(&mut self) -> Option<Received<M>> {
        self.delivered.recv().await
    }

    /// A message already delivered, without waiting: what a receiver drains to commit
    /// several messages in one transaction.
    pub fn try_recv(&mut self) -> Option<Received<M>> {
        self.delivered.try_recv().ok()
    }

    /// `robot`'s message `seq` is durable (committed, or known from before): it is
    /// acknowledged now, and every copy of it that arrives again is acknowledged too.
    /// An acknowledgement tells the sender it may forget the message, so call this only
    /// once losing the process cannot lose the message.
    pub fn acknowledge(&self, robot: &RobotId, seq: Seq) {
        // The intake task is gone only when this receiver is being dropped.
        let _ = self.commits.send((robot.clone(), seq));
    }

    pub fn stats(&self) -> ReceiverStats {
        *lock(&self.stats)
    }
}

async fn subscribe(
    session: &Session,
    selector: &StreamSelector,
    raw_tx: &mpsc::Sender<(String, Vec<u8>)>,
    stats: &Arc<Mutex<ReceiverStats>>,
) -> Result<zenoh::pubsub::Subscriber<()>, LinkError> {
    let (raw_tx, stats) = (raw_tx.clone(), stats.clone());
    Ok(session
        .declare_subscriber(selector.key())
        .callback(move |sample: Sample| {
            let item = (
                sample.key_expr().as_str().to_owned(),
                sample.payload().to_bytes().into_owned(),
            );
            if raw_tx.try_send(item).is_err() {
                let overflows = {
                    let mut stats = lock(&stats);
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
        .await?)
}

/// Delivered sequence numbers of one robot and whether each is durable: everything
/// below `floor` counts as durable, `recent` holds the rest.
struct SeenWindow {
    floor: u64,
    recent: BTreeMap<u64, bool>,
}

/// What the intake knows of a sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Seen {
    New,
    /// Delivered; the application has not said it is durable yet.
    Delivered,
    Durable,
}

impl SeenWindow {
    fn new() -> Self {
        Self {
            floor: 0,
            recent: BTreeMap::new(),
        }
    }

    fn get(&self, seq: Seq) -> Seen {
        if seq.0 < self.floor {
            return Seen::Durable;
        }
        match self.recent.get(&seq.0) {
            None => Seen::New,
            Some(false) => Seen::Delivered,
            Some(true) => Seen::Durable,
        }
    }

    fn insert(&mut self, seq: Seq, durable: bool, capacity: usize) {
        if seq.0 < self.floor {
            return;
        }
        let entry = self.recent.entry(seq.0).or_insert(durable);
        *entry |= durable;
        while self.recent.len() > capacity.max(1) {
            if let Some((oldest, _)) = self.recent.pop_first() {
                self.floor = self.floor.max(oldest.saturating_add(1));
            }
        }
    }
}

struct IntakeInputs {
    raw: mpsc::Receiver<(String, Vec<u8>)>,
    raw_tx: mpsc::Sender<(String, Vec<u8>)>,
    committed: mpsc::UnboundedReceiver<(RobotId, Seq)>,
}

struct Intake<M> {
    /// The subscriber on the current session (replaced with the session).
    subscriber: Option<zenoh::pubsub::Subscriber<()>>,
    selector: StreamSelector,
    options: ReceiverOptions,
    reassembler: Reassembler<RobotId>,
    seen: HashMap<RobotId, SeenWindow>,
    deliver: mpsc::Sender<Received<M>>,
    stats: Arc<Mutex<ReceiverStats>>,
    _message: PhantomData<fn() -> M>,
}

impl<M: WireMessage + Sequenced> Intake<M> {
    async fn run(
        mut self,
        mut inputs: IntakeInputs,
        mut sessions: watch::Receiver<(Session, u64)>,
    ) {
        loop {
            let session = sessions.borrow().0.clone();
            tokio::select! {
                raw = inputs.raw.recv() => {
                    let Some((key, bytes)) = raw else { return };
                    if !self.handle(&session, &key, &bytes).await {
                        tracing::debug!(key = %self.selector.key(), "receiver dropped: intake stops");
                        return;
                    }
                }
                committed = inputs.committed.recv() => {
                    let Some((robot, seq)) = committed else { return };
                    self.mark(&robot, seq, true);
                    self.ack(&session, &robot, seq).await;
                }
                changed = sessions.changed() => {
                    if changed.is_err() {
                        return;
                    }
                    let (session, _) = sessions.borrow_and_update().clone();
                    match subscribe(&session, &self.selector, &inputs.raw_tx, &self.stats).await {
                        Ok(new) => self.subscriber = Some(new),
                        Err(e) => tracing::warn!(key = %self.selector.key(), "subscribing on the new session failed: {e}"),
                    }
                }
            }
        }
    }

    fn reject(&self, key: &str, reason: &dyn std::fmt::Display) {
        lock(&self.stats).rejected += 1;
        tracing::warn!(key, "dropped invalid data: {reason}");
    }

    /// Handles one sample; false when the application is gone.
    async fn handle(&mut self, session: &Session, key: &str, bytes: &[u8]) -> bool {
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
        match self.seen.get(&robot).map_or(Seen::New, |w| w.get(seq)) {
            Seen::New => {}
            seen => {
                lock(&self.stats).duplicates += 1;
                // A repeat of a durable message means its ack was lost: repeat the ack.
                // One only delivered gets its ack when the application commits it.
                if seen == Seen::Durable && chunk.index == 0 {
                    self.ack(session, &robot, seq).await;
                }
                return true;
            }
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
        if !self.mark(&robot, seq, false) {
            self.reject(key, &"too many robots on this stream");
            return true;
        }
        {
            let mut stats = lock(&self.stats);
            stats.messages += 1;
            stats.bytes += payload.len() as u64;
        }
        self.deliver
            .send(Received {
                robot,
                seq,
                message,
            })
            .await
            .is_ok()
    }

    /// Records `seq` as delivered (or durable); false when the robot is one too many.
    fn mark(&mut self, robot: &RobotId, seq: Seq, durable: bool) -> bool {
        if !self.seen.contains_key(robot) && self.seen.len() >= self.options.max_robots {
            return false;
        }
        self.seen
            .entry(robot.clone())
            .or_insert_with(SeenWindow::new)
            .insert(seq, durable, self.options.dedup_window);
        true
    }

    async fn ack(&self, session: &Session, robot: &RobotId, seq: Seq) {
        let stream = self.selector.stream;
        let ack = Ack {
            robot: robot.clone(),
            stream,
            seq,
        };
        let result = match encode(&ack) {
            Ok(bytes) => session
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
    fn seen_window_slides_and_remembers_durability() {
        let mut window = SeenWindow::new();
        for seq in [5, 3, 9] {
            window.insert(Seq(seq), false, 2);
        }
        // 3 fell out of the window: everything up to it counts as durable.
        assert_eq!(window.get(Seq(3)), Seen::Durable);
        assert_eq!(window.get(Seq(2)), Seen::Durable);
        assert_eq!(window.get(Seq(5)), Seen::Delivered);
        assert_eq!(window.get(Seq(6)), Seen::New);
        window.insert(Seq(5), true, 2);
        assert_eq!(window.get(Seq(5)), Seen::Durable);
        // A later "delivered" does not undo durability.
        window.insert(Seq(5), false, 2);
        assert_eq!(window.get(Seq(5)), Seen::Durable);
    }
}
