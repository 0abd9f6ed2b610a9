//! Ceres' own `bundle_adjuster` example as the peer of this crate's benchmarks: found or
//! built from Debian's `ceres-solver-doc` sources, run on a BAL file, its per-iteration
//! log parsed, so ours and Ceres can be timed on the identical problem in one run.
//!
//! Ceres reports the cost as `0.5 Σ |r|²` (unit pixel sigma), the definition of
//! [`crate::Summary::final_cost`] for a BAL problem without a robust loss. Its example
//! normalizes the reconstruction first (median at the origin, a fixed spread), a
//! similarity that leaves every reprojection, and so the cost, unchanged.

use std::path::{Path, PathBuf};
use std::process::Command;

use thiserror::Error;

/// Why the peer could not be used.
#[derive(Debug, Error)]
pub enum CeresError {
    #[error(
        "Ceres' bundle_adjuster is not available (apt-get install -y libceres-dev ceres-solver-doc): {0}"
    )]
    Unavailable(String),
    #[error("cannot run {binary}: {source}")]
    Run {
        binary: PathBuf,
        source: std::io::Error,
    },
    #[error("bundle_adjuster failed ({status}): {stderr}")]
    Failed { status: String, stderr: String },
    #[error("bundle_adjuster printed no iterations")]
    NoIterations,
}

/// One line of Ceres' iteration log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CeresIteration {
    /// Cost of the iterate Ceres holds after this iteration (a rejected step keeps the
    /// previous one; the log itself prints the rejected candidate's cost).
    pub cost: f64,
    /// Seconds since the solve started, preprocessing included (Ceres' `total_time`).
    pub seconds: f64,
}

/// What one run of `bundle_adjuster` printed.
#[derive(Debug, Clone, PartialEq)]
pub struct CeresRun {
    /// Iteration 0 (the start) first.
    pub iterations: Vec<CeresIteration>,
    pub initial_cost: f64,
    pub final_cost: f64,
}

impl CeresRun {
    /// First iteration whose held cost is at most `cost`, with its time.
    pub fn first_at_most(&self, cost: f64) -> Option<(usize, f64)> {
        self.iterations
            .iter()
            .position(|i| i.cost <= cost)
            .map(|k| (k, self.iterations[k].seconds))
    }

    /// LM iterations run (the log's last iteration number).
    pub fn iteration_count(&self) -> usize {
        self.iterations.len().saturating_sub(1)
    }

    /// Seconds of the whole minimization (the last iteration's `total_time`).
    pub fn seconds(&self) -> f64 {
        self.iterations.last().map_or(0.0, |i| i.seconds)
    }
}

/// The `bundle_adjuster` binary: `$CERES_BUNDLE_ADJUSTER` if set, else
/// `ceres_bundle_adjuster` in `$CARGO_TARGET_DIR` (or the temp directory), built there
/// by `peers/build-ceres-bundle-adjuster.sh` (g++, about 10 s) when missing.
pub fn find_or_build() -> Result<PathBuf, CeresError> {
    if let Ok(path) = std::env::var("CERES_BUNDLE_ADJUSTER") {
        let path = PathBuf::from(path);
        return if path.is_file() {
            Ok(path)
        } else {
            Err(CeresError::Unavailable(format!(
                "$CERES_BUNDLE_ADJUSTER={} does not exist",
                path.display()
            )))
        };
    }
    let dir = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let path = dir.join("ceres_bundle_adjuster");
    if path.is_file() {
        return Ok(path);
    }
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/peers/build-ceres-bundle-adjuster.sh"
    );
    let output = Command::new("bash")
        .arg(script)
        .arg(&path)
        .output()
        .map_err(|e| CeresError::Unavailable(format!("cannot run {script}: {e}")))?;
    if output.status.success() && path.is_file() {
        Ok(path)
    } else {
        Err(CeresError::Unavailable(
            String::from_utf8_lossy(&output.stderr).trim().to_string(),
        ))
    }
}

/// Runs `bundle_adjuster` on `input` with SPARSE_SCHUR, Levenberg-Marquardt, no robust
/// loss and no perturbation of its own, for `iterations` iterations on `threads`
/// threads (the example sets its function and gradient tolerances to 1e-16, so it stops
/// at the iteration limit or Ceres' parameter tolerance, 1e-8).
pub fn run(
    binary: &Path,
    input: &Path,
    threads: usize,
    iterations: usize,
) -> Result<CeresRun, CeresError> {
    let output = Command::new(binary)
        .arg(format!("--input={}", input.display()))
        .arg(format!("--num_threads={threads}"))
        .arg(format!("--num_iterations={iterations}"))
        .args([
            "--linear_solver=sparse_schur",
            "--trust_region_strategy=levenberg_marquardt",
        ])
        .output()
        .map_err(|source| CeresError::Run {
            binary: binary.to_path_buf(),
            source,
        })?;
    if !output.status.success() {
        return Err(CeresError::Failed {
            status: output.status.to_string(),
            stderr: String::from_utf8_lossy(&output.stderr).trim().to_string(),
        });
    }
    parse_log(&String::from_utf8_lossy(&output.stdout))
}

/// Parses `bundle_adjuster`'s standard output: the iteration table and the
/// `Initial`/`Final` cost lines of its summary.
pub fn parse_log(text: &str) -> Result<CeresRun, CeresError> {
    let mut run = CeresRun {
        iterations: Vec::new(),
        initial_cost: f64::NAN,
        final_cost: f64::NAN,
    };
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() == 10 && f[0].parse::<usize>().is_ok() {
            let (Ok(cost), Ok(change), Ok(seconds)) = (
                f[1].parse::<f64>(),
                f[2].parse::<f64>(),
                f[9].parse::<f64>(),
            ) else {
                continue;
            };
            let cost = match run.iterations.last() {
                Some(previous) if change < 0.0 => previous.cost,
                _ => cost,
            };
            run.iterations.push(CeresIteration { cost, seconds });
        } else if f.len() == 2 && f[0] == "Initial" {
            run.initial_cost = f[1].parse().unwrap_or(f64::NAN);
        } else if f.len() == 2 && f[0] == "Final" {
            run.final_cost = f[1].parse().unwrap_or(f64::NAN);
        }
    }
    if run.iterations.is_empty() {
        return Err(CeresError::NoIterations);
    }
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Excerpt of a real `bundle_adjuster` log (Ceres 2.1, KITTI 00 perturbed).
    const LOG: &str = "\
iter      cost      cost_change  |gradient|   |step|    tr_ratio  tr_radius  ls_iter  iter_time  total_time
   0  1.363687e+07    0.00e+00    5.45e+07   0.00e+00   0.00e+00  1.00e+04        0    9.72e-02    3.07e-01
   1  5.248142e+04    1.36e+07    1.40e+06   1.44e+03   9.97e-01  3.00e+04        1    2.20e-01    5.27e-01
   2  1.906624e+04    3.34e+04    9.57e+06   1.84e+03   7.01e-01  3.21e+04        1    1.62e-01    6.90e-01
   3  5.918416e+03    1.31e+04    2.62e+06   1.51e+03   9.53e-01  9.62e+04        1    1.55e-01    8.44e-01
   4  6.847562e+03   -9.29e+02    2.62e+06   4.57e+03  -1.21e+00  4.81e+04        1    8.73e-02    9.32e-01
   5  5.668327e+03    2.50e+02    5.16e+06   3.54e+03   3.32e-01  4.63e+04        1    1.55e-01    1.09e+00

Cost:
Initial                          1.363687e+07
Final                            5.668327e+03
Change                           1.363120e+07
";

    #[test]
    fn a_rejected_step_keeps_the_previous_cost() {
        let run = parse_log(LOG).expect("parses");
        assert_eq!(run.iteration_count(), 5);
        assert_eq!(run.initial_cost, 1.363687e7);
        assert_eq!(run.final_cost, 5.668327e3);
        assert_eq!(run.iterations[4].cost, 5.918416e3);
        assert_eq!(run.iterations[5].cost, run.final_cost);
        assert_eq!(run.first_at_most(6000.0), Some((3, 0.844)));
        assert_eq!(run.first_at_most(5000.0), None);
        assert_eq!(run.seconds(), 1.09);
        assert!(matches!(
            parse_log("no table"),
            Err(CeresError::NoIterations)
        ));
    }
}
