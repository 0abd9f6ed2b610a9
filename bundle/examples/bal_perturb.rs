//! Writes a seeded hard perturbation of a BAL file, for the bundle adjuster and a peer
//! (Ceres' `bundle_adjuster`) to start from the identical problem:
//!
//! ```text
//! cargo run -p bundle --release --example bal_perturb -- IN OUT --seed 1 \
//!     --max-rotation-deg 1 --max-translation-m 0.5 --max-point-m 0.5
//! ```
//!
//! Prints the initial RMS reprojection error (px) and cost (`0.5 Σ |r|²`, as Ceres
//! reports it) of the written file.

use std::path::PathBuf;

use anyhow::Context;
use bundle::bal::{self, BoundedPerturbation, Perturbation};
use clap::Parser;

#[derive(Debug, Parser)]
struct Args {
    input: PathBuf,
    output: PathBuf,
    #[arg(long)]
    seed: u64,
    #[arg(long)]
    max_rotation_deg: f64,
    #[arg(long)]
    max_translation_m: f64,
    #[arg(long)]
    max_point_m: f64,
    /// Gaussian noise with these as sigmas instead (per axis; unbounded).
    #[arg(long)]
    gaussian: bool,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let mut problem = bal::read(&args.input)?;
    if args.gaussian {
        problem.perturb(&Perturbation {
            rotation_sigma_deg: args.max_rotation_deg,
            translation_sigma_m: args.max_translation_m,
            point_sigma_m: args.max_point_m,
            seed: args.seed,
        });
    } else {
        problem.perturb_bounded(&BoundedPerturbation {
            max_rotation_deg: args.max_rotation_deg,
            max_translation_m: args.max_translation_m,
            max_point_m: args.max_point_m,
            seed: args.seed,
        });
    }
    problem.write(&args.output)?;
    // What a reader of the file gets, not the in-memory copy.
    let written = bal::read(&args.output)?
        .to_problem()
        .context("perturbed problem")?;
    let rms_px = written.rms_px();
    let cost = 0.5 * rms_px * rms_px * written.num_observations() as f64;
    println!("initial_rms_px {rms_px:.4} initial_cost {cost:.6e}");
    Ok(())
}
