//! The map-server: fuses the team's depth and laser data into one elevation map and serves
//! it to walkers as terrain batches (A, B, C, …) that can be fetched again by id.
//!
//! Data path: [`server::run`] receives `DepthBatch`es and `TerrainPatch`es over
//! acknowledged streams → [`fusion::TeamTerrain`] fuses them → every batch period the
//! changed cells become a `TerrainBatch` → [`store::BatchStore`] persists it → it is
//! published and served by id.

pub mod config;
pub mod fusion;
pub mod server;
pub mod store;

pub use config::ServerConfig;
pub use server::{ServerSummary, run};
