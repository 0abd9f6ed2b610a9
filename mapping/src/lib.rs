//! The map-server's landmark back end, free of networking so it builds and tests fast:
//! per-trajectory triangulation of tracked keypoints, merging of trajectories whose
//! relative start is unknown (appearance matching plus x, y, z, yaw verification),
//! pruning to the landmarks most useful for localization, and the landmark map with the
//! deltas the server publishes.

pub mod keyframe;
pub mod map;
pub mod merge;
pub mod optimize;
pub mod prune;
pub mod synthetic;
pub mod trajectory;
pub mod triangulate;

pub use keyframe::{Keyframe, KeyframeObservation, RobotId};
pub use map::{AddReport, Landmark, LandmarkChanges, LandmarkMap, MapConfig, ObservationRef};
pub use merge::{MergeConfig, MergeLandmark, MergeRefusal, Merged, Pair};
pub use optimize::{OptimizeConfig, OptimizeReport, optimize};
pub use prune::PruneConfig;
pub use trajectory::{KeyframeEntry, Track, Trajectory};
pub use triangulate::{TriangulateConfig, Triangulated, TriangulationFailure, View};
