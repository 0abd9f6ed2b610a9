//! One robot's trajectory: its keyframes in arrival order of sequence number, the pose
//! corrections bundle adjustment made, the anchoring in the map once merged, and the
//! grouping of its keypoints into tracks.

use std::collections::{BTreeMap, HashMap};

use nalgebra::Isometry3;

use crate::keyframe::{Keyframe, KeyframeObservation, RobotId};
use crate::triangulate::View;

/// Observations of one tracked keypoint and the landmark it became, if any.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Track {
    /// (keyframe seq, index into that keyframe's observations).
    pub observations: Vec<(u64, u32)>,
    pub landmark: Option<u64>,
}

/// A keyframe with its current best pose.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeEntry {
    pub keyframe: Keyframe,
    /// Pose in the odometry frame after corrections (the odometry estimate until bundle
    /// adjustment moves it).
    pub odom_from_camera: Isometry3<f64>,
}

/// One robot's keyframes and tracks.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub robot: RobotId,
    /// Where the odometry frame sits in the map; `None` until merged.
    pub map_from_odom: Option<Isometry3<f64>>,
    keyframes: BTreeMap<u64, KeyframeEntry>,
    tracks: HashMap<u64, Track>,
}

impl Trajectory {
    /// An empty trajectory; `map_from_odom` is `None` while it is not merged.
    pub fn new(robot: RobotId, map_from_odom: Option<Isometry3<f64>>) -> Self {
        Self {
            robot,
            map_from_odom,
            keyframes: BTreeMap::new(),
            tracks: HashMap::new(),
        }
    }

    /// Adds a keyframe and returns the track ids it extended; a repeated sequence number
    /// (a retransmission) is ignored.
    pub fn insert(&mut self, keyframe: Keyframe) -> Vec<u64> {
        if self.keyframes.contains_key(&keyframe.seq) {
            return Vec::new();
        }
        let seq = keyframe.seq;
        let mut touched = Vec::with_capacity(keyframe.observations.len());
        for (i, o) in keyframe.observations.iter().enumerate() {
            let track = self.tracks.entry(o.track_id).or_default();
            // A track is one keypoint per keyframe; a repeated id is a front-end fault.
            if track.observations.iter().any(|&(s, _)| s == seq) {
                continue;
            }
            track.observations.push((seq, i as u32));
            touched.push(o.track_id);
        }
        let odom_from_camera = keyframe.odom_from_camera;
        self.keyframes.insert(
            seq,
            KeyframeEntry {
                keyframe,
                odom_from_camera,
            },
        );
        touched
    }

    pub fn keyframe(&self, seq: u64) -> Option<&KeyframeEntry> {
        self.keyframes.get(&seq)
    }

    /// Keyframes in sequence order.
    pub fn keyframes(&self) -> impl Iterator<Item = &KeyframeEntry> {
        self.keyframes.values()
    }

    pub fn len(&self) -> usize {
        self.keyframes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty()
    }

    pub fn observation(&self, seq: u64, index: u32) -> Option<&KeyframeObservation> {
        self.keyframes
            .get(&seq)?
            .keyframe
            .observations
            .get(index as usize)
    }

    pub fn track(&self, id: u64) -> Option<&Track> {
        self.tracks.get(&id)
    }

    /// Track for the map to point at its landmark.
    pub fn track_mut(&mut self, id: u64) -> Option<&mut Track> {
        self.tracks.get_mut(&id)
    }

    /// Pose of a keyframe in the frame its landmarks live in: the map once merged, the
    /// odometry frame before.
    pub fn frame_from_camera(&self, seq: u64) -> Option<Isometry3<f64>> {
        let entry = self.keyframes.get(&seq)?;
        Some(self.map_from_odom.unwrap_or_else(Isometry3::identity) * entry.odom_from_camera)
    }

    /// Pose of a keyframe in the map; `None` before the trajectory is merged.
    pub fn map_from_camera(&self, seq: u64) -> Option<Isometry3<f64>> {
        self.map_from_odom?;
        self.frame_from_camera(seq)
    }

    /// Views of observations for triangulation, in the trajectory's frame.
    pub fn view(&self, seq: u64, index: u32) -> Option<View> {
        Some(View {
            frame_from_camera: self.frame_from_camera(seq)?,
            pixel: self.observation(seq, index)?.pixel,
        })
    }

    /// Replaces a keyframe's pose by one in the map frame (from bundle adjustment).
    pub fn set_map_from_camera(&mut self, seq: u64, map_from_camera: Isometry3<f64>) {
        let map_from_odom = self.map_from_odom.unwrap_or_else(Isometry3::identity);
        if let Some(entry) = self.keyframes.get_mut(&seq) {
            entry.odom_from_camera = map_from_odom.inverse() * map_from_camera;
        }
    }

    /// Re-anchors the trajectory so that its newest keyframe's raw odometry pose maps to
    /// its corrected map pose: keyframes that arrive later then land where they belong.
    /// Corrected poses of existing keyframes stay where they are in the map.
    pub fn reanchor_to_newest(&mut self) {
        let Some(map_from_odom) = self.map_from_odom else {
            return;
        };
        let Some(newest) = self.keyframes.values().next_back() else {
            return;
        };
        let corrected = map_from_odom * newest.odom_from_camera;
        let anchor = corrected * newest.keyframe.odom_from_camera.inverse();
        let change = anchor.inverse() * map_from_odom;
        for entry in self.keyframes.values_mut() {
            entry.odom_from_camera = change * entry.odom_from_camera;
        }
        self.map_from_odom = Some(anchor);
    }

    /// Moves the whole trajectory into the map (a merge).
    pub fn anchor(&mut self, map_from_odom: Isometry3<f64>) {
        self.map_from_odom = Some(map_from_odom);
    }
}
