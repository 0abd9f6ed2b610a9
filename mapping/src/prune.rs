//! Landmark pruning for the served map: the walker localizes best against landmarks
//! seen often, from many places and angles, and well located; and it can localize from
//! anywhere the drone flew only if every keyframe keeps enough of its landmarks. A greedy
//! pass in score order first secures that coverage, then fills the budget.
//!
//! Keyframe coverage alone serves the drone's own viewpoints: the landmarks every
//! keyframe shares are the ones seen straight down, and the few the drone saw at a
//! grazing angle (a box's side, a deck seen from its edge) are dropped although they are
//! the ones a walker's forward-looking camera finds. Coverage is therefore also kept per
//! view cell: a map tile and the direction it was seen from (steep, or one of eight
//! azimuth sectors at a medium or low elevation). Measured on the scaffold (seed 1): at
//! 40 per keyframe alone, the walker's first 30 s on the deck found no correspondence in
//! a fifth of its frames.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// What the pruned map must keep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PruneConfig {
    /// Landmarks every keyframe keeps (all of its own when it has fewer).
    pub min_per_keyframe: usize,
    /// Landmarks every view cell keeps (all of its own when it has fewer).
    pub min_per_view: usize,
    /// Side of a view cell's map tile (metres).
    pub view_tile_m: f64,
    /// Total landmarks wanted; coverage wins when it needs more.
    pub max_landmarks: Option<usize>,
    /// Viewpoint spread at which a landmark's score stops growing (degrees).
    pub full_spread_deg: f64,
    /// Position standard deviation at which a landmark's score halves (metres).
    pub sigma_ref_m: f64,
}

impl Default for PruneConfig {
    fn default() -> Self {
        Self {
            min_per_keyframe: 15,
            min_per_view: 4,
            view_tile_m: 1.0,
            max_landmarks: None,
            full_spread_deg: 30.0,
            sigma_ref_m: 0.05,
        }
    }
}

/// A landmark as pruning sees it: its score, the keyframes seeing it and the view cells
/// it was seen in (dense indices of each).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Candidate {
    pub score: f64,
    pub keyframes: Vec<usize>,
    pub views: Vec<usize>,
}

/// A view cell: the map tile a landmark lies in and the direction it was seen from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ViewCell {
    pub tile: [i64; 2],
    /// 0: steeper than 60°; 1–8: azimuth sectors between 30° and 60°; 9–16: below 30°.
    pub sector: u8,
}

impl ViewCell {
    /// The cell of a landmark at `position` seen along `to_camera` (unit, landmark to
    /// camera, map frame: z up).
    pub fn of(position: &Vector3<f64>, to_camera: &Vector3<f64>, config: &PruneConfig) -> Self {
        let tile = [
            (position.x / config.view_tile_m).floor() as i64,
            (position.y / config.view_tile_m).floor() as i64,
        ];
        let elevation = to_camera.z.clamp(-1.0, 1.0).asin().to_degrees();
        let sector = if elevation >= 60.0 {
            0
        } else {
            let azimuth = to_camera.y.atan2(to_camera.x) + std::f64::consts::PI;
            let octant = ((azimuth / std::f64::consts::FRAC_PI_4) as u8).min(7);
            1 + octant + if elevation < 30.0 { 8 } else { 0 }
        };
        Self { tile, sector }
    }
}

/// Usefulness for localization: the number of keyframes that saw the landmark, up to
/// doubled by the spread of their viewing directions (a landmark seen from many angles
/// is found again from a new viewpoint), divided by its position uncertainty.
pub fn score(
    keyframes: usize,
    spread_rad: f64,
    covariance: &Matrix3<f64>,
    config: &PruneConfig,
) -> f64 {
    let spread = (spread_rad.to_degrees() / config.full_spread_deg).clamp(0.0, 1.0);
    let sigma = covariance.trace().max(0.0).sqrt();
    keyframes as f64 * (1.0 + spread) / (1.0 + sigma / config.sigma_ref_m)
}

/// Kept landmarks per coverage unit (keyframe or view cell) against a quota.
struct Coverage {
    kept: Vec<usize>,
    quota: usize,
}

impl Coverage {
    fn new(units: usize, quota: usize) -> Self {
        Self {
            kept: vec![0; units],
            quota,
        }
    }

    fn short(&self, units: &[usize]) -> bool {
        units
            .iter()
            .any(|&u| self.kept.get(u).is_some_and(|&n| n < self.quota))
    }

    fn add(&mut self, units: &[usize]) {
        for &u in units {
            if let Some(n) = self.kept.get_mut(u) {
                *n += 1;
            }
        }
    }
}

/// Indices of the candidates to keep, in descending score.
///
/// Pass one visits candidates best first and keeps one whenever a keyframe that sees it
/// is still short of `min_per_keyframe`, or a view cell it was seen in short of
/// `min_per_view`; every keyframe and view cell therefore ends with at least min(K, its
/// landmarks), and with its best-scored ones. Pass two adds the best of the rest until
/// `max_landmarks`.
pub fn select(
    candidates: &[Candidate],
    keyframe_count: usize,
    view_count: usize,
    config: &PruneConfig,
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&a, &b| candidates[b].score.total_cmp(&candidates[a].score));
    let mut keyframes = Coverage::new(keyframe_count, config.min_per_keyframe);
    let mut views = Coverage::new(view_count, config.min_per_view);
    let mut keep = vec![false; candidates.len()];
    for &i in &order {
        let c = &candidates[i];
        if keyframes.short(&c.keyframes) || views.short(&c.views) {
            keep[i] = true;
            keyframes.add(&c.keyframes);
            views.add(&c.views);
        }
    }
    let mut total = keep.iter().filter(|&&k| k).count();
    let budget = config.max_landmarks.unwrap_or(0);
    for &i in &order {
        if total >= budget {
            break;
        }
        if !keep[i] {
            keep[i] = true;
            total += 1;
        }
    }
    order.into_iter().filter(|&i| keep[i]).collect()
}
