//! `fault-proxy`: forwards TCP connections with added latency both ways (see
//! [`tandem::proxy`]); the fault tests run it inside a robot's network namespace.

use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(about = "TCP proxy adding latency (delay ± jitter) in both directions")]
struct Args {
    #[arg(long)]
    listen: SocketAddr,
    #[arg(long)]
    upstream: SocketAddr,
    #[arg(long, default_value_t = 200)]
    delay_ms: u64,
    #[arg(long, default_value_t = 100)]
    jitter_ms: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[tokio::main]
async fn main() -> ExitCode {
    link::cli::init_logging();
    let args = Args::parse();
    let latency = tandem::proxy::Latency {
        delay: Duration::from_millis(args.delay_ms),
        jitter: Duration::from_millis(args.jitter_ms.min(args.delay_ms)),
    };
    match tandem::proxy::serve(args.listen, args.upstream, latency, args.seed).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fault-proxy: {e}");
            ExitCode::FAILURE
        }
    }
}
