//! Map-server → walker messages.

use crate::envelope::{MessageKind, WireMessage};
use crate::ids::{BatchId, RobotId};
use crate::validate::{Validate, ValidationError, at_most, finite, non_negative};
use crate::walker_to_server::{CellWire, GridGeometryWire, MAX_CELLS_PER_MESSAGE, validate_cells};
use serde::{Deserialize, Serialize};

/// Most landmarks added, moved or removed in one batch.
pub const MAX_LANDMARKS_PER_BATCH: usize = 1 << 20;

/// A landmark of the served (pruned) localization map, in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LandmarkWire {
    pub id: u64,
    pub position_m: [f64; 3],
    pub descriptor: [u64; 4],
    /// Standard deviation of the position, metres (isotropic bound).
    pub sigma_m: f32,
}

/// Where a robot's odometry frame now sits in the map frame, after merging and bundle
/// adjustment (the 4 gravity-aligned degrees of freedom: x, y, z, yaw).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryCorrection {
    pub robot: RobotId,
    pub map_from_odom_xyz_m: [f64; 3],
    pub map_from_odom_yaw_rad: f64,
}

/// What changed in the map since batch `base` (`None`: since the empty map), in the
/// global map frame: terrain cells, landmarks and trajectory corrections. Applying
/// batches in chain order (`base` first) reproduces the server's map; cells are sorted
/// by index, without duplicates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapBatch {
    pub batch: BatchId,
    pub base: Option<BatchId>,
    pub stamp_secs: f64,
    pub geometry: GridGeometryWire,
    pub cells: Vec<CellWire>,
    /// Every expected drone had finished its flight when this batch was cut: a walker in
    /// sequential mode starts on the first such batch.
    pub complete: bool,
    /// Landmarks added or moved (the newest value replaces any earlier one).
    pub landmarks: Vec<LandmarkWire>,
    /// Landmarks pruned or merged away.
    pub removed_landmarks: Vec<u64>,
    pub corrections: Vec<TrajectoryCorrection>,
}

impl Validate for MapBatch {
    fn validate(&self) -> Result<(), ValidationError> {
        if self.base.is_some_and(|base| base >= self.batch) {
            return Err(ValidationError::Inconsistent(
                "base batch must precede the batch",
            ));
        }
        finite("stamp_secs", [self.stamp_secs])?;
        validate_cells(&self.geometry, &self.cells)?;
        let changed = self.landmarks.len() + self.removed_landmarks.len();
        at_most("landmarks", changed, MAX_LANDMARKS_PER_BATCH)?;
        finite(
            "landmarks.position_m",
            self.landmarks.iter().flat_map(|l| l.position_m),
        )?;
        non_negative(
            "landmarks.sigma_m",
            self.landmarks.iter().map(|l| f64::from(l.sigma_m)),
        )?;
        at_most("corrections", self.corrections.len(), 1024)?;
        for c in &self.corrections {
            c.robot.check()?;
            finite(
                "corrections",
                c.map_from_odom_xyz_m
                    .into_iter()
                    .chain([c.map_from_odom_yaw_rad]),
            )?;
        }
        Ok(())
    }
}

impl WireMessage for MapBatch {
    const KIND: MessageKind = MessageKind::MapBatch;
    const MAX_PAYLOAD_BYTES: usize =
        MAX_CELLS_PER_MESSAGE * 13 + MAX_LANDMARKS_PER_BATCH * 72 + 1024 * 64 + 4096;
}

/// The newest batch the server has published (`None` before the first); repeated every
/// second, so a walker that missed batches (late start, partition) notices and fetches
/// them, and one that hears nothing for long knows its link carries nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BatchAnnounce {
    pub latest: Option<BatchId>,
}

impl Validate for BatchAnnounce {
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

impl WireMessage for BatchAnnounce {
    const KIND: MessageKind = MessageKind::BatchAnnounce;
    const MAX_PAYLOAD_BYTES: usize = 16;
}
