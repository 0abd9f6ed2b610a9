//! KITTI 00 bundle adjustment: time to reach 0.33 px RMS on one core, ours against
//! Ceres' own `bundle_adjuster` (SPARSE_SCHUR, Levenberg-Marquardt, no robust loss,
//! one thread) in the same run, on the file as given and on a perturbed copy.
//!
//! Ceres is found at `$CERES_BUNDLE_ADJUSTER`, else `$CARGO_TARGET_DIR/ceres_bundle_adjuster`
//! (built by `peers/build-ceres-bundle-adjuster.sh` when missing). Each timing is the
//! minimum of a few interleaved runs, as the machine is shared.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use bundle::bal::{self, BalProblem, Perturbation};
use bundle::{SolverOptions, Summary};

const TARGET_RMS_PX: f64 = 0.33;
const REPEATS: usize = 3;

fn main() {
    let data = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/ba/kitti00_left_bal.txt"
    ));
    let original = bal::read(&data).expect("KITTI BAL file in shared data");
    let mut perturbed = original.clone();
    perturbed.perturb(&Perturbation {
        rotation_sigma_deg: 0.2,
        translation_sigma_m: 0.05,
        point_sigma_m: 0.05,
        seed: 7,
    });
    let out_dir =
        PathBuf::from(std::env::var("CARGO_TARGET_DIR").unwrap_or_else(|_| "/tmp".into()));
    let perturbed_path = out_dir.join("kitti00_left_perturbed.bal");
    perturbed
        .write(&perturbed_path)
        .expect("write perturbed copy");
    let ceres = ceres_binary(&out_dir);
    if ceres.is_none() {
        println!(
            "ceres: bundle_adjuster unavailable (apt-get install -y libceres-dev ceres-solver-doc); ours only"
        );
    }
    for (name, problem, path) in [
        ("kitti00", &original, data.as_path()),
        ("kitti00-perturbed", &perturbed, perturbed_path.as_path()),
    ] {
        bench_case(name, problem, path, ceres.as_deref());
    }
}

fn bench_case(name: &str, problem: &BalProblem, path: &Path, ceres: Option<&Path>) {
    let n_obs = problem.observations.len();
    let full = ours(problem, None);
    println!(
        "{name} ours full: rms {:.4} -> {:.4} px, {} iterations, {:.3} s ({:?})",
        full.initial_rms_px, full.final_rms_px, full.iterations, full.seconds, full.termination
    );
    let ceres_full = ceres.and_then(|c| run_ceres(c, path, 50));
    if let Some(run) = &ceres_full {
        println!(
            "{name} ceres full: rms {:.4} -> {:.4} px, {} iterations, {:.3} s",
            rms(run.initial_cost, n_obs),
            rms(run.final_cost, n_obs),
            run.iterations.len() - 1,
            run.iterations.last().map_or(0.0, |i| i.1)
        );
    }
    let ceres_iters = ceres_full.as_ref().and_then(|run| {
        run.iterations
            .iter()
            .position(|&(cost, _)| rms(cost, n_obs) <= TARGET_RMS_PX)
    });
    let (mut best_ours, mut best_ceres) = (f64::INFINITY, f64::INFINITY);
    let mut ours_iters = 0;
    for _ in 0..REPEATS {
        let s = ours(problem, Some(TARGET_RMS_PX));
        best_ours = best_ours.min(s.seconds);
        ours_iters = s.iterations;
        if let (Some(c), Some(k)) = (ceres, ceres_iters)
            && let Some(t) = run_ceres(c, path, k).and_then(|r| r.iterations.get(k).map(|i| i.1))
        {
            best_ceres = best_ceres.min(t);
        }
    }
    println!(
        "{name} time to {TARGET_RMS_PX} px: ours {best_ours:.3} s ({ours_iters} iterations, {:.0} residual evaluations/s)",
        n_obs as f64 * ours_iters as f64 / best_ours
    );
    match ceres_iters {
        Some(k) if best_ceres.is_finite() => println!(
            "{name} time to {TARGET_RMS_PX} px: ceres {best_ceres:.3} s ({k} iterations); ours / ceres = {:.2}",
            best_ours / best_ceres
        ),
        _ if ceres.is_some() => println!("{name}: ceres did not reach {TARGET_RMS_PX} px"),
        _ => {}
    }
}

fn ours(problem: &BalProblem, target: Option<f64>) -> Summary {
    let mut p = problem.to_problem().expect("valid problem");
    let start = Instant::now();
    let options = SolverOptions {
        max_iterations: 50,
        stop_at_rms_px: target,
        ..SolverOptions::default()
    };
    let mut s = p.solve(&options);
    s.seconds = start.elapsed().as_secs_f64();
    s
}

fn rms(cost: f64, n_obs: usize) -> f64 {
    (2.0 * cost / n_obs as f64).sqrt()
}

/// Ceres' per-iteration (cost, cumulative seconds) and its initial and final cost.
struct CeresRun {
    iterations: Vec<(f64, f64)>,
    initial_cost: f64,
    final_cost: f64,
}

fn run_ceres(binary: &Path, input: &Path, iterations: usize) -> Option<CeresRun> {
    let output = Command::new(binary)
        .arg(format!("--input={}", input.display()))
        .args([
            "--num_threads=1",
            "--linear_solver=sparse_schur",
            "--trust_region_strategy=levenberg_marquardt",
        ])
        .arg(format!("--num_iterations={iterations}"))
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&output.stdout);
    let mut run = CeresRun {
        iterations: Vec::new(),
        initial_cost: f64::NAN,
        final_cost: f64::NAN,
    };
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() == 10 && f[0].parse::<usize>().is_ok() {
            let (cost, total) = (f[1].parse().ok()?, f[9].parse().ok()?);
            // A rejected step reports the trial cost; the iterate keeps the previous one.
            let accepted = f[2].parse::<f64>().map_or(true, |change| change >= 0.0);
            let kept = if accepted || run.iterations.is_empty() {
                cost
            } else {
                run.iterations.last()?.0
            };
            run.iterations.push((kept, total));
        } else if f.len() == 2 && f[0] == "Initial" {
            run.initial_cost = f[1].parse().ok()?;
        } else if f.len() == 2 && f[0] == "Final" {
            run.final_cost = f[1].parse().ok()?;
        }
    }
    (!run.iterations.is_empty()).then_some(run)
}

fn ceres_binary(out_dir: &Path) -> Option<PathBuf> {
    if let Ok(p) = std::env::var("CERES_BUNDLE_ADJUSTER") {
        return Some(PathBuf::from(p));
    }
    let path = out_dir.join("ceres_bundle_adjuster");
    if !path.exists() {
        let script = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/peers/build-ceres-bundle-adjuster.sh"
        );
        let ok = Command::new("bash")
            .arg(script)
            .arg(&path)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            return None;
        }
    }
    Some(path)
}
