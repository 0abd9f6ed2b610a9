//! The one `encode`/`decode` pair; call sites never name postcard or lz4.

use crate::envelope::{
    COMPRESS_THRESHOLD, DecodeError, EncodeError, FLAG_LZ4, HEADER_LEN, WireMessage, read_header,
    write_header,
};

/// Validates `message` and encodes it in an envelope, lz4-compressing payloads of at
/// least [`COMPRESS_THRESHOLD`] bytes when that makes them smaller.
///
/// Errors: the message fails [`crate::Validate`], or its payload exceeds
/// `M::MAX_PAYLOAD_BYTES`. Cost: linear in the message size.
pub fn encode<M: WireMessage>(message: &M) -> Result<Vec<u8>, EncodeError> {
    message.validate()?;
    encode_unvalidated(message)
}

/// Encoding without the semantic checks; crate tests use it to forge invalid messages.
pub(crate) fn encode_unvalidated<M: WireMessage>(message: &M) -> Result<Vec<u8>, EncodeError> {
    let raw = postcard::to_allocvec(message)?;
    if raw.len() > M::MAX_PAYLOAD_BYTES {
        return Err(EncodeError::Oversized {
            kind: M::KIND,
            len: raw.len(),
            max: M::MAX_PAYLOAD_BYTES,
        });
    }
    let compressed = (raw.len() >= COMPRESS_THRESHOLD && worth_compressing(&raw))
        .then(|| compress(&raw))
        .filter(|c| c.len() < raw.len());
    let (flags, payload) = match compressed {
        Some(c) => (FLAG_LZ4, c),
        None => (0, raw),
    };
    let payload_len = u32::try_from(payload.len()).map_err(|_| EncodeError::Oversized {
        kind: M::KIND,
        len: payload.len(),
        max: M::MAX_PAYLOAD_BYTES,
    })?;
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    write_header(&mut out, M::KIND, flags, payload_len);
    out.extend_from_slice(&payload);
    Ok(out)
}

/// Bytes of the payload's start compressed to judge whether the whole is compressible.
const COMPRESS_PROBE_BYTES: usize = 8 << 10;

/// Compresses a probe of the start; incompressible data (noisy float point clouds) is
/// then sent raw without paying for a full compression attempt.
fn worth_compressing(raw: &[u8]) -> bool {
    if raw.len() <= 2 * COMPRESS_PROBE_BYTES {
        return true;
    }
    let probe = &raw[..COMPRESS_PROBE_BYTES];
    lz4_flex::block::compress(probe).len() * 10 < probe.len() * 9
}

fn compress(raw: &[u8]) -> Vec<u8> {
    // raw.len() <= MAX_PAYLOAD_BYTES, far below u32::MAX.
    let mut out = (raw.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(&lz4_flex::block::compress(raw));
    out
}

/// Decodes an envelope holding an `M`, and validates it.
///
/// Rejects (with the reason in [`DecodeError`]): short input, wrong magic or version, a
/// different kind, unknown flags, a declared or decompressed size over
/// `M::MAX_PAYLOAD_BYTES` (checked before allocating, so a zip bomb costs nothing),
/// truncation, trailing bytes after the envelope or inside the payload, and messages
/// failing [`crate::Validate`]. Never panics. Cost: linear in the input.
pub fn decode<M: WireMessage>(bytes: &[u8]) -> Result<M, DecodeError> {
    let header = read_header(bytes)?;
    if header.kind != M::KIND.tag() {
        return Err(DecodeError::WrongKind {
            expected: M::KIND,
            got: header.kind,
        });
    }
    if header.flags & !FLAG_LZ4 != 0 {
        return Err(DecodeError::UnknownFlags(header.flags));
    }
    // A compressed payload may be a few bytes longer than the limit (incompressible data
    // is never sent compressed, but allow the framing).
    let max_wire = M::MAX_PAYLOAD_BYTES + 4 + M::MAX_PAYLOAD_BYTES / 255 + 16;
    if header.payload_len > max_wire {
        return Err(oversized::<M>(header.payload_len));
    }
    let body = &bytes[HEADER_LEN..];
    if body.len() < header.payload_len {
        return Err(DecodeError::Truncated {
            declared: header.payload_len,
            available: body.len(),
        });
    }
    if body.len() > header.payload_len {
        return Err(DecodeError::TrailingBytes {
            extra: body.len() - header.payload_len,
        });
    }
    let message: M = if header.flags & FLAG_LZ4 != 0 {
        parse_exact(&decompress::<M>(body)?)?
    } else {
        if body.len() > M::MAX_PAYLOAD_BYTES {
            return Err(oversized::<M>(body.len()));
        }
        parse_exact(body)?
    };
    message.validate()?;
    Ok(message)
}

/// Upper bound of lz4's expansion ratio.
const LZ4_MAX_RATIO: usize = 255;

fn oversized<M: WireMessage>(len: usize) -> DecodeError {
    DecodeError::Oversized {
        kind: M::KIND,
        len,
        max: M::MAX_PAYLOAD_BYTES,
    }
}

fn decompress<M: WireMessage>(body: &[u8]) -> Result<Vec<u8>, DecodeError> {
    let (len_bytes, block) = body
        .split_first_chunk::<4>()
        .ok_or_else(|| DecodeError::Decompress("missing uncompressed length".into()))?;
    let declared = u32::from_le_bytes(*len_bytes) as usize;
    if declared > M::MAX_PAYLOAD_BYTES {
        return Err(oversized::<M>(declared));
    }
    // lz4 cannot expand more than 255:1, so a larger claim is a lie; checking it keeps a
    // tiny packet from making us allocate the full limit.
    if declared > block.len().saturating_mul(LZ4_MAX_RATIO) + 16 {
        return Err(DecodeError::Decompress(format!(
            "{declared} bytes claimed from a {}-byte block",
            block.len()
        )));
    }
    let mut out = vec![0u8; declared];
    let written = lz4_flex::block::decompress_into(block, &mut out)
        .map_err(|e| DecodeError::Decompress(e.to_string()))?;
    if written != declared {
        return Err(DecodeError::Decompress(format!(
            "declared {declared} bytes, block holds {written}"
        )));
    }
    Ok(out)
}

fn parse_exact<M: WireMessage>(payload: &[u8]) -> Result<M, DecodeError> {
    let (message, rest) = postcard::take_from_bytes::<M>(payload)?;
    if rest.is_empty() {
        Ok(message)
    } else {
        Err(DecodeError::TrailingBytes { extra: rest.len() })
    }
}
