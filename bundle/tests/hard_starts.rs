//! Hard starts on real problems: KITTI 00 and Balbianello perturbed by our seeded bounded
//! perturbation (initial RMS 17 to 21 px), each solved to the final cost Ceres reaches
//! from the identical file, within 0.1 %, inside Ceres' own budget of 100 iterations.
//!
//! The reference costs were recorded from real Ceres 2.1 runs (Debian `libceres-dev`,
//! its `bundle_adjuster` example built by `bundle/peers/build-ceres-bundle-adjuster.sh`):
//!
//! ```text
//! cargo run -p bundle --release --example bal_perturb -- \
//!     ../shared/data/ba/kitti00_left_bal.txt /tmp/kitti-seed2.bal \
//!     --seed 2 --max-rotation-deg 1 --max-translation-m 0.5 --max-point-m 0.5
//! ceres_bundle_adjuster --input=/tmp/kitti-seed2.bal --num_threads=1 \
//!     --linear_solver=sparse_schur --trust_region_strategy=levenberg_marquardt \
//!     --num_iterations=100
//! ```
//!
//! (Balbianello: `balbianello_bal.txt`, `--max-translation-m 0.1 --max-point-m 0.1`),
//! taking the `Final` line of Ceres' summary (`0.5 Σ |r|²`, the cost we report too).
//! `cargo bench -p bundle --bench kitti` reruns Ceres on the same files and times both.

use std::path::PathBuf;

use bundle::bal::{self, BalProblem, BoundedPerturbation};
use bundle::{SolverOptions, Termination};

/// A perturbed problem and the cost Ceres reached from it in 100 iterations.
struct HardStart {
    file: &'static str,
    max_rotation_deg: f64,
    max_translation_m: f64,
    max_point_m: f64,
    seed: u64,
    ceres_final_cost: f64,
}

const KITTI: &str = "kitti00_left_bal.txt";
const BALBIANELLO: &str = "balbianello_bal.txt";

/// Ceres' `Final` costs (Ceres 2.1, 1 thread, SPARSE_SCHUR, LM, 100 iterations; the
/// KITTI runs end at the iteration limit, the Balbianello ones at Ceres' parameter
/// tolerance). KITTI seed 1 is left out: Ceres ends it at 5113.486 (0.339 px), a start
/// it does not converge from (ours reaches 4661).
const CASES: [HardStart; 6] = [
    kitti(2, 4664.117),
    kitti(3, 4670.072),
    kitti(4, 4669.032),
    balbianello(1, 125.1696),
    balbianello(2, 125.1696),
    balbianello(3, 125.1696),
];

const fn kitti(seed: u64, ceres_final_cost: f64) -> HardStart {
    HardStart {
        file: KITTI,
        max_rotation_deg: 1.0,
        max_translation_m: 0.5,
        max_point_m: 0.5,
        seed,
        ceres_final_cost,
    }
}

const fn balbianello(seed: u64, ceres_final_cost: f64) -> HardStart {
    HardStart {
        file: BALBIANELLO,
        max_rotation_deg: 1.0,
        max_translation_m: 0.1,
        max_point_m: 0.1,
        seed,
        ceres_final_cost,
    }
}

fn data(file: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/ba")).join(file)
}

impl HardStart {
    /// The problem exactly as Ceres read it: perturbed, written as BAL text, parsed.
    fn problem(&self) -> BalProblem {
        let mut bal = bal::read(&data(self.file)).expect("shared BAL data present");
        bal.perturb_bounded(&self.perturbation());
        bal::parse(&bal.to_text()).expect("our own BAL text parses")
    }

    fn perturbation(&self) -> BoundedPerturbation {
        BoundedPerturbation {
            max_rotation_deg: self.max_rotation_deg,
            max_translation_m: self.max_translation_m,
            max_point_m: self.max_point_m,
            seed: self.seed,
        }
    }
}

/// Ceres' example settings: 100 iterations, function and gradient tolerances 1e-16.
fn ceres_like(threads: usize, stop_at_cost: f64) -> SolverOptions {
    SolverOptions {
        max_iterations: 100,
        function_tolerance: 1e-16,
        gradient_tolerance: 1e-16,
        stop_at_cost: Some(stop_at_cost),
        threads,
        ..SolverOptions::default()
    }
}

fn reaches_ceres(case: &HardStart, threads: usize) {
    let bal = case.problem();
    let mut problem = bal.to_problem().expect("valid");
    let target = case.ceres_final_cost * 1.001;
    let summary = problem.solve(&ceres_like(threads, target));
    let name = format!("{} seed {} ({threads} threads)", case.file, case.seed);
    eprintln!("{name}: {summary:?}");
    assert!(
        (10.0..=30.0).contains(&summary.initial_rms_px),
        "{name}: not a hard start: {summary:?}"
    );
    assert_eq!(summary.termination, Termination::TargetCost, "{name}");
    assert!(summary.final_cost <= target, "{name}: {summary:?}");
    // The reported cost is Ceres' definition, recomputed from the solved problem.
    let rms_px = problem.rms_px();
    let cost = 0.5 * rms_px * rms_px * problem.num_observations() as f64;
    assert!((cost - summary.final_cost).abs() <= 1e-9 * cost, "{name}");
    if case.file == KITTI {
        assert!(summary.final_rms_px < 0.33, "{name}: {summary:?}");
    }
}

#[test]
fn hard_starts_reach_ceres_final_cost() {
    for case in &CASES {
        reaches_ceres(case, 1);
    }
}

#[test]
fn hard_starts_reach_ceres_final_cost_on_two_threads() {
    for case in CASES.iter().filter(|c| c.file == KITTI) {
        reaches_ceres(case, 2);
    }
}

#[test]
fn the_perturbation_stays_within_its_bounds() {
    let case = &CASES[0];
    let original = bal::read(&data(case.file)).expect("shared BAL data present");
    let perturbed = case.problem();
    let mut largest = (0.0_f64, 0.0_f64, 0.0_f64);
    for ((before, _), (after, _)) in original.cameras.iter().zip(&perturbed.cameras) {
        let turn_deg = (after.rotation * before.rotation.inverse())
            .angle()
            .to_degrees();
        let centre = |p: &nalgebra::Isometry3<f64>| p.inverse().translation.vector;
        largest.0 = largest.0.max(turn_deg);
        largest.1 = largest.1.max((centre(after) - centre(before)).norm());
    }
    for (before, after) in original.points.iter().zip(&perturbed.points) {
        largest.2 = largest.2.max((after - before).norm());
    }
    // Within the bounds (plus the text round trip), and using most of them.
    assert!(largest.0 <= case.max_rotation_deg + 1e-9 && largest.0 > 0.9 * case.max_rotation_deg);
    assert!(largest.1 <= case.max_translation_m + 1e-9 && largest.1 > 0.9 * case.max_translation_m);
    assert!(largest.2 <= case.max_point_m + 1e-9 && largest.2 > 0.9 * case.max_point_m);
    // Seeded: the same seed gives the same problem, another seed another.
    assert_eq!(case.problem(), perturbed);
    let other = HardStart {
        seed: 99,
        ..kitti(0, 0.0)
    }
    .problem();
    assert_ne!(other.points, perturbed.points);
}
