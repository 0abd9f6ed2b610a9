//! Bundle adjustment from hard starts: ours against Ceres' own `bundle_adjuster`
//! (SPARSE_SCHUR, Levenberg-Marquardt, no robust loss) in the same run, on 1 and on 2
//! threads, on the identical problems: real BAL files perturbed by our seeded bounded
//! perturbation and written to disk for both.
//!
//! Per problem it prints both solvers' final cost after Ceres' budget of 100 iterations,
//! the time each takes to reach Ceres' single-thread final cost within 0.1 %, the time to
//! 0.33 px RMS (KITTI), and our time over Ceres'. Ceres' times are its own `total_time`
//! column (preprocessing included, file reading not); ours are [`bundle::Summary::seconds`]
//! of a solve that starts from the problem in memory. Each time is the minimum over
//! interleaved repeats, as the machine is shared.
//!
//! Ceres is found at `$CERES_BUNDLE_ADJUSTER`, else built into `$CARGO_TARGET_DIR` (see
//! [`bundle::ceres::find_or_build`]); without it the bench says so and prints ours only.
//! `BA_BENCH_KITTI_SEEDS` (default `1,2,3,4`) and `BA_BENCH_REPEATS` (default 2) trim it.

use std::path::{Path, PathBuf};

use bundle::bal::{self, BalProblem, BoundedPerturbation};
use bundle::ceres::{self, CeresRun};
use bundle::{SolverOptions, Summary, Termination};

const TARGET_RMS_PX: f64 = 0.33;
const CERES_ITERATIONS: usize = 100;
const COST_TOLERANCE: f64 = 1e-3;

/// KITTI 00: rotations up to 1°, camera centres and points up to 0.5 m.
const KITTI_BOUNDS: (f64, f64, f64) = (1.0, 0.5, 0.5);
/// Balbianello's reconstruction is about 2 units deep: 0.1 units moves a point by as
/// many pixels as 0.5 m does at KITTI's depths (seeds 1-3 start at 17 to 21 px).
const BALBIANELLO_BOUNDS: (f64, f64, f64) = (1.0, 0.1, 0.1);

struct Case {
    name: String,
    problem: BalProblem,
    path: PathBuf,
    /// Whether 0.33 px is a meaningful target (KITTI's converged RMS is 0.324 px).
    pixel_target: bool,
}

fn main() {
    let data = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/ba"));
    let out_dir =
        PathBuf::from(std::env::var("CARGO_TARGET_DIR").unwrap_or_else(|_| "/tmp".into()));
    let repeats = env_list("BA_BENCH_REPEATS", &[2])[0].max(1) as usize;
    let kitti_seeds = env_list("BA_BENCH_KITTI_SEEDS", &[1, 2, 3, 4]);
    let kitti = bal::read(&data.join("kitti00_left_bal.txt")).expect("KITTI BAL file");
    let balbianello = bal::read(&data.join("balbianello_bal.txt")).expect("Balbianello BAL file");
    let mut cases = vec![write_case(
        "kitti00 as given",
        kitti.clone(),
        None,
        &out_dir,
        true,
    )];
    for &seed in &kitti_seeds {
        cases.push(write_case(
            &format!("kitti00 seed {seed}"),
            kitti.clone(),
            Some(bounded(KITTI_BOUNDS, seed)),
            &out_dir,
            true,
        ));
    }
    for seed in 1..=3 {
        cases.push(write_case(
            &format!("balbianello seed {seed}"),
            balbianello.clone(),
            Some(bounded(BALBIANELLO_BOUNDS, seed)),
            &out_dir,
            false,
        ));
    }
    let peer = match ceres::find_or_build() {
        Ok(binary) => Some(binary),
        Err(e) => {
            println!("ceres: {e}; ours only");
            None
        }
    };
    let mut rows = Vec::new();
    for case in &cases {
        // Ceres' single-thread final cost is the target of both thread counts.
        let reference = peer.as_deref().and_then(|b| {
            ceres::run(b, &case.path, 1, CERES_ITERATIONS)
                .map_err(|e| println!("{}: ceres: {e}", case.name))
                .ok()
        });
        for threads in [1, 2] {
            rows.push(bench_case(
                case,
                threads,
                peer.as_deref(),
                reference.as_ref(),
                repeats,
            ));
        }
    }
    print_table(&rows);
}

fn env_list(name: &str, default: &[u64]) -> Vec<u64> {
    std::env::var(name)
        .ok()
        .map(|v| v.split(',').filter_map(|s| s.trim().parse().ok()).collect())
        .filter(|v: &Vec<u64>| !v.is_empty())
        .unwrap_or_else(|| default.to_vec())
}

fn bounded(
    (rotation_deg, translation_m, point_m): (f64, f64, f64),
    seed: u64,
) -> BoundedPerturbation {
    BoundedPerturbation {
        max_rotation_deg: rotation_deg,
        max_translation_m: translation_m,
        max_point_m: point_m,
        seed,
    }
}

/// Perturbs (if asked), writes the BAL file both solvers read and reads it back, so
/// ours starts from exactly the numbers Ceres parses.
fn write_case(
    name: &str,
    mut problem: BalProblem,
    perturbation: Option<BoundedPerturbation>,
    out_dir: &Path,
    pixel_target: bool,
) -> Case {
    if let Some(p) = &perturbation {
        problem.perturb_bounded(p);
    }
    let path = out_dir.join(format!("ba-bench-{}.bal", name.replace(' ', "-")));
    problem.write(&path).expect("write the BAL file");
    let problem = bal::read(&path).expect("read back the BAL file");
    Case {
        name: name.to_string(),
        problem,
        path,
        pixel_target,
    }
}

/// One problem on `threads` threads: both solvers' full runs and their times to the
/// targets.
struct Row {
    name: String,
    threads: usize,
    initial_rms_px: f64,
    ceres: Option<CeresRun>,
    ours: Summary,
    target_cost: f64,
    ceres_to_cost_s: Option<f64>,
    ours_to_cost: Option<(f64, usize)>,
    ceres_to_px_s: Option<f64>,
    ours_to_px: Option<(f64, usize)>,
    pixel_target: bool,
}

fn bench_case(
    case: &Case,
    threads: usize,
    ceres_binary: Option<&Path>,
    reference: Option<&CeresRun>,
    repeats: usize,
) -> Row {
    let n_obs = case.problem.observations.len();
    let px_cost = 0.5 * TARGET_RMS_PX * TARGET_RMS_PX * n_obs as f64;
    let full = solve_ours(&case.problem, threads, None, None);
    let mut ceres_runs = Vec::new();
    let mut ours_to_cost: Option<(f64, usize)> = None;
    let mut ours_to_px: Option<(f64, usize)> = None;
    let target_cost = reference.map_or(full.final_cost, |r| r.final_cost) * (1.0 + COST_TOLERANCE);
    if threads == 1
        && let Some(r) = reference
    {
        ceres_runs.push(r.clone());
    }
    for _ in 0..repeats {
        if let Some(b) = ceres_binary
            && ceres_runs.len() < repeats
            && let Ok(r) = ceres::run(b, &case.path, threads, CERES_ITERATIONS)
        {
            ceres_runs.push(r);
        }
        let s = solve_ours(&case.problem, threads, Some(target_cost), None);
        if s.termination == Termination::TargetCost {
            ours_to_cost = Some(faster(ours_to_cost, (s.seconds, s.iterations)));
        }
        if case.pixel_target {
            let s = solve_ours(&case.problem, threads, None, Some(TARGET_RMS_PX));
            if s.termination == Termination::TargetRms {
                ours_to_px = Some(faster(ours_to_px, (s.seconds, s.iterations)));
            }
        }
    }
    let min_time = |target: f64| {
        ceres_runs
            .iter()
            .filter_map(|r| r.first_at_most(target).map(|(_, s)| s))
            .reduce(f64::min)
    };
    let ceres_to_cost_s = min_time(target_cost);
    let ceres_to_px_s = if case.pixel_target {
        min_time(px_cost)
    } else {
        None
    };
    let ceres = ceres_runs
        .into_iter()
        .min_by(|a, b| a.seconds().total_cmp(&b.seconds()));
    let row = Row {
        name: case.name.clone(),
        threads,
        initial_rms_px: full.initial_rms_px,
        ceres,
        ours: full,
        target_cost,
        ceres_to_cost_s,
        ours_to_cost,
        ceres_to_px_s,
        ours_to_px,
        pixel_target: case.pixel_target,
    };
    print_row(&row, n_obs);
    row
}

fn faster(best: Option<(f64, usize)>, new: (f64, usize)) -> (f64, usize) {
    match best {
        Some(b) if b.0 <= new.0 => b,
        _ => new,
    }
}

fn solve_ours(
    problem: &BalProblem,
    threads: usize,
    stop_at_cost: Option<f64>,
    stop_at_rms_px: Option<f64>,
) -> Summary {
    let mut p = problem.to_problem().expect("valid problem");
    // Ceres' example: 100 iterations, function and gradient tolerances 1e-16.
    let options = SolverOptions {
        max_iterations: CERES_ITERATIONS,
        function_tolerance: 1e-16,
        gradient_tolerance: 1e-16,
        stop_at_cost,
        stop_at_rms_px,
        threads,
        ..SolverOptions::default()
    };
    p.solve(&options)
}

fn rms(cost: f64, n_obs: usize) -> f64 {
    (2.0 * cost / n_obs as f64).sqrt()
}

fn print_row(row: &Row, n_obs: usize) {
    let o = &row.ours;
    let mut line = format!(
        "{} ({} thread{}): start {:.2} px; ours {:.4} ({:.4} px) in {} iterations, {:.3} s",
        row.name,
        row.threads,
        if row.threads == 1 { "" } else { "s" },
        row.initial_rms_px,
        o.final_cost,
        o.final_rms_px,
        o.iterations,
        o.seconds
    );
    if let Some(c) = &row.ceres {
        line += &format!(
            "; ceres {:.4} ({:.4} px) in {} iterations, {:.3} s",
            c.final_cost,
            rms(c.final_cost, n_obs),
            c.iteration_count(),
            c.seconds()
        );
    }
    println!("{line}");
    let ratio = |ours: Option<(f64, usize)>, ceres: Option<f64>| match (ours, ceres) {
        (Some((o, k)), Some(c)) => format!(
            "ours {o:.3} s ({k} it), ceres {c:.3} s, ours/ceres {:.2}",
            o / c
        ),
        (Some((o, k)), None) => format!("ours {o:.3} s ({k} it), ceres not reached"),
        (None, Some(c)) => format!("ours not reached, ceres {c:.3} s"),
        (None, None) => "neither reached".to_string(),
    };
    println!(
        "  to cost {:.4} (ceres' 1-thread final + 0.1 %): {}",
        row.target_cost,
        ratio(row.ours_to_cost, row.ceres_to_cost_s)
    );
    if row.pixel_target {
        println!(
            "  to {TARGET_RMS_PX} px: {}",
            ratio(row.ours_to_px, row.ceres_to_px_s)
        );
    }
}

fn print_table(rows: &[Row]) {
    let s = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
    let r = |o: Option<(f64, usize)>, c: Option<f64>| match (o, c) {
        (Some((o, _)), Some(c)) => format!("{:.2}", o / c),
        _ => "-".to_string(),
    };
    println!();
    println!(
        "| problem | threads | start px | ceres final cost | ceres it | ceres s | ours final cost | ours it | ours s | to cost: ceres s | ours s | ratio | to 0.33 px: ceres s | ours s | ratio |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for row in rows {
        let (cc, ci, cs) =
            row.ceres
                .as_ref()
                .map_or(("-".to_string(), "-".to_string(), "-".to_string()), |c| {
                    (
                        format!("{:.4}", c.final_cost),
                        c.iteration_count().to_string(),
                        format!("{:.3}", c.seconds()),
                    )
                });
        let (px_c, px_o, px_r) = if row.pixel_target {
            (
                s(row.ceres_to_px_s),
                s(row.ours_to_px.map(|x| x.0)),
                r(row.ours_to_px, row.ceres_to_px_s),
            )
        } else {
            ("n/a".into(), "n/a".into(), "n/a".into())
        };
        println!(
            "| {} | {} | {:.2} | {cc} | {ci} | {cs} | {:.4} | {} | {:.3} | {} | {} | {} | {px_c} | {px_o} | {px_r} |",
            row.name,
            row.threads,
            row.initial_rms_px,
            row.ours.final_cost,
            row.ours.iterations,
            row.ours.seconds,
            s(row.ceres_to_cost_s),
            s(row.ours_to_cost.map(|x| x.0)),
            r(row.ours_to_cost, row.ceres_to_cost_s),
        );
    }
}
