//! A program's Zenoh session that can be replaced: the streams built on it follow the
//! current session and declare themselves again on a new one.
//!
//! Zenoh recovers a lost TCP connection by itself, but not always what rides on it: after
//! a partition longer than the lease, a drone once saw the server's subscriber come back
//! and resent everything, and no acknowledgement ever reached it again (the transport had
//! been closed on one side and reopened from the other; zenoh issue #1886). Nothing in the
//! session says so. The streams do: a stream with data in flight to a receiver that is
//! present, and no acknowledgement for a long while, or a batch feed that hears no
//! announcement of a server that announces every second, reports a stall, and the
//! session is closed and opened afresh (a new Zenoh id, so nothing of the old transport
//! is reused). Reopening is rate-limited with a doubling interval, so a partition that
//! goes on for hours costs a reopen every few minutes, not a storm.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{Notify, watch};
use tokio_util::task::AbortOnDropHandle;
use zenoh::Session;

use crate::LinkError;
use crate::reliable::lock;
use crate::session::{LinkConfig, open_session};

/// Shortest and longest interval between two reopenings.
const MIN_REOPEN_INTERVAL: Duration = Duration::from_secs(15);
const MAX_REOPEN_INTERVAL: Duration = Duration::from_secs(240);
/// How long closing a replaced session may take before it is left to the runtime.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(5);

struct Inner {
    /// The session and its generation, bumped with every new session so that a stall
    /// seen on a replaced one is ignored.
    current: watch::Sender<(Session, u64)>,
    /// `None`: this session is never reopened (a router, or a session a test built).
    config: Option<LinkConfig>,
    stall: Mutex<Option<String>>,
    wake: Arc<Notify>,
    reopens: AtomicU64,
}

/// See the [module docs](self). Cheap to clone.
#[derive(Clone)]
pub struct TeamSession {
    inner: Arc<Inner>,
    _supervisor: Option<Arc<AbortOnDropHandle<()>>>,
}

impl TeamSession {
    /// Opens a session for `config` that is reopened when a stream reports a stall
    /// (clients and peers; a router serves the team and is never reopened).
    ///
    /// A client whose router does not answer keeps trying, saying so every few seconds,
    /// for up to `wait_limit`: zenoh fails a client's open when its first connection
    /// times out, and over a link losing 30 % of its packets the TCP and zenoh
    /// handshakes of one attempt did (a drone then never flew).
    pub async fn open(config: &LinkConfig, wait_limit: Duration) -> Result<Self, LinkError> {
        let session = open_retrying(config, wait_limit).await?;
        let reopenable = config.mode != crate::session::Mode::Router;
        let team = Self::with(session, reopenable.then(|| config.clone()));
        let supervisor = reopenable.then(|| {
            Arc::new(AbortOnDropHandle::new(tokio::spawn(supervise(
                Arc::downgrade(&team.inner),
                team.inner.wake.clone(),
            ))))
        });
        Ok(Self {
            _supervisor: supervisor,
            ..team
        })
    }

    /// Wraps a session that is never replaced.
    pub fn fixed(session: Session) -> Self {
        Self::with(session, None)
    }

    fn with(session: Session, config: Option<LinkConfig>) -> Self {
        Self {
            inner: Arc::new(Inner {
                current: watch::Sender::new((session, 0)),
                config,
                stall: Mutex::new(None),
                wake: Arc::new(Notify::new()),
                reopens: AtomicU64::new(0),
            }),
            _supervisor: None,
        }
    }

    /// The session in use now and its generation (see [`TeamSession::report_stall`]).
    pub fn current(&self) -> (Session, u64) {
        self.inner.current.borrow().clone()
    }

    /// Follows replacements: `changed()` fires when a new session is in use.
    pub fn watch(&self) -> watch::Receiver<(Session, u64)> {
        self.inner.current.subscribe()
    }

    /// A stream found the session of `generation` carrying nothing (`what` says how, for
    /// the log). A report about a session already replaced is ignored.
    pub fn report_stall(&self, generation: u64, what: String) {
        if self.inner.current.borrow().1 != generation {
            return;
        }
        if self.inner.config.is_none() {
            tracing::warn!("{what} (this session is not reopened)");
            return;
        }
        *lock(&self.inner.stall) = Some(what);
        self.inner.wake.notify_one();
    }

    /// Sessions opened afresh after a stall.
    pub fn reopens(&self) -> u64 {
        self.inner.reopens.load(Ordering::Relaxed)
    }
}

async fn supervise(inner: std::sync::Weak<Inner>, wake: Arc<Notify>) {
    let mut interval = MIN_REOPEN_INTERVAL;
    let mut last_reopen: Option<Instant> = None;
    loop {
        wake.notified().await;
        if let Some(at) = last_reopen {
            let since = at.elapsed();
            if since < interval {
                tokio::time::sleep(interval - since).await;
            }
            // Stalls that keep coming space the reopenings out; a quiet spell resets it.
            interval = if since < interval * 4 {
                (interval * 2).min(MAX_REOPEN_INTERVAL)
            } else {
                MIN_REOPEN_INTERVAL
            };
        }
        let Some(inner) = inner.upgrade() else {
            return;
        };
        let Some(what) = lock(&inner.stall).take() else {
            continue;
        };
        let Some(config) = inner.config.clone() else {
            return;
        };
        tracing::warn!("{what}: reopening the Zenoh session");
        last_reopen = Some(Instant::now());
        match open_session(&config).await {
            Ok(session) => {
                let generation = inner.current.borrow().1 + 1;
                let (old, _) = inner.current.send_replace((session, generation));
                inner.reopens.fetch_add(1, Ordering::Relaxed);
                tokio::spawn(async move {
                    if tokio::time::timeout(CLOSE_TIMEOUT, old.close())
                        .await
                        .is_err()
                    {
                        tracing::debug!("the replaced session did not close in time");
                    }
                });
            }
            Err(e) => {
                tracing::warn!(
                    "reopening the Zenoh session failed (retrying on the next stall): {e}"
                )
            }
        }
    }
}

/// [`open_session`], tried again after a failure to connect until `wait_limit` passes.
async fn open_retrying(config: &LinkConfig, wait_limit: Duration) -> Result<Session, LinkError> {
    let mut wait = crate::wait::BoundedWait::new(
        format!("a Zenoh session to {:?}", config.connect),
        wait_limit,
        crate::wait::DEFAULT_LOG_EVERY,
    );
    loop {
        match open_session(config).await {
            Ok(session) => return Ok(session),
            Err(LinkError::Zenoh(e)) if config.mode != crate::session::Mode::Router => {
                if let Err(expired) = wait.check(|| format!("the last attempt failed: {e}")) {
                    return Err(LinkError::NeverConnected {
                        expired,
                        last: e.to_string(),
                    });
                }
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            Err(e) => return Err(e),
        }
    }
}
