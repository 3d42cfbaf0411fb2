//! The gateway's command line (`magtrack-gateway`, and `magtrack up` runs the same):
//! its configuration, then `run` on a tokio runtime until SIGINT or SIGTERM (`magtrack_process`).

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
    magtrack_process::service_main("magtrack-gateway", |shutdown| {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .map_err(|e| anyhow::anyhow!("cannot start the runtime: {e}"))?;
        runtime.block_on(crate::run(cli.config, shutdown))
    })
}
