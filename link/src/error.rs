use protocol::{BatchId, ChunkError, DecodeError, EncodeError, RobotId};

/// Errors of the transport. Data problems on receive are logged and dropped, never
/// returned; these are the caller's problems or the network's.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("zenoh: {0}")]
    Zenoh(#[from] zenoh::Error),
    #[error("invalid link configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error(transparent)]
    Chunk(#[from] ChunkError),
    #[error("message is from robot {got}, but this stream belongs to {expected}")]
    WrongRobot { expected: RobotId, got: RobotId },
    #[error("no batch server answered")]
    NoReply,
    #[error("the batch reply was incomplete or inconsistent")]
    IncompleteReply,
    #[error("batch server error: {0}")]
    Remote(String),
    #[error("{0} is needed to catch up but the server does not have it")]
    MissingBatch(BatchId),
    #[error("a blocking zenoh call did not complete: {0}")]
    Blocking(String),
    #[error(transparent)]
    Outbox(#[from] crate::outbox::OutboxError),
    #[error("{expired}; the last attempt: {last}")]
    NeverConnected {
        expired: crate::wait::WaitExpired,
        last: String,
    },
    #[error("clock rate must be finite and > 0, got {0}")]
    BadClockRate(f64),
}
