//! The team's one elevation map: depth batches and walker laser patches go in, terrain
//! batches (changed cells only) come out.
//!
//! Depth is fused point by point with its sensor noise model propagated through the pose
//! the drone sent ([`terrain::ElevationMap::fuse_scan`]); a walker's laser patch arrives
//! already as cells (height, variance) and each cell is fused as one measurement with the
//! same Kalman/Mahalanobis rule, so a box seen by the walker replaces the drone's floor.

use nalgebra::Isometry3;
use protocol::{BatchId, DepthBatch, MapBatch, TerrainPatch};
use terrain::{CellUpdate, ElevationMap, FuseStats, GridGeometry, RangeScan};
use thiserror::Error;

use crate::landmarks::LandmarkDelta;
use protocol::convert as wire;

/// Why an input could not be fused.
#[derive(Debug, Error, PartialEq)]
pub enum FusionError {
    #[error("patch geometry {got:?} does not match the team map {expected:?}")]
    GeometryMismatch {
        expected: GridGeometry,
        got: GridGeometry,
    },
}

/// How far an anchored depth frame's pose may still be off after bundle adjustment: the
/// adjustment reports no marginal covariances, and fusing as if the pose were exact turns
/// a centimetre between two overlapping flight strips into a gate failure in every cell,
/// where the higher strip replaces the lower one cell by cell and leaves speckled,
/// untraversable roughness (measured on rubble: drone ATE after adjustment 1–4 cm, tilt
/// about 0.1°).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnchoredPoseNoise {
    pub height_sigma_m: f32,
    pub tilt_sigma_rad: f32,
}

impl Default for AnchoredPoseNoise {
    fn default() -> Self {
        Self {
            height_sigma_m: 0.03,
            tilt_sigma_rad: 0.1f32.to_radians(),
        }
    }
}

/// The server's map and the sequence of batches cut from it.
pub struct TeamTerrain {
    map: ElevationMap,
    anchored_noise: AnchoredPoseNoise,
    last_batch: Option<BatchId>,
    points_fused: u64,
    /// Every expected drone has finished its flight.
    complete: bool,
    /// `complete` became true and no batch has said so yet.
    completion_unpublished: bool,
    /// Every input since start, so the map can be fused again when bundle adjustment
    /// moves the keyframes the depth frames are anchored to.
    depth_inputs: Vec<DepthBatch>,
    patch_inputs: Vec<Vec<CellUpdate>>,
}

impl TeamTerrain {
    pub fn new(geometry: GridGeometry) -> Self {
        Self {
            map: ElevationMap::new(geometry),
            anchored_noise: AnchoredPoseNoise::default(),
            last_batch: None,
            points_fused: 0,
            complete: false,
            completion_unpublished: false,
            depth_inputs: Vec::new(),
            patch_inputs: Vec::new(),
        }
    }

    pub fn map(&self) -> &ElevationMap {
        &self.map
    }

    pub fn last_batch(&self) -> Option<BatchId> {
        self.last_batch
    }

    pub fn points_fused(&self) -> u64 {
        self.points_fused
    }

    /// Fuses one depth batch at `map_from_sensor` (the pose it carries, or its anchor
    /// keyframe's optimized pose) and keeps it for re-anchoring; a batch whose pose is
    /// not known yet (`None`) is only kept, and the next re-anchoring fuses it.
    pub fn ingest_depth(
        &mut self,
        batch: &DepthBatch,
        map_from_sensor: Option<Isometry3<f64>>,
    ) -> FuseStats {
        let stats = map_from_sensor
            .map(|pose| fuse_depth(&mut self.map, batch, pose, self.anchored_noise))
            .unwrap_or_default();
        self.points_fused += batch.points_in_sensor.len() as u64;
        if !batch.points_in_sensor.is_empty() {
            self.depth_inputs.push(batch.clone());
        }
        stats
    }

    /// Fuses every kept input again with the depth poses `pose_of` gives now (after bundle
    /// adjustment moved keyframes), and marks the cells whose state changed for the next
    /// batch. A cell that had data keeps it even when no re-anchored point lands on it
    /// (a published cell cannot be taken back). Returns the number of changed cells.
    pub fn reanchor(&mut self, pose_of: impl Fn(&DepthBatch) -> Option<Isometry3<f64>>) -> usize {
        let mut fresh = ElevationMap::with_params(*self.map.geometry(), *self.map.params());
        for batch in &self.depth_inputs {
            if let Some(pose) = pose_of(batch) {
                fuse_depth(&mut fresh, batch, pose, self.anchored_noise);
            }
        }
        for cells in &self.patch_inputs {
            fresh.fuse_cells(cells);
        }
        let (old_h, old_v) = (
            self.map.heights().as_slice(),
            self.map.variances().as_slice(),
        );
        let (new_h, new_v) = (fresh.heights().as_slice(), fresh.variances().as_slice());
        // A cell re-fused to within a millimetre and 10 % of its variance is not news: a
        // bundle adjustment that nudges every keyframe would otherwise republish the whole
        // map each round, and a walker catching up after a partition could not fetch it.
        let news = |i: usize| {
            old_h[i].is_nan()
                || (new_h[i] - old_h[i]).abs() > 1e-3
                || (new_v[i] - old_v[i]).abs() > 0.1 * old_v[i]
        };
        let changed: Vec<CellUpdate> = (0..new_h.len())
            .filter(|&i| !new_h[i].is_nan() && news(i))
            .map(|i| CellUpdate {
                cell: self.map.geometry().from_linear(i),
                height_m: new_h[i],
                variance_m2: new_v[i],
            })
            .collect();
        self.map.overwrite_cells(&changed);
        changed.len()
    }

    /// Fuses a walker's laser cells; the patch must be on the team map's grid.
    pub fn ingest_patch(&mut self, patch: &TerrainPatch) -> Result<usize, FusionError> {
        let cells = self.patch_cells(patch)?;
        self.map.fuse_cells(&cells);
        let count = cells.len();
        self.patch_inputs.push(cells);
        Ok(count)
    }

    fn patch_cells(&self, patch: &TerrainPatch) -> Result<Vec<CellUpdate>, FusionError> {
        let got = wire::geometry(&patch.geometry);
        if got != *self.map.geometry() {
            return Err(FusionError::GeometryMismatch {
                expected: *self.map.geometry(),
                got,
            });
        }
        Ok(wire::cell_updates(self.map.geometry(), &patch.cells))
    }

    /// Keeps an input whose fused state a restored batch already holds, for the next
    /// re-anchoring, without fusing it again.
    pub fn keep_fused_depth(&mut self, batch: &DepthBatch) {
        self.points_fused += batch.points_in_sensor.len() as u64;
        if !batch.points_in_sensor.is_empty() {
            self.depth_inputs.push(batch.clone());
        }
    }

    /// The laser-patch counterpart of [`TeamTerrain::keep_fused_depth`].
    pub fn keep_fused_patch(&mut self, patch: &TerrainPatch) -> Result<(), FusionError> {
        let cells = self.patch_cells(patch)?;
        self.patch_inputs.push(cells);
        Ok(())
    }

    /// Records that every expected drone has finished: the next batch (and all after it)
    /// says the map is complete, which is what a sequential-mode walker waits for.
    pub fn mark_complete(&mut self) {
        if !self.complete {
            self.complete = true;
            self.completion_unpublished = true;
        }
    }

    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// Cuts the next batch, numbered `id`, from every cell changed since the previous
    /// one; `None` when there is nothing new to say.
    pub fn cut_batch(
        &mut self,
        id: BatchId,
        stamp_secs: f64,
        landmarks: LandmarkDelta,
    ) -> Option<MapBatch> {
        let changed = self.map.take_changed();
        let no_landmarks = landmarks == LandmarkDelta::default();
        if changed.is_empty() && !self.completion_unpublished && no_landmarks {
            return None;
        }
        self.completion_unpublished = false;
        let complete = self.complete;
        let batch = MapBatch {
            batch: id,
            base: self.last_batch,
            stamp_secs,
            geometry: wire::geometry_to_wire(self.map.geometry()),
            cells: wire::cells_to_wire(self.map.geometry(), &changed),
            complete,
            landmarks: landmarks.landmarks,
            removed_landmarks: landmarks.removed,
            corrections: landmarks.corrections,
        };
        self.last_batch = Some(id);
        Some(batch)
    }

    /// Rebuilds the map from stored batches after a restart (each batch holds the cells'
    /// fused state, so applying them in order restores the map exactly).
    pub fn restore(&mut self, batches: &[MapBatch]) {
        for batch in batches {
            let cells = wire::cell_updates(self.map.geometry(), &batch.cells);
            self.map.overwrite_cells(&cells);
            self.last_batch = Some(batch.batch);
            self.complete |= batch.complete;
        }
        self.map.take_changed();
    }
}

/// Fuses one depth frame; a frame anchored to a keyframe sits on an estimated pose and
/// carries its residual noise, one without an anchor was taken at a true pose.
fn fuse_depth(
    map: &mut ElevationMap,
    batch: &DepthBatch,
    map_from_sensor: Isometry3<f64>,
    anchored_noise: AnchoredPoseNoise,
) -> FuseStats {
    let noise = if batch.anchor.is_some() {
        anchored_noise
    } else {
        AnchoredPoseNoise {
            height_sigma_m: 0.0,
            tilt_sigma_rad: 0.0,
        }
    };
    map.fuse_scan(&RangeScan {
        map_from_sensor,
        points_in_sensor: &batch.points_in_sensor,
        noise: wire::noise_model(&batch.noise),
        max_height_m: batch.max_height_m,
        sensor_tilt_variance_rad2: noise.tilt_sigma_rad.powi(2),
        sensor_height_variance_m2: noise.height_sigma_m.powi(2),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point2, Translation3, UnitQuaternion};
    use protocol::{DepthAnchor, NoiseParams, PoseWithCovariance, RobotId, Seq};

    /// A 1 m × 1 m patch of floor 2 m below a sensor whose axes are the map's.
    fn floor_batch() -> DepthBatch {
        let points = (0..10)
            .flat_map(|i| (0..10).map(move |j| [0.1 * i as f32, 0.1 * j as f32, -2.0]))
            .collect();
        DepthBatch {
            robot: RobotId::new("drone-1").expect("valid id"),
            seq: Seq(1),
            stamp_secs: 1.0,
            map_from_sensor: PoseWithCovariance::identity_with_diagonal([1e-4; 6]),
            noise: NoiseParams {
                along: [0.005, 0.0, 0.0],
                lateral: [0.001, 0.0, 0.0],
            },
            max_height_m: None,
            points_in_sensor: points,
            flight_complete: false,
            anchor: Some(DepthAnchor {
                keyframe: 3,
                translation_m: [0.0; 3],
                rotation: [1.0, 0.0, 0.0, 0.0],
            }),
        }
    }

    fn team() -> TeamTerrain {
        TeamTerrain::new(GridGeometry::covering(
            Point2::new(-1.0, -1.0),
            Point2::new(3.0, 3.0),
            0.1,
        ))
    }

    fn sensor_at(x: f64, z: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, 0.0, z), UnitQuaternion::identity())
    }

    #[test]
    fn a_frame_whose_anchor_is_unknown_waits_for_the_next_reanchoring() {
        let mut terrain = team();
        let batch = floor_batch();
        let stats = terrain.ingest_depth(&batch, None);
        assert_eq!(stats, FuseStats::default());
        assert_eq!(terrain.map().height_at(Point2::new(0.45, 0.45)), None);

        let changed = terrain.reanchor(|_| Some(sensor_at(1.0, 2.5)));
        assert!(changed >= 81, "{changed} cells fused on re-anchoring");
        let floor = terrain.map().height_at(Point2::new(1.45, 0.45));
        assert!(floor.is_some_and(|h| (h - 0.5).abs() < 0.02), "{floor:?}");
        // The pose it carried was never used: nothing lies where it would have put it.
        assert_eq!(terrain.map().height_at(Point2::new(0.05, 0.05)), None);
    }

    #[test]
    fn reanchoring_skips_frames_that_still_have_no_pose() {
        let mut terrain = team();
        terrain.ingest_depth(&floor_batch(), None);
        assert_eq!(terrain.reanchor(|_| None), 0);
        assert_eq!(terrain.map().height_at(Point2::new(0.45, 0.45)), None);
    }
}
