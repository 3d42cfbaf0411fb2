//! `magtrack`: the user's command — `up` (the whole system), `track` (samples CSV → poses CSV),
//! `analyze` (offline tables, figures, report), `export` and `calibrate` (recordings); `__service` runs one service (used by `up`).

mod up;

use magtrack_analysis::{analyze, recordings, track};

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
    /// Start the whole system: (simulated) board, acquisition, tracker, outlets, gateway.
    Up(up::UpArgs),
    /// Track every sample of a samples CSV and write a poses CSV.
    Track(track::TrackArgs),
    /// Track every sample with 15 then 9 parameters and write tables, figures and a report.
    Analyze(analyze::AnalyzeArgs),
    /// Convert a recording into the samples CSV that track and analyze read.
    Export(recordings::ExportArgs),
    /// Fit a calibration from the recording of a calibration session.
    Calibrate(recordings::CalibrateArgs),
    /// Run one service with its own arguments (what `up` starts).
    #[command(name = "__service", hide = true)]
    Service {
        /// simulator, acquisition, tracker, outlets or gateway.
        name: String,
        /// The service's arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
}

/// Runs one service's command line in this process.
fn service(name: &str, args: Vec<std::ffi::OsString>) -> std::process::ExitCode {
    // Started by `up`: die with it, even when it is killed without a chance to stop us.
    if let Ok(parent) = std::env::var(up::PARENT_ENV) {
        let _ = rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM));
        // The parent may have died before the line above: then we were re-parented already.
        if rustix::process::getppid().map(|p| p.as_raw_nonzero().get().to_string()) != Some(parent) {
            return std::process::ExitCode::FAILURE;
        }
    }
    let argv = |program: &str| std::iter::once(std::ffi::OsString::from(program)).chain(args.clone());
    match name {
        "simulator" => magtrack_simulator::cli::main(argv("magtrack-simulator")),
        "tracker" => magtrack_tracker::cli::main(argv("magtrack-tracker")),
        "acquisition" => magtrack_acquisition::cli::main(argv("magtrack-acquisition")),
        "gateway" => magtrack_gateway::cli::main(argv("magtrack-gateway")),
        "outlets" => magtrack_outlets::cli::main(argv("magtrack-outlets")),
        other => {
            eprintln!(
                "magtrack: error: no service {other:?}; the services are simulator, acquisition, tracker, outlets, gateway"
            );
            std::process::ExitCode::FAILURE
        }
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Service { name, args } => return service(&name, args),
        Command::Up(args) => up::run(&args),
        Command::Export(args) => recordings::export(&args),
        Command::Calibrate(args) => recordings::calibrate(&args),
        Command::Track(args) => track::run(&args),
        Command::Analyze(args) => analyze::run(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("magtrack: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
