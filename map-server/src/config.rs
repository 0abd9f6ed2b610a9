//! The map-server's configuration.

use std::path::PathBuf;

use protocol::TeamId;
use terrain::GridGeometry;

use crate::landmarks::BackendConfig;

#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub team: TeamId,
    /// The team map's grid (area and resolution of the mission).
    pub geometry: GridGeometry,
    /// Simulated or wall seconds between two terrain batches.
    pub batch_period_s: f64,
    /// How many drones must report their flight complete before the map is complete.
    pub drones_expected: usize,
    /// Embedded database for published batches; `None` keeps them in memory only.
    pub database: Option<PathBuf>,
    /// The landmark back end's cadence and pruning.
    pub backend: BackendConfig,
}
