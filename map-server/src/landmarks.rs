//! The team's landmark map on the server: keyframes from every robot go in; after enough
//! new keyframes the back end triangulates, merges trajectories, bundle-adjusts and
//! prunes, and the served (pruned) landmarks' delta goes out in the next map batch.
//! Depth frames are re-anchored to their keyframe's optimized pose.

use std::collections::{BTreeMap, BTreeSet};

use mapping::optimize::{OptimizeConfig, optimize};
use mapping::{LandmarkChanges, LandmarkMap, MapConfig, PruneConfig};
use nalgebra::{Isometry3, Point2};
use protocol::{DepthBatch, Keyframe, LandmarkWire, TrajectoryCorrection};
use serde::Serialize;
use tracing::{info, warn};

/// When the back end runs, and whether it prunes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackendConfig {
    /// New keyframes that trigger a round of triangulation, merging and adjustment.
    pub keyframes_per_round: usize,
    /// Serve the pruned map (`None`: every landmark — the pruning control).
    pub prune: Option<PruneConfig>,
    pub optimize: OptimizeConfig,
}

impl Default for BackendConfig {
    fn default() -> Self {
        Self {
            keyframes_per_round: 20,
            prune: Some(PruneConfig::default()),
            optimize: OptimizeConfig::default(),
        }
    }
}

/// What the back end did, for the report.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MappingSummary {
    pub keyframes: u64,
    pub rounds: u64,
    pub landmarks_before_prune: u64,
    pub landmarks_served: u64,
    pub ba_initial_rms_px: Option<f64>,
    pub ba_final_rms_px: Option<f64>,
    /// Inliers of the geometric verification of each merged trajectory.
    pub merge_inliers: Vec<(String, usize)>,
    pub merges_refused: u64,
    /// Optimized keyframe positions in the map frame (robot, index, xyz), for scoring.
    pub keyframe_positions: Vec<(String, u64, [f64; 3])>,
}

/// One round's output for the map batch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LandmarkDelta {
    pub landmarks: Vec<LandmarkWire>,
    pub removed: Vec<u64>,
    pub corrections: Vec<TrajectoryCorrection>,
}

impl LandmarkDelta {
    /// This delta and then `later` as one (a walker removes a batch's `removed` before
    /// it adds its `landmarks`, and a later correction of a robot replaces an earlier).
    pub fn followed_by(self, later: LandmarkDelta) -> LandmarkDelta {
        let dropped: BTreeSet<u64> = later.removed.iter().copied().collect();
        let mut landmarks: BTreeMap<u64, LandmarkWire> = self
            .landmarks
            .into_iter()
            .filter(|l| !dropped.contains(&l.id))
            .map(|l| (l.id, l))
            .collect();
        landmarks.extend(later.landmarks.into_iter().map(|l| (l.id, l)));
        let removed: BTreeSet<u64> = self.removed.into_iter().chain(dropped).collect();
        let mut corrections: Vec<TrajectoryCorrection> = self
            .corrections
            .into_iter()
            .filter(|c| later.corrections.iter().all(|l| l.robot != c.robot))
            .collect();
        corrections.extend(later.corrections);
        LandmarkDelta {
            landmarks: landmarks.into_values().collect(),
            removed: removed.into_iter().collect(),
            corrections,
        }
    }
}

pub struct TeamLandmarks {
    config: BackendConfig,
    map: Option<LandmarkMap>,
    pending: Vec<mapping::Keyframe>,
    finished: BTreeSet<String>,
    summary: MappingSummary,
    /// A restart's rebuild, for the next round to send with its own delta.
    restored: Option<LandmarkDelta>,
}

impl TeamLandmarks {
    pub fn new(config: BackendConfig) -> Self {
        Self {
            config,
            map: None,
            pending: Vec::new(),
            finished: BTreeSet::new(),
            summary: MappingSummary::default(),
            restored: None,
        }
    }

    pub fn summary(&self) -> &MappingSummary {
        &self.summary
    }

    /// Takes a robot's keyframe (its final marker only records that the robot is done).
    pub fn ingest(&mut self, keyframe: &Keyframe) {
        if self.map.is_none() {
            let camera = protocol::convert::camera(&keyframe.camera);
            self.map = Some(LandmarkMap::new(camera, MapConfig::default()));
        }
        if keyframe.final_keyframe {
            self.finished.insert(keyframe.robot.as_str().to_owned());
            return;
        }
        self.summary.keyframes += 1;
        self.pending.push(to_backend(keyframe));
    }

    /// True when a round is due: enough new keyframes, or the last ones of a robot that
    /// finished (another robot's keyframes still wait for a full round, so a walker
    /// mapping after the drone landed does not start a round per keyframe).
    pub fn round_due(&self) -> bool {
        self.pending.len() >= self.config.keyframes_per_round
            || self
                .pending
                .iter()
                .any(|k| self.finished.contains(&k.robot.0))
    }

    /// Whether the back end has adjusted everything `robots` sent: no round due and
    /// none of their keyframes waiting (a robot's final marker may still be on its
    /// way). A map is complete for a sequential walker only then: before, the end of
    /// the flight's depth sits on drifted odometry poses, and a walker that started on
    /// it planned through the noise they make.
    pub fn has_adjusted(&self, robots: &BTreeSet<protocol::RobotId>) -> bool {
        !self.round_due()
            && !self
                .pending
                .iter()
                .any(|k| robots.iter().any(|r| r.as_str() == k.robot.0))
    }

    /// Runs one round of the back end when due (seconds on a large map); returns the
    /// served map's delta, with a restart's rebuild while it has not gone out.
    ///
    /// The round runs in the caller's loop. Run beside the server's loop, it let inputs
    /// keep flowing, but depth fused meanwhile on poses the round had not yet adjusted
    /// left cells that re-anchoring cannot take back (a published cell stays), and on a
    /// loaded machine the rubble map filled with false steps.
    pub fn run_round(&mut self) -> Option<LandmarkDelta> {
        let fresh = if self.round_due() { self.round() } else { None };
        match (self.restored.take(), fresh) {
            (Some(restored), Some(fresh)) => Some(restored.followed_by(fresh)),
            (restored, fresh) => restored.or(fresh),
        }
    }

    /// Rebuilds the back end after a restart from every keyframe accepted before it, in
    /// one round. The delta it holds for the next batch takes a walker's copy of the
    /// served map from what the stored batches served (`served_before`) to the rebuilt
    /// map: the rebuilt landmarks under their new ids, and the old ids removed.
    pub fn restore(&mut self, keyframes: &[Keyframe], served_before: &BTreeSet<u64>) {
        for keyframe in keyframes {
            self.ingest(keyframe);
        }
        let Some(mut delta) = self.round() else {
            return;
        };
        let rebuilt: BTreeSet<u64> = delta.landmarks.iter().map(|l| l.id).collect();
        let removed: BTreeSet<u64> = delta
            .removed
            .iter()
            .chain(served_before.difference(&rebuilt))
            .copied()
            .collect();
        delta.removed = removed.into_iter().collect();
        info!(
            keyframes = keyframes.len(),
            landmarks = rebuilt.len(),
            replaced = served_before.len(),
            "landmark back end rebuilt from the database"
        );
        self.restored = Some(delta);
    }

    /// Triangulates, merges, adjusts and prunes what is pending.
    fn round(&mut self) -> Option<LandmarkDelta> {
        if self.pending.is_empty() {
            return None;
        }
        let map = self.map.as_mut()?;
        let added = map.add_keyframes(std::mem::take(&mut self.pending));
        for (robot, merged) in &added.merged {
            let inliers = merged.inliers.len();
            info!(robot = %robot, inliers, "trajectory merged into the map");
            self.summary.merge_inliers.push((robot.0.clone(), inliers));
        }
        for (robot, refusal) in &added.refused {
            warn!(robot = %robot, "merge refused: {refusal}");
            self.summary.merges_refused += 1;
        }
        if let Some(report) = optimize(map, &self.config.optimize) {
            self.summary
                .ba_initial_rms_px
                .get_or_insert(report.summary.initial_rms_px);
            self.summary.ba_final_rms_px = Some(report.summary.final_rms_px);
            info!(
                keyframes = report.keyframes,
                landmarks = report.landmarks,
                initial_rms_px = format!("{:.3}", report.summary.initial_rms_px),
                final_rms_px = format!("{:.3}", report.summary.final_rms_px),
                "bundle adjustment"
            );
        }
        self.summary.rounds += 1;
        let changes = map.take_changes(self.config.prune.as_ref());
        self.summary.landmarks_before_prune = map.landmarks().count() as u64;
        self.summary.landmarks_served = match &self.config.prune {
            Some(prune) => map.pruned_landmarks(prune).len() as u64,
            None => self.summary.landmarks_before_prune,
        };
        self.summary.keyframe_positions = keyframe_positions(map);
        Some(to_wire(changes))
    }

    /// Where a depth frame was taken in the map: its anchor keyframe's optimized pose
    /// composed with the frame's offset from it, else the pose it carries moved by its
    /// trajectory's correction, else as sent (the first trajectory defines the map).
    /// `None` while the anchor keyframe has not reached the map of its merged trajectory:
    /// the pose it carries is off by all the odometry drift the adjustment has not yet
    /// taken out (decimetres), and cells fused there outlive the re-anchoring wherever
    /// the corrected frame no longer reaches.
    pub fn depth_pose(&self, batch: &DepthBatch) -> Option<Isometry3<f64>> {
        let sent = protocol::convert::isometry(&batch.map_from_sensor);
        let Some(map) = &self.map else {
            return Some(sent);
        };
        let robot = mapping::RobotId(batch.robot.as_str().to_owned());
        let Some(map_from_odom) = map.map_from_odom(&robot) else {
            return Some(sent);
        };
        match &batch.anchor {
            Some(anchor) => {
                let map_from_keyframe = map.keyframe_pose_in_map(&robot, anchor.keyframe)?;
                let offset = protocol::convert::rigid(anchor.translation_m, anchor.rotation);
                Some(map_from_keyframe * offset)
            }
            None => Some(map_from_odom * sent),
        }
    }
}

fn to_backend(keyframe: &Keyframe) -> mapping::Keyframe {
    mapping::Keyframe {
        robot: mapping::RobotId(keyframe.robot.as_str().to_owned()),
        seq: keyframe.index,
        time_s: keyframe.stamp_secs,
        odom_from_camera: protocol::convert::isometry(&keyframe.odom_from_camera),
        covariance: protocol::convert::covariance(&keyframe.odom_from_camera.covariance),
        observations: keyframe
            .observations
            .iter()
            .map(|o| mapping::KeyframeObservation {
                inverse_depth: o.inverse_depth.map(|d| vision::InverseDepth {
                    per_m: f64::from(d.per_m),
                    sigma_per_m: f64::from(d.sigma_per_m),
                }),
                ..mapping::KeyframeObservation::new(
                    Point2::new(f64::from(o.pixel[0]), f64::from(o.pixel[1])),
                    vision::Descriptor(o.descriptor),
                    o.track,
                )
            })
            .collect(),
    }
}

fn to_wire(changes: LandmarkChanges) -> LandmarkDelta {
    LandmarkDelta {
        landmarks: changes
            .upserted
            .iter()
            .map(|l| LandmarkWire {
                id: l.id,
                position_m: l.position.coords.into(),
                descriptor: l.descriptor.0,
                sigma_m: l.covariance.trace().max(0.0).sqrt() as f32,
            })
            .collect(),
        removed: changes.removed,
        corrections: changes
            .trajectory_corrections
            .iter()
            .filter_map(|(robot, map_from_odom)| {
                Some(TrajectoryCorrection {
                    robot: protocol::RobotId::new(robot.0.clone()).ok()?,
                    map_from_odom_xyz_m: map_from_odom.translation.vector.into(),
                    map_from_odom_yaw_rad: map_from_odom.rotation.euler_angles().2,
                })
            })
            .collect(),
    }
}

fn keyframe_positions(map: &LandmarkMap) -> Vec<(String, u64, [f64; 3])> {
    map.trajectories()
        .iter()
        .flat_map(|t| {
            t.keyframes().filter_map(move |k| {
                let seq = k.keyframe.seq;
                let pose = t.map_from_camera(seq)?;
                Some((t.robot.0.clone(), seq, pose.translation.vector.into()))
            })
        })
        .collect()
}
