//! The outlets' command line (`magtrack-outlets`, and `magtrack up` runs the same): its
//! configuration, then `run` until SIGINT or SIGTERM (`magtrack_process`).

use std::process::ExitCode;

use clap::Parser;

/// The outlets service: poses → OpenTrack, OSC, poses files.
#[derive(Debug, Parser)]
#[command(name = "magtrack-outlets", version, about)]
struct Cli {
    #[command(flatten)]
    config: crate::Config,
}

/// Runs the command line `args` (the program name first) to its exit code.
pub fn main(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    let cli = Cli::parse_from(args);
    magtrack_process::service_main("magtrack-outlets", |shutdown| crate::run(cli.config, shutdown))
}
