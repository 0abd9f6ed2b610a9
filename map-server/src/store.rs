//! Published batches, kept so any batch can be fetched again by id, and persisted in an
//! embedded database (redb: ACID, stable file format) so a restarted server resumes its map
//! and its batch numbering.

use std::path::Path;
use std::sync::{PoisonError, RwLock};

use protocol::{BatchId, TerrainBatch};
use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use thiserror::Error;

const BATCHES: TableDefinition<u64, &[u8]> = TableDefinition::new("terrain_batches");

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
    batches: RwLock<Vec<TerrainBatch>>,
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

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Vec<TerrainBatch>> {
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
    pub fn all(&self) -> Vec<TerrainBatch> {
        self.read().clone()
    }

    /// Appends the next batch; it must follow the latest one. Durable before it returns.
    pub fn append(&self, batch: TerrainBatch) -> Result<(), StoreError> {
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
            }
            txn.commit().map_err(db_error)?;
        }
        batches.push(batch);
        Ok(())
    }
}

impl link::BatchStore for BatchStore {
    fn batch(&self, id: BatchId) -> Result<Option<TerrainBatch>, link::StoreError> {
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

    fn batch(id: u64) -> TerrainBatch {
        TerrainBatch {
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
}
