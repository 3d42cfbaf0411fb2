//! The gateway's command line (`magtrack-gateway`, and `magtrack up` runs the same):
//! configuration, logging, then `run` on a tokio runtime until SIGINT or SIGTERM.

use std::process::ExitCode;

use clap::Parser;

/// The gateway: magtrack's services over HTTP and WebSocket, and a browser page.
#[derive(Debug, Parser)]
#[command(name = "magtrack-gateway", version, about)]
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
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("magtrack-gateway: error: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(crate::run(cli.config, shutdown_signal())) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("magtrack-gateway: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        Err(_) => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
