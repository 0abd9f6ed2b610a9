//! Bounded waits: every wait of a Tandem program says what it waits for every few seconds
//! and ends after its limit with an error that names what never came. Measured in wall
//! time: what is waited for (a peer, a map, an acknowledgement) comes over the network,
//! whose delays do not scale with simulated time.

use std::time::{Duration, Instant};

/// How often a wait says what it is waiting for.
pub const DEFAULT_LOG_EVERY: Duration = Duration::from_secs(5);

/// A wait that ran out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("gave up after {waited_s:.0} s waiting for {what}")]
pub struct WaitExpired {
    pub what: String,
    pub waited_s: f64,
}

/// One wait: [`BoundedWait::check`] it from the loop that waits.
#[derive(Debug, Clone)]
pub struct BoundedWait {
    what: String,
    limit: Duration,
    log_every: Duration,
    since: Instant,
    next_log: Instant,
}

impl BoundedWait {
    /// A wait for `what` (for example "the first map batch") that gives up after `limit`.
    pub fn new(what: impl Into<String>, limit: Duration, log_every: Duration) -> Self {
        let now = Instant::now();
        Self {
            what: what.into(),
            limit,
            log_every,
            since: now,
            next_log: now + log_every,
        }
    }

    /// Logs what is waited for when a log is due (with `detail`, what is known so far),
    /// and errs once the limit has passed since the start or the last progress.
    pub fn check(&mut self, detail: impl FnOnce() -> String) -> Result<(), WaitExpired> {
        let now = Instant::now();
        let waited = now.saturating_duration_since(self.since);
        if waited >= self.limit {
            return Err(WaitExpired {
                what: self.what.clone(),
                waited_s: waited.as_secs_f64(),
            });
        }
        if now >= self.next_log {
            self.next_log = now + self.log_every;
            tracing::info!(
                waited_s = waited.as_secs(),
                limit_s = self.limit.as_secs(),
                "waiting for {}: {}",
                self.what,
                detail()
            );
        }
        Ok(())
    }

    /// Something came: the limit counts from now.
    pub fn progress(&mut self) {
        self.since = Instant::now();
    }

    pub fn what(&self) -> &str {
        &self.what
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wait_ends_at_its_limit_and_progress_extends_it() {
        let mut wait = BoundedWait::new(
            "the map",
            Duration::from_millis(60),
            Duration::from_millis(10),
        );
        assert!(wait.check(|| "nothing yet".into()).is_ok());
        std::thread::sleep(Duration::from_millis(40));
        wait.progress();
        std::thread::sleep(Duration::from_millis(40));
        assert!(
            wait.check(String::new).is_ok(),
            "progress restarted the limit"
        );
        std::thread::sleep(Duration::from_millis(30));
        let expired = wait.check(String::new).unwrap_err();
        assert_eq!(expired.what, "the map");
        assert!(expired.to_string().contains("waiting for the map"));
    }
}
