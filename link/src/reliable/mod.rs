//! An acknowledged, chunked stream on top of Zenoh for data that must arrive, and that
//! survives the crash of either end.
//!
//! # Scheme
//!
//! - **Outbox first.** [`ReliableSender::try_send`] stamps a message with the stream's
//!   next [`Seq`] and hands it to the stream's task, which commits it to the robot's
//!   [`Outbox`](crate::outbox::Outbox) before it first goes on the wire. A robot started
//!   again on the same outbox resends what was not acknowledged and continues the
//!   sequence. The caller never waits on the network; at its bound the stream refuses
//!   new messages and the producer thins what it makes (backpressure), instead of
//!   dropping what it holds.
//! - **Frames.** The encoded message is [`protocol::split`] into chunks (32 KiB by
//!   default); each chunk is one Zenoh put on `tandem/<team>/<robot>/<stream>` with
//!   `CongestionControl::Block`, `Priority::DataLow`, not express, on the blocking pool.
//! - **A window, not a flood.** How much is in flight is bounded by a congestion window
//!   that follows the acknowledgements ([`window`]); a message's resend timer starts when
//!   its put returned. See [`sender_core`], the stream's state machine without IO.
//! - **Acks mean durable.** The receiver delivers each message once and acknowledges it
//!   only when the application calls [`ReliableReceiver::acknowledge`], after its commit:
//!   [`Ack`](protocol::Ack)`{ robot, stream, seq }` on `<data key>/ack` (`Priority::Data`,
//!   express, `Drop`: a lost ack is repaired by the resend). A repeat of a durable message
//!   is acknowledged again; a repeat of one not yet durable is dropped.
//! - **Exactly once.** The receiver remembers delivered `(robot, seq)` pairs in a window
//!   per robot (65 536 by default) and drops repeats; after a receiver restart a
//!   persisting consumer dedups by `(robot, seq)` itself (the map-server's database does).
//! - **Sessions come and go.** Both ends follow their [`TeamSession`](crate::TeamSession)
//!   and declare themselves again on a new session; a sender whose receiver is present
//!   but silent reports a stall, and the session is reopened.
//! - **Never trust the wire.** Garbage on the data or ack key is logged (WARN, with the
//!   reason) and dropped; the stream carries on.

mod receiver;
mod sender;
pub mod sender_core;
pub mod window;

use std::sync::{Mutex, MutexGuard, PoisonError};

use protocol::{RobotId, StreamKind, TeamId, keys};

pub use receiver::{Received, ReceiverOptions, ReceiverStats, ReliableReceiver};
pub use sender::{Drained, ReliableSender, SendError, SenderOptions, StreamStats};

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
