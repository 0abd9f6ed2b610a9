//! The map-server: builds the team's landmark map (triangulation, merging, bundle
//! adjustment, pruning) and its elevation map, and serves both to walkers as map batches
//! (A, B, C, …) that can be fetched again by id.
//!
//! Data path: [`server::run`] receives `Keyframe`s, `DepthBatch`es and `TerrainPatch`es
//! over acknowledged streams → [`landmarks::TeamLandmarks`] runs the landmark back end and
//! gives each depth frame its optimized pose → [`fusion::TeamTerrain`] fuses depth and
//! laser cells (and fuses again when bundle adjustment moved keyframes) → every batch
//! period the changed cells and served landmarks become a `MapBatch` →
//! [`store::BatchStore`] persists it → it is published and served by id.

pub mod config;
pub mod fusion;
pub mod landmarks;
pub mod server;
pub mod store;

pub use config::ServerConfig;
pub use server::{ServerSummary, run};
