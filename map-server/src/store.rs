//! What the server has accepted and what it has published, in an embedded database (redb:
//! ACID, stable file format), so that a crash loses nothing it acknowledged and a restart
//! resumes the map, the batch numbering and every robot's streams.
//!
//! - **Inputs** (depth frames, laser patches, keyframes) are committed before they are
//!   acknowledged, several per transaction ([`BatchStore::accept_inputs`]), and kept for
//!   the life of the map: bundle adjustment re-anchors every depth frame to its moved
//!   keyframe, a depth frame may wait for a keyframe not yet arrived, and a restarted
//!   back end is rebuilt from every keyframe, so none of them is ever "used up". Each
//!   accepted `(stream, robot, seq)` is recorded, so a message resent after a restart is
//!   recognised and taken once.
//! - **Batches** are committed before they are published, with how many inputs their
//!   fused state covers: after a restart the inputs past that point are fused again.
//! - **Batch ids never go backwards**: a store that starts empty numbers its first batch
//!   from the wall clock (milliseconds), so a server restarted without its database still
//!   publishes ids above any a walker has applied; afterwards ids are consecutive.
//!
//! In memory (no file) the store keeps the batches only: there is no restart to survive.

use std::path::Path;
use std::sync::{PoisonError, RwLock};
use std::time::{SystemTime, UNIX_EPOCH};

use link::ServedMap;
use protocol::{BatchId, MapBatch, RobotId, Seq, StreamKind};
use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use thiserror::Error;

const BATCHES: TableDefinition<u64, &[u8]> = TableDefinition::new("batches");
/// Every accepted input in acceptance order: stream name, message as on the wire.
const INPUTS: TableDefinition<u64, (&str, &[u8])> = TableDefinition::new("inputs");
/// Every accepted input's key, with its index in `INPUTS`.
const ACCEPTED: TableDefinition<(&str, &str, u64), u64> = TableDefinition::new("accepted");
/// `covered`: how many inputs (from index 0) the latest batch's fused state holds.
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");
const COVERED: &str = "covered";

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("map-server database: {0}")]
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

/// One input to accept: the message as encoded on the wire and its stream key.
#[derive(Debug, Clone, PartialEq)]
pub struct Input {
    pub stream: StreamKind,
    pub robot: RobotId,
    pub seq: Seq,
    pub bytes: Vec<u8>,
}

/// An input read back from the database.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredInput {
    /// Its place in acceptance order.
    pub index: u64,
    pub stream: StreamKind,
    /// The message as encoded on the wire (`protocol::encode`).
    pub bytes: Vec<u8>,
}

impl StoredInput {
    /// Decodes the stored message (validated like any wire input).
    pub fn decode<M: protocol::WireMessage>(&self) -> Result<M, protocol::DecodeError> {
        protocol::decode(&self.bytes)
    }
}

struct Published {
    /// Batches in id order; `batches[i]` has id `first + i`.
    batches: Vec<MapBatch>,
    first: Option<BatchId>,
    served: ServedMap,
}

/// See the [module docs](self). Shared between the server loop (appends, accepts) and
/// the batch queryable (reads).
pub struct BatchStore {
    db: Option<Database>,
    published: RwLock<Published>,
}

impl BatchStore {
    /// A store that lives only in memory.
    pub fn in_memory() -> Self {
        Self {
            db: None,
            published: RwLock::new(Published {
                batches: Vec::new(),
                first: None,
                served: ServedMap::default(),
            }),
        }
    }

    /// Opens (or creates) the database at `path` and loads every batch it holds.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let db = Database::create(path).map_err(db_error)?;
        let txn = db.begin_write().map_err(db_error)?;
        txn.open_table(BATCHES).map_err(db_error)?;
        txn.open_table(INPUTS).map_err(db_error)?;
        txn.open_table(ACCEPTED).map_err(db_error)?;
        txn.open_table(META).map_err(db_error)?;
        txn.commit().map_err(db_error)?;
        let mut published = Published {
            batches: Vec::new(),
            first: None,
            served: ServedMap::default(),
        };
        let txn = db.begin_read().map_err(db_error)?;
        let table = txn.open_table(BATCHES).map_err(db_error)?;
        for entry in table.iter().map_err(db_error)? {
            let (id, bytes) = entry.map_err(db_error)?;
            let id = id.value();
            let expected = published.batches.last().map(|b| b.batch.0 + 1);
            if expected.is_some_and(|e| e != id) {
                return Err(StoreError::OutOfOrder {
                    got: id,
                    expected: expected.map(|e| e - 1),
                });
            }
            let batch: MapBatch = protocol::decode(bytes.value())
                .map_err(|source| StoreError::Corrupt { id, source })?;
            published.first.get_or_insert(batch.batch);
            published.served.apply(&batch);
            published.batches.push(batch);
        }
        drop(table);
        drop(txn);
        Ok(Self {
            db: Some(db),
            published: RwLock::new(published),
        })
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Published> {
        self.published
            .read()
            .unwrap_or_else(PoisonError::into_inner)
    }

    pub fn latest_id(&self) -> Option<BatchId> {
        self.read().batches.last().map(|b| b.batch)
    }

    /// The id the next batch gets: one past the latest, or, for the first, the wall
    /// clock in milliseconds (module docs).
    pub fn next_id(&self) -> BatchId {
        self.latest_id().map_or_else(
            || {
                let ms = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map_or(1, |d| d.as_millis());
                BatchId(u64::try_from(ms).unwrap_or(u64::MAX / 2))
            },
            |latest| BatchId(latest.0 + 1),
        )
    }

    pub fn len(&self) -> usize {
        self.read().batches.len()
    }

    pub fn is_empty(&self) -> bool {
        self.read().batches.is_empty()
    }

    /// Every stored batch, in order (to rebuild the map after a restart).
    pub fn all(&self) -> Vec<MapBatch> {
        self.read().batches.clone()
    }

    /// Appends the next batch, which must follow the latest one (any id for the first),
    /// recording that its fused state covers the first `covered_inputs` inputs. Durable
    /// before it returns.
    pub fn append(&self, batch: MapBatch, covered_inputs: u64) -> Result<(), StoreError> {
        let mut published = self
            .published
            .write()
            .unwrap_or_else(PoisonError::into_inner);
        let latest = published.batches.last().map(|b| b.batch.0);
        if latest.is_some_and(|l| batch.batch.0 != l + 1) || batch.base.map(|b| b.0) != latest {
            return Err(StoreError::OutOfOrder {
                got: batch.batch.0,
                expected: latest,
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
                let mut meta = txn.open_table(META).map_err(db_error)?;
                meta.insert(COVERED, covered_inputs).map_err(db_error)?;
            }
            txn.commit().map_err(db_error)?;
        }
        published.first.get_or_insert(batch.batch);
        published.served.apply(&batch);
        published.batches.push(batch);
        Ok(())
    }

    /// Commits `inputs` in one transaction, durably when backed by a file, and says for
    /// each whether it is new (false: its `(stream, robot, seq)` was accepted before, a
    /// resend, whose data is already held). Only after this returns may they be
    /// acknowledged. In memory there is no restart to survive and the reliable receiver
    /// already drops repeats, so every input counts as new.
    pub fn accept_inputs(&self, inputs: &[Input]) -> Result<Vec<bool>, StoreError> {
        let Some(db) = &self.db else {
            return Ok(vec![true; inputs.len()]);
        };
        if inputs.is_empty() {
            return Ok(Vec::new());
        }
        let txn = db.begin_write().map_err(db_error)?;
        let fresh = {
            let mut accepted = txn.open_table(ACCEPTED).map_err(db_error)?;
            let mut stored = txn.open_table(INPUTS).map_err(db_error)?;
            let mut next = match stored.last().map_err(db_error)? {
                Some((index, _)) => index.value() + 1,
                None => 0,
            };
            let mut fresh = Vec::with_capacity(inputs.len());
            for input in inputs {
                let key = (input.stream.as_str(), input.robot.as_str(), input.seq.0);
                if accepted.get(key).map_err(db_error)?.is_some() {
                    fresh.push(false);
                    continue;
                }
                accepted.insert(key, next).map_err(db_error)?;
                stored
                    .insert(next, (input.stream.as_str(), input.bytes.as_slice()))
                    .map_err(db_error)?;
                next += 1;
                fresh.push(true);
            }
            fresh
        };
        txn.commit().map_err(db_error)?;
        Ok(fresh)
    }

    /// Every input ever accepted, in acceptance order (empty in memory).
    pub fn inputs(&self) -> Result<Vec<StoredInput>, StoreError> {
        let Some(db) = &self.db else {
            return Ok(Vec::new());
        };
        let txn = db.begin_read().map_err(db_error)?;
        let table = txn.open_table(INPUTS).map_err(db_error)?;
        let mut inputs = Vec::new();
        for entry in table.iter().map_err(db_error)? {
            let (index, value) = entry.map_err(db_error)?;
            let (name, bytes) = value.value();
            let index = index.value();
            let stream =
                StreamKind::from_segment(name).ok_or_else(|| StoreError::UnknownStream {
                    index,
                    stream: name.to_owned(),
                })?;
            inputs.push(StoredInput {
                index,
                stream,
                bytes: bytes.to_vec(),
            });
        }
        Ok(inputs)
    }

    /// How many inputs (from the first) the latest batch's fused state holds.
    pub fn covered_inputs(&self) -> Result<u64, StoreError> {
        let Some(db) = &self.db else {
            return Ok(0);
        };
        let txn = db.begin_read().map_err(db_error)?;
        let meta = txn.open_table(META).map_err(db_error)?;
        Ok(meta
            .get(COVERED)
            .map_err(db_error)?
            .map_or(0, |v| v.value()))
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
        let published = self.read();
        Ok(published
            .first
            .and_then(|first| id.0.checked_sub(first.0))
            .and_then(|i| usize::try_from(i).ok())
            .and_then(|i| published.batches.get(i).cloned()))
    }

    fn latest(&self) -> Result<Option<BatchId>, link::StoreError> {
        Ok(self.latest_id())
    }

    fn snapshot(&self) -> Result<Option<MapBatch>, link::StoreError> {
        Ok(self.read().served.snapshot())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{CellWire, GridGeometryWire};

    fn batch(id: u64, base: Option<u64>) -> MapBatch {
        MapBatch {
            batch: BatchId(id),
            base: base.map(BatchId),
            stamp_secs: id as f64,
            geometry: GridGeometryWire {
                resolution_m: 0.1,
                origin_m: [0.0, 0.0],
                cols: 4,
                rows: 4,
            },
            cells: vec![CellWire {
                index: (id % 16) as u32,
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
    fn batches_survive_a_restart_in_order_and_ids_continue() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.redb");
        let first = {
            let store = BatchStore::open(&path).unwrap();
            let first = store.next_id().0;
            for id in first..first + 3 {
                store
                    .append(batch(id, (id > first).then(|| id - 1)), 0)
                    .unwrap();
            }
            assert!(store.append(batch(first + 7, Some(first + 2)), 0).is_err());
            assert!(store.append(batch(first + 3, Some(first)), 0).is_err());
            first
        };
        let store = BatchStore::open(&path).unwrap();
        assert_eq!(store.latest_id(), Some(BatchId(first + 2)));
        assert_eq!(store.next_id(), BatchId(first + 3));
        let expected: Vec<MapBatch> = (first..first + 3)
            .map(|id| batch(id, (id > first).then(|| id - 1)))
            .collect();
        assert_eq!(store.all(), expected);
        let served = |id| link::BatchStore::batch(&store, BatchId(id)).unwrap();
        assert_eq!(served(first + 1), Some(expected[1].clone()));
        assert_eq!(served(first + 3), None);
        assert_eq!(served(first - 1), None);
        // The snapshot is the fold of the chain, at the newest id, with no base.
        let snapshot = link::BatchStore::snapshot(&store).unwrap().unwrap();
        assert_eq!((snapshot.batch, snapshot.base), (BatchId(first + 2), None));
        assert_eq!(snapshot.cells.len(), 3);
    }

    #[test]
    fn a_fresh_store_numbers_above_anything_published_before() {
        // A batch id a walker applied from an earlier server: wall-clock milliseconds
        // then, plus one per batch since.
        let earlier = BatchStore::in_memory().next_id();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let restarted = BatchStore::in_memory();
        assert!(restarted.next_id() > earlier);
    }

    fn patch(seq: u64) -> Input {
        Input {
            stream: StreamKind::TerrainPatch,
            robot: RobotId::new("walker1").unwrap(),
            seq: Seq(seq),
            bytes: vec![seq as u8; 4],
        }
    }

    #[test]
    fn inputs_are_kept_in_order_and_accepted_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.redb");
        let walker = RobotId::new("walker1").unwrap();
        {
            let store = BatchStore::open(&path).unwrap();
            assert_eq!(store.accept_inputs(&[patch(5)]).unwrap(), vec![true]);
            let id = store.next_id().0;
            store.append(batch(id, None), 1).unwrap();
            assert_eq!(
                store
                    .accept_inputs(&[patch(6), patch(7), patch(6)])
                    .unwrap(),
                vec![true, true, false]
            );
        }
        // As after a crash: every input comes back in order, with what the batch covers.
        let store = BatchStore::open(&path).unwrap();
        let inputs = store.inputs().unwrap();
        assert_eq!(
            inputs.iter().map(|i| i.index).collect::<Vec<_>>(),
            vec![0, 1, 2]
        );
        assert_eq!(inputs[1].bytes, patch(6).bytes);
        assert!(inputs.iter().all(|i| i.stream == StreamKind::TerrainPatch));
        assert_eq!(store.covered_inputs().unwrap(), 1);
        assert_eq!(store.accept_inputs(&[patch(5)]).unwrap(), vec![false]);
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
    }
}
