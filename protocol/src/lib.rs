//! Every Tandem message on the wire: typed ids, the key-expression space, the messages
//! (one file per direction), a versioned envelope with one [`encode`]/[`decode`] pair,
//! validation of everything decoded, and chunking of large payloads.
//!
//! # Wire format is positional
//!
//! Payloads are [postcard](https://docs.rs/postcard), which is **not self-describing**:
//! the order of struct fields and enum variants *is* the protocol. Reordering, inserting,
//! removing or retyping a field or variant of any message (or of a type it contains)
//! changes the wire format and must come with a bump of [`PROTOCOL_VERSION`]. Peers with
//! a different version are rejected with [`DecodeError::UnsupportedVersion`] rather than
//! misread. Message kind tags ([`MessageKind`]) are never reused.
//!
//! # Never trust the wire
//!
//! [`decode`] checks the envelope (magic, version, kind, flags, declared and actual
//! lengths, per-kind size limits, decompressed size before decompressing), rejects
//! trailing bytes, and then runs [`Validate`] (finite floats, unit quaternions, sane
//! grids, indices in range, bounded counts, valid ids). A message that decodes is safe
//! to use. [`encode`] validates too, so a sender learns about bad data at the source.
//!
//! ```
//! use protocol::{decode, encode, BatchAnnounce, BatchId};
//! let bytes = encode(&BatchAnnounce { latest: Some(BatchId(7)) }).unwrap();
//! let back: BatchAnnounce = decode(&bytes).unwrap();
//! assert_eq!(back.latest, Some(BatchId(7)));
//! ```

pub mod chunk;
pub mod codec;
pub mod common;
pub mod convert;
pub mod drone_to_server;
pub mod envelope;
pub mod ids;
pub mod keyframe;
pub mod keys;
pub mod server_to_walker;
mod validate;
pub mod walker_to_server;

pub use chunk::{Chunk, ChunkError, ChunkOutcome, Reassembler, ReassemblerLimits, split};
pub use codec::{decode, encode};
pub use common::{Ack, PoseWithCovariance, Sequenced};
pub use drone_to_server::{DepthAnchor, DepthBatch, NoiseParams};
pub use envelope::{
    DecodeError, EncodeError, HEADER_LEN, MAGIC, MessageKind, PROTOCOL_VERSION, WireMessage,
    peek_kind,
};
pub use ids::{BatchId, IdError, RobotId, Seq, StreamKind, TeamId};
pub use keyframe::{CameraWire, InverseDepthWire, Keyframe, KeyframeCapture, ObservationWire};
pub use server_to_walker::{BatchAnnounce, LandmarkWire, MapBatch, TrajectoryCorrection};
pub use validate::{Validate, ValidationError};
pub use walker_to_server::{
    CellWire, GridGeometryWire, TerrainPatch, WalkerTelemetry, normalize_cells,
};
