//! Landmark pruning for the served map: the walker localizes best against landmarks
//! seen often, from many places and angles, and well located; and it can localize from
//! anywhere the drone flew only if every keyframe keeps enough of its landmarks. A greedy
//! pass in score order first secures that coverage, then fills the budget.

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// What the pruned map must keep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PruneConfig {
    /// Landmarks every keyframe keeps (all of its own when it has fewer).
    pub min_per_keyframe: usize,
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
            min_per_keyframe: 25,
            max_landmarks: None,
            full_spread_deg: 30.0,
            sigma_ref_m: 0.05,
        }
    }
}

/// A landmark as pruning sees it: its score and the keyframes (dense indices) seeing it.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub score: f64,
    pub keyframes: Vec<usize>,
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

/// Indices of the candidates to keep, in descending score.
///
/// Pass one visits candidates best first and keeps one whenever a keyframe that sees it
/// is still short of `min_per_keyframe`; every keyframe therefore ends with at least
/// min(K, its landmarks), and with its best-scored ones. Pass two adds the best of the
/// rest until `max_landmarks`.
pub fn select(candidates: &[Candidate], keyframe_count: usize, config: &PruneConfig) -> Vec<usize> {
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&a, &b| candidates[b].score.total_cmp(&candidates[a].score));
    let mut kept_per_keyframe = vec![0usize; keyframe_count];
    let mut keep = vec![false; candidates.len()];
    for &i in &order {
        let needed = candidates[i].keyframes.iter().any(|&k| {
            kept_per_keyframe
                .get(k)
                .is_some_and(|&n| n < config.min_per_keyframe)
        });
        if needed {
            keep[i] = true;
            for &k in &candidates[i].keyframes {
                if let Some(n) = kept_per_keyframe.get_mut(k) {
                    *n += 1;
                }
            }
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
