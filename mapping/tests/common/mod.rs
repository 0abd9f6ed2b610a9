//! Shared set-up of the integration tests: a scene, flights over it, a truth lookup.
#![allow(clippy::unwrap_used, clippy::expect_used)]
#![allow(dead_code)]

use mapping::synthetic::{self, Flight, FlightConfig, Scene, SceneConfig};
use mapping::{Landmark, LandmarkMap, MapConfig};
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vision::Camera;

pub fn scene(seed: u64) -> Scene {
    Scene::generate(
        &SceneConfig::default(),
        &mut ChaCha8Rng::seed_from_u64(seed),
    )
}

pub fn flight(scene: &Scene, config: &FlightConfig, seed: u64) -> Flight {
    synthetic::fly(
        scene,
        &Camera::vi_sensor(),
        config,
        &mut ChaCha8Rng::seed_from_u64(seed),
    )
}

pub fn map() -> LandmarkMap {
    let mut config = MapConfig::default();
    config.triangulate.pixel_sigma_px = 0.5;
    LandmarkMap::new(Camera::vi_sensor(), config)
}

/// The scene landmark most of a map landmark's observations came from, and the share.
pub fn truth_of(l: &Landmark, flights: &[&Flight]) -> (Option<usize>, f64) {
    let mut counts = std::collections::HashMap::new();
    for o in &l.observations {
        let t = flights[o.trajectory as usize].truth[o.seq as usize][o.index as usize];
        *counts.entry(t).or_insert(0usize) += 1;
    }
    let (best, n) = counts
        .into_iter()
        .max_by_key(|(_, n)| *n)
        .unwrap_or((None, 0));
    (best, n as f64 / l.observations.len().max(1) as f64)
}

pub fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

pub fn position(scene: &Scene, i: usize) -> Point3<f64> {
    scene.landmarks[i].position
}
