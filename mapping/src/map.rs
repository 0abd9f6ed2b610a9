//! The landmark map the server keeps: every robot's trajectory, the landmarks their
//! tracks became (in the map frame once the trajectory is merged, in its own odometry
//! frame before), and the bookkeeping that turns changes into publishable deltas.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};
use vision::{Camera, Descriptor};

use crate::keyframe::{Keyframe, RobotId};
use crate::merge::{self, MergeConfig, MergeLandmark, MergeRefusal, Merged};
use crate::prune::{self, Candidate, PruneConfig, ViewCell};
use crate::trajectory::Trajectory;
use crate::triangulate::{self, TriangulateConfig, Triangulated, View};

/// Frame key of landmarks that live in the map (the others use their trajectory index).
const MAP_FRAME: u32 = u32::MAX;

/// 99.9 % quantile of chi-square with 3 degrees of freedom: the fusion gate.
const FUSE_CHI2: f64 = 16.27;

/// Tuning of the map's life cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapConfig {
    pub triangulate: TriangulateConfig,
    pub merge: MergeConfig,
    /// Spatial grid cell for finding duplicates, and the floor of the fusion gate: two
    /// similar-looking landmarks statistically at the same place are one point (a
    /// revisit under a new track id, or the same point seen by two robots).
    pub fuse_radius_m: f64,
    pub fuse_max_hamming: u32,
    /// A refused merge is retried once the trajectory's landmarks grew by this factor.
    pub merge_retry_growth: f64,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            triangulate: TriangulateConfig::default(),
            merge: MergeConfig::default(),
            fuse_radius_m: 0.1,
            fuse_max_hamming: 60,
            merge_retry_growth: 1.25,
        }
    }
}

/// One keypoint observation of a landmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ObservationRef {
    /// Index into [`LandmarkMap::trajectories`].
    pub trajectory: u32,
    pub seq: u64,
    /// Index into the keyframe's observations.
    pub index: u32,
}

/// A triangulated point with what localization needs (position, descriptor, covariance)
/// and what the back end needs (its observations).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Landmark {
    pub id: u64,
    pub position: Point3<f64>,
    pub descriptor: Descriptor,
    pub covariance: Matrix3<f64>,
    pub observations: Vec<ObservationRef>,
    /// Trajectory that created it: its position is in that trajectory's odometry frame
    /// until the trajectory is merged.
    pub trajectory: u32,
}

/// A delta for the served map since the previous cut.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LandmarkChanges {
    pub upserted: Vec<Landmark>,
    pub removed: Vec<u64>,
    /// `map_from_odom` of every trajectory merged or corrected since the previous cut.
    pub trajectory_corrections: Vec<(RobotId, Isometry3<f64>)>,
}

/// What one [`LandmarkMap::add_keyframes`] call did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AddReport {
    pub keyframes: usize,
    /// Keyframes dropped for non-finite values.
    pub rejected: usize,
    pub landmarks_created: usize,
    pub landmarks_fused: usize,
    pub merged: Vec<(RobotId, Merged)>,
    pub refused: Vec<(RobotId, MergeRefusal)>,
}

/// Landmarks of all trajectories; see the module doc.
#[derive(Debug, Clone)]
pub struct LandmarkMap {
    pub(crate) camera: Camera,
    pub(crate) config: MapConfig,
    pub(crate) trajectories: Vec<Trajectory>,
    by_robot: HashMap<RobotId, u32>,
    pub(crate) landmarks: BTreeMap<u64, Landmark>,
    next_id: u64,
    grid: HashMap<(u32, i64, i64, i64), Vec<u64>>,
    pub(crate) dirty: BTreeSet<u64>,
    published: BTreeSet<u64>,
    pub(crate) corrected: BTreeSet<u32>,
    merge_attempt_size: HashMap<u32, usize>,
}

impl LandmarkMap {
    /// An empty map; the first trajectory to arrive defines the map frame.
    pub fn new(camera: Camera, config: MapConfig) -> Self {
        Self {
            camera,
            config,
            trajectories: Vec::new(),
            by_robot: HashMap::new(),
            landmarks: BTreeMap::new(),
            next_id: 1,
            grid: HashMap::new(),
            dirty: BTreeSet::new(),
            published: BTreeSet::new(),
            corrected: BTreeSet::new(),
            merge_attempt_size: HashMap::new(),
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Ingests keyframes (any robots, any order within a robot), triangulates the tracks
    /// they extend, fuses revisited points and tries to merge unmerged trajectories.
    pub fn add_keyframes(&mut self, keyframes: impl IntoIterator<Item = Keyframe>) -> AddReport {
        let mut report = AddReport::default();
        let mut touched: BTreeMap<u32, BTreeSet<u64>> = BTreeMap::new();
        for kf in keyframes {
            if !kf.is_finite() {
                tracing::warn!(robot = %kf.robot, seq = kf.seq, "keyframe with non-finite values dropped");
                report.rejected += 1;
                continue;
            }
            let t = self.trajectory_index(&kf.robot);
            let tracks = self.trajectories[t as usize].insert(kf);
            report.keyframes += usize::from(!tracks.is_empty());
            touched.entry(t).or_default().extend(tracks);
        }
        for (&t, tracks) in &touched {
            for &track in tracks {
                if let Some(created) = self.update_track(t, track) {
                    report.landmarks_created += 1;
                    report.landmarks_fused += usize::from(self.try_fuse(created));
                }
            }
        }
        for &t in touched.keys() {
            match self.try_merge(t) {
                Some(Ok(m)) => report
                    .merged
                    .push((self.trajectories[t as usize].robot.clone(), m)),
                Some(Err(e)) => report
                    .refused
                    .push((self.trajectories[t as usize].robot.clone(), e)),
                None => {}
            }
        }
        report
    }

    /// Landmarks in the map frame (those of merged trajectories).
    pub fn landmarks(&self) -> impl Iterator<Item = &Landmark> {
        self.landmarks.values().filter(|l| self.in_map(l))
    }

    /// Every landmark, merged or not, with the frame it is in given by its trajectory.
    pub fn all_landmarks(&self) -> impl Iterator<Item = &Landmark> {
        self.landmarks.values()
    }

    /// A landmark by id, merged or not.
    pub fn landmark(&self, id: u64) -> Option<&Landmark> {
        self.landmarks.get(&id)
    }

    /// All trajectories, indexed as [`ObservationRef::trajectory`] and
    /// [`Landmark::trajectory`] refer to them.
    pub fn trajectories(&self) -> &[Trajectory] {
        &self.trajectories
    }

    pub fn trajectory(&self, robot: &RobotId) -> Option<&Trajectory> {
        let &t = self.by_robot.get(robot)?;
        self.trajectories.get(t as usize)
    }

    /// Pose of a robot's odometry frame in the map; `None` until merged.
    pub fn map_from_odom(&self, robot: &RobotId) -> Option<Isometry3<f64>> {
        self.trajectory(robot)?.map_from_odom
    }

    /// Current (optimized) pose of a keyframe in the map, to re-anchor data taken there.
    pub fn keyframe_pose_in_map(&self, robot: &RobotId, seq: u64) -> Option<Isometry3<f64>> {
        self.trajectory(robot)?.map_from_camera(seq)
    }

    /// The served subset of the map-frame landmarks (see [`prune::select`]).
    pub fn pruned_landmarks(&self, config: &PruneConfig) -> Vec<&Landmark> {
        let in_map: Vec<&Landmark> = self.landmarks().collect();
        let mut keyframe_index: HashMap<(u32, u64), usize> = HashMap::new();
        let mut view_index: HashMap<ViewCell, usize> = HashMap::new();
        let candidates: Vec<Candidate> = in_map
            .iter()
            .map(|l| {
                let mut keyframes: Vec<usize> = l
                    .observations
                    .iter()
                    .map(|o| dense_index(&mut keyframe_index, (o.trajectory, o.seq)))
                    .collect();
                keyframes.sort_unstable();
                keyframes.dedup();
                let directions = self.viewing_directions(l);
                let mut views: Vec<usize> = directions
                    .iter()
                    .map(|d| {
                        let cell = ViewCell::of(&l.position.coords, d, config);
                        dense_index(&mut view_index, cell)
                    })
                    .collect();
                views.sort_unstable();
                views.dedup();
                let spread = viewpoint_spread(&directions);
                Candidate {
                    score: prune::score(keyframes.len(), spread, &l.covariance, config),
                    keyframes,
                    views,
                }
            })
            .collect();
        prune::select(&candidates, keyframe_index.len(), view_index.len(), config)
            .into_iter()
            .map(|i| in_map[i])
            .collect()
    }

    /// The delta of the served map (pruned with `prune`, or all map landmarks) since the
    /// previous call: what a new map batch must carry.
    pub fn take_changes(&mut self, prune: Option<&PruneConfig>) -> LandmarkChanges {
        let served: BTreeSet<u64> = match prune {
            Some(c) => self.pruned_landmarks(c).iter().map(|l| l.id).collect(),
            None => self.landmarks().map(|l| l.id).collect(),
        };
        let upserted = served
            .iter()
            .filter(|id| self.dirty.contains(id) || !self.published.contains(id))
            .filter_map(|id| self.landmarks.get(id).cloned())
            .collect();
        let removed = self.published.difference(&served).copied().collect();
        let trajectory_corrections = std::mem::take(&mut self.corrected)
            .into_iter()
            .filter_map(|t| {
                let tr = &self.trajectories[t as usize];
                Some((tr.robot.clone(), tr.map_from_odom?))
            })
            .collect();
        self.published = served;
        self.dirty.clear();
        LandmarkChanges {
            upserted,
            removed,
            trajectory_corrections,
        }
    }

    fn trajectory_index(&mut self, robot: &RobotId) -> u32 {
        if let Some(&t) = self.by_robot.get(robot) {
            return t;
        }
        let anchor = self.trajectories.is_empty().then(Isometry3::identity);
        let t = self.trajectories.len() as u32;
        self.trajectories
            .push(Trajectory::new(robot.clone(), anchor));
        self.by_robot.insert(robot.clone(), t);
        t
    }

    pub(crate) fn in_map(&self, l: &Landmark) -> bool {
        self.trajectories
            .get(l.trajectory as usize)
            .is_some_and(|t| t.map_from_odom.is_some())
    }

    fn frame_key(&self, l: &Landmark) -> u32 {
        if self.in_map(l) {
            MAP_FRAME
        } else {
            l.trajectory
        }
    }

    fn cell(&self, frame: u32, p: &Point3<f64>) -> (u32, i64, i64, i64) {
        let s = self.config.fuse_radius_m.max(1e-3);
        let c = |v: f64| (v / s).floor() as i64;
        (frame, c(p.x), c(p.y), c(p.z))
    }

    fn grid_insert(&mut self, id: u64) {
        if let Some(l) = self.landmarks.get(&id) {
            let key = self.cell(self.frame_key(l), &l.position);
            self.grid.entry(key).or_default().push(id);
        }
    }

    fn grid_remove(&mut self, id: u64) {
        if let Some(l) = self.landmarks.get(&id) {
            let key = self.cell(self.frame_key(l), &l.position);
            if let Some(v) = self.grid.get_mut(&key) {
                v.retain(|&x| x != id);
            }
        }
    }

    /// Rebuilds the spatial grid after bulk moves (merges, bundle adjustment).
    pub(crate) fn rebuild_grid(&mut self) {
        self.grid.clear();
        let ids: Vec<u64> = self.landmarks.keys().copied().collect();
        for id in ids {
            self.grid_insert(id);
        }
    }

    pub(crate) fn views(&self, observations: &[ObservationRef]) -> Vec<View> {
        observations
            .iter()
            .filter_map(|o| {
                self.trajectories
                    .get(o.trajectory as usize)?
                    .view(o.seq, o.index)
            })
            .collect()
    }

    fn medoid_descriptor(&self, observations: &[ObservationRef]) -> Option<Descriptor> {
        let descriptors: Vec<Descriptor> = observations
            .iter()
            .filter_map(|o| {
                let t = self.trajectories.get(o.trajectory as usize)?;
                Some(t.observation(o.seq, o.index)?.descriptor)
            })
            .collect();
        triangulate::medoid(&descriptors)
    }

    /// Extends or creates the landmark of a track; returns the id of a new landmark.
    fn update_track(&mut self, t: u32, track_id: u64) -> Option<u64> {
        let track = self.trajectories[t as usize].track(track_id)?.clone();
        let refs: Vec<ObservationRef> = track
            .observations
            .iter()
            .map(|&(seq, index)| ObservationRef {
                trajectory: t,
                seq,
                index,
            })
            .collect();
        if let Some(id) = track.landmark.filter(|id| self.landmarks.contains_key(id)) {
            if self.extend_landmark(id, &refs) {
                self.try_fuse(id);
            }
            return None;
        }
        if refs.len() < self.config.triangulate.min_views {
            return None;
        }
        let views = self.views(&refs);
        if views.len() != refs.len() {
            return None;
        }
        let tri = triangulate::triangulate(&self.camera, &views, &self.config.triangulate).ok()?;
        let id = self.next_id;
        self.next_id += 1;
        let observations: Vec<ObservationRef> = tri.inliers.iter().map(|&i| refs[i]).collect();
        let descriptor = self.medoid_descriptor(&observations)?;
        self.landmarks.insert(
            id,
            Landmark {
                id,
                position: tri.position,
                descriptor,
                covariance: tri.covariance,
                observations,
                trajectory: t,
            },
        );
        self.grid_insert(id);
        self.dirty.insert(id);
        if let Some(tr) = self.trajectories[t as usize].track_mut(track_id) {
            tr.landmark = Some(id);
        }
        Some(id)
    }

    /// Adds a track's new observations to its landmark and refines it; observations that
    /// do not fit are left out.
    fn extend_landmark(&mut self, id: u64, track_refs: &[ObservationRef]) -> bool {
        let Some(l) = self.landmarks.get(&id) else {
            return false;
        };
        let known: HashSet<ObservationRef> = l.observations.iter().copied().collect();
        let mut refs = l.observations.clone();
        refs.extend(track_refs.iter().filter(|r| !known.contains(r)));
        if refs.len() == l.observations.len() {
            return false;
        }
        let start = l.position;
        self.refine_landmark(id, refs, start)
    }

    /// Re-estimates a landmark from `refs` starting at `start`; `false` (landmark left as
    /// it was) when the observations do not support a point.
    fn refine_landmark(&mut self, id: u64, refs: Vec<ObservationRef>, start: Point3<f64>) -> bool {
        let views = self.views(&refs);
        if views.len() != refs.len() {
            return false;
        }
        let Ok(tri) = triangulate::refine(&self.camera, &views, start, &self.config.triangulate)
        else {
            return false;
        };
        let observations: Vec<ObservationRef> = tri.inliers.iter().map(|&i| refs[i]).collect();
        let Some(descriptor) = self.medoid_descriptor(&observations) else {
            return false;
        };
        self.set_landmark(id, &tri, observations, descriptor);
        true
    }

    fn set_landmark(
        &mut self,
        id: u64,
        tri: &Triangulated,
        observations: Vec<ObservationRef>,
        descriptor: Descriptor,
    ) {
        self.grid_remove(id);
        if let Some(l) = self.landmarks.get_mut(&id) {
            l.position = tri.position;
            l.covariance = tri.covariance;
            l.observations = observations;
            l.descriptor = descriptor;
        }
        self.grid_insert(id);
        self.dirty.insert(id);
    }

    /// Fuses a landmark into a similar-looking one in the same frame that is
    /// statistically the same point (Mahalanobis gate on both covariances, floored at
    /// `fuse_radius_m`), if any.
    pub(crate) fn try_fuse(&mut self, id: u64) -> bool {
        let Some(l) = self.landmarks.get(&id) else {
            return false;
        };
        let cell = self.config.fuse_radius_m.max(1e-3);
        let reach = (3.0 * l.covariance.trace().max(0.0).sqrt()).clamp(cell, 5.0 * cell);
        let k = (reach / cell).ceil() as i64;
        let (f, x, y, z) = self.cell(self.frame_key(l), &l.position);
        let floor = Matrix3::identity() * (0.5 * cell).powi(2);
        let mut best: Option<(u32, u64)> = None;
        for dx in -k..=k {
            for dy in -k..=k {
                for dz in -k..=k {
                    for &other in self
                        .grid
                        .get(&(f, x + dx, y + dy, z + dz))
                        .into_iter()
                        .flatten()
                    {
                        let Some(o) = self.landmarks.get(&other).filter(|_| other != id) else {
                            continue;
                        };
                        let d = l.descriptor.hamming(&o.descriptor);
                        if d > self.config.fuse_max_hamming || best.is_some_and(|b| d >= b.0) {
                            continue;
                        }
                        let delta = o.position - l.position;
                        let gate = (l.covariance + o.covariance + floor)
                            .try_inverse()
                            .is_some_and(|inv| delta.dot(&(inv * delta)) <= FUSE_CHI2);
                        if gate {
                            best = Some((d, other));
                        }
                    }
                }
            }
        }
        best.is_some_and(|(_, other)| self.fuse(other.min(id), other.max(id)))
    }

    /// Moves `drop`'s observations into `keep` when together they still form one point
    /// seen at most once per keyframe.
    pub(crate) fn fuse(&mut self, keep: u64, drop: u64) -> bool {
        let (Some(a), Some(b)) = (self.landmarks.get(&keep), self.landmarks.get(&drop)) else {
            return false;
        };
        let frames: HashSet<(u32, u64)> = a
            .observations
            .iter()
            .map(|o| (o.trajectory, o.seq))
            .collect();
        if keep == drop
            || b.observations
                .iter()
                .any(|o| frames.contains(&(o.trajectory, o.seq)))
        {
            return false;
        }
        let mut refs = a.observations.clone();
        refs.extend(b.observations.iter().copied());
        let total = refs.len();
        let start = a.position;
        let dropped = b.observations.clone();
        let before = a.observations.len();
        if !self.refine_landmark(keep, refs, start) {
            return false;
        }
        let kept = self
            .landmarks
            .get(&keep)
            .map_or(0, |l| l.observations.len());
        if kept < before.max(total * 4 / 5) {
            return false;
        }
        self.grid_remove(drop);
        self.landmarks.remove(&drop);
        self.dirty.remove(&drop);
        self.repoint_tracks(&dropped, keep);
        true
    }

    fn repoint_tracks(&mut self, observations: &[ObservationRef], to: u64) {
        for o in observations {
            let Some(t) = self.trajectories.get_mut(o.trajectory as usize) else {
                continue;
            };
            let Some(track_id) = t.observation(o.seq, o.index).map(|x| x.track_id) else {
                continue;
            };
            if let Some(track) = t.track_mut(track_id) {
                track.landmark = Some(to);
            }
        }
    }

    /// Tries to merge an unmerged trajectory into the map; `None` when not attempted.
    fn try_merge(&mut self, t: u32) -> Option<Result<Merged, MergeRefusal>> {
        if self.trajectories[t as usize].map_from_odom.is_some() {
            return None;
        }
        let own: Vec<(u64, MergeLandmark)> = self
            .landmarks
            .values()
            .filter(|l| l.trajectory == t)
            .map(|l| (l.id, merge_landmark(l)))
            .collect();
        let last = self.merge_attempt_size.get(&t).copied().unwrap_or(0);
        let grown = own.len() as f64 >= last as f64 * self.config.merge_retry_growth;
        if own.len() < self.config.merge.min_inliers || !grown {
            return None;
        }
        self.merge_attempt_size.insert(t, own.len());
        let map: Vec<(u64, MergeLandmark)> = self
            .landmarks()
            .map(|l| (l.id, merge_landmark(l)))
            .collect();
        let new_set: Vec<MergeLandmark> = own.iter().map(|x| x.1).collect();
        let map_set: Vec<MergeLandmark> = map.iter().map(|x| x.1).collect();
        let result = merge::merge(&new_set, &map_set, &self.config.merge);
        match &result {
            Ok(m) => {
                let pairs: Vec<(u64, u64)> = m
                    .inliers
                    .iter()
                    .map(|&(i, j)| (map[j].0, own[i].0))
                    .collect();
                self.apply_merge(t, m.map_from_odom, &pairs);
                tracing::info!(robot = %self.trajectories[t as usize].robot, inliers = m.inliers.len(), "trajectory merged");
            }
            Err(e) => {
                tracing::debug!(robot = %self.trajectories[t as usize].robot, %e, "merge refused")
            }
        }
        Some(result)
    }

    /// Anchors trajectory `t`, moves its landmarks into the map and fuses the matched
    /// (map id, new id) pairs and any other coinciding points.
    pub(crate) fn apply_merge(
        &mut self,
        t: u32,
        map_from_odom: Isometry3<f64>,
        pairs: &[(u64, u64)],
    ) {
        self.trajectories[t as usize].anchor(map_from_odom);
        let r = map_from_odom.rotation.to_rotation_matrix();
        let moved: Vec<u64> = self
            .landmarks
            .values_mut()
            .filter(|l| l.trajectory == t)
            .map(|l| {
                l.position = map_from_odom * l.position;
                l.covariance = r.matrix() * l.covariance * r.matrix().transpose();
                l.id
            })
            .collect();
        self.dirty.extend(moved.iter().copied());
        self.corrected.insert(t);
        self.rebuild_grid();
        for &(keep, drop) in pairs {
            self.fuse(keep, drop);
        }
        for id in moved {
            self.try_fuse(id);
        }
    }

    /// Unit directions from the landmark to the cameras that observed it.
    fn viewing_directions(&self, l: &Landmark) -> Vec<Vector3<f64>> {
        l.observations
            .iter()
            .filter_map(|o| {
                let pose = self
                    .trajectories
                    .get(o.trajectory as usize)?
                    .frame_from_camera(o.seq)?;
                (pose.translation.vector - l.position.coords).try_normalize(1e-9)
            })
            .collect()
    }
}

/// The index of `key` among those seen so far, a new one when it is new.
fn dense_index<K: std::hash::Hash + Eq>(index: &mut HashMap<K, usize>, key: K) -> usize {
    let n = index.len();
    *index.entry(key).or_insert(n)
}

/// Largest angle between the directions a landmark was seen from (radians), measured
/// from the one farthest from their mean.
fn viewpoint_spread(dirs: &[Vector3<f64>]) -> f64 {
    let Some(mean) = dirs.iter().sum::<Vector3<f64>>().try_normalize(1e-9) else {
        return 0.0;
    };
    let far = dirs
        .iter()
        .min_by(|a, b| a.dot(&mean).total_cmp(&b.dot(&mean)));
    far.map_or(0.0, |f| {
        dirs.iter()
            .map(|d| f.dot(d).clamp(-1.0, 1.0).acos())
            .fold(0.0, f64::max)
    })
}

fn merge_landmark(l: &Landmark) -> MergeLandmark {
    MergeLandmark {
        position: l.position,
        descriptor: l.descriptor,
        variance_m2: l.covariance.trace().max(0.0),
    }
}
