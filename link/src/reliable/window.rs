//! How much a sender may have on its way: a round-trip estimate that gives the resend
//! timeout, and a congestion window over bytes in flight that grows while
//! acknowledgements come back promptly and shrinks when they come back late or not at all.
//!
//! Zenoh runs over TCP, which never loses a byte while the connection lives, so a
//! stream's "loss" is a queue that grew (a slow link), a partition, or a receiver that
//! restarted. On a slow link the danger is not loss but queueing: everything put beyond
//! the link's rate waits in Zenoh's and the kernel's buffers, its acknowledgement comes
//! late, the resend timer fires and the resend joins the same queue (a drone on 1 Mbit/s
//! once sent 327 MB for 17.6 MB of data). So the window reacts to delay as well as to
//! timeouts, as LEDBAT does: when the round trip grows well past the smallest one seen
//! lately, the queue is ours and the window shrinks before anything times out. The
//! timeout itself is Jacobson's `srtt + 4·rttvar`, backed off by doubling per attempt.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Tuning of [`CongestionWindow`] and [`RttEstimator`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowOptions {
    /// Bytes the window opens with.
    pub initial_bytes: usize,
    /// Largest window.
    pub max_bytes: usize,
    /// The unit of additive increase: one chunk.
    pub segment_bytes: usize,
    /// Shortest and longest resend timeout.
    pub min_rto: Duration,
    pub max_rto: Duration,
    /// Round-trip growth over the recent minimum that counts as our own queue: the
    /// larger of this and the minimum itself.
    pub queue_delay_target: Duration,
    /// How long the recent minimum round trip is remembered.
    pub min_rtt_horizon: Duration,
}

impl Default for WindowOptions {
    fn default() -> Self {
        Self {
            initial_bytes: 256 << 10,
            max_bytes: 16 << 20,
            segment_bytes: 32 << 10,
            min_rto: Duration::from_millis(1000),
            max_rto: Duration::from_secs(60),
            queue_delay_target: Duration::from_millis(500),
            min_rtt_horizon: Duration::from_secs(30),
        }
    }
}

/// Smoothed round trip (RFC 6298) and the minimum over a sliding horizon.
#[derive(Debug, Clone)]
pub struct RttEstimator {
    srtt: Option<Duration>,
    rttvar: Duration,
    /// (when, sample) with increasing samples: the front is the horizon's minimum.
    recent_min: VecDeque<(Instant, Duration)>,
    options: WindowOptions,
}

impl RttEstimator {
    pub fn new(options: WindowOptions) -> Self {
        Self {
            srtt: None,
            rttvar: Duration::ZERO,
            recent_min: VecDeque::new(),
            options,
        }
    }

    pub fn on_sample(&mut self, sample: Duration, now: Instant) {
        match self.srtt {
            None => {
                self.srtt = Some(sample);
                self.rttvar = sample / 2;
            }
            Some(srtt) => {
                let deviation = srtt.abs_diff(sample);
                self.rttvar = (self.rttvar * 3 + deviation) / 4;
                self.srtt = Some((srtt * 7 + sample) / 8);
            }
        }
        while self.recent_min.back().is_some_and(|&(_, s)| s >= sample) {
            self.recent_min.pop_back();
        }
        self.recent_min.push_back((now, sample));
        let horizon = self.options.min_rtt_horizon;
        while self
            .recent_min
            .front()
            .is_some_and(|&(t, _)| now.saturating_duration_since(t) > horizon)
            && self.recent_min.len() > 1
        {
            self.recent_min.pop_front();
        }
    }

    pub fn srtt(&self) -> Option<Duration> {
        self.srtt
    }

    pub fn min_rtt(&self) -> Option<Duration> {
        self.recent_min.front().map(|&(_, s)| s)
    }

    /// The resend timeout for a message's `attempt`-th send (1 = first).
    pub fn rto(&self, attempt: u32) -> Duration {
        let base = match self.srtt {
            Some(srtt) => srtt + (self.rttvar * 4).max(Duration::from_millis(100)),
            None => self.options.min_rto,
        };
        let factor = 2u32.saturating_pow(attempt.saturating_sub(1).min(16));
        base.clamp(self.options.min_rto, self.options.max_rto)
            .saturating_mul(factor)
            .min(self.options.max_rto)
    }

    /// Whether `sample` says a queue of our own has grown on the path.
    pub fn is_queueing(&self, sample: Duration) -> bool {
        self.min_rtt().is_some_and(|min| {
            let target = self.options.queue_delay_target.max(min);
            sample > min + target
        })
    }

    /// Forgets the path (a new session may take another route).
    pub fn reset(&mut self) {
        *self = Self::new(self.options);
    }
}

/// The rate at which a stream's acknowledgements come back, in bytes per second, over
/// the last few seconds: with the bytes in flight it says how long the newest message
/// may take to arrive. On a slow link a message's round trip is mostly the bytes ahead
/// of it; a timeout from the round trip alone resent a 1 Mbit/s drone's depth while it
/// was still on its way (7 MB of resends for 14 MB of data).
#[derive(Debug, Clone)]
pub struct DeliveryRate {
    /// (when, bytes acknowledged then), oldest first, within the horizon.
    acks: VecDeque<(Instant, usize)>,
    horizon: Duration,
}

impl DeliveryRate {
    pub fn new(horizon: Duration) -> Self {
        Self {
            acks: VecDeque::new(),
            horizon,
        }
    }

    pub fn on_ack(&mut self, bytes: usize, now: Instant) {
        self.acks.push_back((now, bytes));
        while self
            .acks
            .front()
            .is_some_and(|&(t, _)| now.saturating_duration_since(t) > self.horizon)
        {
            self.acks.pop_front();
        }
    }

    /// Bytes per second acknowledged after the horizon's first ack; `None` until the
    /// acks span a tenth of a second (a burst of acks says nothing about the rate).
    pub fn bytes_per_s(&self) -> Option<f64> {
        let (&(first, _), &(last, _)) = (self.acks.front()?, self.acks.back()?);
        let span = last.saturating_duration_since(first).as_secs_f64();
        (span >= 0.1)
            .then(|| self.acks.iter().skip(1).map(|&(_, b)| b).sum::<usize>() as f64 / span)
    }

    /// How long `bytes` take to come through at the measured rate.
    pub fn drain_time(&self, bytes: usize) -> Option<Duration> {
        let rate = self.bytes_per_s()?;
        (rate > 0.0).then(|| Duration::from_secs_f64((bytes as f64 / rate).min(3600.0)))
    }

    pub fn reset(&mut self) {
        self.acks.clear();
    }
}

/// Bytes a stream may have in flight (sent, not yet acknowledged).
#[derive(Debug, Clone)]
pub struct CongestionWindow {
    bytes: f64,
    slow_start_threshold: f64,
    /// No second decrease before this: one decrease per round trip.
    hold_until: Option<Instant>,
    options: WindowOptions,
}

impl CongestionWindow {
    pub fn new(options: WindowOptions) -> Self {
        Self {
            bytes: options.initial_bytes as f64,
            slow_start_threshold: options.max_bytes as f64,
            hold_until: None,
            options,
        }
    }

    pub fn bytes(&self) -> usize {
        self.bytes as usize
    }

    /// Whether `in_flight` more `next` bytes fit. One message always may go, however
    /// large, so that nothing waits for ever on a small window.
    pub fn admits(&self, in_flight: usize, next: usize) -> bool {
        in_flight == 0 || (in_flight + next) as f64 <= self.bytes
    }

    /// `acked` bytes came back in time: slow start doubles per round trip up to the
    /// threshold, then one segment per window.
    pub fn on_ack(&mut self, acked: usize) {
        let acked = acked as f64;
        if self.bytes < self.slow_start_threshold {
            self.bytes += acked;
        } else {
            self.bytes += self.options.segment_bytes as f64 * acked / self.bytes;
        }
        self.bytes = self.bytes.min(self.options.max_bytes as f64);
    }

    /// The round trip says our queue grew: shrink by a third, once per round trip.
    pub fn on_queueing(&mut self, now: Instant, srtt: Duration) {
        self.decrease(now, srtt, 0.7);
    }

    /// A message timed out: halve, once per round trip.
    pub fn on_loss(&mut self, now: Instant, srtt: Duration) {
        self.decrease(now, srtt, 0.5);
    }

    fn decrease(&mut self, now: Instant, srtt: Duration, factor: f64) {
        if self.hold_until.is_some_and(|t| now < t) {
            return;
        }
        self.bytes = (self.bytes * factor).max(self.options.segment_bytes as f64);
        self.slow_start_threshold = self.bytes;
        self.hold_until = Some(now + srtt.max(Duration::from_millis(50)));
    }

    /// Starts over, as on a new path.
    pub fn reset(&mut self) {
        *self = Self::new(self.options);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rto_follows_the_round_trip_and_backs_off() {
        let options = WindowOptions::default();
        let mut rtt = RttEstimator::new(options);
        assert_eq!(rtt.rto(1), options.min_rto);
        let now = Instant::now();
        for _ in 0..20 {
            rtt.on_sample(Duration::from_secs(3), now);
        }
        let rto = rtt.rto(1);
        assert!(
            rto >= Duration::from_secs(3) && rto < Duration::from_secs(4),
            "{rto:?}"
        );
        assert_eq!(rtt.rto(2), rto * 2);
        assert_eq!(rtt.rto(30), options.max_rto);
    }

    #[test]
    fn recent_minimum_slides() {
        let options = WindowOptions {
            min_rtt_horizon: Duration::from_secs(10),
            ..WindowOptions::default()
        };
        let mut rtt = RttEstimator::new(options);
        let t0 = Instant::now();
        rtt.on_sample(Duration::from_millis(50), t0);
        rtt.on_sample(Duration::from_millis(400), t0 + Duration::from_secs(5));
        assert_eq!(rtt.min_rtt(), Some(Duration::from_millis(50)));
        assert!(rtt.is_queueing(Duration::from_millis(700)));
        assert!(!rtt.is_queueing(Duration::from_millis(500)));
        rtt.on_sample(Duration::from_millis(300), t0 + Duration::from_secs(12));
        assert_eq!(rtt.min_rtt(), Some(Duration::from_millis(300)));
    }

    #[test]
    fn delivery_rate_is_bytes_acknowledged_over_the_span() {
        let mut rate = DeliveryRate::new(Duration::from_secs(10));
        let t0 = Instant::now();
        rate.on_ack(50_000, t0);
        assert_eq!(rate.bytes_per_s(), None);
        rate.on_ack(50_000, t0 + Duration::from_millis(10));
        assert_eq!(rate.bytes_per_s(), None, "a burst");
        for k in 2..=10u64 {
            rate.on_ack(50_000, t0 + Duration::from_millis(400 * k));
        }
        let per_s = rate.bytes_per_s().unwrap();
        assert!((per_s - 125_000.0).abs() < 1.0, "{per_s}");
        assert_eq!(rate.drain_time(250_000), Some(Duration::from_secs(2)));
        // Old acks leave the horizon.
        rate.on_ack(500_000, t0 + Duration::from_secs(20));
        assert_eq!(rate.bytes_per_s(), None);
    }

    #[test]
    fn window_grows_on_acks_and_shrinks_once_per_round_trip() {
        let options = WindowOptions::default();
        let mut window = CongestionWindow::new(options);
        let start = window.bytes();
        window.on_ack(start);
        assert_eq!(window.bytes(), 2 * start);
        let now = Instant::now();
        let srtt = Duration::from_millis(200);
        window.on_loss(now, srtt);
        assert_eq!(window.bytes(), start);
        window.on_loss(now + Duration::from_millis(100), srtt);
        assert_eq!(window.bytes(), start, "second loss within a round trip");
        window.on_queueing(now + Duration::from_millis(300), srtt);
        assert_eq!(window.bytes(), (start as f64 * 0.7) as usize);
        // Past the threshold, growth is one segment per window.
        let before = window.bytes();
        window.on_ack(before);
        assert!(window.bytes() - before <= options.segment_bytes + 1);
        assert!(window.admits(0, usize::MAX));
        assert!(!window.admits(window.bytes(), 1));
    }
}
