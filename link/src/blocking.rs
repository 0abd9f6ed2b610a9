//! Zenoh calls that may block, run off the async workers.
//!
//! Zenoh's futures are ready at once: a put under `CongestionControl::Block` waits for
//! queue space synchronously, on the calling thread. On a tokio worker that stalls every
//! task scheduled there (a walker's control loop froze for the whole of a partition), so
//! such calls go to tokio's blocking pool instead.

use crate::LinkError;

/// Runs `call` on the blocking pool and waits for it without holding a worker.
pub(crate) async fn off_workers<T, F>(call: F) -> Result<T, LinkError>
where
    F: FnOnce() -> zenoh::Result<T> + Send + 'static,
    T: Send + 'static,
{
    tokio::task::spawn_blocking(call)
        .await
        .map_err(|e| LinkError::Blocking(e.to_string()))?
        .map_err(LinkError::from)
}
