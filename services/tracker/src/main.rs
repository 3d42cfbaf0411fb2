//! magtrack-tracker: configuration, logging, then `run` until SIGINT or SIGTERM.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use clap::Parser;

/// The tracker service: samples → poses over iceoryx2.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    config: magtrack_tracker::Config,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let shutdown = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&shutdown))?;
    }
    magtrack_tracker::run(&cli.config, &shutdown)
}
