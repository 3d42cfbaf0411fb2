//! The acquisition's command line (`magtrack-acquisition`, and `magtrack up` runs the same):
//! the board (or a recording) → calibrated samples on iceoryx2.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::{Config, SourceConfig};
use anyhow::Context;
use clap::Parser;
use magtrack_board::RawConfig;
use magtrack_wire::Names;

/// The acquisition service: reads the magnetometer board or replays a recording, publishes
/// calibrated samples and status, answers control requests, records and calibrates.
#[derive(Debug, Parser)]
#[command(name = "magtrack-acquisition", version, about)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["device", "replay"])))]
struct Cli {
    /// Serial device, the simulator's pty or its --link (re-opened after a disconnect).
    #[arg(long)]
    device: Option<PathBuf>,
    /// Replay a recording instead of reading a device.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// With --replay: no pacing.
    #[arg(long, requires = "replay")]
    as_fast_as_possible: bool,
    /// Folder of the recordings.
    #[arg(long, default_value = "recordings")]
    recordings: PathBuf,
    /// Free space (MB) the recordings folder needs for a recording to start; a running
    /// recording stops cleanly below half of it (0: only a full disk stops it).
    #[arg(long, default_value_t = crate::config::DEFAULT_MIN_FREE_MB)]
    min_free_mb: u64,
    /// A calibration document applied from the start.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Configuration TOML of the sensor array (the tracker's --geometry); the shipped defaults
    /// if absent. Recordings carry its sensor positions; self-calibration refines on it.
    #[arg(long)]
    geometry: Option<PathBuf>,
    /// Sample rate, Sa/s (1–200).
    #[arg(long, default_value_t = DEFAULT_RATE_HZ)]
    rate: u16,
    /// Field range, ±µT (200 or 500). The paper's application uses the smaller, finer one.
    #[arg(long, default_value_t = DEFAULT_RANGE_UT)]
    range: u16,
    /// On-board averaging (1, 2, 4, 8, 16).
    #[arg(long, default_value_t = DEFAULT_FILTER)]
    filter: u8,
    /// Do not start streaming at connection.
    #[arg(long)]
    no_stream: bool,
    /// Service namespace (default: $MAGTRACK_NAMESPACE, else none).
    #[arg(long)]
    namespace: Option<String>,
    /// State folder: the board settings and the calibration changed at run time are saved there
    /// as they change and restored at start, over --rate, --range, --filter and --calibration
    /// (default: none, nothing saved; ignored with --replay, whose recording says both).
    #[arg(long)]
    state: Option<PathBuf>,
}

/// `--rate`'s default, Sa/s.
pub const DEFAULT_RATE_HZ: u16 = 200;
/// `--range`'s default, ±µT.
pub const DEFAULT_RANGE_UT: u16 = 200;
/// `--filter`'s default.
pub const DEFAULT_FILTER: u8 = 1;

fn config_from(cli: Cli) -> anyhow::Result<Config> {
    let raw = RawConfig { rate_hz: cli.rate, range_ut: cli.range, averaging: cli.filter, streaming: !cli.no_stream };
    let board = raw.validate().map_err(|code| {
        anyhow::anyhow!("invalid board settings ({code:?}): --rate 1–200, --range 200 or 500, --filter 1, 2, 4, 8, 16")
    })?;
    let source = match (cli.device, cli.replay) {
        (Some(d), None) => SourceConfig::Device(d),
        (None, Some(path)) => SourceConfig::Replay { path, as_fast_as_possible: cli.as_fast_as_possible },
        _ => anyhow::bail!("give exactly one of --device and --replay"),
    };
    let geometry = match &cli.geometry {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            magtrack_physics::Config::from_toml(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => magtrack_physics::Config::defaults(),
    };
    Ok(Config {
        source,
        geometry,
        names: cli.namespace.as_deref().map(Names::new).unwrap_or_else(Names::from_env),
        recordings: cli.recordings,
        calibration: cli.calibration,
        min_free_bytes: cli.min_free_mb.saturating_mul(crate::recorder::BYTES_PER_MB),
        board,
        state: cli.state,
    })
}

/// Runs the command line `args` (the program name first) to its exit code.
pub fn main(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    let cli = Cli::try_parse_from(args).unwrap_or_else(|e| e.exit());
    magtrack_process::service_main("magtrack-acquisition", |shutdown| {
        // Bad options do not heal by a restart.
        let config = config_from(cli).map_err(|e| magtrack_process::ConfigError::new(format!("{e:#}")))?;
        crate::run(config, shutdown)
    })
}
