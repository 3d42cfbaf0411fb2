//! `magtrack`: the user's command. Subcommands: `track` (samples CSV → poses CSV).
//! More (`up`, `analyze`, `export`) join as the services land.

mod samples;
mod track;

use clap::{Parser, Subcommand};

/// magtrack: 6-DoF tracking of a two-magnet assembly from a magnetometer array.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Track every sample of a samples CSV and write a poses CSV.
    Track(track::TrackArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Track(args) => track::run(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("magtrack: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
