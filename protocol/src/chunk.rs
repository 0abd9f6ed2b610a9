//! Splitting large payloads into chunks and putting them back together with bounded
//! memory.
//!
//! A sender encodes a message ([`crate::encode`]) and [`split`]s the bytes; every chunk
//! is itself a [`WireMessage`] and travels in its own envelope. The receiver feeds chunks
//! in any order, with duplicates, into a [`Reassembler`], which hands back the whole
//! payload once every piece is there. Partial messages are dropped when they go stale or
//! when the memory bound needs room; a resend by the sender repairs either.

use crate::envelope::{MessageKind, WireMessage};
use crate::ids::Seq;
use crate::validate::{Validate, ValidationError};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;
use std::time::{Duration, Instant};

/// Largest chunk body.
pub const MAX_CHUNK_BYTES: usize = 1 << 20;
/// Most chunks one message may be split into.
pub const MAX_CHUNKS: u32 = 1 << 16;
/// Largest payload that may be chunked (the largest message envelope fits).
pub const MAX_CHUNKED_PAYLOAD_BYTES: u32 = 48 << 20;

/// Piece `index` of `count` of the payload of message `stream_seq`, `total_len` bytes
/// in all.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Chunk {
    pub stream_seq: Seq,
    pub index: u32,
    pub count: u32,
    pub total_len: u32,
    pub bytes: Vec<u8>,
}

impl Validate for Chunk {
    fn validate(&self) -> Result<(), ValidationError> {
        if self.count == 0 || self.count > MAX_CHUNKS || self.index >= self.count {
            return Err(ValidationError::Inconsistent(
                "chunk index/count out of range",
            ));
        }
        if self.total_len > MAX_CHUNKED_PAYLOAD_BYTES {
            return Err(ValidationError::TooMany {
                field: "chunk total_len",
                count: self.total_len as usize,
                max: MAX_CHUNKED_PAYLOAD_BYTES as usize,
            });
        }
        if self.bytes.len() > MAX_CHUNK_BYTES || self.bytes.len() > self.total_len as usize {
            return Err(ValidationError::Inconsistent(
                "chunk longer than its message",
            ));
        }
        if self.count > self.total_len.max(1) {
            return Err(ValidationError::Inconsistent(
                "more chunks than payload bytes",
            ));
        }
        Ok(())
    }
}

impl WireMessage for Chunk {
    const KIND: MessageKind = MessageKind::Chunk;
    const MAX_PAYLOAD_BYTES: usize = MAX_CHUNK_BYTES + 64;
}

/// Why a payload could not be split or a chunk was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChunkError {
    #[error("payload of {len} bytes exceeds the limit of {max}")]
    TooLarge { len: usize, max: usize },
    #[error("inconsistent chunk for {seq}: {reason}")]
    Inconsistent { seq: Seq, reason: &'static str },
}

/// Splits `payload` into chunks of at most `max_chunk` bytes (clamped to
/// 1..=[`MAX_CHUNK_BYTES`], and raised if needed to stay within [`MAX_CHUNKS`]). An empty
/// payload gives one empty chunk. Errors if the payload is over
/// [`MAX_CHUNKED_PAYLOAD_BYTES`].
pub fn split(stream_seq: Seq, payload: &[u8], max_chunk: usize) -> Result<Vec<Chunk>, ChunkError> {
    let max = MAX_CHUNKED_PAYLOAD_BYTES as usize;
    if payload.len() > max {
        return Err(ChunkError::TooLarge {
            len: payload.len(),
            max,
        });
    }
    let min_for_count = payload.len().div_ceil(MAX_CHUNKS as usize);
    let size = max_chunk.clamp(1, MAX_CHUNK_BYTES).max(min_for_count);
    let total_len = payload.len() as u32;
    if payload.is_empty() {
        return Ok(vec![Chunk {
            stream_seq,
            index: 0,
            count: 1,
            total_len,
            bytes: Vec::new(),
        }]);
    }
    let count = payload.len().div_ceil(size) as u32;
    Ok(payload
        .chunks(size)
        .enumerate()
        .map(|(index, bytes)| Chunk {
            stream_seq,
            index: index as u32,
            count,
            total_len,
            bytes: bytes.to_vec(),
        })
        .collect())
}

/// Memory bounds of a [`Reassembler`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReassemblerLimits {
    /// Most partially received messages kept at once.
    pub max_in_flight: usize,
    /// Most bytes buffered over all partial messages.
    pub max_total_bytes: usize,
    /// Largest single message accepted (clamped to `max_total_bytes`).
    pub max_message_bytes: usize,
    /// A partial message with no new chunk for this long is dropped.
    pub stale_after: Duration,
}

impl Default for ReassemblerLimits {
    fn default() -> Self {
        Self {
            max_in_flight: 32,
            max_total_bytes: 128 << 20,
            max_message_bytes: MAX_CHUNKED_PAYLOAD_BYTES as usize,
            stale_after: Duration::from_secs(30),
        }
    }
}

/// What accepting one chunk produced.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChunkOutcome {
    /// The message is complete: its whole payload.
    Complete(Vec<u8>),
    /// Stored; more chunks are needed.
    Pending,
    /// This chunk was already held; nothing changed.
    Duplicate,
}

struct Partial {
    count: u32,
    total_len: u32,
    received_bytes: usize,
    parts: BTreeMap<u32, Vec<u8>>,
    last_update: Instant,
}

/// Reassembles chunked messages from several sources (`S`, for example the robot id),
/// keyed by `(source, stream_seq)`.
pub struct Reassembler<S> {
    limits: ReassemblerLimits,
    partials: HashMap<(S, Seq), Partial>,
    buffered_bytes: usize,
    dropped_partials: u64,
}

impl<S: Eq + Hash + Clone> Reassembler<S> {
    pub fn new(mut limits: ReassemblerLimits) -> Self {
        limits.max_message_bytes = limits.max_message_bytes.min(limits.max_total_bytes);
        limits.max_in_flight = limits.max_in_flight.max(1);
        Self {
            limits,
            partials: HashMap::new(),
            buffered_bytes: 0,
            dropped_partials: 0,
        }
    }

    /// Adds one (already validated) chunk received at `now`.
    ///
    /// Errors: the message is larger than the limits, or the chunk contradicts what was
    /// received before for the same message (different count, length or bytes); the
    /// partial message is then discarded. Cost: O(chunk) plus O(in-flight) for the stale
    /// scan, O(message) on completion.
    pub fn accept(
        &mut self,
        source: S,
        chunk: Chunk,
        now: Instant,
    ) -> Result<ChunkOutcome, ChunkError> {
        self.drop_stale(now);
        let seq = chunk.stream_seq;
        let total = chunk.total_len as usize;
        if total > self.limits.max_message_bytes {
            return Err(ChunkError::TooLarge {
                len: total,
                max: self.limits.max_message_bytes,
            });
        }
        if chunk.count == 1 {
            return if chunk.bytes.len() == total {
                Ok(ChunkOutcome::Complete(chunk.bytes))
            } else {
                Err(ChunkError::Inconsistent {
                    seq,
                    reason: "single chunk length differs from total",
                })
            };
        }
        let key = (source, seq);
        if let Some(partial) = self.partials.get(&key) {
            if let Some(reason) = contradiction(partial, &chunk) {
                self.remove(&key);
                return Err(ChunkError::Inconsistent { seq, reason });
            }
            if partial.parts.contains_key(&chunk.index) {
                return Ok(ChunkOutcome::Duplicate);
            }
        } else {
            while self.partials.len() >= self.limits.max_in_flight {
                self.evict_oldest_except(&key);
            }
        }
        while self.buffered_bytes + chunk.bytes.len() > self.limits.max_total_bytes {
            if !self.evict_oldest_except(&key) {
                self.remove(&key);
                return Err(ChunkError::TooLarge {
                    len: total,
                    max: self.limits.max_total_bytes,
                });
            }
        }
        self.insert(key, chunk, now)
    }

    fn insert(
        &mut self,
        key: (S, Seq),
        chunk: Chunk,
        now: Instant,
    ) -> Result<ChunkOutcome, ChunkError> {
        let seq = chunk.stream_seq;
        let partial = self.partials.entry(key.clone()).or_insert_with(|| Partial {
            count: chunk.count,
            total_len: chunk.total_len,
            received_bytes: 0,
            parts: BTreeMap::new(),
            last_update: now,
        });
        partial.last_update = now;
        partial.received_bytes += chunk.bytes.len();
        self.buffered_bytes += chunk.bytes.len();
        partial.parts.insert(chunk.index, chunk.bytes);
        if partial.received_bytes > partial.total_len as usize {
            self.remove(&key);
            return Err(ChunkError::Inconsistent {
                seq,
                reason: "chunks exceed the total length",
            });
        }
        if partial.parts.len() < partial.count as usize {
            return Ok(ChunkOutcome::Pending);
        }
        if partial.received_bytes != partial.total_len as usize {
            self.remove(&key);
            return Err(ChunkError::Inconsistent {
                seq,
                reason: "chunks fall short of the total length",
            });
        }
        let Some(partial) = self.take(&key) else {
            return Ok(ChunkOutcome::Pending);
        };
        let mut payload = Vec::with_capacity(partial.total_len as usize);
        for bytes in partial.parts.into_values() {
            payload.extend_from_slice(&bytes);
        }
        Ok(ChunkOutcome::Complete(payload))
    }

    /// Number of partially received messages.
    pub fn in_flight(&self) -> usize {
        self.partials.len()
    }

    /// Bytes held in partial messages.
    pub fn buffered_bytes(&self) -> usize {
        self.buffered_bytes
    }

    /// Partial messages dropped so far (stale, evicted for room, or inconsistent).
    pub fn dropped_partials(&self) -> u64 {
        self.dropped_partials
    }

    fn drop_stale(&mut self, now: Instant) {
        let stale_after = self.limits.stale_after;
        let stale: Vec<(S, Seq)> = self
            .partials
            .iter()
            .filter(|(_, p)| now.saturating_duration_since(p.last_update) > stale_after)
            .map(|(k, _)| k.clone())
            .collect();
        for key in stale {
            self.remove(&key);
        }
    }

    /// Drops the least recently updated partial other than `keep`; false if none.
    fn evict_oldest_except(&mut self, keep: &(S, Seq)) -> bool {
        let oldest = self
            .partials
            .iter()
            .filter(|(k, _)| *k != keep)
            .min_by_key(|(_, p)| p.last_update)
            .map(|(k, _)| k.clone());
        match oldest {
            Some(key) => {
                self.remove(&key);
                true
            }
            None => false,
        }
    }

    fn take(&mut self, key: &(S, Seq)) -> Option<Partial> {
        let partial = self.partials.remove(key)?;
        self.buffered_bytes -= partial.received_bytes;
        Some(partial)
    }

    fn remove(&mut self, key: &(S, Seq)) {
        if self.take(key).is_some() {
            self.dropped_partials += 1;
        }
    }
}

fn contradiction(partial: &Partial, chunk: &Chunk) -> Option<&'static str> {
    if partial.count != chunk.count || partial.total_len != chunk.total_len {
        return Some("count or total length differs from earlier chunks");
    }
    match partial.parts.get(&chunk.index) {
        Some(held) if *held != chunk.bytes => Some("duplicate chunk with different bytes"),
        _ => None,
    }
}
