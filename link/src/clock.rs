//! Time for every component: wall time for deployment, scaled simulation time for runs
//! faster (or slower) than real time.

use crate::LinkError;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Longest single sleep, so a stepped wall clock is noticed within this long.
const MAX_SLEEP_SLICE: Duration = Duration::from_millis(250);

/// A clock in seconds. Cheap to clone, `Send + Sync`.
///
/// Scaled time is `(wall_now - epoch) * rate`: processes on one host given the same
/// epoch and rate agree on the time without talking to each other.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    epoch: SystemTime,
    rate: f64,
}

impl Clock {
    /// Wall time: seconds since the UNIX epoch.
    pub fn wall() -> Clock {
        Clock {
            epoch: UNIX_EPOCH,
            rate: 1.0,
        }
    }

    /// Simulation time starting at 0 at `epoch`, running `rate` times as fast as wall
    /// time. Errors if `rate` is not finite and positive.
    pub fn scaled(epoch: SystemTime, rate: f64) -> Result<Clock, LinkError> {
        if rate.is_finite() && rate > 0.0 {
            Ok(Clock { epoch, rate })
        } else {
            Err(LinkError::BadClockRate(rate))
        }
    }

    /// Simulated seconds per wall second.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// When this clock reads 0, UNIX milliseconds: what identifies a mission whose
    /// programs share one epoch.
    pub fn epoch_unix_ms(&self) -> u64 {
        self.epoch
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
    }

    /// Current time in seconds; negative before a scaled clock's epoch.
    pub fn now_secs(&self) -> f64 {
        let wall = match SystemTime::now().duration_since(self.epoch) {
            Ok(after) => after.as_secs_f64(),
            Err(before) => -before.duration().as_secs_f64(),
        };
        wall * self.rate
    }

    /// Wall duration that `secs` of this clock's time take.
    pub fn wall_duration(&self, secs: f64) -> Duration {
        Duration::try_from_secs_f64((secs / self.rate).max(0.0)).unwrap_or(Duration::MAX)
    }

    /// Sleeps until `now_secs() >= t_secs` (returns at once if already past). Sleeps in
    /// slices of at most 250 ms wall time, so wall-clock steps are followed.
    pub async fn sleep_until(&self, t_secs: f64) {
        loop {
            let remaining = t_secs - self.now_secs();
            if remaining <= 0.0 {
                return;
            }
            tokio::time::sleep(self.wall_duration(remaining).min(MAX_SLEEP_SLICE)).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_clocks_with_one_epoch_agree() {
        let epoch = SystemTime::now() - Duration::from_secs(10);
        let a = Clock::scaled(epoch, 4.0).unwrap();
        let b = a;
        let (ta, tb) = (a.now_secs(), b.now_secs());
        assert!((ta - tb).abs() < 0.05, "{ta} {tb}");
        assert!((ta - 40.0).abs() < 0.5, "{ta}");
        assert!(Clock::scaled(epoch, 0.0).is_err());
        assert!(Clock::scaled(epoch, f64::NAN).is_err());
        let future = Clock::scaled(SystemTime::now() + Duration::from_secs(5), 1.0).unwrap();
        assert!(future.now_secs() < -4.0);
    }

    #[test]
    fn wall_clock_is_unix_time() {
        let expected = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        assert!((Clock::wall().now_secs() - expected).abs() < 0.1);
    }

    #[tokio::test]
    async fn sleep_until_waits_scaled_time() {
        let clock = Clock::scaled(SystemTime::now(), 10.0).unwrap();
        let wall_start = std::time::Instant::now();
        clock.sleep_until(2.0).await;
        let waited = wall_start.elapsed().as_secs_f64();
        assert!(clock.now_secs() >= 2.0);
        assert!((0.19..0.6).contains(&waited), "{waited}");
        let again = std::time::Instant::now();
        clock.sleep_until(1.0).await;
        assert!(again.elapsed() < Duration::from_millis(5));
    }
}
