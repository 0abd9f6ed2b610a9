//! `faults`: runs the fault matrix ([`tandem::matrix`]) and prints it as a table; with
//! `--out FILE` also writes it as JSON, one object per row. Needs root (network
//! namespaces). Exit 0 when every row passed, 1 otherwise.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use tandem::matrix::{MatrixConfig, Row, RowResult, run_row, table};

#[derive(Debug, Parser)]
#[command(about = "Run Tandem's fault matrix in network namespaces (root)")]
struct Args {
    /// Where to write the rows as JSON.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Rows to run (repeatable); all when absent.
    #[arg(long = "row", value_enum)]
    rows: Vec<Row>,
    #[arg(long, default_value_t = 2)]
    seed: u64,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
}

fn main() -> ExitCode {
    link::cli::init_logging();
    let args = Args::parse();
    match run(&args) {
        Ok(all_passed) => {
            if all_passed {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: &Args) -> anyhow::Result<bool> {
    let exe = std::env::current_exe()?;
    let config = MatrixConfig {
        bins: tandem::matrix::bin_dir_of(&exe)?,
        seed: args.seed,
        rate: args.rate,
    };
    let rows = if args.rows.is_empty() {
        Row::ALL.to_vec()
    } else {
        args.rows.clone()
    };
    let mut results: Vec<RowResult> = Vec::new();
    for row in rows {
        eprintln!("== fault row {}", row.name());
        results.push(run_row(row, &config)?);
        println!("{}", table(&results));
        if let Some(out) = &args.out {
            std::fs::write(out, serde_json::to_string_pretty(&results)?)?;
        }
    }
    Ok(results.iter().all(RowResult::passed))
}
