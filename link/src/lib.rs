//! The Zenoh 1.x transport shared by the Tandem programs.
//!
//! - [`session`]: opening a session on explicit TCP endpoints (no multicast scouting);
//!   the map-server runs in router mode, robots connect to it as clients.
//! - [`clock`]: wall or scaled simulation time, shared by processes given one epoch.
//! - [`team_session`]: the current session, reopened when a stream finds it carrying
//!   nothing.
//! - [`outbox`]: a robot's unacknowledged messages on its own disk.
//! - [`reliable`]: an acknowledged, chunked, deduplicated stream for data that must
//!   arrive (depth batches, terrain patches, keyframes), with a congestion window,
//!   resends after loss, partition or a late or restarted receiver, and acks only for
//!   what the receiver has made durable.
//! - [`batches`]: map batches: publishing, a queryable for "send me batch N again", and a
//!   walker-side feed that catches up on missed batches in order on a task of its own.
//! - [`telemetry`]: small droppable pose messages.
//!
//! Zenoh facts this relies on: the default `Drop` congestion control silently loses
//! large messages, so bulk data is published with `CongestionControl::Block` at
//! `Priority::DataLow`, below small, frequent messages; zenoh never tells the
//! application about a drop, so the reliable stream carries its own sequence numbers
//! and acknowledgements. A `Block` put waits on the calling thread, so every one runs on
//! tokio's blocking pool, never on an async worker. Key expressions are those of
//! [`protocol::keys`].

pub mod batches;
mod blocking;
pub mod cli;
pub mod clock;
mod error;
pub mod outbox;
pub mod reliable;
pub mod session;
pub mod team_session;
pub mod telemetry;
pub mod wait;

pub use batches::{
    BatchEvent, BatchFeed, BatchFollower, BatchPublisher, BatchPublisherOptions, BatchServer,
    BatchStore, BatchSubscriber, FeedOptions, MemoryBatchStore, ServedMap, StoreError, fetch_batch,
    fetch_latest_batch, fetch_snapshot, follow_batches, serve_batches, subscribe_batches,
};
pub use clock::Clock;
pub use error::LinkError;
pub use outbox::{Outbox, OutboxError};
pub use reliable::{
    Drained, Received, ReceiverOptions, ReceiverStats, ReliableReceiver, ReliableSender, SendError,
    SenderOptions, StreamKeys, StreamSelector, StreamStats,
};
pub use session::{LinkConfig, Mode, open_session};
pub use team_session::TeamSession;
pub use telemetry::{TelemetryPublisher, TelemetrySubscriber};
