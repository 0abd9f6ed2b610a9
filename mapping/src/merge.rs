//! Merging a trajectory whose start relative to the map is unknown: appearance matching
//! of landmark descriptors (Hamming distance with a ratio test), then RANSAC over the
//! four degrees of freedom gravity leaves free (x, y, z, yaw) with a two-point minimal
//! solver, a least-squares refit on the inliers, and acceptance only with enough inliers
//! and a sufficient inlier ratio: a wrong merge corrupts the whole map, a missed one
//! only delays it.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use vision::Descriptor;

use vision::index::{DescriptorIndex, IndexParams, NearestTwo, brute_force_nearest_two};

/// Thresholds of [`merge`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MergeConfig {
    /// Largest Hamming distance of a match (random 256-bit descriptors sit near 128).
    pub max_hamming: u32,
    /// Best distance must be below this fraction of the second best.
    pub ratio: f64,
    /// Largest 3-D distance of an inlier after alignment.
    pub inlier_threshold_m: f64,
    pub min_inliers: usize,
    /// Inliers over matches needed to accept.
    pub min_inlier_ratio: f64,
    pub max_iterations: usize,
    pub confidence: f64,
    pub seed: u64,
}

impl Default for MergeConfig {
    fn default() -> Self {
        Self {
            max_hamming: 70,
            ratio: 0.8,
            inlier_threshold_m: 0.15,
            min_inliers: 20,
            min_inlier_ratio: 0.25,
            max_iterations: 5000,
            confidence: 0.9999,
            seed: 7,
        }
    }
}

/// An accepted merge.
#[derive(Debug, Clone, PartialEq)]
pub struct Merged {
    /// Pose of the merged trajectory's odometry frame in the map.
    pub map_from_odom: Isometry3<f64>,
    /// Descriptor matches that passed the ratio test.
    pub matches: usize,
    /// Inlier pairs (index in the new set, index in the map set), one per map landmark.
    pub inliers: Vec<(usize, usize)>,
    /// RMS 3-D residual of the inliers (m).
    pub rms_m: f64,
}

/// Why a merge was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum MergeRefusal {
    #[error("{matches} descriptor matches, at least {needed} needed")]
    TooFewMatches { matches: usize, needed: usize },
    #[error("{inliers} geometric inliers, at least {needed} needed")]
    TooFewInliers { inliers: usize, needed: usize },
    #[error("{inliers} inliers of {matches} matches is below the required ratio")]
    LowInlierRatio { inliers: usize, matches: usize },
}

/// A landmark as merging sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MergeLandmark {
    pub position: Point3<f64>,
    pub descriptor: Descriptor,
    /// Trace of the position covariance (m²): weights the least-squares refit.
    pub variance_m2: f64,
}

/// Matches landmarks of a new trajectory (`new`, positions in its odometry frame) to the
/// map's and estimates the gravity-aligned transform between them.
pub fn merge(
    new: &[MergeLandmark],
    map: &[MergeLandmark],
    config: &MergeConfig,
) -> Result<Merged, MergeRefusal> {
    let query: Vec<Descriptor> = new.iter().map(|l| l.descriptor).collect();
    let reference: Vec<Descriptor> = map.iter().map(|l| l.descriptor).collect();
    let matches = match_descriptors(&query, &reference, config);
    let pairs: Vec<Pair> = matches
        .iter()
        .map(|&(i, j)| Pair {
            odom: new[i].position,
            map: map[j].position,
            weight: 1.0 / (new[i].variance_m2 + map[j].variance_m2 + WEIGHT_FLOOR_M2),
        })
        .collect();
    let (transform, inlier_idx, rms_m) = verify(&pairs, config)?;
    let mut inliers: Vec<(usize, usize)> = inlier_idx.iter().map(|&k| matches[k]).collect();
    inliers.sort_by_key(|&(i, j)| (j, query[i].hamming(&reference[j])));
    inliers.dedup_by_key(|p| p.1);
    Ok(Merged {
        map_from_odom: transform,
        matches: matches.len(),
        inliers,
        rms_m,
    })
}

/// Variance added to every pair's before weighting, so that no pair dominates.
const WEIGHT_FLOOR_M2: f64 = 1e-4;

/// A correspondence: the same point in the odometry frame and in the map, with the
/// least-squares weight it gets in the refit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    pub odom: Point3<f64>,
    pub map: Point3<f64>,
    pub weight: f64,
}

impl Pair {
    /// An unweighted correspondence.
    pub fn new(odom: Point3<f64>, map: Point3<f64>) -> Self {
        Self {
            odom,
            map,
            weight: 1.0,
        }
    }

    fn residual(&self, model: &Isometry3<f64>) -> f64 {
        (self.map - model * self.odom).norm_squared()
    }
}

/// Nearest and second-nearest by Hamming distance with the ratio test; brute force on
/// small maps, `vision`'s multi-index hash from `INDEX_FROM` landmarks on. The search
/// reaches `max_hamming / ratio`, so a second neighbour that would fail the ratio test
/// is found even beyond `max_hamming`.
pub fn match_descriptors(
    query: &[Descriptor],
    reference: &[Descriptor],
    config: &MergeConfig,
) -> Vec<(usize, usize)> {
    let radius = (f64::from(config.max_hamming) / config.ratio).ceil() as u32;
    let accept = |n: NearestTwo| {
        let best = n.best.filter(|b| b.distance <= config.max_hamming)?;
        let unique = n
            .second
            .is_none_or(|s| f64::from(best.distance) < config.ratio * f64::from(s.distance));
        unique.then_some(best.index)
    };
    if reference.len() < INDEX_FROM {
        return query
            .iter()
            .enumerate()
            .filter_map(|(i, q)| Some((i, accept(brute_force_nearest_two(reference, q, radius))?)))
            .collect();
    }
    let index = DescriptorIndex::new(reference.to_vec(), IndexParams::default());
    query
        .iter()
        .enumerate()
        .filter_map(|(i, q)| Some((i, accept(index.nearest_two(q, radius))?)))
        .collect()
}

/// Map size from which matching goes through the index.
const INDEX_FROM: usize = 2000;

/// RANSAC plus refit on (odom point, map point) pairs; returns the transform, the inlier
/// indices into `pairs` and their RMS residual.
pub fn verify(
    pairs: &[Pair],
    config: &MergeConfig,
) -> Result<(Isometry3<f64>, Vec<usize>, f64), MergeRefusal> {
    let needed = config.min_inliers.max(2);
    if pairs.len() < needed {
        return Err(MergeRefusal::TooFewMatches {
            matches: pairs.len(),
            needed,
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut best: Vec<usize> = Vec::new();
    let mut iterations = config.max_iterations;
    let mut k = 0;
    while k < iterations {
        k += 1;
        let (a, b) = (
            rng.random_range(0..pairs.len()),
            rng.random_range(0..pairs.len()),
        );
        let Some(model) = (a != b)
            .then(|| two_point(&pairs[a], &pairs[b], config))
            .flatten()
        else {
            continue;
        };
        let inliers = inliers_of(&model, pairs, config.inlier_threshold_m);
        if inliers.len() > best.len() {
            best = inliers;
            iterations = iterations.min(needed_iterations(best.len(), pairs.len(), config));
        }
    }
    let (model, inliers) = refit(pairs, best, config);
    accept(pairs, model, inliers, config)
}

fn accept(
    pairs: &[Pair],
    model: Isometry3<f64>,
    inliers: Vec<usize>,
    config: &MergeConfig,
) -> Result<(Isometry3<f64>, Vec<usize>, f64), MergeRefusal> {
    if inliers.len() < config.min_inliers {
        return Err(MergeRefusal::TooFewInliers {
            inliers: inliers.len(),
            needed: config.min_inliers,
        });
    }
    if (inliers.len() as f64) < config.min_inlier_ratio * pairs.len() as f64 {
        return Err(MergeRefusal::LowInlierRatio {
            inliers: inliers.len(),
            matches: pairs.len(),
        });
    }
    let sq: f64 = inliers.iter().map(|&i| pairs[i].residual(&model)).sum();
    let rms = (sq / inliers.len() as f64).sqrt();
    Ok((model, inliers, rms))
}

fn needed_iterations(inliers: usize, total: usize, config: &MergeConfig) -> usize {
    let w = inliers as f64 / total as f64;
    let p_fail = 1.0 - w * w;
    if p_fail <= 1e-12 {
        return 1;
    }
    let n = (1.0 - config.confidence).ln() / p_fail.ln();
    (n.ceil() as usize).clamp(1, config.max_iterations)
}

/// Yaw and translation from two correspondences; `None` when the pair cannot fix yaw
/// or disagrees in distance (a quick test that saves scoring hopeless samples).
fn two_point(a: &Pair, b: &Pair, config: &MergeConfig) -> Option<Isometry3<f64>> {
    let dp = b.odom - a.odom;
    let dq = b.map - a.map;
    let (hp, hq) = (dp.xy().norm(), dq.xy().norm());
    let tol = 2.0 * config.inlier_threshold_m;
    if hp < 0.3 || (hp - hq).abs() > tol || (dp.z - dq.z).abs() > tol {
        return None;
    }
    let yaw = dq.y.atan2(dq.x) - dp.y.atan2(dp.x);
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
    let t = 0.5
        * ((a.map.coords - rotation * a.odom.coords) + (b.map.coords - rotation * b.odom.coords));
    Some(Isometry3::from_parts(Translation3::from(t), rotation))
}

fn inliers_of(model: &Isometry3<f64>, pairs: &[Pair], threshold: f64) -> Vec<usize> {
    let t2 = threshold * threshold;
    (0..pairs.len())
        .filter(|&i| pairs[i].residual(model) <= t2)
        .collect()
}

/// Alternates a least-squares fit on the inliers with re-selection until the set settles.
fn refit(
    pairs: &[Pair],
    mut inliers: Vec<usize>,
    config: &MergeConfig,
) -> (Isometry3<f64>, Vec<usize>) {
    let mut model = Isometry3::identity();
    for _ in 0..10 {
        let Some(fit) = fit_yaw_translation(pairs, &inliers) else {
            break;
        };
        model = fit;
        let next = inliers_of(&model, pairs, config.inlier_threshold_m);
        if next == inliers {
            break;
        }
        inliers = next;
    }
    (model, inliers)
}

/// Closed-form weighted least squares of yaw and translation over the selected pairs.
pub fn fit_yaw_translation(pairs: &[Pair], selected: &[usize]) -> Option<Isometry3<f64>> {
    if selected.len() < 2 {
        return None;
    }
    let w: f64 = selected.iter().map(|&i| pairs[i].weight).sum();
    let mean = |f: &dyn Fn(&Pair) -> Vector3<f64>| {
        selected
            .iter()
            .map(|&i| f(&pairs[i]) * pairs[i].weight)
            .sum::<Vector3<f64>>()
            / w
    };
    let cp = mean(&|p| p.odom.coords);
    let cq = mean(&|p| p.map.coords);
    let (mut s, mut c) = (0.0, 0.0);
    for &i in selected {
        let p = pairs[i].odom.coords - cp;
        let q = pairs[i].map.coords - cq;
        s += pairs[i].weight * (p.x * q.y - p.y * q.x);
        c += pairs[i].weight * (p.x * q.x + p.y * q.y);
    }
    if s.hypot(c) < 1e-12 || !w.is_finite() {
        return None;
    }
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), s.atan2(c));
    let t = cq - rotation * cp;
    Some(Isometry3::from_parts(Translation3::from(t), rotation))
}
