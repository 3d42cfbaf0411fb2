//! `magtrack`: the user's command — `up` (the whole system), `track` (samples CSV → poses CSV),
//! `analyze` (offline tables, figures, report), `export` and `calibrate` (recordings); `__service` runs one service (used by `up`).

mod up;

use magtrack_analysis::{analyze, recordings, track};

use clap::{Parser, Subcommand};

/// magtrack: 6-DoF tracking of a two-magnet assembly from a magnetometer array.
///
/// `up` runs the whole system live (a simulated or a real board, acquisition, tracker, outlets,
/// gateway with the browser page); `track`, `analyze`, `export` and `calibrate` work on files
/// with no service running. Units everywhere: mm, µT, mA·m², degrees where named `_deg`.
/// The user's guide: docs/src (mdBook) in the repository.
#[derive(Debug, Parser)]
#[command(version, about, long_about, after_help = CLI_EXAMPLES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

const CLI_EXAMPLES: &str = "Examples:
  magtrack up                                     the whole system on the simulated board
  magtrack up --device /dev/magtrack-board        on a real board
  magtrack-simulator --scenario helical --csv samples.csv --samples 2000
  magtrack track --input samples.csv --output poses.csv
  magtrack analyze samples.csv --out report/
Each command's options: magtrack COMMAND --help.";

#[derive(Debug, Subcommand)]
enum Command {
    /// Start the whole system: (simulated) board, acquisition, tracker, outlets, gateway.
    ///
    /// Checks first what would fail forever (the namespace held by another `up`, the listen
    /// address taken or malformed, an unknown scenario) and exits non-zero naming it; then
    /// starts each service as its own process, prints `magtrack: page http://…/#token=…` and
    /// `magtrack: token …`, restarts a child that crashes, and stops them all on Ctrl-C
    /// (consumers first, the board last). Without --device the board is simulated on a
    /// pseudo-terminal. Each flag overrides its key of the --config file.
    #[command(after_help = "Examples:
  magtrack up
  magtrack up --device /dev/ttyACM0 --config deploy/magtrack.toml
  magtrack up --scenario calibration --speed 4 --listen 127.0.0.1:0
  magtrack up --namespace lab2 --listen 127.0.0.1:8751    a second system beside the first")]
    Up(up::UpArgs),
    /// Track every sample of a samples CSV and write a poses CSV.
    ///
    /// Modes: 15 (15-parameter fits: position, ambient field, both moments, their offset), 9
    /// (9-parameter fits with a known structure: position, ambient field, rotation), auto (15
    /// until the structure ⟨R⟩ settles, then the whole input again with 9). Positions mm, fields
    /// µT, moments mA·m². Bad input stops with the line and column, and no output file.
    #[command(after_help = "Examples:
  magtrack track --input samples.csv --output poses.csv
  magtrack track --input samples.csv --output poses.csv --mode 15 --save-structure structure.json
  magtrack track --input samples.csv --output poses.csv --structure structure.json --gaze-direction 0,0,-1")]
    Track(track::TrackArgs),
    /// Track every sample with 15 then 9 parameters and write tables, figures and a report.
    ///
    /// A 15-parameter pass over every sample, the structure ⟨R⟩ (median of the locked samples),
    /// a 9-parameter pass with it; then the paper's Tables II–IV (Markdown, CSV, JSON), its
    /// Figs. 5–11 and torsion (SVG) and an offline index.html in --out, on every core.
    #[command(after_help = "Examples:
  magtrack analyze samples.csv --out report/
  magtrack analyze samples.csv --out report/ --force --gaze-direction 0,0,-1 --threads 2")]
    Analyze(analyze::AnalyzeArgs),
    /// Convert a recording into the samples CSV that track and analyze read.
    ///
    /// The samples are the ones the live stream carried (the acquisition's own conversion,
    /// calibration included); samples with a saturated or unreadable sensor are left out.
    #[command(after_help = "Example:
  magtrack export recordings/run1.mtrec --csv samples.csv")]
    Export(recordings::ExportArgs),
    /// Fit a calibration from the recording of a calibration session.
    ///
    /// Without --refine: the board calibration (an ellipsoid per sensor from a recording of the
    /// array turned slowly in a uniform field, no magnet), a magtrack-calibration v1 document.
    /// With --refine: self-calibration, every sensor's offset, response (gains, misalignment)
    /// and position refined from recordings or samples CSVs of the tracked assembly moving
    /// (≥ 60 s of helical and eye-like motion), a magtrack-calibration-refinement v1 document
    /// for `track --correction`, `analyze --correction` or `PUT /api/v1/calibration/refine`.
    #[command(after_help = "Examples:
  magtrack calibrate recordings/calibration.mtrec --out calibration.json
  magtrack calibrate --refine recordings/helical.mtrec recordings/eye.mtrec --out refinement.json")]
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
