//! The tracker's command line (`magtrack-tracker`, and `magtrack up` runs the same):
//! configuration, logging, then `run` until SIGINT or SIGTERM.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use clap::Parser;

/// The tracker service: samples → poses over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "magtrack-tracker", version, about)]
struct Cli {
    #[command(flatten)]
    config: crate::Config,
}

/// Runs the command line `args` (the program name first) to its exit code.
pub fn main(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    let cli = Cli::parse_from(args);
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .try_init();
    let shutdown = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(signal, Arc::clone(&shutdown)) {
            eprintln!("magtrack-tracker: error: cannot install the signal handler: {e}");
            return ExitCode::FAILURE;
        }
    }
    match crate::run(&cli.config, &shutdown) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("magtrack-tracker: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
