//! The sending side of a reliable stream as a state machine with no IO (as quinn-proto
//! is to quinn): it is told what was queued, sent, acknowledged and when, and it says
//! what to put on the wire next and when it next needs the time. The Zenoh task in
//! [`super::sender`] drives it; tests drive it with a virtual clock and a simulated link.
//!
//! - A message waits in the queue until the receiver is known to be there (a Zenoh
//!   client drops puts for keys it knows no subscriber of) and the congestion window
//!   admits it; the oldest goes first.
//! - Its resend timer starts when its put returned, not when it was queued: a message
//!   that waited behind a slow link is not resent for having waited. An acknowledgement
//!   restarts the timers of the messages put after the acknowledged one (RFC 6298, 5.3):
//!   they are behind it in the same FIFO (one Zenoh session over TCP), and its arrival
//!   shows that queue draining; otherwise a backlog deeper than one timeout is resent
//!   while it is still on its way.
//! - A timeout puts the message back in the queue (its next timeout doubled) and halves
//!   the window; a late acknowledgement shrinks it too ([`super::window`]).
//! - A receiver that appears again, or a new session, puts everything in flight back in
//!   the queue: what was on the old path may be gone.
//! - The stream counts as stalled when the receiver is there, messages are in flight,
//!   and no acknowledgement has come for [`CoreOptions::stall_after`] (and several
//!   timeouts): the transport carries nothing, and the session should be reopened.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use protocol::Seq;

use super::window::{CongestionWindow, DeliveryRate, RttEstimator, WindowOptions};

/// How far back the delivery rate looks: a few seconds of acknowledgements.
const DELIVERY_RATE_HORIZON: Duration = Duration::from_secs(10);

/// Tuning of a [`SenderCore`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreOptions {
    pub window: WindowOptions,
    /// Silence with messages in flight, after which the stream is stalled.
    pub stall_after: Duration,
}

impl Default for CoreOptions {
    fn default() -> Self {
        Self {
            window: WindowOptions::default(),
            stall_after: Duration::from_secs(20),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Queued,
    /// Its put is under way.
    Sending,
    InFlight {
        sent_at: Instant,
        due: Instant,
    },
}

#[derive(Debug, Clone)]
struct Entry {
    bytes: usize,
    /// Puts so far.
    attempts: u32,
    state: State,
}

/// What the core counts (the IO layer adds bytes on the wire).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CoreStats {
    /// Puts of a message that had been put before.
    pub resends: u64,
    pub acked: u64,
    /// Messages found lost by timeout.
    pub timeouts: u64,
    /// Times the window shrank because the round trip grew.
    pub queueing_signals: u64,
}

/// See the [module docs](self).
#[derive(Debug, Clone)]
pub struct SenderCore {
    options: CoreOptions,
    entries: BTreeMap<Seq, Entry>,
    window: CongestionWindow,
    rtt: RttEstimator,
    delivery: DeliveryRate,
    in_flight_bytes: usize,
    receiver_present: bool,
    /// The last acknowledgement, or when there came to be something to acknowledge (a
    /// first message, or a receiver that appeared).
    last_progress: Instant,
    stats: CoreStats,
}

impl SenderCore {
    pub fn new(options: CoreOptions, now: Instant) -> Self {
        Self {
            window: CongestionWindow::new(options.window),
            rtt: RttEstimator::new(options.window),
            delivery: DeliveryRate::new(DELIVERY_RATE_HORIZON),
            options,
            entries: BTreeMap::new(),
            in_flight_bytes: 0,
            receiver_present: false,
            last_progress: now,
            stats: CoreStats::default(),
        }
    }

    /// A message of `bytes` on the wire, to be sent and kept until acknowledged.
    pub fn push(&mut self, seq: Seq, bytes: usize, now: Instant) {
        if self.entries.is_empty() {
            self.last_progress = now;
        }
        self.entries.entry(seq).or_insert(Entry {
            bytes,
            attempts: 0,
            state: State::Queued,
        });
    }

    /// Messages not yet acknowledged.
    pub fn unacked(&self) -> usize {
        self.entries.len()
    }

    pub fn unacked_bytes(&self) -> usize {
        self.entries.values().map(|e| e.bytes).sum()
    }

    pub fn stats(&self) -> CoreStats {
        self.stats
    }

    pub fn window_bytes(&self) -> usize {
        self.window.bytes()
    }

    pub fn srtt(&self) -> Option<Duration> {
        self.rtt.srtt()
    }

    /// The next message to put, marked as being sent; `None` while a put is under way,
    /// the receiver is absent, the window is full or nothing is queued.
    pub fn poll_transmit(&mut self) -> Option<Seq> {
        if !self.receiver_present || self.entries.values().any(|e| e.state == State::Sending) {
            return None;
        }
        let (seq, entry) = self
            .entries
            .iter_mut()
            .find(|(_, e)| e.state == State::Queued)?;
        if !self.window.admits(self.in_flight_bytes, entry.bytes) {
            return None;
        }
        entry.state = State::Sending;
        entry.attempts += 1;
        if entry.attempts > 1 {
            self.stats.resends += 1;
        }
        self.in_flight_bytes += entry.bytes;
        Some(*seq)
    }

    /// The put of `seq` returned at `now`: its resend timer starts.
    pub fn on_sent(&mut self, seq: Seq, now: Instant) {
        let rto = self.timeout(self.entries.get(&seq).map_or(1, |e| e.attempts));
        if let Some(entry) = self.entries.get_mut(&seq)
            && entry.state == State::Sending
        {
            entry.state = State::InFlight {
                sent_at: now,
                due: now + rto,
            };
        }
    }

    /// The put of `seq` failed: it goes back to the queue.
    pub fn on_send_failed(&mut self, seq: Seq) {
        if let Some(entry) = self.entries.get_mut(&seq)
            && entry.state == State::Sending
        {
            entry.state = State::Queued;
            self.in_flight_bytes -= entry.bytes;
        }
    }

    /// `seq` was acknowledged: true when it was still unacknowledged (the caller then
    /// forgets it in the outbox).
    pub fn on_ack(&mut self, seq: Seq, now: Instant) -> bool {
        let Some(entry) = self.entries.remove(&seq) else {
            return false;
        };
        if entry.state != State::Queued {
            self.in_flight_bytes -= entry.bytes;
        }
        self.stats.acked += 1;
        self.last_progress = now;
        if entry.state != State::Queued {
            self.delivery.on_ack(entry.bytes, now);
        }
        if let State::InFlight { sent_at, .. } = entry.state {
            self.restart_timers_behind(sent_at, now);
        }
        // Karn: a resent message's round trip is ambiguous, and a late ack of a message
        // already put back in the queue says nothing either.
        if let State::InFlight { sent_at, .. } = entry.state
            && entry.attempts == 1
        {
            let sample = now.saturating_duration_since(sent_at);
            let queueing = self.rtt.is_queueing(sample);
            self.rtt.on_sample(sample, now);
            if queueing {
                self.stats.queueing_signals += 1;
                self.window.on_queueing(now, self.rtt_or_min());
            } else {
                self.window.on_ack(entry.bytes);
            }
        }
        true
    }

    /// The resend timeout of a message's `attempt`-th put: the round trip's (backed off),
    /// and never less than twice the time everything in flight takes to come through at
    /// the rate acknowledgements come back.
    fn timeout(&self, attempt: u32) -> Duration {
        let by_round_trip = self.rtt.rto(attempt);
        let by_rate = self
            .delivery
            .drain_time(self.in_flight_bytes)
            .map_or(Duration::ZERO, |d| d * 2);
        by_round_trip.max(by_rate).min(self.options.window.max_rto)
    }

    /// Restarts the resend timers of the messages put after `acked_sent_at`.
    fn restart_timers_behind(&mut self, acked_sent_at: Instant, now: Instant) {
        let timeouts: Vec<(Seq, Duration)> = self
            .entries
            .iter()
            .filter(|(_, e)| matches!(e.state, State::InFlight { sent_at, .. } if sent_at > acked_sent_at))
            .map(|(&seq, e)| (seq, self.timeout(e.attempts)))
            .collect();
        for (seq, timeout) in timeouts {
            if let Some(Entry {
                state: State::InFlight { due, .. },
                ..
            }) = self.entries.get_mut(&seq)
            {
                *due = (*due).max(now + timeout);
            }
        }
    }

    fn rtt_or_min(&self) -> Duration {
        self.rtt.srtt().unwrap_or(self.options.window.min_rto)
    }

    /// Whether the receiver is known on the data key. Its appearance (first, or again
    /// after a loss of the session or a restart) puts everything in flight back in the
    /// queue.
    pub fn on_receiver(&mut self, present: bool, now: Instant) {
        if present && !self.receiver_present {
            self.requeue_in_flight();
            self.last_progress = now;
        }
        self.receiver_present = present;
    }

    /// The stream now runs on a new session: the path is new and the receiver unknown. A
    /// put still under way on the old session is abandoned (it may never return).
    pub fn on_new_session(&mut self, now: Instant) {
        for entry in self.entries.values_mut() {
            if entry.state == State::Sending {
                entry.state = State::Queued;
            }
        }
        self.requeue_in_flight();
        self.receiver_present = false;
        self.rtt.reset();
        self.delivery.reset();
        self.window.reset();
        self.last_progress = now;
    }

    fn requeue_in_flight(&mut self) {
        for entry in self.entries.values_mut() {
            if matches!(entry.state, State::InFlight { .. }) {
                entry.state = State::Queued;
            }
        }
        self.in_flight_bytes = self
            .entries
            .values()
            .filter(|e| e.state == State::Sending)
            .map(|e| e.bytes)
            .sum();
    }

    /// Messages whose timeout passed go back to the queue; the window halves.
    pub fn on_timeout(&mut self, now: Instant) {
        let mut lost = 0;
        for entry in self.entries.values_mut() {
            if let State::InFlight { due, .. } = entry.state
                && due <= now
            {
                entry.state = State::Queued;
                self.in_flight_bytes -= entry.bytes;
                lost += 1;
            }
        }
        if lost > 0 {
            self.stats.timeouts += lost;
            self.window.on_loss(now, self.rtt_or_min());
        }
    }

    /// When [`SenderCore::on_timeout`] should next run.
    pub fn next_timeout(&self) -> Option<Instant> {
        self.entries
            .values()
            .filter_map(|e| match e.state {
                State::InFlight { due, .. } => Some(due),
                _ => None,
            })
            .min()
    }

    /// See the [module docs](self); `None` when not stalled, else how long it has been
    /// silent.
    pub fn stalled(&self, now: Instant) -> Option<Duration> {
        let silent = now.saturating_duration_since(self.last_progress);
        let limit = self.options.stall_after.max(self.rtt.rto(1) * 4);
        let waiting = self.receiver_present && !self.entries.is_empty();
        (waiting && silent > limit).then_some(silent)
    }

    /// Counts the stall as handled: the next one is measured from `now`.
    pub fn restart_stall_clock(&mut self, now: Instant) {
        self.last_progress = now;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core(now: Instant) -> SenderCore {
        let mut core = SenderCore::new(CoreOptions::default(), now);
        core.on_receiver(true, now);
        core
    }

    #[test]
    fn nothing_goes_out_before_the_receiver_is_there() {
        let t0 = Instant::now();
        let mut core = SenderCore::new(CoreOptions::default(), t0);
        core.push(Seq(1), 100, t0);
        assert_eq!(core.poll_transmit(), None);
        core.on_receiver(true, t0);
        assert_eq!(core.poll_transmit(), Some(Seq(1)));
        assert_eq!(core.poll_transmit(), None, "one put at a time");
    }

    #[test]
    fn the_resend_timer_starts_when_the_put_returns() {
        let t0 = Instant::now();
        let mut core = core(t0);
        core.push(Seq(1), 100, t0);
        assert_eq!(core.poll_transmit(), Some(Seq(1)));
        // The put blocked for 10 s behind a slow link.
        let sent = t0 + Duration::from_secs(10);
        core.on_sent(Seq(1), sent);
        let due = core.next_timeout().unwrap();
        assert_eq!(due, sent + core.rtt.rto(1));
        core.on_timeout(sent + Duration::from_millis(500));
        assert_eq!(core.poll_transmit(), None, "not due yet");
        core.on_timeout(due);
        assert_eq!(core.poll_transmit(), Some(Seq(1)));
        assert_eq!(core.stats().resends, 1);
    }

    #[test]
    fn an_ack_restarts_the_timers_of_the_messages_behind_it() {
        let t0 = Instant::now();
        let mut core = core(t0);
        // Five 50 kB messages put at once onto a 125 kB/s link (2 s of queue, twice the
        // shortest timeout); each ack arrives 0.4 s after the one before.
        for seq in 1..=5 {
            core.push(Seq(seq), 50_000, t0);
            assert_eq!(core.poll_transmit(), Some(Seq(seq)));
            core.on_sent(Seq(seq), t0 + Duration::from_millis(seq));
        }
        for seq in 1..=5u64 {
            let at = t0 + Duration::from_millis(400 * seq + 40);
            core.on_timeout(at);
            assert!(core.on_ack(Seq(seq), at), "seq {seq} was resent");
        }
        assert_eq!(core.stats().resends, 0);
        assert_eq!(core.stats().timeouts, 0);
        // The oldest message's timer is not restarted by later ones: a message lost
        // ahead of acknowledged ones is still found by its own timeout.
        core.push(Seq(6), 10, t0);
        core.push(Seq(7), 10, t0);
        let t1 = t0 + Duration::from_secs(10);
        for seq in 6..=7 {
            assert_eq!(core.poll_transmit(), Some(Seq(seq)));
            core.on_sent(Seq(seq), t1 + Duration::from_millis(seq));
        }
        let due = core.next_timeout().unwrap();
        core.on_ack(Seq(7), t1 + Duration::from_millis(100));
        assert_eq!(core.next_timeout(), Some(due));
        core.on_timeout(due);
        assert_eq!(core.poll_transmit(), Some(Seq(6)));
    }

    #[test]
    fn acks_free_the_window_and_duplicates_change_nothing() {
        let t0 = Instant::now();
        let mut core = core(t0);
        let big = core.window_bytes();
        for seq in 1..=3 {
            core.push(Seq(seq), big / 2, t0);
        }
        for seq in 1..=2 {
            assert_eq!(core.poll_transmit(), Some(Seq(seq)));
            core.on_sent(Seq(seq), t0);
        }
        assert_eq!(core.poll_transmit(), None, "window full");
        let t1 = t0 + Duration::from_millis(100);
        assert!(core.on_ack(Seq(1), t1));
        assert!(!core.on_ack(Seq(1), t1));
        assert_eq!(core.poll_transmit(), Some(Seq(3)));
        assert_eq!(core.unacked(), 2);
    }

    #[test]
    fn a_reappearing_receiver_gets_everything_in_flight_again() {
        let t0 = Instant::now();
        let mut core = core(t0);
        core.push(Seq(1), 10, t0);
        core.push(Seq(2), 10, t0);
        for seq in 1..=2 {
            assert_eq!(core.poll_transmit(), Some(Seq(seq)));
            core.on_sent(Seq(seq), t0);
        }
        core.on_receiver(false, t0);
        assert_eq!(core.poll_transmit(), None);
        core.on_receiver(true, t0);
        assert_eq!(core.poll_transmit(), Some(Seq(1)));
    }

    #[test]
    fn silence_with_data_in_flight_is_a_stall() {
        let t0 = Instant::now();
        let mut core = core(t0);
        core.push(Seq(1), 10, t0);
        assert_eq!(core.poll_transmit(), Some(Seq(1)));
        core.on_sent(Seq(1), t0);
        let limit = CoreOptions::default().stall_after;
        assert_eq!(core.stalled(t0 + limit / 2), None);
        assert!(core.stalled(t0 + limit * 2).is_some());
        core.restart_stall_clock(t0 + limit * 2);
        assert_eq!(core.stalled(t0 + limit * 2), None);
        // Without a receiver there is nobody to stall on (a partition, not a stall).
        core.on_receiver(false, t0);
        assert_eq!(core.stalled(t0 + limit * 10), None);
    }

    /// A simulated link: one FIFO queue drained at `rate` bytes per second, a fixed
    /// propagation delay each way; the put of a message returns as soon as the sender's
    /// side takes it (no backpressure at all, the worst case for queueing).
    struct SlowLink {
        rate_bytes_per_s: f64,
        one_way: Duration,
        /// When the link finishes sending what is queued.
        busy_until: Instant,
        /// (ack arrival time, seq)
        acks: Vec<(Instant, Seq)>,
        delivered: std::collections::BTreeSet<Seq>,
        wire_bytes: usize,
    }

    impl SlowLink {
        fn put(&mut self, seq: Seq, bytes: usize, now: Instant) {
            let start = self.busy_until.max(now);
            self.busy_until = start + Duration::from_secs_f64(bytes as f64 / self.rate_bytes_per_s);
            self.wire_bytes += bytes;
            let arrives = self.busy_until + self.one_way;
            self.delivered.insert(seq);
            self.acks.push((arrives + self.one_way, seq));
        }
    }

    /// Depth and keyframes, each its own stream, share one 1 Mbit/s link: each stream's
    /// round trip is mostly the other's messages ahead of its own, and neither resends
    /// what is still on its way.
    #[test]
    fn two_streams_on_one_slow_link_do_not_resend_what_is_on_its_way() {
        let t0 = Instant::now();
        let mut streams = [core(t0), core(t0)];
        let mut link = SlowLink {
            rate_bytes_per_s: 125_000.0,
            one_way: Duration::from_millis(20),
            busy_until: t0,
            acks: Vec::new(),
            delivered: Default::default(),
            wire_bytes: 0,
        };
        // (bytes, period ms): 60 kB depth at 5 Hz and 120 kB keyframes at 1.25 Hz.
        let traffic = [(60_000usize, 200u64), (120_000, 800)];
        let mut now = t0;
        let step = Duration::from_millis(10);
        let mut acks: Vec<(Instant, usize, Seq)> = Vec::new();
        let flight = Duration::from_secs(60);
        let mut next_seq = 0u64;
        while now < t0 + flight || streams.iter().any(|s| s.unacked() > 0) {
            let elapsed_ms = now.duration_since(t0).as_millis() as u64;
            for (k, &(bytes, period_ms)) in traffic.iter().enumerate() {
                if now < t0 + flight && elapsed_ms.is_multiple_of(period_ms) {
                    next_seq += 1;
                    streams[k].push(Seq(next_seq), bytes, now);
                }
            }
            acks.sort_by_key(|a| a.0);
            while acks.first().is_some_and(|&(t, _, _)| t <= now) {
                let (_, k, seq) = acks.remove(0);
                streams[k].on_ack(seq, now);
            }
            for (k, stream) in streams.iter_mut().enumerate() {
                stream.on_timeout(now);
                while let Some(seq) = stream.poll_transmit() {
                    link.put(seq, traffic[k].0, now);
                    let (arrival, _) = link.acks.pop().expect("the put's ack");
                    acks.push((arrival, k, seq));
                    stream.on_sent(seq, now);
                }
            }
            now += step;
            assert!(now < t0 + Duration::from_secs(900), "never drained");
        }
        let resends: u64 = streams.iter().map(|s| s.stats().resends).sum();
        let acked: u64 = streams.iter().map(|s| s.stats().acked).sum();
        // Only the first window, put before any rate was measured, may time out (8 of
        // 375 messages measured; 226 with the round-trip timeout alone).
        assert!(
            resends * 20 <= acked,
            "{resends} resends for {acked} messages"
        );
    }

    #[test]
    fn a_slow_link_is_filled_without_a_flood_of_resends() {
        let t0 = Instant::now();
        let mut core = core(t0);
        let mut link = SlowLink {
            rate_bytes_per_s: 125_000.0, // 1 Mbit/s
            one_way: Duration::from_millis(20),
            busy_until: t0,
            acks: Vec::new(),
            delivered: Default::default(),
            wire_bytes: 0,
        };
        // A drone's depth: 50 kB every 0.2 s (2 Mbit/s) for 70 s, twice the link.
        let (frame_bytes, frames) = (50_000usize, 350u64);
        let mut now = t0;
        let step = Duration::from_millis(10);
        let mut next_frame = 0u64;
        while core.unacked() > 0 || next_frame < frames {
            if next_frame < frames && now >= t0 + Duration::from_millis(200 * next_frame) {
                core.push(Seq(next_frame), frame_bytes, now);
                next_frame += 1;
            }
            link.acks.sort();
            while link.acks.first().is_some_and(|&(t, _)| t <= now) {
                let (_, seq) = link.acks.remove(0);
                core.on_ack(seq, now);
            }
            core.on_timeout(now);
            while let Some(seq) = core.poll_transmit() {
                link.put(seq, frame_bytes, now);
                core.on_sent(seq, now);
            }
            now += step;
            assert!(now < t0 + Duration::from_secs(600), "never drained");
        }
        let data = frame_bytes * frames as usize;
        let elapsed = now.duration_since(t0).as_secs_f64();
        // Everything arrives, at close to the link's rate, with few resends.
        assert_eq!(link.delivered.len(), frames as usize);
        assert!(
            elapsed < 1.25 * data as f64 / link.rate_bytes_per_s,
            "{elapsed} s"
        );
        assert!(
            link.wire_bytes < data + data / 10,
            "{} bytes on the wire for {data}",
            link.wire_bytes
        );
        // The window kept the queue short: the smoothed round trip stays within a few
        // seconds instead of growing with the backlog (~70 s).
        assert!(core.srtt().unwrap() < Duration::from_secs(5));
    }
}
