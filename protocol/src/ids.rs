//! Typed identifiers that are easy to confuse as bare integers or strings.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Longest robot or team id, in bytes.
pub const MAX_ID_LEN: usize = 32;

/// Why a robot or team id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    #[error("id must be 1..={MAX_ID_LEN} characters, got {0}")]
    Length(usize),
    #[error("id may only contain [a-z0-9_-], got {0:?}")]
    Charset(String),
    #[error("id {0:?} is reserved")]
    Reserved(String),
}

/// Ids that would collide with fixed key-expression segments.
const RESERVED: &[&str] = &["server", "ack"];

fn check_id(s: &str) -> Result<(), IdError> {
    if s.is_empty() || s.len() > MAX_ID_LEN {
        return Err(IdError::Length(s.len()));
    }
    let allowed = |c: char| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-';
    if !s.chars().all(allowed) {
        return Err(IdError::Charset(s.to_owned()));
    }
    if RESERVED.contains(&s) {
        return Err(IdError::Reserved(s.to_owned()));
    }
    Ok(())
}

macro_rules! string_id {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(transparent)]
        pub struct $name(String);

        impl $name {
            /// Checks the id: 1–32 characters of `[a-z0-9_-]`, not a reserved key segment
            /// (`server`, `ack`), so it is safe inside a key expression.
            pub fn new(id: impl Into<String>) -> Result<Self, IdError> {
                let id = id.into();
                check_id(&id)?;
                Ok(Self(id))
            }

            pub fn as_str(&self) -> &str {
                &self.0
            }

            /// Re-checks an id that arrived through deserialization.
            pub fn check(&self) -> Result<(), IdError> {
                check_id(&self.0)
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl std::str::FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                Self::new(s)
            }
        }
    };
}

string_id!(
    /// A robot's id, part of every key expression (`tandem/<team>/<robot>/...`).
    RobotId
);
string_id!(
    /// A team's id: the robots and the map-server that share one key space.
    TeamId
);

/// Per-stream sequence number assigned by the sender; the unit of acknowledgement and
/// deduplication.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, Default,
)]
#[serde(transparent)]
pub struct Seq(pub u64);

impl Seq {
    pub fn next(self) -> Seq {
        Seq(self.0.wrapping_add(1))
    }
}

impl fmt::Display for Seq {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// Id of a map batch published by the server; ids increase with publication order.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, Default,
)]
#[serde(transparent)]
pub struct BatchId(pub u64);

impl fmt::Display for BatchId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "batch {}", self.0)
    }
}

/// The kinds of stream in the key space; the last key segment before any `ack`.
///
/// Wire order matters (it is serialized inside [`crate::Ack`]): append only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum StreamKind {
    /// Drone → server semi-dense depth batches (reliable).
    Depth,
    /// Walker → server laser terrain patches (reliable).
    TerrainPatch,
    /// Robot → anyone small droppable pose telemetry.
    Telemetry,
    /// Server → walkers map batches (chunked, re-fetchable).
    MapBatch,
    /// Server → walkers announcement of the latest batch id (small, express).
    BatchAnnounce,
    /// Robot → server keyframes with landmark observations (reliable).
    Keyframes,
}

impl StreamKind {
    pub const ALL: [StreamKind; 6] = [
        StreamKind::Depth,
        StreamKind::TerrainPatch,
        StreamKind::Telemetry,
        StreamKind::MapBatch,
        StreamKind::BatchAnnounce,
        StreamKind::Keyframes,
    ];

    /// The key-expression segment naming this stream.
    pub fn as_str(self) -> &'static str {
        match self {
            StreamKind::Depth => "depth",
            StreamKind::TerrainPatch => "terrain_patch",
            StreamKind::Telemetry => "telemetry",
            StreamKind::MapBatch => "map_batch",
            StreamKind::BatchAnnounce => "batch_announce",
            StreamKind::Keyframes => "keyframes",
        }
    }

    /// Inverse of [`StreamKind::as_str`]; `None` for an unknown segment.
    pub fn from_segment(segment: &str) -> Option<StreamKind> {
        StreamKind::ALL.into_iter().find(|k| k.as_str() == segment)
    }
}

impl fmt::Display for StreamKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_ids_are_checked() {
        assert!(RobotId::new("drone-1").is_ok());
        assert!(RobotId::new("w_2").is_ok());
        assert_eq!(RobotId::new(""), Err(IdError::Length(0)));
        assert_eq!(RobotId::new("a".repeat(33)), Err(IdError::Length(33)));
        assert!(RobotId::new("a".repeat(32)).is_ok());
        assert!(matches!(RobotId::new("Drone"), Err(IdError::Charset(_))));
        assert!(matches!(RobotId::new("a/b"), Err(IdError::Charset(_))));
        assert!(matches!(RobotId::new("*"), Err(IdError::Charset(_))));
        assert!(matches!(RobotId::new("server"), Err(IdError::Reserved(_))));
    }

    #[test]
    fn stream_segments_round_trip() {
        for kind in StreamKind::ALL {
            assert_eq!(StreamKind::from_segment(kind.as_str()), Some(kind));
        }
        assert_eq!(StreamKind::from_segment("ack"), None);
    }
}
