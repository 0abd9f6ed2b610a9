//! A robot's outbox: every message it handed to a reliable stream and has not yet seen
//! acknowledged, kept in an embedded database (redb: ACID, stable file format) on the
//! robot's own disk, so that a robot killed at any moment and started again with the
//! same outbox resends exactly what the server has not committed, and continues each
//! stream's sequence numbers instead of reusing them.
//!
//! One file per robot holds all its streams: redb locks the file, so two programs
//! cannot share an outbox by mistake. Layout:
//!
//! | table | key | value |
//! |---|---|---|
//! | `messages` | (stream, seq) | the message as encoded on the wire |
//! | `sequence` | (stream, field) | `next` (the seq the next message gets) and `first` (the first ever given) |
//! | `meta` | name | what the robot keeps across restarts (for example the mission it is in) |
//!
//! A message is committed here before it is first put on the wire, and removed only
//! after its acknowledgement arrived (which the server sends only once the message is
//! in its own database), so every message is at all times on at least one disk.
//!
//! [`Outbox::in_memory`] keeps the same tables in memory, for a team run inside one
//! process where there is no restart to survive.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use protocol::{Seq, StreamKind};
use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};

const MESSAGES: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("messages");
const SEQUENCE: TableDefinition<(&str, &str), u64> = TableDefinition::new("sequence");
/// What a robot remembers across its restarts beside its messages.
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");
const NEXT: &str = "next";
const FIRST: &str = "first";

/// Why the outbox could not do what was asked. Every variant is a disk problem.
#[derive(Debug, thiserror::Error)]
pub enum OutboxError {
    #[error("outbox {path}: {source}")]
    Database {
        path: String,
        #[source]
        source: Box<redb::Error>,
    },
    #[error("outbox {path}: cannot create its directory: {source}")]
    Directory {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// A message of one stream waiting for its acknowledgement.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unacked {
    pub seq: Seq,
    /// The message as encoded on the wire (`protocol::encode`), seq included.
    pub bytes: Vec<u8>,
}

/// Where each stream's sequence stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceState {
    /// The first seq this outbox ever gave the stream.
    pub first: Seq,
    /// The seq the stream's next message gets.
    pub next: Seq,
}

/// The robot's outbox; cheap to clone (all clones share one database).
#[derive(Clone)]
pub struct Outbox {
    db: Arc<Database>,
    name: Arc<str>,
}

impl std::fmt::Debug for Outbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbox").field("name", &self.name).finish()
    }
}

impl Outbox {
    /// Opens (or creates, with its directory) the outbox at `path`.
    ///
    /// Errors: the directory cannot be made, the file is not a redb database, or another
    /// program holds it open.
    pub fn open(path: &Path) -> Result<Self, OutboxError> {
        let name: Arc<str> = path.display().to_string().into();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| OutboxError::Directory {
                path: name.to_string(),
                source,
            })?;
        }
        let db = Database::create(path).map_err(|e| db_error(&name, e))?;
        Self::with_database(db, name)
    }

    /// An outbox that lives only in memory (nothing survives the process).
    pub fn in_memory() -> Result<Self, OutboxError> {
        let name: Arc<str> = "(in memory)".into();
        let db = Database::builder()
            .create_with_backend(redb::backends::InMemoryBackend::new())
            .map_err(|e| db_error(&name, e))?;
        Self::with_database(db, name)
    }

    fn with_database(db: Database, name: Arc<str>) -> Result<Self, OutboxError> {
        let outbox = Self {
            db: Arc::new(db),
            name,
        };
        let txn = outbox.db.begin_write().map_err(|e| outbox.error(e))?;
        txn.open_table(MESSAGES).map_err(|e| outbox.error(e))?;
        txn.open_table(SEQUENCE).map_err(|e| outbox.error(e))?;
        txn.open_table(META).map_err(|e| outbox.error(e))?;
        txn.commit().map_err(|e| outbox.error(e))?;
        Ok(outbox)
    }

    /// A value the robot stored with [`Outbox::set_meta`].
    pub fn meta(&self, name: &str) -> Result<Option<u64>, OutboxError> {
        let txn = self.db.begin_read().map_err(|e| self.error(e))?;
        let table = txn.open_table(META).map_err(|e| self.error(e))?;
        Ok(table
            .get(name)
            .map_err(|e| self.error(e))?
            .map(|v| v.value()))
    }

    /// Stores `value` under `name`, durably.
    pub fn set_meta(&self, name: &str, value: u64) -> Result<(), OutboxError> {
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        txn.open_table(META)
            .map_err(|e| self.error(e))?
            .insert(name, value)
            .map_err(|e| self.error(e))?;
        txn.commit().map_err(|e| self.error(e))
    }

    /// Where this outbox lives (a path, or `(in memory)`).
    pub fn name(&self) -> &str {
        &self.name
    }

    fn error(&self, e: impl Into<redb::Error>) -> OutboxError {
        db_error(&self.name, e)
    }

    /// The stream's sequence state; `fresh` is used (and persisted) for a stream this
    /// outbox has never seen.
    pub fn sequence(&self, stream: StreamKind, fresh: Seq) -> Result<SequenceState, OutboxError> {
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        let state = {
            let mut table = txn.open_table(SEQUENCE).map_err(|e| self.error(e))?;
            let get = |table: &redb::Table<(&str, &str), u64>, field| {
                table
                    .get((stream.as_str(), field))
                    .map(|v| v.map(|v| Seq(v.value())))
            };
            let next = get(&table, NEXT).map_err(|e| self.error(e))?;
            let first = get(&table, FIRST).map_err(|e| self.error(e))?;
            match (first, next) {
                (Some(first), Some(next)) => SequenceState { first, next },
                _ => {
                    table
                        .insert((stream.as_str(), FIRST), fresh.0)
                        .map_err(|e| self.error(e))?;
                    table
                        .insert((stream.as_str(), NEXT), fresh.0)
                        .map_err(|e| self.error(e))?;
                    SequenceState {
                        first: fresh,
                        next: fresh,
                    }
                }
            }
        };
        txn.commit().map_err(|e| self.error(e))?;
        Ok(state)
    }

    /// Commits `messages` (already stamped with consecutive seqs from the stream's
    /// `next`) in one transaction and advances `next` past the last; durable when it
    /// returns.
    pub fn append(&self, stream: StreamKind, messages: &[Unacked]) -> Result<(), OutboxError> {
        let Some(last) = messages.iter().map(|m| m.seq).max() else {
            return Ok(());
        };
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        {
            let mut table = txn.open_table(MESSAGES).map_err(|e| self.error(e))?;
            for message in messages {
                table
                    .insert((stream.as_str(), message.seq.0), message.bytes.as_slice())
                    .map_err(|e| self.error(e))?;
            }
            let mut sequence = txn.open_table(SEQUENCE).map_err(|e| self.error(e))?;
            let next = sequence
                .get((stream.as_str(), NEXT))
                .map_err(|e| self.error(e))?
                .map_or(0, |v| v.value());
            sequence
                .insert((stream.as_str(), NEXT), next.max(last.0 + 1))
                .map_err(|e| self.error(e))?;
        }
        txn.commit().map_err(|e| self.error(e))
    }

    /// Forgets acknowledged messages (unknown seqs are ignored), in one transaction.
    pub fn remove(&self, stream: StreamKind, seqs: &[Seq]) -> Result<(), OutboxError> {
        if seqs.is_empty() {
            return Ok(());
        }
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        {
            let mut table = txn.open_table(MESSAGES).map_err(|e| self.error(e))?;
            for seq in seqs {
                table
                    .remove((stream.as_str(), seq.0))
                    .map_err(|e| self.error(e))?;
            }
        }
        txn.commit().map_err(|e| self.error(e))
    }

    /// The stream's unacknowledged messages, oldest first.
    pub fn unacked(&self, stream: StreamKind) -> Result<Vec<Unacked>, OutboxError> {
        let txn = self.db.begin_read().map_err(|e| self.error(e))?;
        let table = txn.open_table(MESSAGES).map_err(|e| self.error(e))?;
        let s = stream.as_str();
        table
            .range((s, 0)..=(s, u64::MAX))
            .map_err(|e| self.error(e))?
            .map(|entry| {
                entry
                    .map(|(key, bytes)| Unacked {
                        seq: Seq(key.value().1),
                        bytes: bytes.value().to_vec(),
                    })
                    .map_err(|e| self.error(e))
            })
            .collect()
    }
}

fn db_error(name: &str, e: impl Into<redb::Error>) -> OutboxError {
    OutboxError::Database {
        path: name.to_owned(),
        source: Box::new(e.into()),
    }
}

/// The outbox file a robot uses when none is given: `<state dir>/<team>/<robot>/outbox.redb`,
/// where the state directory is `$TANDEM_STATE_DIR`, else `$XDG_STATE_HOME/tandem`, else
/// `~/.local/state/tandem`, else `./.tandem-state`.
pub fn default_outbox_path(team: &str, robot: &str) -> PathBuf {
    state_dir().join(team).join(robot).join("outbox.redb")
}

/// The state directory named in [`default_outbox_path`].
pub fn state_dir() -> PathBuf {
    let var = |name| std::env::var_os(name).filter(|v| !v.is_empty());
    if let Some(dir) = var("TANDEM_STATE_DIR") {
        return dir.into();
    }
    if let Some(dir) = var("XDG_STATE_HOME") {
        return PathBuf::from(dir).join("tandem");
    }
    if let Some(home) = var("HOME") {
        return PathBuf::from(home).join(".local/state/tandem");
    }
    PathBuf::from(".tandem-state")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(seq: u64) -> Unacked {
        Unacked {
            seq: Seq(seq),
            bytes: vec![seq as u8; 3],
        }
    }

    #[test]
    fn messages_and_sequence_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot/outbox.redb");
        {
            let outbox = Outbox::open(&path).unwrap();
            let state = outbox.sequence(StreamKind::Depth, Seq(100)).unwrap();
            assert_eq!(state.next, Seq(100));
            outbox
                .append(
                    StreamKind::Depth,
                    &[message(100), message(101), message(102)],
                )
                .unwrap();
            outbox.remove(StreamKind::Depth, &[Seq(101)]).unwrap();
            outbox.append(StreamKind::Keyframes, &[message(7)]).unwrap();
        }
        let outbox = Outbox::open(&path).unwrap();
        // The fresh value is ignored once the stream is known.
        let state = outbox.sequence(StreamKind::Depth, Seq(5)).unwrap();
        assert_eq!(
            state,
            SequenceState {
                first: Seq(100),
                next: Seq(103)
            }
        );
        assert_eq!(
            outbox.unacked(StreamKind::Depth).unwrap(),
            vec![message(100), message(102)]
        );
        assert_eq!(
            outbox.unacked(StreamKind::Keyframes).unwrap(),
            vec![message(7)]
        );
        assert!(outbox.unacked(StreamKind::TerrainPatch).unwrap().is_empty());
        assert_eq!(outbox.meta("mission").unwrap(), None);
        outbox.set_meta("mission", 42).unwrap();
        assert_eq!(outbox.meta("mission").unwrap(), Some(42));
    }

    #[test]
    fn a_second_program_cannot_open_the_same_outbox() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("outbox.redb");
        let _first = Outbox::open(&path).unwrap();
        assert!(Outbox::open(&path).is_err());
    }
}
