//! OMPL as a peer for benchmarks: the same planning problem, run through OMPL's RRT* and
//! Informed RRT* in the same process run as ours.
//!
//! The peer is a small C++ program of ours (sources in `navigation/peer/`, embedded here)
//! linked against the installed OMPL (Debian `libompl-dev`) and built with `g++` into a
//! build directory the caller picks. It plans with a C++ port of [`TraversabilityCost`]:
//! the same capsule validity check and the same edge cost, so both planners see the
//! identical problem: grid, footprint, start, goal, steer length (OMPL's `range`), goal bias
//! and objective. [`CostScorer`] prices paths with that port and needs no OMPL, which is how
//! a test checks that the two agree.
//!
//! Data path: [`PeerProblem::write`] → problem file → [`OmplPeer::run`] (one process per
//! planner and seed, since OMPL seeds all its generators from one process-wide seed) →
//! [`PlannerFigures`]; [`compare`] runs ours beside it on every seed and [`Comparison`]
//! summarises medians, spread and ratios.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use terrain::grid::{Grid, GridGeometry};
use thiserror::Error;

use crate::cost::{ParamsError, TraversabilityCost, TraversabilityParams};
use crate::rrt_star::{PlannerStatus, RrtStar, RrtStarConfig, Termination};

const TRAVERSABILITY_HPP: &str = include_str!("../peer/traversability.hpp");
const OMPL_PLANNER_CPP: &str = include_str!("../peer/ompl_planner.cpp");
const SCORE_PATHS_CPP: &str = include_str!("../peer/score_paths.cpp");

#[derive(Debug, Error)]
pub enum PeerError {
    #[error("OMPL is not installed (no `pkg-config ompl` and no /usr/include/ompl-*)")]
    OmplNotInstalled,
    #[error("no C++ compiler: {0}")]
    NoCompiler(std::io::Error),
    #[error("compiling {program} failed:\n{stderr}")]
    Compile { program: String, stderr: String },
    #[error("{program} failed: {stderr}")]
    Run { program: String, stderr: String },
    #[error("unexpected output from {program}: {detail}")]
    Output { program: String, detail: String },
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Params(#[from] ParamsError),
}

/// One planning query as both planners see it.
#[derive(Debug, Clone, Copy)]
pub struct PeerProblem<'a> {
    pub traversability: &'a Grid<f32>,
    pub params: TraversabilityParams,
    pub start: Point2<f64>,
    pub goal: Point2<f64>,
    /// Our `max_step_m`, OMPL's `range`.
    pub max_step_m: f64,
    pub goal_bias: f64,
}

impl PeerProblem<'_> {
    /// Writes the file `peer/traversability.hpp` reads: `key value` lines, `data`, then the
    /// cells as little-endian f32, row-major from the lowest row. Floats are written in
    /// Rust's shortest round-trip form, so the C++ side reads the same bits back.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let g = self.traversability.geometry();
        let p = &self.params;
        let mut header = String::new();
        for (key, value) in [
            ("origin_x_m", g.origin_m[0].to_string()),
            ("origin_y_m", g.origin_m[1].to_string()),
            ("resolution_m", g.resolution_m.to_string()),
            ("cols", g.cols.to_string()),
            ("rows", g.rows.to_string()),
            ("footprint_radius_m", p.footprint_radius_m.to_string()),
            (
                "unknown_traversability",
                p.unknown_traversability.to_string(),
            ),
            ("min_traversability", p.min_traversability.to_string()),
            ("length_weight", p.length_weight.to_string()),
            ("traversability_weight", p.traversability_weight.to_string()),
            ("start_x_m", self.start.x.to_string()),
            ("start_y_m", self.start.y.to_string()),
            ("goal_x_m", self.goal.x.to_string()),
            ("goal_y_m", self.goal.y.to_string()),
            ("max_step_m", self.max_step_m.to_string()),
            ("goal_bias", self.goal_bias.to_string()),
        ] {
            header.push_str(&format!("{key} {value}\n"));
        }
        header.push_str("data\n");
        let mut bytes = header.into_bytes();
        bytes.reserve(self.traversability.as_slice().len() * 4);
        for v in self.traversability.as_slice() {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let mut file = std::fs::File::create(path)?;
        file.write_all(&bytes)?;
        file.flush()
    }
}

/// Writes `sources` into `dir` and compiles them into `dir/program` unless an executable
/// built from the identical sources is already there.
fn build_program(
    dir: &Path,
    program: &str,
    main_source: (&str, &str),
    extra_flags: &[String],
) -> Result<PathBuf, PeerError> {
    std::fs::create_dir_all(dir)?;
    let exe = dir.join(program);
    let stamp = dir.join(format!("{program}.sources"));
    let fingerprint = format!(
        "{}\n{}\n{}",
        extra_flags.join(" "),
        TRAVERSABILITY_HPP,
        main_source.1
    );
    if exe.exists() && std::fs::read_to_string(&stamp).is_ok_and(|s| s == fingerprint) {
        return Ok(exe);
    }
    std::fs::write(dir.join("traversability.hpp"), TRAVERSABILITY_HPP)?;
    let source = dir.join(main_source.0);
    std::fs::write(&source, main_source.1)?;
    let compiler = std::env::var("CXX").unwrap_or_else(|_| "g++".to_owned());
    // No FMA contraction, so every product and sum rounds as in the Rust code.
    let output = Command::new(&compiler)
        .args(["-std=c++17", "-O2", "-ffp-contract=off", "-o"])
        .arg(&exe)
        .arg(&source)
        .args(extra_flags)
        .output()
        .map_err(PeerError::NoCompiler)?;
    if !output.status.success() {
        return Err(PeerError::Compile {
            program: program.to_owned(),
            stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
        });
    }
    std::fs::write(&stamp, fingerprint)?;
    Ok(exe)
}

/// Include flags of the installed OMPL, or `None` when it is not installed.
fn ompl_include_flags() -> Option<Vec<String>> {
    let from_pkg_config = Command::new("pkg-config")
        .args(["--cflags-only-I", "ompl"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| {
            String::from_utf8_lossy(&o.stdout)
                .split_whitespace()
                .map(str::to_owned)
                .collect::<Vec<_>>()
        })
        .filter(|flags| !flags.is_empty());
    from_pkg_config.or_else(|| {
        let dir = std::fs::read_dir("/usr/include")
            .ok()?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("ompl-"))
            })?;
        Some(vec![
            format!("-I{}", dir.display()),
            "-I/usr/include/eigen3".to_owned(),
        ])
    })
}

/// Which OMPL planner to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OmplPlanner {
    RrtStar,
    InformedRrtStar,
}

impl OmplPlanner {
    pub fn name(self) -> &'static str {
        match self {
            OmplPlanner::RrtStar => "OMPL RRT*",
            OmplPlanner::InformedRrtStar => "OMPL InformedRRT*",
        }
    }

    fn flag(self) -> &'static str {
        match self {
            OmplPlanner::RrtStar => "rrtstar",
            OmplPlanner::InformedRrtStar => "informed",
        }
    }
}

/// What one planner did on one seed: a run to its first solution and a run for the budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerFigures {
    /// Wall time to the first exact solution, `None` when the cap ran out first.
    pub first_solution_s: Option<f64>,
    pub first_solution_cost: Option<f64>,
    pub first_solution_iterations: u64,
    /// Best solution cost when the budget ran out, `None` without a solution.
    pub budget_cost: Option<f64>,
    pub budget_iterations: u64,
}

/// The compiled OMPL planner program.
#[derive(Debug, Clone)]
pub struct OmplPeer {
    exe: PathBuf,
}

impl OmplPeer {
    /// Builds the peer in `dir` (about 5 s with g++, skipped when the same sources were
    /// built there before). [`PeerError::OmplNotInstalled`] when OMPL's headers are absent.
    pub fn build(dir: &Path) -> Result<Self, PeerError> {
        let mut flags = ompl_include_flags().ok_or(PeerError::OmplNotInstalled)?;
        flags.push("-lompl".to_owned());
        let exe = build_program(
            dir,
            "tandem_ompl_planner",
            ("ompl_planner.cpp", OMPL_PLANNER_CPP),
            &flags,
        )?;
        Ok(Self { exe })
    }

    /// Runs `planner` on the problem file with OMPL's generators seeded from `seed`: once
    /// until the first exact solution (at most `first_solution_cap`), once for `budget`.
    /// With `r_nearest`, OMPL rewires within the RRT* radius instead of its default
    /// k-nearest neighbours.
    pub fn run(
        &self,
        problem_file: &Path,
        planner: OmplPlanner,
        seed: u64,
        budget: Duration,
        first_solution_cap: Duration,
        r_nearest: bool,
    ) -> Result<PlannerFigures, PeerError> {
        let mut command = Command::new(&self.exe);
        command
            .arg(problem_file)
            .args(["--planner", planner.flag(), "--seed", &seed.to_string()])
            .args(["--budget-s", &budget.as_secs_f64().to_string()])
            .args([
                "--first-cap-s",
                &first_solution_cap.as_secs_f64().to_string(),
            ]);
        if r_nearest {
            command.arg("--r-nearest");
        }
        let output = command.output()?;
        let program = "tandem_ompl_planner".to_owned();
        if !output.status.success() {
            return Err(PeerError::Run {
                program,
                stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
            });
        }
        let text = String::from_utf8_lossy(&output.stdout);
        let values: HashMap<&str, f64> = text
            .lines()
            .filter_map(|line| {
                let (key, value) = line.split_once(' ')?;
                Some((key, parse_c_float(value)?))
            })
            .collect();
        let get = |key: &str| {
            values.get(key).copied().ok_or_else(|| PeerError::Output {
                program: program.clone(),
                detail: format!("no `{key}` in {text:?}"),
            })
        };
        let finite = |v: f64| v.is_finite().then_some(v);
        Ok(PlannerFigures {
            first_solution_s: finite(get("first_solution_s")?),
            first_solution_cost: finite(get("first_solution_cost")?),
            first_solution_iterations: get("first_solution_iterations")? as u64,
            budget_cost: finite(get("budget_cost")?),
            budget_iterations: get("budget_iterations")? as u64,
        })
    }
}

/// `printf("%g")` output, including `inf`, `-inf` and `nan`.
fn parse_c_float(s: &str) -> Option<f64> {
    match s.trim() {
        "inf" => Some(f64::INFINITY),
        "-inf" => Some(f64::NEG_INFINITY),
        "nan" | "-nan" => Some(f64::NAN),
        other => other.parse().ok(),
    }
}

/// What the C++ port says about one path: per-state validity and per-edge cost.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredPath {
    pub states_valid: Vec<bool>,
    /// `None` for an invalid edge.
    pub edge_costs: Vec<Option<f64>>,
}

/// The C++ port of the validity check and the cost as a standalone scorer (no OMPL).
#[derive(Debug, Clone)]
pub struct CostScorer {
    exe: PathBuf,
}

impl CostScorer {
    pub fn build(dir: &Path) -> Result<Self, PeerError> {
        let exe = build_program(
            dir,
            "tandem_score_paths",
            ("score_paths.cpp", SCORE_PATHS_CPP),
            &[],
        )?;
        Ok(Self { exe })
    }

    /// Prices every path of `paths` on the problem file's grid.
    pub fn score(
        &self,
        problem_file: &Path,
        paths: &[Vec<Point2<f64>>],
    ) -> Result<Vec<ScoredPath>, PeerError> {
        let paths_file = problem_file.with_extension("paths");
        let mut text = String::new();
        for path in paths {
            text.push_str(&path.len().to_string());
            for p in path {
                text.push_str(&format!(" {} {}", p.x, p.y));
            }
            text.push('\n');
        }
        std::fs::write(&paths_file, text)?;
        let output = Command::new(&self.exe)
            .arg(problem_file)
            .arg(&paths_file)
            .output()?;
        let program = "tandem_score_paths".to_owned();
        if !output.status.success() {
            return Err(PeerError::Run {
                program,
                stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
            });
        }
        let stdout = String::from_utf8_lossy(&output.stdout);
        let scored: Vec<ScoredPath> = stdout
            .lines()
            .zip(paths)
            .map(|(line, path)| {
                let tokens: Vec<&str> = line.split_whitespace().collect();
                let n = path.len();
                if tokens.len() != n + n.saturating_sub(1) {
                    return Err(PeerError::Output {
                        program: program.clone(),
                        detail: format!("{} tokens for a {n}-state path", tokens.len()),
                    });
                }
                let edge_costs = tokens[n..]
                    .iter()
                    .map(|t| {
                        parse_c_float(t)
                            .map(|c| c.is_finite().then_some(c))
                            .ok_or_else(|| PeerError::Output {
                                program: program.clone(),
                                detail: format!("bad cost {t:?}"),
                            })
                    })
                    .collect::<Result<_, _>>()?;
                Ok(ScoredPath {
                    states_valid: tokens[..n].iter().map(|t| *t == "1").collect(),
                    edge_costs,
                })
            })
            .collect::<Result<_, _>>()?;
        if scored.len() != paths.len() {
            return Err(PeerError::Output {
                program,
                detail: format!("{} lines for {} paths", scored.len(), paths.len()),
            });
        }
        Ok(scored)
    }
}

/// The synthetic map of the comparison: `size_m` × `size_m` at `resolution_m`, smooth
/// traversability between 0.45 and 1.0, `obstacles` blocked discs and boxes (0.3–1.4 m)
/// placed from `seed`, and the corners (0.6, 0.6) and (size − 0.6, size − 0.6) kept clear
/// for the start and the goal.
pub fn obstacle_field(size_m: f64, resolution_m: f64, obstacles: usize, seed: u64) -> Grid<f32> {
    let geo = GridGeometry::covering(
        Point2::new(0.0, 0.0),
        Point2::new(size_m, size_m),
        resolution_m,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let waves: Vec<(f64, f64, f64)> = (0..3)
        .map(|_| {
            (
                rng.random_range(0.3..1.2),
                rng.random_range(0.3..1.2),
                rng.random_range(0.0..std::f64::consts::TAU),
            )
        })
        .collect();
    let clear = [
        Point2::new(0.6, 0.6),
        Point2::new(size_m - 0.6, size_m - 0.6),
    ];
    let mut shapes = Vec::with_capacity(obstacles);
    while shapes.len() < obstacles {
        let centre = Point2::new(rng.random_range(0.0..size_m), rng.random_range(0.0..size_m));
        let half = nalgebra::Vector2::new(rng.random_range(0.15..0.7), rng.random_range(0.15..0.7));
        let disc = rng.random_bool(0.4);
        // Keep 1 m around the start and the goal free of obstacle bounding boxes.
        if clear
            .iter()
            .all(|c| (c.x - centre.x).abs() > half.x + 1.0 || (c.y - centre.y).abs() > half.y + 1.0)
        {
            shapes.push((centre, half, disc));
        }
    }
    let mut grid = Grid::filled(geo, 1.0f32);
    for cell in geo.bounds().iter() {
        let p = geo.center_of(cell);
        let blocked = shapes.iter().any(|&(c, half, disc)| {
            let d = p - c;
            if disc {
                d.norm() <= half.x
            } else {
                d.x.abs() <= half.x && d.y.abs() <= half.y
            }
        });
        grid[cell] = if blocked {
            0.0
        } else {
            let wave: f64 = waves
                .iter()
                .map(|&(kx, ky, phase)| (kx * p.x + phase).sin() * (ky * p.y).cos())
                .sum::<f64>()
                / waves.len() as f64;
            (0.725 + 0.275 * wave) as f32
        };
    }
    grid
}

/// How [`compare`] runs each planner.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    pub seeds: Vec<u64>,
    /// The "cost at" budget (100 ms in the issue).
    pub budget: Duration,
    pub first_solution_cap: Duration,
    /// Our planner's configuration; `seed` is replaced per run. Its `max_step_m` and
    /// `goal_bias` are what OMPL gets as `range` and goal bias.
    pub rrt: RrtStarConfig,
    /// Also run both OMPL planners with r-nearest rewiring (rows of their own). OMPL's
    /// default k-nearest RRT* prices `36·ln n` neighbours per state however far they are;
    /// within the RRT* radius it is much faster, so this is the stronger peer.
    pub ompl_r_nearest: bool,
}

impl Default for CompareOptions {
    fn default() -> Self {
        Self {
            seeds: (0..10).collect(),
            budget: Duration::from_millis(100),
            first_solution_cap: Duration::from_secs(10),
            rrt: RrtStarConfig::default(),
            ompl_r_nearest: true,
        }
    }
}

/// Ours on one seed. `figures` are the tree's (no shortcut, as OMPL's); `shortcut_cost` is
/// the returned path after our shortcutting, and `shortcut_s` the time that took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OursFigures {
    pub figures: PlannerFigures,
    pub shortcut_cost: Option<f64>,
    pub shortcut_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SeedRow {
    pub seed: u64,
    pub ours: OursFigures,
    /// (planner label, figures); empty when OMPL is not available.
    pub peers: Vec<(String, PlannerFigures)>,
}

/// Every seed of one map.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub map: String,
    pub budget: Duration,
    pub rows: Vec<SeedRow>,
    /// Why OMPL did not run, if it did not.
    pub peer_missing: Option<String>,
}

/// Median, min and max of the finite values, and how many values were finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    pub max: f64,
    pub count: usize,
    pub of: usize,
}

impl Spread {
    /// The median counts missing values as +inf (a seed without a solution is the worst);
    /// min and max are over the finite values.
    pub fn of(values: impl IntoIterator<Item = Option<f64>>) -> Self {
        let mut all: Vec<f64> = values
            .into_iter()
            .map(|v| v.filter(|x| x.is_finite()).unwrap_or(f64::INFINITY))
            .collect();
        all.sort_by(f64::total_cmp);
        let finite: Vec<f64> = all.iter().copied().filter(|v| v.is_finite()).collect();
        let median = if all.is_empty() {
            f64::NAN
        } else if all.len() % 2 == 1 {
            all[all.len() / 2]
        } else {
            (all[all.len() / 2 - 1] + all[all.len() / 2]) / 2.0
        };
        Self {
            median,
            min: finite.first().copied().unwrap_or(f64::NAN),
            max: finite.last().copied().unwrap_or(f64::NAN),
            count: finite.len(),
            of: all.len(),
        }
    }
}

/// One planner's medians on one map.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerSummary {
    pub planner: String,
    pub first_solution_ms: Spread,
    pub first_solution_cost: Spread,
    pub first_solution_iterations: Spread,
    pub budget_cost: Spread,
    pub budget_iterations: Spread,
}

impl Comparison {
    pub fn summaries(&self) -> Vec<PlannerSummary> {
        let summarise = |planner: String, figures: Vec<PlannerFigures>| PlannerSummary {
            planner,
            first_solution_ms: Spread::of(
                figures.iter().map(|f| f.first_solution_s.map(|s| s * 1e3)),
            ),
            first_solution_cost: Spread::of(figures.iter().map(|f| f.first_solution_cost)),
            first_solution_iterations: Spread::of(
                figures
                    .iter()
                    .map(|f| Some(f.first_solution_iterations as f64)),
            ),
            budget_cost: Spread::of(figures.iter().map(|f| f.budget_cost)),
            budget_iterations: Spread::of(figures.iter().map(|f| Some(f.budget_iterations as f64))),
        };
        let mut out = vec![summarise(
            "ours RRT*".to_owned(),
            self.rows.iter().map(|r| r.ours.figures).collect(),
        )];
        let labels: Vec<String> = self
            .rows
            .first()
            .map(|r| r.peers.iter().map(|(l, _)| l.clone()).collect())
            .unwrap_or_default();
        for (k, label) in labels.into_iter().enumerate() {
            out.push(summarise(
                label,
                self.rows
                    .iter()
                    .filter_map(|r| r.peers.get(k).map(|p| p.1))
                    .collect(),
            ));
        }
        out
    }

    /// Median cost of our shortcut paths at the budget.
    pub fn shortcut_cost(&self) -> Spread {
        Spread::of(self.rows.iter().map(|r| r.ours.shortcut_cost))
    }

    pub fn shortcut_ms(&self) -> Spread {
        Spread::of(self.rows.iter().map(|r| Some(r.ours.shortcut_s * 1e3)))
    }

    /// The summary of the planner labelled `label`.
    pub fn summary(&self, label: &str) -> Option<PlannerSummary> {
        self.summaries().into_iter().find(|s| s.planner == label)
    }

    /// A printable table: one line per planner, then the ratios against each OMPL planner.
    pub fn table(&self) -> String {
        let budget_ms = self.budget.as_secs_f64() * 1e3;
        let mut s = format!(
            "{} ({} seeds)\n  {:<30} {:>28} {:>7} {:>34} {:>7}\n",
            self.map,
            self.rows.len(),
            "planner",
            "first solution ms med [min-max]",
            "iters",
            format!("cost at {budget_ms:.0} ms med [min-max]"),
            "iters"
        );
        let summaries = self.summaries();
        let fmt = |sp: &Spread, digits: usize| {
            let solved = if sp.count < sp.of {
                format!(" ({}/{})", sp.count, sp.of)
            } else {
                String::new()
            };
            format!(
                "{:.d$} [{:.d$}-{:.d$}]{solved}",
                sp.median,
                sp.min,
                sp.max,
                d = digits
            )
        };
        for sm in &summaries {
            s.push_str(&format!(
                "  {:<30} {:>28} {:>7.0} {:>34} {:>7.0}\n",
                sm.planner,
                fmt(&sm.first_solution_ms, 2),
                sm.first_solution_iterations.median,
                fmt(&sm.budget_cost, 3),
                sm.budget_iterations.median
            ));
        }
        s.push_str(&format!(
            "  {:<30} {:>28} {:>7} {:>34}   shortcut {:.2} ms\n",
            "ours RRT* + shortcut",
            "",
            "",
            fmt(&self.shortcut_cost(), 3),
            self.shortcut_ms().median
        ));
        let ours = &summaries[0];
        for peer in &summaries[1..] {
            let cost = if peer.budget_cost.median.is_finite() {
                format!(
                    "{:.4}x (shortcut {:.4}x)",
                    ours.budget_cost.median / peer.budget_cost.median,
                    self.shortcut_cost().median / peer.budget_cost.median
                )
            } else {
                "- (OMPL has no solution at the median)".to_owned()
            };
            s.push_str(&format!(
                "  ours / {:<27} first solution {:.3}x, cost at {budget_ms:.0} ms {cost}\n",
                peer.planner,
                ours.first_solution_ms.median / peer.first_solution_ms.median,
            ));
        }
        if let Some(why) = &self.peer_missing {
            s.push_str(&format!("  OMPL not run: {why}\n"));
        }
        s
    }
}

fn ours(
    cost: &TraversabilityCost,
    problem: &PeerProblem<'_>,
    config: RrtStarConfig,
    options: &CompareOptions,
) -> Result<OursFigures, PeerError> {
    let tree_config = RrtStarConfig {
        shortcut: false,
        ..config
    };
    let started = Instant::now();
    let planner = RrtStar::new(cost, cost, cost.sampling_bounds(), tree_config).map_err(|e| {
        PeerError::Output {
            program: "RrtStar::new".to_owned(),
            detail: e.to_string(),
        }
    })?;
    let first = planner.plan(
        problem.start,
        problem.goal,
        &Termination::time(options.first_solution_cap).or_first_solution(),
    );
    let first_s = started.elapsed().as_secs_f64();
    let solved = first.status == PlannerStatus::ExactSolution;

    let planner = RrtStar::new(
        cost,
        cost,
        cost.sampling_bounds(),
        RrtStarConfig {
            shortcut: true,
            ..config
        },
    )
    .map_err(|e| PeerError::Output {
        program: "RrtStar::new".to_owned(),
        detail: e.to_string(),
    })?;
    let started = Instant::now();
    let budget = planner.plan(
        problem.start,
        problem.goal,
        &Termination::time(options.budget),
    );
    let total_s = started.elapsed().as_secs_f64();
    let budget_solved = budget.status == PlannerStatus::ExactSolution;
    Ok(OursFigures {
        figures: PlannerFigures {
            first_solution_s: solved.then_some(first_s),
            first_solution_cost: solved.then_some(first.cost.0),
            first_solution_iterations: first.iterations as u64,
            budget_cost: budget_solved.then_some(budget.tree_cost.0),
            budget_iterations: budget.iterations as u64,
        },
        shortcut_cost: budget_solved.then_some(budget.cost.0),
        shortcut_s: (total_s - options.budget.as_secs_f64()).max(0.0),
    })
}

/// Runs ours and (when `peer` is given) OMPL's RRT* and Informed RRT* on every seed,
/// interleaved per seed so machine load hits all planners alike. `work_dir` receives the
/// problem file.
pub fn compare(
    map: &str,
    problem: &PeerProblem<'_>,
    peer: Result<&OmplPeer, &PeerError>,
    work_dir: &Path,
    options: &CompareOptions,
) -> Result<Comparison, PeerError> {
    let cost = TraversabilityCost::new(problem.traversability, problem.params)?;
    std::fs::create_dir_all(work_dir)?;
    let problem_file = work_dir.join(format!(
        "{}.problem",
        map.replace(|c: char| !c.is_ascii_alphanumeric(), "_")
    ));
    let problem = PeerProblem {
        max_step_m: options.rrt.max_step_m,
        goal_bias: options.rrt.goal_bias,
        ..*problem
    };
    problem.write(&problem_file)?;
    let mut planners = vec![
        (OmplPlanner::RrtStar, false),
        (OmplPlanner::InformedRrtStar, false),
    ];
    if options.ompl_r_nearest {
        planners.push((OmplPlanner::RrtStar, true));
        planners.push((OmplPlanner::InformedRrtStar, true));
    }
    let mut rows = Vec::with_capacity(options.seeds.len());
    for &seed in &options.seeds {
        let config = RrtStarConfig {
            seed,
            ..options.rrt
        };
        let ours = ours(&cost, &problem, config, options)?;
        let mut peers = Vec::new();
        if let Ok(peer) = peer {
            for &(planner, r_nearest) in &planners {
                let figures = peer.run(
                    &problem_file,
                    planner,
                    seed,
                    options.budget,
                    options.first_solution_cap,
                    r_nearest,
                )?;
                let label = if r_nearest {
                    format!("{} r-nearest", planner.name())
                } else {
                    planner.name().to_owned()
                };
                peers.push((label, figures));
            }
        }
        rows.push(SeedRow { seed, ours, peers });
    }
    Ok(Comparison {
        map: map.to_owned(),
        budget: options.budget,
        rows,
        peer_missing: peer.err().map(ToString::to_string),
    })
}
