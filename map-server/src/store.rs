//! Published batches, kept so any batch can be fetched again by id, and persisted in an
//! embedded database (redb: ACID, stable file format) so a restarted server resumes its map
//! and its batch numbering.
//!
//! Inputs (depth batches, laser patches) are persisted too, before they are fused: each
//! accepted `(stream, robot, seq)` is recorded, so a message resent after a restart is
//! recognised and fused only once, and the accepted messages not yet covered by a
//! published batch are kept, so a restart replays them instead of losing them. Appending a
//! batch drops those inputs in the same transaction, since the batch now holds their
//! fused state.

use std::path::Path;
use std::sync::{PoisonError, RwLock};

use protocol::{BatchId, MapBatch, RobotId, Seq, Sequenced, StreamKind, WireMessage};
use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use thiserror::Error;

const BATCHES: TableDefinition<u64, &[u8]> = TableDefinition::new("map_batches");
/// Accepted inputs not yet covered by a batch, in acceptance order: stream name, message.
const PENDING_INPUTS: TableDefinition<u64, (&str, &[u8])> = TableDefinition::new("pending_inputs");
/// Every accepted keyframe, in acceptance order, for the life of the map: the landmark
/// back end's whole input. A batch holds only the landmarks served, not the observations
/// bundle adjustment needs, so a restarted server rebuilds its back end from these.
const KEYFRAMES: TableDefinition<u64, &[u8]> = TableDefinition::new("keyframes");
/// Every accepted input: (stream name, robot, seq).
const ACCEPTED: TableDefinition<(&str, &str, u64), ()> = TableDefinition::new("accepted_inputs");

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("batch store database: {0}")]
    Database(#[from] redb::Error),
    #[error("stored batch {id} does not decode: {source}")]
    Corrupt {
        id: u64,
        source: protocol::DecodeError,
    },
    #[error("batch does not encode: {0}")]
    Encode(protocol::EncodeError),
    #[error("stored input {index} names no known stream: {stream}")]
    UnknownStream { index: u64, stream: String },
    #[error("batch {got} does not follow batch {expected:?}")]
    OutOfOrder { got: u64, expected: Option<u64> },
}

fn db_error(e: impl Into<redb::Error>) -> StoreError {
    StoreError::Database(e.into())
}

/// Published batches in id order (ids are dense from 0), optionally backed by a file.
/// Shared between the server loop (appends) and the batch queryable (reads).
pub struct BatchStore {
    db: Option<Database>,
    batches: RwLock<Vec<MapBatch>>,
}

impl BatchStore {
    /// A store that lives only in memory.
    pub fn in_memory() -> Self {
        Self {
            db: None,
            batches: RwLock::new(Vec::new()),
        }
    }

    /// Opens (or creates) the database at `path` and loads every batch it holds.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let db = Database::create(path).map_err(db_error)?;
        let txn = db.begin_write().map_err(db_error)?;
        txn.open_table(BATCHES).map_err(db_error)?;
        txn.open_table(PENDING_INPUTS).map_err(db_error)?;
        txn.open_table(ACCEPTED).map_err(db_error)?;
        txn.open_table(KEYFRAMES).map_err(db_error)?;
        txn.commit().map_err(db_error)?;
        let mut batches = Vec::new();
        let txn = db.begin_read().map_err(db_error)?;
        let table = txn.open_table(BATCHES).map_err(db_error)?;
        for entry in table.iter().map_err(db_error)? {
            let (id, bytes) = entry.map_err(db_error)?;
            let id = id.value();
            if id != batches.len() as u64 {
                return Err(StoreError::OutOfOrder {
                    got: id,
                    expected: Some(batches.len() as u64),
                });
            }
            let batch = protocol::decode(bytes.value())
                .map_err(|source| StoreError::Corrupt { id, source })?;
            batches.push(batch);
        }
        drop(table);
        drop(txn);
        Ok(Self {
            db: Some(db),
            batches: RwLock::new(batches),
        })
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Vec<MapBatch>> {
        self.batches.read().unwrap_or_else(PoisonError::into_inner)
    }

    pub fn latest_id(&self) -> Option<BatchId> {
        self.read().last().map(|b| b.batch)
    }

    pub fn len(&self) -> usize {
        self.read().len()
    }

    pub fn is_empty(&self) -> bool {
        self.read().is_empty()
    }

    /// Every stored batch, in order (to rebuild the map after a restart).
    pub fn all(&self) -> Vec<MapBatch> {
        self.read().clone()
    }

    /// Appends the next batch; it must follow the latest one. Durable before it returns.
    pub fn append(&self, batch: MapBatch) -> Result<(), StoreError> {
        let mut batches = self.batches.write().unwrap_or_else(PoisonError::into_inner);
        let expected = batches.len() as u64;
        if batch.batch.0 != expected {
            return Err(StoreError::OutOfOrder {
                got: batch.batch.0,
                expected: expected.checked_sub(1),
            });
        }
        if let Some(db) = &self.db {
            let bytes = protocol::encode(&batch).map_err(StoreError::Encode)?;
            let txn = db.begin_write().map_err(db_error)?;
            {
                let mut table = txn.open_table(BATCHES).map_err(db_error)?;
                table
                    .insert(batch.batch.0, bytes.as_slice())
                    .map_err(db_error)?;
                // The batch holds the fused state of every input accepted so far.
                let mut pending = txn.open_table(PENDING_INPUTS).map_err(db_error)?;
                pending.retain(|_, _| false).map_err(db_error)?;
            }
            txn.commit().map_err(db_error)?;
        }
        batches.push(batch);
        Ok(())
    }
}

/// An input kept in the database: one accepted after the latest batch was cut, to be
/// fused again after a restart, or a keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredInput {
    pub stream: StreamKind,
    /// The message as encoded on the wire (`protocol::encode`).
    pub bytes: Vec<u8>,
}

impl StoredInput {
    /// Decodes the stored message (validated like any wire input).
    pub fn decode<M: WireMessage>(&self) -> Result<M, protocol::DecodeError> {
        protocol::decode(&self.bytes)
    }
}

impl BatchStore {
    /// Persists an input before it is fused, durably when backed by a file. Returns false
    /// when this `(stream, robot, seq)` was accepted before: a resend after a restart,
    /// whose data is already in the map or among the pending inputs.
    ///
    /// In memory there is no restart to survive, and the reliable receiver already drops
    /// repeats, so this only returns true.
    pub fn accept_input<M: WireMessage + Sequenced>(
        &self,
        stream: StreamKind,
        message: &M,
    ) -> Result<bool, StoreError> {
        let Some(db) = &self.db else {
            return Ok(true);
        };
        let key = (stream.as_str(), message.robot().as_str(), message.seq().0);
        let bytes = protocol::encode(message).map_err(StoreError::Encode)?;
        let txn = db.begin_write().map_err(db_error)?;
        {
            let mut accepted = txn.open_table(ACCEPTED).map_err(db_error)?;
            if accepted.insert(key, ()).map_err(db_error)?.is_some() {
                return Ok(false);
            }
            if stream == StreamKind::Keyframes {
                let mut keyframes = txn.open_table(KEYFRAMES).map_err(db_error)?;
                let next = match keyframes.last().map_err(db_error)? {
                    Some((index, _)) => index.value() + 1,
                    None => 0,
                };
                keyframes.insert(next, bytes.as_slice()).map_err(db_error)?;
            } else {
                let mut pending = txn.open_table(PENDING_INPUTS).map_err(db_error)?;
                let next = match pending.last().map_err(db_error)? {
                    Some((index, _)) => index.value() + 1,
                    None => 0,
                };
                pending
                    .insert(next, (stream.as_str(), bytes.as_slice()))
                    .map_err(db_error)?;
            }
        }
        txn.commit().map_err(db_error)?;
        Ok(true)
    }

    /// Inputs accepted since the latest batch, in the order they were accepted.
    pub fn pending_inputs(&self) -> Result<Vec<StoredInput>, StoreError> {
        let Some(db) = &self.db else {
            return Ok(Vec::new());
        };
        let txn = db.begin_read().map_err(db_error)?;
        let table = txn.open_table(PENDING_INPUTS).map_err(db_error)?;
        let mut inputs = Vec::new();
        for entry in table.iter().map_err(db_error)? {
            let (index, value) = entry.map_err(db_error)?;
            let (name, bytes) = value.value();
            let stream =
                StreamKind::from_segment(name).ok_or_else(|| StoreError::UnknownStream {
                    index: index.value(),
                    stream: name.to_owned(),
                })?;
            inputs.push(StoredInput {
                stream,
                bytes: bytes.to_vec(),
            });
        }
        Ok(inputs)
    }

    /// Every keyframe ever accepted, in the order accepted (empty in memory): what the
    /// landmark back end is rebuilt from after a restart.
    pub fn keyframes(&self) -> Result<Vec<StoredInput>, StoreError> {
        let Some(db) = &self.db else {
            return Ok(Vec::new());
        };
        let txn = db.begin_read().map_err(db_error)?;
        let table = txn.open_table(KEYFRAMES).map_err(db_error)?;
        table
            .iter()
            .map_err(db_error)?
            .map(|entry| {
                entry.map_err(db_error).map(|(_, bytes)| StoredInput {
                    stream: StreamKind::Keyframes,
                    bytes: bytes.value().to_vec(),
                })
            })
            .collect()
    }

    /// Sequence numbers of `robot`'s `stream` ever accepted (from the file; empty in
    /// memory): what a test compares with what the robot sent.
    pub fn accepted_seqs(
        &self,
        stream: StreamKind,
        robot: &RobotId,
    ) -> Result<Vec<Seq>, StoreError> {
        let Some(db) = &self.db else {
            return Ok(Vec::new());
        };
        let txn = db.begin_read().map_err(db_error)?;
        let table = txn.open_table(ACCEPTED).map_err(db_error)?;
        let (s, r) = (stream.as_str(), robot.as_str());
        table
            .range((s, r, 0)..=(s, r, u64::MAX))
            .map_err(db_error)?
            .map(|entry| entry.map(|(key, _)| Seq(key.value().2)).map_err(db_error))
            .collect()
    }
}

impl link::BatchStore for BatchStore {
    fn batch(&self, id: BatchId) -> Result<Option<MapBatch>, link::StoreError> {
        Ok(usize::try_from(id.0)
            .ok()
            .and_then(|i| self.read().get(i).cloned()))
    }

    fn latest(&self) -> Result<Option<BatchId>, link::StoreError> {
        Ok(self.latest_id())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{CellWire, GridGeometryWire};

    fn batch(id: u64) -> MapBatch {
        MapBatch {
            batch: BatchId(id),
            base: id.checked_sub(1).map(BatchId),
            stamp_secs: id as f64,
            geometry: GridGeometryWire {
                resolution_m: 0.1,
                origin_m: [0.0, 0.0],
                cols: 4,
                rows: 4,
            },
            cells: vec![CellWire {
                index: id as u32,
                height_m: 0.5,
                variance_m2: 1e-4,
            }],
            complete: false,
            landmarks: Vec::new(),
            removed_landmarks: Vec::new(),
            corrections: Vec::new(),
        }
    }

    #[test]
    fn batches_survive_a_restart_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.redb");
        {
            let store = BatchStore::open(&path).unwrap();
            for id in 0..3 {
                store.append(batch(id)).unwrap();
            }
            assert!(store.append(batch(7)).is_err());
        }
        let store = BatchStore::open(&path).unwrap();
        assert_eq!(store.latest_id(), Some(BatchId(2)));
        assert_eq!(store.all(), (0..3).map(batch).collect::<Vec<_>>());
        assert!(
            link::BatchStore::batch(&store, BatchId(3))
                .unwrap()
                .is_none()
        );
    }

    fn patch(seq: u64) -> protocol::TerrainPatch {
        protocol::TerrainPatch {
            robot: RobotId::new("walker1").unwrap(),
            seq: Seq(seq),
            stamp_secs: seq as f64,
            geometry: batch(0).geometry,
            cells: vec![CellWire {
                index: seq as u32,
                height_m: 0.1,
                variance_m2: 1e-3,
            }],
        }
    }

    #[test]
    fn inputs_are_kept_until_a_batch_covers_them_and_accepted_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.redb");
        let walker = RobotId::new("walker1").unwrap();
        {
            let store = BatchStore::open(&path).unwrap();
            assert!(
                store
                    .accept_input(StreamKind::TerrainPatch, &patch(5))
                    .unwrap()
            );
            store.append(batch(0)).unwrap();
            for seq in [6, 7] {
                assert!(
                    store
                        .accept_input(StreamKind::TerrainPatch, &patch(seq))
                        .unwrap()
                );
            }
            assert!(
                !store
                    .accept_input(StreamKind::TerrainPatch, &patch(6))
                    .unwrap()
            );
        }
        // As after a crash: the inputs after the last batch come back, in order, once.
        let store = BatchStore::open(&path).unwrap();
        let pending = store.pending_inputs().unwrap();
        let replayed: Vec<protocol::TerrainPatch> =
            pending.iter().map(|p| p.decode().unwrap()).collect();
        assert_eq!(replayed, vec![patch(6), patch(7)]);
        assert!(pending.iter().all(|p| p.stream == StreamKind::TerrainPatch));
        assert!(
            !store
                .accept_input(StreamKind::TerrainPatch, &patch(5))
                .unwrap()
        );
        assert_eq!(
            store
                .accepted_seqs(StreamKind::TerrainPatch, &walker)
                .unwrap(),
            vec![Seq(5), Seq(6), Seq(7)]
        );
        assert!(
            store
                .accepted_seqs(StreamKind::Depth, &walker)
                .unwrap()
                .is_empty()
        );
        store.append(batch(1)).unwrap();
        assert!(store.pending_inputs().unwrap().is_empty());
    }
}
