//! Real data nobody here made: KITTI sequence 00 (left camera) as a BAL problem.

use std::path::PathBuf;

use bundle::bal::{self, Perturbation};
use bundle::{Problem, SolverOptions};

fn kitti_path() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/ba/kitti00_left_bal.txt"
    ))
}

fn options() -> SolverOptions {
    SolverOptions {
        max_iterations: 20,
        ..SolverOptions::default()
    }
}

#[test]
fn kitti_converges_below_a_third_of_a_pixel() {
    let bal = bal::read(&kitti_path()).expect("KITTI BAL file in shared data");
    assert_eq!(
        (bal.cameras.len(), bal.points.len(), bal.observations.len()),
        (135, 26_136, 88_781)
    );
    let mut problem = bal.to_problem().expect("valid");
    let summary = problem.solve(&options());
    eprintln!("kitti: {summary:?}");
    // The data's README states the initial RMS.
    assert!((summary.initial_rms_px - 1.30).abs() < 0.01);
    assert!(summary.final_rms_px <= 0.33, "{summary:?}");
    // The summary agrees with an independent evaluation of the optimized problem.
    assert!((problem.rms_px() - summary.final_rms_px).abs() < 1e-9);
}

#[test]
fn perturbed_kitti_converges_below_a_third_of_a_pixel() {
    let mut bal = bal::read(&kitti_path()).expect("KITTI BAL file in shared data");
    let original_rms = bal.to_problem().expect("valid").rms_px();
    bal.perturb(&kitti_perturbation());
    let mut problem: Problem<_> = bal.to_problem().expect("valid");
    let summary = problem.solve(&options());
    eprintln!("perturbed kitti: {summary:?}");
    assert!(
        summary.initial_rms_px > 2.0 * original_rms,
        "perturbation too weak: {summary:?}"
    );
    assert!(summary.final_rms_px <= 0.33, "{summary:?}");
}

/// Rotations 0.2 deg, camera centres 5 cm, points 5 cm (one sigma per axis).
pub fn kitti_perturbation() -> Perturbation {
    Perturbation {
        rotation_sigma_deg: 0.2,
        translation_sigma_m: 0.05,
        point_sigma_m: 0.05,
        seed: 7,
    }
}
