//! The envelope in front of every payload, the per-message contract ([`WireMessage`]),
//! and the errors of encoding and decoding.
//!
//! Layout (little endian), [`HEADER_LEN`] bytes then the payload:
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | [`MAGIC`] `b"TNDM"` |
//! | 4..6 | [`PROTOCOL_VERSION`] (u16) |
//! | 6 | [`MessageKind`] tag (u8) |
//! | 7 | flags: bit 0 = payload is lz4 compressed; other bits must be 0 |
//! | 8..12 | payload length in bytes (u32) |
//!
//! An uncompressed payload is the postcard encoding of the message. A compressed one is
//! the uncompressed length (u32) followed by an lz4 block of the postcard bytes; the
//! declared length is checked against the kind's limit before anything is allocated.

use crate::validate::{Validate, ValidationError};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// First bytes of every Tandem envelope.
pub const MAGIC: [u8; 4] = *b"TNDM";
/// Version of the whole wire format; bump on any change of field or variant order.
pub const PROTOCOL_VERSION: u16 = 4;
/// Length of the envelope header in bytes.
pub const HEADER_LEN: usize = 12;
/// Flag bit: the payload is lz4-compressed.
pub const FLAG_LZ4: u8 = 0b1;
/// Payloads at least this large are compressed (when that makes them smaller).
pub const COMPRESS_THRESHOLD: usize = 1024;

/// Message kind tags. Never reuse or renumber a tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    DepthBatch = 1,
    TerrainPatch = 2,
    WalkerTelemetry = 3,
    MapBatch = 4,
    BatchAnnounce = 5,
    Ack = 6,
    Chunk = 7,
    Keyframe = 8,
}

impl MessageKind {
    pub fn tag(self) -> u8 {
        self as u8
    }
}

/// A message that can travel in an envelope: its kind tag and its size limit.
pub trait WireMessage: Serialize + DeserializeOwned + Validate {
    const KIND: MessageKind;
    /// Largest accepted postcard payload (uncompressed) in bytes; anything larger is
    /// refused before it is decompressed or parsed.
    const MAX_PAYLOAD_BYTES: usize;
}

/// Why a message could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("message is invalid: {0}")]
    Invalid(#[from] ValidationError),
    #[error("{kind:?} payload of {len} bytes exceeds the limit of {max}")]
    Oversized {
        kind: MessageKind,
        len: usize,
        max: usize,
    },
    #[error("serialization failed: {0}")]
    Serialize(#[from] postcard::Error),
}

/// Why received bytes were rejected. Every variant is an input problem, never a bug.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("{len} bytes is shorter than the {HEADER_LEN}-byte header")]
    TooShort { len: usize },
    #[error("bad magic {0:02x?}")]
    BadMagic([u8; 4]),
    #[error("unsupported protocol version {got} (this build speaks {PROTOCOL_VERSION})")]
    UnsupportedVersion { got: u16 },
    #[error("expected a {expected:?} message, got kind tag {got}")]
    WrongKind { expected: MessageKind, got: u8 },
    #[error("unknown flags {0:#010b}")]
    UnknownFlags(u8),
    #[error("{kind:?} payload of {len} bytes exceeds the limit of {max}")]
    Oversized {
        kind: MessageKind,
        len: usize,
        max: usize,
    },
    #[error("truncated: header declares {declared} payload bytes, {available} present")]
    Truncated { declared: usize, available: usize },
    #[error("{extra} trailing bytes after the message")]
    TrailingBytes { extra: usize },
    #[error("corrupt compressed payload: {0}")]
    Decompress(String),
    #[error("payload does not parse: {0}")]
    Deserialize(#[from] postcard::Error),
    #[error("message is invalid: {0}")]
    Invalid(#[from] ValidationError),
}

/// The parsed, length-checked header.
pub(crate) struct Header {
    pub kind: u8,
    pub flags: u8,
    pub payload_len: usize,
}

pub(crate) fn write_header(out: &mut Vec<u8>, kind: MessageKind, flags: u8, payload_len: u32) {
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.push(kind.tag());
    out.push(flags);
    out.extend_from_slice(&payload_len.to_le_bytes());
}

/// Reads and checks magic and version; lengths are checked by the caller.
pub(crate) fn read_header(bytes: &[u8]) -> Result<Header, DecodeError> {
    let header: &[u8; HEADER_LEN] = bytes
        .get(..HEADER_LEN)
        .and_then(|h| h.try_into().ok())
        .ok_or(DecodeError::TooShort { len: bytes.len() })?;
    let magic = [header[0], header[1], header[2], header[3]];
    if magic != MAGIC {
        return Err(DecodeError::BadMagic(magic));
    }
    let version = u16::from_le_bytes([header[4], header[5]]);
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion { got: version });
    }
    let payload_len = u32::from_le_bytes([header[8], header[9], header[10], header[11]]) as usize;
    Ok(Header {
        kind: header[6],
        flags: header[7],
        payload_len,
    })
}

/// The kind tag of an envelope, after checking magic and version; for receivers that
/// accept several kinds on one key.
pub fn peek_kind(bytes: &[u8]) -> Result<u8, DecodeError> {
    read_header(bytes).map(|h| h.kind)
}
